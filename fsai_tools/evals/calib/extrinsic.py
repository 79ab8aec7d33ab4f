"""calib-check's LiDAR-camera fit: the extrinsic correction and the clock offset.

LiDAR cone clusters come from the LiDAR tier's own segmentation (:func:`segment`, with
calib-check's :class:`LidarConfig` values); each cluster's points are deskewed to the image
time with the tier's :func:`deskew_points` and its axis placed with the tier's
:func:`axis_behind_mean`. Residuals are the box centre column minus the axis column, and
the box top minus the projected apex (or the top keypoint where labelled), in pixels. The
correction (yaw, x, y of the LiDAR, the camera height) and the camera-LiDAR time offset are
found together by robust least squares over all frames, after a coarse search of the offset
over +-:data:`MAX_OFFSET_MS`; roll, pitch and height of the LiDAR come from the ground
planes the segmentation found.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from fsai_tools.cones import model_for
from fsai_tools.geometry import invert_T, make_T, project, rpy_to_matrix, transform_points
from fsai_tools.pipelines.depth.lidar import (
    LidarConfig,
    axis_behind_mean,
    deskew_points,
    segment,
    surface_radius,
)
from fsai_tools.rig import Rig

PoseAt = Callable[[np.ndarray], np.ndarray]
MAX_OFFSET_MS = 100.0       # the coarse search of the clock offset spans +-100 ms
OFFSET_STEP_MS = 10.0
COARSE_FRAMES = 100         # frames the coarse search looks at
GATES_PX = (60.0, 25.0, 12.0)
# absolute finite-difference steps: 0.01 deg, 0.01 cm, 0.01 cm, 0.01 cm, 0.05 ms (relative
# ones vanish at zero and drown in the nanosecond stamps)
STEPS = np.array([1e-2, 1e-2, 1e-2, 1e-2, 5e-2])


@dataclass
class Cluster:
    """A LiDAR cone cluster of one frame."""

    frame: int
    t_cam: int
    pts: np.ndarray          # (n, 3) in the LiDAR frame
    times: np.ndarray        # (n,) firing times, ns


def frame_clusters(cloud: np.ndarray, stamp_ns: int, frame: int, t_cam: int, rig: Rig,
                   cfg: LidarConfig) -> tuple[list[Cluster], tuple[np.ndarray, float] | None]:
    """Cone clusters of one sweep (segmented with the rig as given) and its ground plane
    (upward normal, offset in base_link)."""
    xyz = np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1).astype(float)
    seg = segment(transform_points(rig.lidar.T_base_lidar, xyz), cfg)
    out = []
    for k in np.unique(seg.labels):
        sel = seg.index[seg.labels == k]
        t = stamp_ns + np.round(cloud['time'][sel].astype(float) * 1e9).astype(np.int64)
        out.append(Cluster(int(frame), int(t_cam), xyz[sel], t))
    return out, seg.ground


class Model:
    """Projected cone axes of LiDAR clusters for an extrinsic correction and a time offset.

    Parameters p: yaw (deg), x, y (cm) of the correction applied on the base_link side
    (T_base_lidar' = C(p) T_base_lidar, after the ground's roll, pitch and height), the
    camera height change (cm) and the camera-LiDAR time offset (ms, positive when the
    camera stamps are late).
    """

    def __init__(self, rig: Rig, pose_at: PoseAt, ground: np.ndarray | None = None) -> None:
        self.rig, self.pose_at = rig, pose_at
        self.ground = np.eye(4) if ground is None else ground

    def correction(self, p: np.ndarray) -> np.ndarray:
        """C(p) = [yaw, x, y] composed after the ground's roll, pitch and height."""
        yaw_xy = make_T(rpy_to_matrix(0.0, 0.0, math.radians(p[0])), [p[1] / 100, p[2] / 100, 0])
        return yaw_xy @ self.ground

    def t_cam_base(self, p: np.ndarray) -> np.ndarray:
        """The left camera's T_cam_base with its height corrected by p[3] cm."""
        t = self.rig.left.T_base_cam.copy()
        t[2, 3] += p[3] / 100
        return invert_T(t)


