"""The LiDAR tier's vectorised paths give what their plain per-box / per-cluster forms give."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import open3d as o3d
import pandas as pd

from fsai_tools.datasets.sim.lidar import AZIMUTHS, Lidar, LidarConfig
from fsai_tools.datasets.sim.scene import SceneCone
from fsai_tools.geometry import (
    interpolate_sorted_poses,
    invert_T,
    make_T,
    project,
    rpy_to_matrix,
    sorted_pose_samples,
    transform_points,
    wrap_angle,
)
from fsai_tools.pipelines.depth import lidar as L
from fsai_tools.pipelines.depth.base import FrameInput, check_box, check_boxes
from fsai_tools.rig import default_rig


class _Loader:
    def __init__(self, cloud: np.ndarray) -> None:
        self.cloud = cloud

    def load_cloud(self, frame: int) -> np.ndarray:
        return self.cloud


def _cones(n: int = 14) -> list[SceneCone]:
    out = []
    for k in range(n):
        d = 3.0 + 14.0 * k / (n - 1)
        y = (1.7 if k % 2 else -1.7) + 0.05 * k
        out.append(SceneCone(k, 'blue' if k % 2 else 'yellow',
                             make_T(rpy_to_matrix(0, 0, 0.3 * k), [d, y, 0.0]), False, False))
    # two cones side by side far out: their boxes overlap, and one box holds both clusters
    out.append(SceneCone(n, 'orange', make_T(np.eye(3), [12.0, -0.2, 0.0]), False, False))
    out.append(SceneCone(n + 1, 'orange', make_T(np.eye(3), [12.6, 0.25, 0.0]), False, False))
    return out


def _frame(moving: bool) -> tuple[FrameInput, np.ndarray]:
    rig = default_rig()
    cones = _cones()
    times = np.arange(AZIMUTHS) * (0.1e9 / AZIMUTHS)
    speed = 9.0 if moving else 0.0
    poses = np.column_stack([speed * times / 1e9, 0.02 * times / 1e9, 0.3 * times / 1e9])
    cloud = Lidar(cones, rig.lidar.T_base_lidar, LidarConfig(range_sigma=0.02)).sweep(
        poses, np.random.default_rng(3))

    def pose_at(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float) / 1e9
        return np.column_stack([speed * t, 0.02 * t, 0.3 * t])

    # boxes: each cone's cloud points projected, plus unusable and empty ones
    cam = rig.left
    t_cam = invert_T(cam.T_base_cam)
    rows = []
    for c in cones:
        p = c.T_map_cone[:3, 3]
        corners = np.array([[p[0], p[1] + s, z] for s in (-0.2, 0.2) for z in (0.0, 0.45)])
        uv, z = project(cam.K, transform_points(t_cam, corners))
        if (z > 0.5).all():
            rows.append({'box_id': c.cone_id, 'cls': c.cls, 'x1': uv[:, 0].min(),
                         'y1': uv[:, 1].min(), 'x2': uv[:, 0].max(), 'y2': uv[:, 1].max()})
    rows += [{'box_id': 100, 'cls': 'blue', 'x1': np.nan, 'y1': 10.0, 'x2': 50.0, 'y2': 60.0},
             {'box_id': 101, 'cls': 'blue', 'x1': 30.0, 'y1': 10.0, 'x2': 30.0, 'y2': 60.0},
             {'box_id': 102, 'cls': 'blue', 'x1': -90.0, 'y1': 10.0, 'x2': -20.0, 'y2': 60.0},
             {'box_id': 103, 'cls': 'blue', 'x1': 2.0, 'y1': 2.0, 'x2': 40.0, 'y2': 30.0}]
    boxes = pd.DataFrame(rows)
    frame = FrameInput(0, 50_000_000, rig, boxes, _Loader(cloud), -50_000_000,
                       pose_at if moving else None)
    return frame, cloud


def _plain_estimates(frame: FrameInput, mode: str) -> list[tuple]:
    """The per-box rule written out one box at a time (the tier's form before it was
    vectorised): the cluster with most points in the box, ties to the nearest."""
    cl = L.clusters_for(frame, L.LidarConfig())
    assert not isinstance(cl, str)
    left = frame.rig.left
    out = []
    for row in frame.boxes.itertuples():
        box, why = check_box(row, left.width, left.height)
        if box is None:
            out.append((row.box_id, why))
            continue
        inside = ((cl.uv[:, 0] >= box[0]) & (cl.uv[:, 0] <= box[2])
                  & (cl.uv[:, 1] >= box[1]) & (cl.uv[:, 1] <= box[3]))
        if not inside.any():
            out.append((row.box_id, 'no LiDAR points in the box'))
            continue
        labels = np.unique(cl.label[inside])
        count = [np.sum(cl.label[inside] == g) for g in labels]
        depth = [cl.z_cam[inside & (cl.label == g)].mean() for g in labels]
        best = labels[sorted(range(len(labels)), key=lambda i: (-count[i], depth[i]))[0]]
        sel = inside & (cl.label == best)
        if mode == 'mean':
            xy = cl.xyz[sel][:, :2].mean(axis=0)
            z = float(cl.z_cam[sel].mean())
        else:
            xy = L.fit_axis(cl.xyz[cl.label == best], row.cls, frame.rig.lidar.T_base_lidar[:2, 3])
            z = float(transform_points(invert_T(left.T_base_cam), np.array([[*xy, 0.0]]))[0, 2])
        out.append((row.box_id, float(xy[0]), float(xy[1]), z, int(sel.sum())))
    return out


def test_the_tier_equals_its_per_box_rule_bit_for_bit() -> None:
    for moving in (False, True):
        frame, _ = _frame(moving)
        for mode in ('mean', 'centroid'):
            got = [(e.box_id, e.reason) if e.reason else
                   (e.box_id, e.x, e.y, e.z, e.extra['lidar_points'])
                   for e in L.LidarTier(mode).estimate(frame)]
            want = _plain_estimates(frame, mode)
            assert got == want
            assert sum(len(g) == 5 for g in got) >= 10      # most cones estimated
            assert {g[1] for g in got if len(g) == 2} == {
                'no box', 'zero-size box', 'box outside the image', 'no LiDAR points in the box'}


def test_deskew_of_an_index_equals_deskew_of_the_rows() -> None:
    frame, cloud = _frame(True)
    t_bl = frame.rig.lidar.T_base_lidar
    raw = transform_points(t_bl, L.cloud_xyz(cloud))
    idx = np.flatnonzero(np.random.default_rng(0).random(len(cloud)) < 0.2)
    a = L.deskew(cloud, t_bl, 0, 50_000_000, frame.odometry, base=raw, index=idx)
    b = L.deskew(cloud[idx], t_bl, 0, 50_000_000, frame.odometry, base=raw[idx])
    c = L.deskew(cloud, t_bl, 0, 50_000_000, frame.odometry, index=idx)
    assert np.array_equal(a, b) and np.array_equal(a, c)
    assert np.abs(a[:, :2] - raw[idx, :2]).max() > 0.3         # it moved them


def test_cluster_filter_equals_a_loop_over_the_clusters() -> None:
    frame, cloud = _frame(False)
    xyz = transform_points(frame.rig.lidar.T_base_lidar, L.cloud_xyz(cloud))
    for cfg in (L.LidarConfig(), L.LidarConfig(max_cluster_width=0.3, min_cluster_points=4)):
        seg = L.segment(xyz, cfg)
        n, d = seg.ground
        h = xyz @ n + d
        rest_i = np.flatnonzero((h > cfg.ground_threshold) & (h < cfg.max_point_height))
        labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
            xyz[rest_i])).cluster_dbscan(cfg.dbscan_eps, cfg.dbscan_min_points))
        keep = np.zeros(len(rest_i), bool)
        for g in range(labels.max() + 1):
            m = labels == g
            p = xyz[rest_i[m]]
            span = p[:, :2].max(axis=0) - p[:, :2].min(axis=0)
            keep |= m & (h[rest_i[m]].max() <= cfg.max_cluster_height
                         and np.hypot(*span) <= cfg.max_cluster_width
                         and m.sum() >= cfg.min_cluster_points)
        assert np.array_equal(seg.index, rest_i[keep])
        assert np.array_equal(seg.points, xyz[rest_i[keep]])
        assert 0 < keep.sum() < len(keep)


def test_refit_equals_the_eigenvector_of_the_inliers_scatter() -> None:
    rng = np.random.default_rng(5)
    xy = rng.uniform(-20, 20, (8000, 2))
    normal = np.array([0.03, -0.02, 1.0]) / np.linalg.norm([0.03, -0.02, 1.0])
    z = -(normal[0] * xy[:, 0] + normal[1] * xy[:, 1] - 0.4) / normal[2]
    pts = np.column_stack([xy, z + rng.normal(0, 0.015, len(z))])
    pts[::7, 2] += rng.uniform(0.2, 1.0, len(pts[::7]))          # cones and clutter
    start = np.r_[normal + [0.004, 0.003, 0.0], -0.39]           # as near as RANSAC's
    n, d = L.refine_plane(pts, start, 0.06)
    # the plain fit: same subsample, inliers until they settle, eigh of the scatter
    sub, m, prev = pts[::4], start[:3] / np.linalg.norm(start[:3]), None
    off = start[3] / np.linalg.norm(start[:3])
    for _ in range(4):
        inl = np.abs(sub @ m + off) < 0.06
        if prev is not None and np.array_equal(inl, prev):
            break
        prev = inl
        c = sub[inl].mean(axis=0)
        w, v = np.linalg.eigh((sub[inl] - c).T @ (sub[inl] - c))
        m = v[:, 0] if v[2, 0] >= 0 else -v[:, 0]
        off = -float(m @ c)
    assert np.abs(n - m).max() < 1e-12 and abs(d - off) < 1e-12
    assert np.abs(n - normal).max() < 2e-3 and abs(d + 0.4) < 0.01


def test_check_boxes_equals_check_box() -> None:
    vals = [np.nan, np.inf, -5.0, -0.0, 0.3, 1.0, 100.0, 639.5, 1280.0, 1280.7, 719.5, 721.0]
    rows = np.array(list(itertools.product(vals, repeat=4)))
    clipped, why = check_boxes(rows, 1280, 720)
    for r, c, w in zip(rows, clipped, why):
        b, w0 = check_box(SimpleNamespace(x1=r[0], y1=r[1], x2=r[2], y2=r[3]), 1280, 720)
        assert w == w0
        assert (np.isnan(c).all() if b is None else np.array_equal(b, c))
    assert len(set(why)) == 4


def test_transform_points_and_pose_interpolation_are_the_plain_formulas() -> None:
    rng = np.random.default_rng(2)
    t = make_T(rpy_to_matrix(0.1, -0.2, 2.5), [1.6, -0.3, 0.4])
    pts = rng.normal(0, 10, (5000, 3))
    assert np.array_equal(transform_points(t, pts), pts @ t[:3, :3].T + t[:3, 3])
    assert np.array_equal(transform_points(t, pts[0]), pts[0] @ t[:3, :3].T + t[:3, 3])
    for k in range(200):
        n = int(rng.integers(1, 40))
        ts = np.sort(rng.integers(0, 10**9, n))
        if k % 3 == 0:
            ts = np.repeat(ts, 2)[:n]                            # repeated stamps
        s = sorted_pose_samples(ts, rng.normal(size=n), rng.normal(size=n), rng.uniform(-4, 4, n))
        tq = np.concatenate([rng.integers(-10**8, 11 * 10**8, 30), ts[:3]]).astype(np.int64)
        want = np.full((len(tq), 3), np.nan)
        for i, q in enumerate(tq):          # one query at a time
            j = int(np.searchsorted(s[0], q))
            hi = min(j, n - 1)
            lo = hi if s[0][hi] == q else max(j - 1, 0)
            if not (s[0][0] <= q <= s[0][-1] and s[0][hi] - s[0][lo] <= 200_000_000):
                continue
            span = float(s[0][hi] - s[0][lo])
            w = (q - s[0][lo]) / span if span > 0 else 0.0
            want[i] = [s[1][lo] + w * (s[1][hi] - s[1][lo]), s[2][lo] + w * (s[2][hi] - s[2][lo]),
                       wrap_angle(s[3][lo] + w * (s[3][hi] - s[3][lo]))]
        assert np.allclose(interpolate_sorted_poses(tq, *s), want, rtol=0, atol=1e-12,
                           equal_nan=True)
