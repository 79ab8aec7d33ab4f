"""LiDAR-camera fusion tiers: ``lidar`` (mean of the cone's points in the box) and
``lidar-centroid`` (the cluster's axis, fitted with the cone's known radius).

Per frame, once: deskew the sweep to the left image's time with odometry, remove the
ground with Open3D's RANSAC plane, cluster with Open3D's DBSCAN, keep clusters of cone
height, project them into the left image.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import open3d as o3d

from fsai_tools.cones import ConeModel, model_for
from fsai_tools.geometry import (
    FloatArray,
    IntArray,
    invert_T,
    optical_depth,
    project,
    se2_apply,
    transform_points,
    world_to_vehicle,
)
from fsai_tools.pipelines.depth.base import (
    Estimate,
    FrameInput,
    check_boxes,
    left_camera,
    rig_lidar,
)


@dataclass(frozen=True)
class LidarConfig:
    """Segmentation parameters (metres); the LiDAR tiers' defaults, calib-check's own in
    :class:`fsai_tools.evals.calib.extrinsic.CalibOptions`."""

    ground_threshold: float = 0.06      # RANSAC inlier distance, and the lowest point kept
    ransac_iterations: int = 200
    dbscan_eps: float = 0.35
    dbscan_min_points: int = 2
    max_range: float = 40.0             # horizontal, from base_link
    max_point_height: float = 1.0       # points above the ground up to this enter DBSCAN
    max_cluster_height: float = 0.65
    max_cluster_width: float = 0.6      # diagonal of the cluster's x-y extent
    min_cluster_points: int = 1
    deskew: bool = True


@dataclass
class Segmentation:
    """The cone clusters of one sweep."""

    points: FloatArray     # (N, 3) cluster points (deskewed when a motion was given)
    labels: IntArray       # (N,) cluster index
    index: IntArray        # (N,) each point's row in the cloud given to :func:`segment`
    ground: tuple[FloatArray, float] | None   # upward unit normal and offset, or None


@dataclass
class Clusters:
    """A frame's cone clusters in base_link at the image time, and their image projection."""

    xyz: FloatArray        # (N, 3) cluster points
    label: IntArray        # (N,) cluster index
    uv: FloatArray         # (N, 2) pixels in the left image
    z_cam: FloatArray      # (N,) optical depth


def cloud_xyz(cloud: np.ndarray) -> FloatArray:
    """(N, 3) float64 x, y, z of a sweep's structured array."""
    xyz = np.empty((len(cloud), 3))
    xyz[:, 0], xyz[:, 1], xyz[:, 2] = cloud['x'], cloud['y'], cloud['z']
    return xyz


def deskew(cloud: np.ndarray, t_base_lidar: FloatArray, stamp_ns: int, ref_ns: int,
           pose_at: Callable[[FloatArray], FloatArray] | None, base: FloatArray | None = None,
           index: IntArray | None = None) -> FloatArray:
    """Points in base_link at ``ref_ns``, each moved by the odometry since its firing time.

    ``base`` may give the points already in base_link (at their firing poses); ``index``
    picks the points to move (rows of ``cloud`` and ``base``) without copying the sweep's
    other fields.
    """
    if base is None:
        base = transform_points(t_base_lidar, cloud_xyz(cloud if index is None else cloud[index]))
    elif index is not None:
        base = base[index]
    if pose_at is None:
        return base
    time_s = cloud['time'] if index is None else cloud['time'][index]
    times = stamp_ns + np.round(time_s.astype(float) * 1e9).astype(np.int64)
    poses = pose_at(np.append(times, ref_ns))
    if not np.isfinite(poses).all():
        return base
    return deskew_points(base, poses[:-1], poses[-1])