class Batch:
    """(cluster, box or None, class) triples prepared once; projection and residuals are
    vectorized over all cones."""

    def __init__(self, model: Model, pairs: list[tuple[Cluster, np.ndarray | None, str]]
                 ) -> None:
        self.model = model
        rig = model.rig
        self.pairs = pairs
        pts = [c.pts for c, _, _ in pairs]
        self.idx = np.concatenate([np.full(len(x), i) for i, x in enumerate(pts)])
        self.n = len(pairs)
        self.base = transform_points(rig.lidar.T_base_lidar, np.concatenate(pts))
        self.fire = model.pose_at(np.concatenate([c.times for c, _, _ in pairs]))
        self.t_cam = np.array([c.t_cam for c, _, _ in pairs], float)
        self.models = [model_for(cls) for _, _, cls in pairs]
        self.height = np.array([m.height for m in self.models])
        self.top_z = np.array([m.body_top_z for m in self.models])
        b = np.full((len(pairs), 6), np.nan)
        for k, (_, box, _) in enumerate(pairs):
            if box is not None:
                b[k, :len(box)] = box
        kp_v, kp_u = b[:, 4], b[:, 5]
        self.has_kp = np.isfinite(kp_v) & np.isfinite(kp_u)
        # the top keypoint is a point of the cone model on its axis: exact when labelled;
        # otherwise the box centre column (axis at mid-height) and the box top (apex),
        # which perspective and the thin tip's pixel coverage bias by a pixel or two
        self.u_target = np.where(self.has_kp, kp_u, (b[:, 0] + b[:, 2]) / 2)
        self.u_z = np.where(self.has_kp, self.top_z, self.height / 2)
        self.v_target = np.where(self.has_kp, kp_v, b[:, 1])
        self.v_z = np.where(self.has_kp, self.top_z, self.height)
        self.cnt = np.bincount(self.idx, minlength=self.n)
        # the correction turns about z and moves in x-y only: heights, and so the cone's
        # radius at each point, do not depend on it
        c0 = model.correction(np.zeros(5))
        z = self.base @ c0[2, :3] + c0[2, 3]
        cls_of_point = np.array([cls for _, _, cls in pairs])[self.idx]
        rad = np.empty(len(z))
        for cls in set(cls_of_point):
            sel = cls_of_point == cls
            rad[sel] = surface_radius(model_for(cls), z[sel])
        self.r_mean = np.bincount(self.idx, rad, self.n) / self.cnt

    def axes(self, p: np.ndarray) -> np.ndarray:
        """(n, 2) cone axes in base_link at each image time (NaN where odometry is missing)."""
        m = self.model
        c = m.correction(p)
        base = self.base @ c[:3, :3].T + c[:3, 3]
        ref = m.pose_at(np.round(self.t_cam - p[4] * 1e6).astype(np.int64))[self.idx]
        xy = deskew_points(base, self.fire, ref)
        cx = np.bincount(self.idx, xy[:, 0], self.n) / self.cnt
        cy = np.bincount(self.idx, xy[:, 1], self.n) / self.cnt
        lidar_xy = (c @ m.rig.lidar.T_base_lidar)[:2, 3]
        return axis_behind_mean(np.stack([cx, cy], axis=1), lidar_xy, self.r_mean)

    def project(self, p: np.ndarray) -> np.ndarray:
        """(n, 2): each cone's axis projected (u at ``u_z``, v at ``v_z``); NaN where the
        odometry does not cover it. Keeps the axes in ``last_axes``."""
        self.last_axes = ax = self.axes(p)
        k = self.model.rig.left.K
        t_cb = self.model.t_cam_base(p)
        mid, _ = project(k, transform_points(t_cb, np.column_stack([ax, self.u_z])))
        top, _ = project(k, transform_points(t_cb, np.column_stack([ax, self.v_z])))
        return np.stack([mid[:, 0], top[:, 1]], axis=1)

    def residuals(self, p: np.ndarray) -> np.ndarray:
        """Projection minus the image targets, flattened (0 where not computable)."""
        r = (self.project(p) - np.stack([self.u_target, self.v_target], axis=1)).ravel()
        return np.where(np.isfinite(r), r, 0.0)


