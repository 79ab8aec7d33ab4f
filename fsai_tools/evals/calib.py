"""``fsai calib-check``: is the rig still calibrated after a sensor remount?

Checks, each with a measured value, a tolerance and a status (pass / fail / cannot-tell):

1. LiDAR to camera: LiDAR cone clusters against the image boxes. A cone's axis from its
   cluster (centroid pushed back by the cone's radius) is projected into the left image;
   residuals are the box centre column minus the axis column, and the box top minus the
   projected apex (px). The extrinsic correction (rotation, translation) and the camera-
   LiDAR time offset are found together by least squares over all frames, with their
   standard deviations from the Jacobian; ``--write-rig`` saves the corrected rig.
2. Stereo: vertical disparity of SIFT matches on the cones (rectification), and stereo
   range against LiDAR range on the same cones (baseline or scale error).
3. Monocular curve: a stored curve's relative error on this data against a fresh fit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import least_squares
from scipy.optimize._numdiff import approx_derivative

from fsai_tools.cones import model_for
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.common import EvalError, odometry_interpolator
from fsai_tools.geometry import invert_T, make_T, matrix_to_rpy, rpy_to_matrix, transform_points
from fsai_tools.pipelines.depth.lidar import LidarConfig, refine_plane
from fsai_tools.rig import Rig, with_mounts


MAX_BOX_H = 110.0   # px: about 4 m for a small cone on a ZED 2i at HD720


@dataclass
class Tolerances:
    """Defaults of calib-check's tolerances (each overridable on the command line)."""

    reprojection_px: float = 3.0
    rotation_deg: float = 0.5
    translation_cm: float = 2.0
    time_offset_ms: float = 10.0
    vertical_disparity_px: float = 0.7
    stereo_scale_pct: float = 2.0
    curve_drift_pct: float = 2.0
    min_cones: int = 30


@dataclass
class Check:
    """One line of the report."""

    name: str
    value: str
    tolerance: str
    status: str
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Cluster:
    """A LiDAR cone cluster of one frame."""

    frame: int
    t_cam: int
    pts: np.ndarray          # (n, 3) in the LiDAR frame
    times: np.ndarray        # (n,) firing times, ns


def _clusters(ds: Dataset, rig: Rig, frame: int, row: pd.Series, cfg: LidarConfig,
              planes: list | None = None) -> list[_Cluster]:
    """Cone clusters of one frame (segmented with the rig as given); the frame's ground
    plane (normal, offset in base_link) is appended to ``planes``."""
    import open3d as o3d

    cloud = ds.load_cloud(frame)
    if cloud is None or len(cloud) < 50 or not np.isfinite(row['dt_cloud_ms']):
        return []
    xyz = np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1).astype(float)
    base = transform_points(rig.lidar.T_base_lidar, xyz)
    near = np.hypot(base[:, 0], base[:, 1]) < 20.0
    if near.sum() < 50:
        return []
    o3d.utility.random.seed(0)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(base[near]))
    plane, _ = pc.segment_plane(cfg.ground_threshold, 3, cfg.ransac_iterations)
    n, d = refine_plane(base[near], np.asarray(plane, float), cfg.ground_threshold)
    if planes is not None:
        planes.append((n, d))
    h = base @ n + d
    idx = np.nonzero(near & (h > cfg.ground_threshold) & (h < 0.8))[0]
    if len(idx) < 3:
        return []
    lab = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(base[idx]))
                     .cluster_dbscan(cfg.dbscan_eps, 2))
    stamp = int(row['t_ns'] + row['dt_cloud_ms'] * 1e6)
    out = []
    for k in range(int(lab.max()) + 1 if len(lab) else 0):
        sel = idx[lab == k]
        if len(sel) < 3 or np.hypot(*np.ptp(base[sel, :2], axis=0)) > 0.6 or h[sel].max() > 0.7:
            continue
        t = stamp + np.round(cloud['time'][sel].astype(float) * 1e9).astype(np.int64)
        out.append(_Cluster(int(frame), int(row['t_ns']), xyz[sel], t))
    return out


class _Model:
    """Projected cone axes of LiDAR clusters for an extrinsic correction and a time offset.

    Parameters p: roll, pitch, yaw (deg), x, y, z (cm) of the correction applied on the
    base_link side (T_base_lidar' = C(p) T_base_lidar), and the camera-LiDAR time offset (ms,
    positive when the camera stamps are late).
    """

    def __init__(self, rig: Rig, pose_at, ground: np.ndarray | None = None) -> None:
        self.rig, self.pose_at = rig, pose_at
        self.t_cb = invert_T(rig.left.T_base_cam)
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