def deskew_points(base: FloatArray, fire: FloatArray, ref: FloatArray) -> FloatArray:
    """base_link points seen at their firing poses ``fire`` (N, 3), moved to the pose
    ``ref`` ((3,) or one per point): T_ref^-1 T_i applied to each point (SE(2), z kept)."""
    odom_xy = se2_apply(fire, base[:, :2])
    return np.column_stack([world_to_vehicle(ref, odom_xy), base[:, 2]])


def refine_plane(xyz: FloatArray, plane: FloatArray, threshold: float
                 ) -> tuple[FloatArray, float]:
    """Least-squares refit of a RANSAC plane on its inliers until they settle.

    Open3D's parallel RANSAC can return slightly different planes run to run; the refit
    makes the ground (and so every estimate) the same for the same cloud. Returns the
    upward unit normal and offset (height = p . n + offset).
    """
    n = plane[:3] / np.linalg.norm(plane[:3])
    d = plane[3] / np.linalg.norm(plane[:3])
    if n[2] < 0:
        n, d = -n, -d
    prev = None
    # a fixed subsample (enough, and the same every run), one row per coordinate so that
    # the inliers' mean and scatter are sums along contiguous rows
    sub = xyz[::4].T.copy()
    for _ in range(4):
        inl = np.abs(n @ sub + d) < threshold
        if np.count_nonzero(inl) < 3 or (prev is not None and np.array_equal(inl, prev)):
            break
        prev = inl
        pts = np.compress(inl, sub, axis=1)    # C-ordered (sub[:, inl] is not)
        c = pts.mean(axis=1)
        pts -= c[:, None]
        _, vecs = np.linalg.eigh(pts @ pts.T)   # smallest eigenvalue first: the normal
        n = vecs[:, 0] if vecs[2, 0] >= 0 else -vecs[:, 0]
        d = -float(n @ c)
    return n, float(d)


def _no_clusters(ground: tuple[FloatArray, float] | None) -> Segmentation:
    return Segmentation(np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int), ground)


def segment(xyz: FloatArray, cfg: LidarConfig,
            motion: Callable[[IntArray], FloatArray] | None = None) -> Segmentation:
    """Ground removal (RANSAC plane, refitted) and DBSCAN; the cone-sized clusters.

    ``xyz`` is the sweep in base_link. ``motion(index)`` deskews the points left after
    ground removal (the car moves in the ground plane, so the ground is found on the raw
    sweep and only the rest is moved).
    """
    x, y = xyz[:, 0], xyz[:, 1]
    keep = x * x + y * y < cfg.max_range * cfg.max_range
    kept_all = bool(keep.all())
    if not kept_all:            # (a boolean index copies, even when it keeps everything)
        xyz = xyz[keep]
    if len(xyz) < 10:
        return _no_clusters(None)
    o3d.utility.random.seed(0)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    plane, _ = pc.segment_plane(cfg.ground_threshold, 3, cfg.ransac_iterations)
    normal, offset = refine_plane(xyz, np.asarray(plane, float), cfg.ground_threshold)
    ground = (normal, offset)
    height = xyz @ normal + offset
    mask = (height > cfg.ground_threshold) & (height < cfg.max_point_height)
    index = np.flatnonzero(mask) if kept_all else np.flatnonzero(keep)[mask]
    rest = xyz[mask] if motion is None else motion(index)
    h_rest = height[mask]
    if len(rest) == 0:
        return _no_clusters(ground)
    labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rest)).cluster_dbscan(
        cfg.dbscan_eps, cfg.dbscan_min_points))
    n = int(labels.max()) + 1
    if n <= 0:
        return _no_clusters(ground)
    # per-cluster extremes by sorting once (ufunc.at is slow); noise (-1) sorts first
    order = np.argsort(labels, kind='stable')
    order = order[np.count_nonzero(labels < 0):]
    lab_s = labels[order]
    starts = np.flatnonzero(np.diff(lab_s, prepend=-1))
    vals = np.column_stack([h_rest, rest[:, :2]])[order]      # height, x, y
    top = np.maximum.reduceat(vals, starts, axis=0)
    low = np.minimum.reduceat(vals[:, 1:], starts, axis=0)
    width = np.hypot(top[:, 1] - low[:, 0], top[:, 2] - low[:, 1])
    good_run = (top[:, 0] <= cfg.max_cluster_height) & (width <= cfg.max_cluster_width)
    if cfg.min_cluster_points > 1:
        good_run &= np.diff(starts, append=len(order)) >= cfg.min_cluster_points
    good = np.zeros(n + 1, bool)          # the last entry stands for noise's -1
    good[lab_s[starts]] = good_run
    sel = good[labels]
    return Segmentation(rest[sel], labels[sel], index[sel], ground)