class Matcher:
    """Pairs each frame's clusters with its boxes for a given correction; the per-frame
    projections are prepared once and reused for every correction tried."""

    def __init__(self, model: Model, clusters: dict[int, list[Cluster]],
                 boxes: dict[int, pd.DataFrame]) -> None:
        self.model = model
        self.frames: list[tuple[list[Cluster], Batch, np.ndarray, list[str]]] = []
        for f, cl in clusters.items():
            b = boxes.get(f)
            if b is None or not len(b) or not cl:
                continue
            bx = b.reindex(columns=['x1', 'y1', 'x2', 'y2', 'kp0_v', 'kp0_u']).to_numpy(float)
            # before matching a cluster has no box or class: project it as a small cone's
            # axis column and apex, as a box would be compared
            self.frames.append((cl, Batch(model, [(c, None, 'blue') for c in cl]), bx,
                                [str(c) for c in b['cls']]))

    def subset(self, n_frames: int) -> Matcher:
        """A matcher on every k-th frame, at most ``n_frames`` of them."""
        out = Matcher(self.model, {}, {})
        out.frames = self.frames[::max(1, len(self.frames) // n_frames)]
        return out

    def pairs(self, p: np.ndarray, gate_px: float) -> list[tuple[Cluster, np.ndarray, str]]:
        """(cluster, box, class): mutual nearest in (axis column, apex row), within the gate."""
        out = []
        for cl, batch, bx, cls in self.frames:
            target = np.stack([(bx[:, 0] + bx[:, 2]) / 2, bx[:, 1]], axis=1)
            proj = batch.project(p)
            d = np.linalg.norm(proj[:, None, :] - target[None, :, :], axis=2)
            d = np.where(np.isfinite(d), d, np.inf)
            for i in range(len(cl)):
                j = int(np.argmin(d[i]))
                if d[i, j] <= gate_px and int(np.argmin(d[:, j])) == i:
                    out.append((cl[i], bx[j], cls[j]))
        return out


def ground_correction(planes: list[tuple[np.ndarray, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Roll, pitch and height of the LiDAR from the ground planes it saw.

    base_link lies on the ground, so a right extrinsic puts the ground at z = 0 with normal
    +z. Returns the correction transform and the std of (roll deg, pitch deg, z cm).
    """
    if not planes:
        return np.eye(4), np.full(3, np.nan)
    normals = np.array([n for n, _ in planes])
    offs = np.array([d for _, d in planes])
    nrm = np.median(normals, axis=0)
    nrm /= np.linalg.norm(nrm)
    d = float(np.median(offs))
    # rotation taking the measured normal to +z (smallest rotation, Rodrigues)
    axis = np.cross(nrm, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(nrm[2])
    if s < 1e-12:
        rot = np.eye(3)
    else:
        k = axis / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + s * kx + (1 - c) * kx @ kx
    corr = make_T(rot, [0.0, 0.0, d])
    roll = np.degrees(np.arctan2(normals[:, 1], normals[:, 2]))
    pitch = np.degrees(np.arctan2(normals[:, 0], normals[:, 2]))
    std = np.array([roll.std(), pitch.std(), 100 * offs.std()]) / math.sqrt(len(planes))
    return corr, std


def _jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, steps: np.ndarray
              ) -> np.ndarray:
    """Forward differences with absolute steps (each step made exact in floating point)."""
    f0 = fun(x)
    jac = np.empty((len(f0), len(x)))
    for i, h in enumerate(steps):
        xi = x.copy()
        xi[i] += h
        jac[:, i] = (fun(xi) - f0) / (xi[i] - x[i])
    return jac


def _coarse_offset(matcher: Matcher) -> float:
    """The clock offset (ms) in +-MAX_OFFSET_MS whose projection pairs the most cones within
    the middle gate (the median residual breaks ties)."""
    sub = matcher.subset(COARSE_FRAMES)
    best, best_key = 0.0, (0, 0.0)
    for off in np.arange(-MAX_OFFSET_MS, MAX_OFFSET_MS + 1e-9, OFFSET_STEP_MS):
        p = np.array([0.0, 0.0, 0.0, 0.0, off])
        pairs = sub.pairs(p, GATES_PX[1])
        if not pairs:
            continue
        res = np.abs(Batch(matcher.model, pairs).residuals(p))
        key = (len(pairs), -float(np.median(res)))
        if key > best_key:
            best, best_key = float(off), key
    return best


def solve_extrinsic(matcher: Matcher, fit_time: bool = True
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Correction p, its std, the final residuals and the pairs used."""
    p = np.zeros(5)
    if fit_time:
        p[4] = _coarse_offset(matcher)
    free = np.arange(5) if fit_time else np.arange(4)
    pairs: list = []
    sol, batch = None, None
    for gate in GATES_PX:
        pairs = matcher.pairs(p, gate)
        if len(pairs) < 6:
            break
        batch = Batch(matcher.model, pairs)

        def fun(x: np.ndarray, batch: Batch = batch) -> np.ndarray:
            q = p.copy()
            q[free] = x
            return batch.residuals(q)

        sol = least_squares(fun, p[free], loss='soft_l1', f_scale=2.0,
                            jac=lambda x, fun=fun: _jacobian(fun, x, STEPS[free]))
        p[free] = sol.x
    res = batch.residuals(p) if batch is not None else np.zeros(0)
    std = np.full(5, np.nan)
    if sol is not None:
        dof = max(len(res) - len(free), 1)
        sigma2 = float(np.sum(res ** 2) / dof)
        try:
            std[free] = np.sqrt(np.clip(np.diag(np.linalg.inv(sol.jac.T @ sol.jac) * sigma2),
                                        0, None))
        except np.linalg.LinAlgError:
            pass
    return p, std, res, pairs


def residuals_as_given(matcher: Matcher) -> np.ndarray:
    """Residuals of the rig as given (no correction, no offset), at the middle gate."""
    pairs = matcher.pairs(np.zeros(5), GATES_PX[1])
    return Batch(matcher.model, pairs).residuals(np.zeros(5)) if pairs else np.zeros(0)