def _match(model: _Model, p: np.ndarray, clusters: dict[int, list[_Cluster]],
           boxes: dict[int, pd.DataFrame], gate_px: float) -> list[tuple[_Cluster, np.ndarray, str]]:
    """(cluster, box, class) pairs: mutual nearest in (axis column, apex row), within the gate."""
    out = []
    for f, cl in clusters.items():
        b = boxes.get(f)
        if b is None or not len(b) or not cl:
            continue
        bx = b.reindex(columns=['x1', 'y1', 'x2', 'y2', 'kp0_v', 'kp0_u']).to_numpy(float)
        target = np.stack([(bx[:, 0] + bx[:, 2]) / 2, bx[:, 1]], axis=1)
        # before matching a cluster has no box or class: project it as a small cone's
        # axis column and apex, as a box would be compared
        proj = _Batch(model, [(c, None, 'blue') for c in cl]).project(p)
        d = np.linalg.norm(proj[:, None, :] - target[None, :, :], axis=2)
        d = np.where(np.isfinite(d), d, np.inf)
        for i in range(len(cl)):
            j = int(np.argmin(d[i]))
            if d[i, j] <= gate_px and int(np.argmin(d[:, j])) == i:
                out.append((cl[i], bx[j], str(b['cls'].iloc[j])))
    return out


class _Batch:
    """(cluster, box or None, class) triples prepared once; projection and residuals are
    vectorized over all cones."""

    def __init__(self, model: _Model, pairs) -> None:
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

    def project(self, p: np.ndarray) -> np.ndarray:
        """(n, 2): each cone's axis point projected (u at ``u_z``, v at ``v_z``); NaN where
        the odometry does not cover it. Keeps the axes in ``last_axes``."""
        m = self.model
        c = m.correction(p)
        base = self.base @ c[:3, :3].T + c[:3, 3]
        q = self.fire
        cq, sq = np.cos(q[:, 2]), np.sin(q[:, 2])
        wx = q[:, 0] + cq * base[:, 0] - sq * base[:, 1]
        wy = q[:, 1] + sq * base[:, 0] + cq * base[:, 1]
        ref = m.pose_at(np.round(self.t_cam - p[4] * 1e6).astype(np.int64))[self.idx]
        cr, sr = np.cos(ref[:, 2]), np.sin(ref[:, 2])
        dx, dy = wx - ref[:, 0], wy - ref[:, 1]
        x, y = cr * dx + sr * dy, -sr * dx + cr * dy
        cnt = np.bincount(self.idx, minlength=self.n)
        cx = np.bincount(self.idx, x, self.n) / cnt
        cy = np.bincount(self.idx, y, self.n) / cnt
        zz = base[:, 2]
        rad = np.empty(len(zz))
        for k, mod in enumerate(self.models):
            sel = self.idx == k
            rad[sel] = mod.body_radius(np.clip(zz[sel], mod.plate_thickness + 1e-3, mod.height))
        r_mean = np.bincount(self.idx, rad, self.n) / cnt
        lid = (c @ m.rig.lidar.T_base_lidar)[:2, 3]
        ax, ay = cx - lid[0], cy - lid[1]
        nrm = np.maximum(np.hypot(ax, ay), 1e-9)
        axis_x = cx + ax / nrm * (math.pi / 4) * r_mean
        axis_y = cy + ay / nrm * (math.pi / 4) * r_mean
        self.last_axes = np.stack([axis_x, axis_y], axis=1)
        k = m.rig.left.K
        t_cb = m.t_cam_base(p)
        mid = transform_points(t_cb, np.stack([axis_x, axis_y, self.u_z], axis=1))
        top = transform_points(t_cb, np.stack([axis_x, axis_y, self.v_z], axis=1))
        return np.stack([k[0, 0] * mid[:, 0] / mid[:, 2] + k[0, 2],
                         k[1, 1] * top[:, 1] / top[:, 2] + k[1, 2]], axis=1)

    def residuals(self, p: np.ndarray) -> np.ndarray:
        """Projection minus the image targets, flattened (0 where not computable)."""
        r = (self.project(p) - np.stack([self.u_target, self.v_target], axis=1)).ravel()
        return np.where(np.isfinite(r), r, 0.0)