def clusters_for(frame: FrameInput, cfg: LidarConfig) -> Clusters | str:
    """The frame's clusters (cached on the frame), or the reason there are none."""
    key = 'lidar_clusters'
    if key in frame.cache:
        cached: Clusters | str = frame.cache[key]
        return cached
    rig = frame.rig
    if rig.lidar is None:
        out: Clusters | str = 'rig has no LiDAR'
    elif frame.cloud is None:
        out = 'frame has no cloud'
    elif len(frame.cloud) == 0:
        out = 'empty cloud'
    else:
        stamp = frame.t_ns + (frame.cloud_dt_ns or 0)
        c = frame.cloud
        t_base_lidar = rig.lidar.T_base_lidar
        raw = transform_points(t_base_lidar, cloud_xyz(c))

        def motion(idx: IntArray) -> FloatArray:
            return deskew(c, t_base_lidar, stamp, frame.t_ns, frame.odometry, base=raw,
                          index=idx)

        seg = segment(raw, cfg, motion if cfg.deskew and frame.odometry else None)
        left = left_camera(rig)
        cam = transform_points(invert_T(left.T_base_cam), seg.points)
        front = cam[:, 2] > 0.5
        cam = cam[front]
        uv, _ = project(left.K, cam)
        out = Clusters(seg.points[front], seg.labels[front], uv, cam[:, 2].copy())
    frame.cache[key] = out
    return out


def surface_radius(model: ConeModel, z: FloatArray) -> FloatArray:
    """The cone body's radius at the heights of its surface points (plate and tip clipped)."""
    radius: FloatArray = model.body_radius(np.clip(z, model.plate_thickness + 1e-3, model.height))
    return radius


def axis_behind_mean(mean_xy: FloatArray, sensor_xy: FloatArray, mean_radius: FloatArray
                     ) -> FloatArray:
    """(N, 2) cone axes pi/4 of the mean radius behind the mean of the visible surface
    points (the mean of a visible half circle), away from the sensor; vectorized."""
    away = np.atleast_2d(mean_xy) - sensor_xy
    dist = np.maximum(np.sqrt(np.sum(away * away, axis=1)), 1e-9)
    shift = away / dist[:, None] * (math.pi / 4) * np.asarray(mean_radius)[:, None]
    axes: FloatArray = mean_xy + shift
    return axes


def fit_axis(points: FloatArray, cls: str, sensor_xy: FloatArray) -> FloatArray:
    """Cone axis (x, y) from surface points and the model's radius at each point's height.

    Gauss-Newton on sum (|p - c| - r(z))^2, started at :func:`axis_behind_mean`.
    """
    model = model_for(cls)
    r = surface_radius(model, points[:, 2])
    xy = points[:, :2]
    mean = xy.mean(axis=0)
    away = mean - sensor_xy
    start: FloatArray = axis_behind_mean(mean[None], sensor_xy, np.array([float(np.mean(r))]))[0]
    c = start
    if len(points) < 3:
        return c
    for _ in range(10):
        d = xy - c
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-6)
        res = dist - r
        jac = -d / dist[:, None]
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        c = c + step
        if np.linalg.norm(step) < 1e-5:
            break
    # the axis lies behind the visible surface: otherwise keep the simple correction
    if np.dot(c - mean, away) < 0 or np.linalg.norm(c - mean) > 2 * model.body_base_radius:
        c = start
    return c