def ground_correction(planes: list) -> tuple[np.ndarray, np.ndarray]:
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
    # rotation taking the measured normal to +z (smallest rotation)
    axis = np.cross(nrm, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(nrm[2])
    if s < 1e-12:
        rot = np.eye(3)
    else:
        k = axis / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + s * kx + (1 - c) * kx @ kx
    corr = make_T(rot, [0.0, 0.0, d])
    n = len(planes)
    roll = np.degrees(np.arctan2(normals[:, 1], normals[:, 2]))
    pitch = np.degrees(np.arctan2(normals[:, 0], normals[:, 2]))
    std = np.array([roll.std(), pitch.std(), 100 * offs.std()]) / math.sqrt(n)
    return corr, std


def _residuals(model: _Model, pairs, p: np.ndarray) -> np.ndarray:
    return _Batch(model, pairs).residuals(p) if pairs else np.zeros(0)


def solve_extrinsic(model: _Model, clusters, boxes, fit_time: bool = True
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Correction p, its std, the final residuals and the pairs used."""
    p = np.zeros(5)
    free = np.arange(5) if fit_time else np.arange(4)
    pairs, sol, batch = [], None, None
    for gate in (60.0, 25.0, 12.0):
        pairs = _match(model, p, clusters, boxes, gate)
        if len(pairs) < 6:
            break
        batch = _Batch(model, pairs)

        def fun(x: np.ndarray, batch: _Batch = batch) -> np.ndarray:
            return batch.residuals(_put(p, free, x))

        # absolute steps: 0.01 deg, 0.01 cm, 0.05 ms (relative ones vanish at zero and drown
        # in the nanosecond stamps)
        steps = np.array([1e-2, 1e-2, 1e-2, 1e-2, 5e-2])[free]
        sol = least_squares(fun, p[free], loss='soft_l1', f_scale=2.0,
                            jac=lambda x, fun=fun: approx_derivative(fun, x, abs_step=steps))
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


def _put(p: np.ndarray, free: np.ndarray, x: np.ndarray) -> np.ndarray:
    q = p.copy()
    q[free] = x
    return q


def _stereo(ds: Dataset, rig: Rig, model: _Model, p: np.ndarray, pairs) -> dict[str, Any]:
    """Vertical disparity of SIFT matches on the cones, and stereo against LiDAR depth."""
    sift = cv2.SIFT_create()
    dys, ratios = [], []
    by_frame: dict[int, list] = {}
    batch = _Batch(model, pairs)
    batch.project(p)   # fills last_axes
    t_cb = model.t_cam_base(p)
    for (c, b, cls), axis in zip(pairs, batch.last_axes):
        # the LiDAR's depth of the cone's axis at the image time (deskewed)
        z_axis = float(transform_points(t_cb, np.array([[*axis, 0.15]]))[0, 2])
        by_frame.setdefault(c.frame, []).append((c, b, cls, z_axis))
    fB = rig.left.fx * rig.baseline
    for f, items in by_frame.items():
        left, right = ds.load_image(f, 'left'), ds.load_image(f, 'right')
        if left is None or right is None:
            continue
        gl = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY) if left.ndim == 3 else left
        gr = cv2.cvtColor(right, cv2.COLOR_BGR2GRAY) if right.ndim == 3 else right
        for c, b, cls, z_axis in items:
            # matches lie on the body's front surface, about 0.6 radii before the axis
            z_l = z_axis - 0.6 * model_for(cls).body_base_radius
            if not np.isfinite(z_l) or z_l <= 1.0 or b[3] - b[1] < 20:
                continue
            d0 = fB / z_l
            x1, y1, x2, y2 = (int(v) for v in b[:4])
            m = int(0.4 * d0) + 4
            rx1, rx2 = max(int(x1 - d0 - m), 0), min(int(x2 - d0 + m), gr.shape[1])
            ry1, ry2 = max(y1 - 8, 0), min(y2 + 8, gr.shape[0])
            if rx2 - rx1 < 8 or x2 - x1 < 8:
                continue
            kl, dl = sift.detectAndCompute(gl[y1:y2, x1:x2], None)
            kr, dr = sift.detectAndCompute(gr[ry1:ry2, rx1:rx2], None)
            if dl is None or dr is None or len(kr) < 2:
                continue
            disp, dy = [], []
            for pair in cv2.BFMatcher().knnMatch(dl, dr, k=2):
                if len(pair) < 2 or pair[0].distance > 0.75 * pair[1].distance:
                    continue
                a, q = kl[pair[0].queryIdx].pt, kr[pair[0].trainIdx].pt
                d = (a[0] + x1) - (q[0] + rx1)
                if abs(d - d0) < 0.15 * d0 + 1.0:
                    disp.append(d)
                    dy.append((a[1] + y1) - (q[1] + ry1))
            if len(disp) >= 2:
                dys += dy
                ratios.append(fB / np.median(disp) / z_l)
    return {'n_cones': len(ratios), 'n_matches': len(dys),
            'vertical_disparity_px': float(np.median(np.abs(dys))) if dys else float('nan'),
            'stereo_over_lidar_depth': float(np.median(ratios)) if ratios else float('nan')}


def run_calib_check(dataset: Path, rig_path: Path | None = None, curve_path: Path | None = None,
                    tol: Tolerances | None = None, max_frames: int = 300,
                    fit_time: bool = True) -> dict[str, Any]:
    """All checks; returns the report (checks, overall status, corrected rig)."""
    from fsai_tools.rig import load_rig

    from fsai_tools.pipelines.depth.curve import load_curve

    tol = tol or Tolerances()
    ds = Dataset(dataset)
    rig = load_rig(rig_path) if rig_path else ds.rig
    if curve_path is not None:
        load_curve(curve_path)  # a bad curve file is refused before the work
    if rig is None or not rig.has('left', 'lidar'):
        raise EvalError(f'{dataset}: calib-check needs a rig with a left camera and a LiDAR')
    pose_at = odometry_interpolator(ds.odometry)
    if pose_at is None:
        raise EvalError(f'{dataset}: calib-check needs odometry to line the sweep up with images')
    lab = ds.labels[ds.labels[['x1', 'y1', 'x2', 'y2']].notna().all(axis=1)]
    # upright, whole cones at 4 m and more: nearer ones show the LiDAR a wide arc of the body
    # and the cluster-centre model of the axis no longer holds
    lab = lab[~lab['truncated'] & ~lab['knocked_over'] & (lab['occluded'].fillna(0) < 0.05)
              & ((lab['y2'] - lab['y1']) >= 12) & ((lab['y2'] - lab['y1']) <= MAX_BOX_H)]
    frames = ds.frames[(ds.frames['cloud'] != '') & ds.frames['frame'].isin(lab['frame'])]
    frames = frames.iloc[::max(1, len(frames) // max_frames)]
    cfg = LidarConfig()
    planes: list = []
    clusters = {int(r['frame']): _clusters(ds, rig, int(r['frame']), r, cfg, planes)
                for _, r in frames.iterrows()}
    boxes = {f: g for f, g in lab.groupby('frame')}
    ground, ground_std = ground_correction(planes)
    model = _Model(rig, pose_at, ground)
    checks: list[Check] = []
    pairs0 = _match(_Model(rig, pose_at), np.zeros(5), clusters, boxes, 25.0)
    res0 = _residuals(_Model(rig, pose_at), pairs0, np.zeros(5))
    p, std, res, pairs = solve_extrinsic(model, clusters, boxes, fit_time)
    n = len(pairs)
    corrected = None
    if n < tol.min_cones or len(planes) < 5:
        why = (f'{n} cones seen by both the LiDAR and the camera, need {tol.min_cones}: record '
               '20-30 s driving past upright cones at 4-15 m, in turns as well as straights')
        checks.append(Check('lidar-camera', f'{n} cones', f'>= {tol.min_cones} cones',
                            'cannot-tell', {'why': why}))
    else:
        rms0 = float(np.sqrt(np.mean(res0 ** 2))) if len(res0) else float('nan')
        rms = float(np.sqrt(np.mean(res ** 2)))
        c = model.correction(p)
        rpy = np.degrees(matrix_to_rpy(c[:3, :3]))
        t_cm = 100 * c[:3, 3]
        rpy_std = [ground_std[0], ground_std[1], std[0]]
        t_std = [std[1], std[2], ground_std[2]]
        rot = float(np.linalg.norm(rpy))
        trans = float(np.linalg.norm(t_cm))
        cam_dz = float(p[3])
        ok = rot <= tol.rotation_deg and trans <= tol.translation_cm and \
            abs(cam_dz) <= tol.translation_cm
        t_base_lidar = c @ rig.lidar.T_base_lidar
        t_base_cam = rig.left.T_base_cam.copy()
        t_base_cam[2, 3] += cam_dz / 100
        corrected = with_mounts(rig, left=t_base_cam, lidar=t_base_lidar)
        checks.append(Check(
            'lidar-camera', f'residual {rms0:.2f} px as given, {rms:.2f} px corrected; LiDAR '
            f'correction {rot:.2f} deg, {trans:.1f} cm; camera height {cam_dz:+.1f} cm',
            f'{tol.rotation_deg} deg, {tol.translation_cm} cm', 'pass' if ok else 'fail',
            {'n_cones': n, 'n_ground_planes': len(planes), 'rms_px_as_given': rms0,
             'rms_px_corrected': rms, 'rotation_rpy_deg': rpy.tolist(),
             'rotation_std_deg': [float(v) for v in rpy_std], 'translation_cm': t_cm.tolist(),
             'translation_std_cm': [float(v) for v in t_std], 'camera_height_cm': cam_dz,
             'camera_height_std_cm': float(std[3])}))
        if fit_time:
            off = float(p[4])
            checks.append(Check('time-offset', f'camera {off:+.1f} ms (± {std[4]:.1f}) after the '
                                'LiDAR', f'{tol.time_offset_ms} ms',
                                'pass' if abs(off) <= tol.time_offset_ms else 'fail',
                                {'camera_late_ms': off, 'std_ms': float(std[4])}))
    if rig.has('right') and n >= tol.min_cones:
        st = _stereo(ds, rig, model, p, pairs)
        if st['n_cones'] < 10:
            checks.append(Check('stereo', f'{st["n_cones"]} cones matched', '>= 10 cones',
                                'cannot-tell', st))
        else:
            dy = st['vertical_disparity_px']
            scale = 100 * (st['stereo_over_lidar_depth'] - 1)
            ok = dy <= tol.vertical_disparity_px and abs(scale) <= tol.stereo_scale_pct
            checks.append(Check('stereo', f'vertical disparity {dy:.2f} px; stereo depth '
                                f'{scale:+.1f} % of LiDAR', f'{tol.vertical_disparity_px} px, '
                                f'{tol.stereo_scale_pct} %', 'pass' if ok else 'fail', st))
    if curve_path is not None:
        checks.append(_curve_check(ds, curve_path, tol))
    statuses = {c.status for c in checks}
    overall = 'fail' if 'fail' in statuses else 'cannot-tell' if 'cannot-tell' in statuses \
        else 'pass'
    return {'dataset': str(dataset), 'overall': overall,
            'checks': [asdict(c) for c in checks], 'corrected_rig': corrected,
            'tolerances': asdict(tol)}


def _curve_check(ds: Dataset, curve_path: Path, tol: Tolerances) -> Check:
    from fsai_tools.evals.depth import curve_points, usable_labels
    from fsai_tools.metrics.depth import relative_errors
    from fsai_tools.pipelines.depth.curve import fit_curve, load_curve

    curve = load_curve(curve_path)
    pts = curve_points(usable_labels(ds))
    if len(pts) < 20:
        return Check('mono-curve', f'{len(pts)} cones', '>= 20 upright, fully visible cones',
                     'cannot-tell')
    fresh, _ = fit_curve(pts['h'], pts['true_z'], pts['cls'], ds.rig.left)
    e_old = np.nanmean(relative_errors([curve.depth(h, c) for h, c in zip(pts['h'], pts['cls'])],
                                       pts['true_z'])) * 100
    e_new = np.nanmean(relative_errors([fresh.depth(h, c) for h, c in zip(pts['h'], pts['cls'])],
                                       pts['true_z'])) * 100
    drift = e_old - e_new
    return Check('mono-curve', f'stored {e_old:.2f} % vs fresh {e_new:.2f} % avg error; fresh z = '
                 f'{fresh.small.a:.4g} h^{fresh.small.b:.4g}', f'{tol.curve_drift_pct} points',
                 'pass' if drift <= tol.curve_drift_pct else 'fail',
                 {'stored_avg_error_pct': e_old, 'fresh_avg_error_pct': e_new,
                  'fresh_a': fresh.small.a, 'fresh_b': fresh.small.b})


def report_lines(res: dict[str, Any]) -> list[str]:
    """The human summary calib-check prints: one line per check (and why), then overall."""
    width = max(len(c['name']) for c in res['checks']) if res['checks'] else 10
    out = []
    for c in res['checks']:
        out.append(f'{c["status"].upper():12s} {c["name"]:{width}s}  {c["value"]}  '
                   f'(tolerance {c["tolerance"]})')
        if c['detail'].get('why'):
            out.append(f'{"":12s} {"":{width}s}  {c["detail"]["why"]}')
    out.append(f'overall: {res["overall"]}')
    return out