def _best_clusters(inside: npt.NDArray[np.bool_], cl: Clusters) -> IntArray:
    """Per box (a row of ``inside``, its cluster points), the cluster with most points in
    it, ties to the nearest (mean optical depth of its points in the box; DBSCAN's ids are
    assigned in thread order, so they must not decide); -1 where no point is in the box."""
    box, point = np.nonzero(inside)
    best = np.full(inside.shape[0], -1, int)
    if not len(box):
        return best
    width = int(cl.label.max()) + 1
    key = box * width + cl.label[point]          # (box, cluster) pairs, counted densely
    size = inside.shape[0] * width
    all_counts = np.bincount(key, minlength=size)
    pairs = np.flatnonzero(all_counts)
    counts = all_counts[pairs]
    depth = np.bincount(key, weights=cl.z_cam[point], minlength=size)[pairs] / counts
    pair_box = pairs // width
    order = np.lexsort((depth, -counts, pair_box))
    first = order[np.r_[True, pair_box[order][1:] != pair_box[order][:-1]]]
    best[pair_box[first]] = pairs[first] % width
    return best


class LidarTier:
    """``lidar`` (mode 'mean') or ``lidar-centroid`` (mode 'centroid')."""

    def __init__(self, mode: str = 'mean', cfg: LidarConfig | None = None) -> None:
        self.mode = mode
        self.name = 'lidar' if mode == 'mean' else 'lidar-centroid'
        self.cfg = cfg or LidarConfig()

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Per box: the cluster with most points inside it."""
        cl = clusters_for(frame, self.cfg)
        boxes = frame.corners
        if isinstance(cl, str):
            return [Estimate(i, reason=cl) for i in boxes.box_id]
        rig = frame.rig
        left = left_camera(rig)
        bx, why = check_boxes(boxes.xyxy, left.width, left.height)
        u, v = cl.uv[:, 0], cl.uv[:, 1]
        # every box against every cluster point at once (an unusable box, NaN, holds none)
        inside_all = ((u[None, :] >= bx[:, :1]) & (u[None, :] <= bx[:, 2:3])
                      & (v[None, :] >= bx[:, 1:2]) & (v[None, :] <= bx[:, 3:4]))
        best_of = _best_clusters(inside_all, cl)
        # each box's points of its cluster, box after box, in the clusters' order
        box_of, point = np.nonzero(inside_all & (cl.label[None, :] == best_of[:, None]))
        bounds = np.searchsorted(box_of, np.arange(len(bx) + 1))
        xyz, z_cam = cl.xyz[point], cl.z_cam[point]
        sensor_xy = rig_lidar(rig).T_base_lidar[:2, 3]
        out = []
        best_l, bounds_l = best_of.tolist(), bounds.tolist()
        for k, box_id in enumerate(boxes.box_id):
            best = best_l[k]
            if why[k] or best < 0:
                out.append(Estimate(box_id, reason=why[k] or 'no LiDAR points in the box'))
                continue
            s, e = bounds_l[k], bounds_l[k + 1]
            if self.mode == 'mean':     # the means (add.reduce / n is what .mean() runs)
                xy = np.add.reduce(xyz[s:e, :2], axis=0) / (e - s)
                z = float(np.add.reduce(z_cam[s:e]) / (e - s))
            else:
                xy = fit_axis(cl.xyz[cl.label == best], frame.box_classes[k], sensor_xy)
                z = float(optical_depth(left.T_base_cam, np.array([[xy[0], xy[1], 0.0]]))[0])
            out.append(Estimate(box_id, float(xy[0]), float(xy[1]), z,
                                extra={'lidar_points': int(e - s)}))
        return out
