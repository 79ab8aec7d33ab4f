"""``fsai calib-check``: run every check on a dataset and build the report."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.calib.curve import curve_check
from fsai_tools.evals.calib.extrinsic import (
    Cluster,
    Matcher,
    Model,
    frame_clusters,
    ground_correction,
    residuals_as_given,
    solve_extrinsic,
)
from fsai_tools.evals.calib.report import CalibReport, Check, Tolerances
from fsai_tools.evals.calib.stereo import stereo_check
from fsai_tools.evals.common import EvalError, odometry_interpolator
from fsai_tools.geometry import matrix_to_rpy
from fsai_tools.pipelines.depth.base import require_rectified
from fsai_tools.pipelines.depth.curve import load_curve
from fsai_tools.pipelines.depth.lidar import LidarConfig
from fsai_tools.rig import Rig, load_rig, with_mounts

MAX_BOX_H = 110.0   # px: about 4 m for a small cone on a ZED 2i at HD720
MIN_CLOUD_POINTS = 50
MIN_GROUND_PLANES = 5


def _calib_lidar() -> LidarConfig:
    # calib-check's own segmentation values, on the LiDAR tier's code: cones at 4-15 m (a
    # 20 m range keeps the ground plane local), points up to 0.8 m, clusters of 3 points or
    # more (the axis needs a few), up to 0.7 m high
    return LidarConfig(max_range=20.0, max_point_height=0.8, max_cluster_height=0.7,
                       min_cluster_points=3, deskew=False)


@dataclass
class CalibOptions:
    """What calib-check was asked to do."""

    dataset: Path
    rig: Path | None = None
    curve: Path | None = None
    tolerances: Tolerances = field(default_factory=Tolerances)
    max_frames: int = 300
    fit_time: bool = True
    lidar: LidarConfig = field(default_factory=_calib_lidar)


def _check_labels(ds: Dataset) -> pd.DataFrame:
    """Upright, whole cones at about 4 m and more: nearer ones show the LiDAR a wide arc of
    the body and the cluster-centre model of the axis no longer holds."""
    lab = ds.labels[ds.labels[['x1', 'y1', 'x2', 'y2']].notna().all(axis=1)]
    h = lab['y2'] - lab['y1']
    return lab[~lab['truncated'] & ~lab['knocked_over'] & (lab['occluded'].fillna(0) < 0.05)
               & (h >= 12) & (h <= MAX_BOX_H)]


def _clusters(ds: Dataset, rig: Rig, frames: pd.DataFrame, cfg: LidarConfig
              ) -> tuple[dict[int, list[Cluster]], list[tuple[np.ndarray, float]]]:
    """Every frame's clusters (its nearest sweep, even beyond ingest's tolerance) and the
    ground planes seen."""
    clusters: dict[int, list[Cluster]] = {}
    planes = []
    for r in frames.itertuples():
        cloud = ds.load_cloud(int(r.frame), nearest=True)
        if cloud is None or len(cloud) < MIN_CLOUD_POINTS or not np.isfinite(r.dt_ms):
            clusters[int(r.frame)] = []
            continue
        cl, ground = frame_clusters(cloud, int(r.t_ns + r.dt_ms * 1e6), int(r.frame),
                                    int(r.t_ns), rig, cfg)
        clusters[int(r.frame)] = cl
        if ground is not None:
            planes.append(ground)
    return clusters, planes


def _frames(ds: Dataset, lab: pd.DataFrame, max_frames: int) -> pd.DataFrame:
    """The labelled frames with a sweep (the nearest at any offset), at most max_frames."""
    f = ds.frames
    nearest = 'nearest_cloud' in f and f['nearest_cloud'].notna().any()
    path = f['nearest_cloud'] if nearest else f['cloud']
    dt = f['dt_nearest_cloud_ms'] if nearest else f['dt_cloud_ms']
    out = pd.DataFrame({'frame': f['frame'], 't_ns': f['t_ns'], 'dt_ms': dt})
    out = out[(path.fillna('') != '').to_numpy() & f['frame'].isin(lab['frame']).to_numpy()]
    return out.iloc[::max(1, len(out) // max_frames)]


def _lidar_camera(rig: Rig, model: Model, p: np.ndarray, std: np.ndarray, res: np.ndarray,
                  res0: np.ndarray, ground_std: np.ndarray, n: int, n_planes: int,
                  tol: Tolerances) -> tuple[Check, Rig]:
    rms0 = float(np.sqrt(np.mean(res0 ** 2))) if len(res0) else float('nan')
    rms = float(np.sqrt(np.mean(res ** 2)))
    c = model.correction(p)
    rpy = np.degrees(matrix_to_rpy(c[:3, :3]))
    t_cm = 100 * c[:3, 3]
    rot = float(np.linalg.norm(rpy))
    trans = float(np.linalg.norm(t_cm))
    cam_dz = float(p[3])
    ok = rot <= tol.rotation_deg and trans <= tol.translation_cm and \
        abs(cam_dz) <= tol.translation_cm
    t_base_cam = rig.left.T_base_cam.copy()
    t_base_cam[2, 3] += cam_dz / 100
    corrected = with_mounts(rig, left=t_base_cam, lidar=c @ rig.lidar.T_base_lidar)
    check = Check(
        'lidar-camera', f'residual {rms0:.2f} px as given, {rms:.2f} px corrected; LiDAR '
        f'correction {rot:.2f} deg, {trans:.1f} cm; camera height {cam_dz:+.1f} cm',
        f'{tol.rotation_deg} deg, {tol.translation_cm} cm', 'pass' if ok else 'fail',
        {'n_cones': n, 'n_ground_planes': n_planes, 'rms_px_as_given': rms0,
         'rms_px_corrected': rms, 'rotation_rpy_deg': rpy.tolist(),
         'rotation_std_deg': [float(v) for v in (ground_std[0], ground_std[1], std[0])],
         'translation_cm': t_cm.tolist(),
         'translation_std_cm': [float(v) for v in (std[1], std[2], ground_std[2])],
         'camera_height_cm': cam_dz, 'camera_height_std_cm': float(std[3])})
    return check, corrected


def run_calib_check(opts: CalibOptions) -> CalibReport:
    """All checks; the report holds each check, the overall status and the corrected rig."""
    tol = opts.tolerances
    ds = Dataset(opts.dataset)
    rig = load_rig(opts.rig) if opts.rig else ds.rig
    if opts.curve is not None:
        load_curve(opts.curve)  # a bad curve file is refused before the work
    if rig is None or not rig.has('left', 'lidar'):
        raise EvalError(f'{opts.dataset}: calib-check needs a rig with a left camera and a LiDAR')
    require_rectified(rig, str(opts.rig or ds.root / 'rig.yaml'))
    pose_at = odometry_interpolator(ds.odometry)
    if pose_at is None:
        raise EvalError(f'{opts.dataset}: calib-check needs odometry to line the sweep up with '
                        'images')
    lab = _check_labels(ds)
    clusters, planes = _clusters(ds, rig, _frames(ds, lab, opts.max_frames), opts.lidar)
    boxes = {f: g for f, g in lab.groupby('frame')}
    ground, ground_std = ground_correction(planes)
    model = Model(rig, pose_at, ground)
    res0 = residuals_as_given(Matcher(Model(rig, pose_at), clusters, boxes))
    p, std, res, pairs = solve_extrinsic(Matcher(model, clusters, boxes), opts.fit_time)
    n = len(pairs)
    checks: list[Check] = []
    corrected = None
    if n < tol.min_cones or len(planes) < MIN_GROUND_PLANES:
        why = (f'{n} cones seen by both the LiDAR and the camera, need {tol.min_cones}: record '
               '20-30 s driving past upright cones at 4-15 m, in turns as well as straights')
        checks.append(Check('lidar-camera', f'{n} cones', f'>= {tol.min_cones} cones',
                            'cannot-tell', {'why': why}))
    else:
        check, corrected = _lidar_camera(rig, model, p, std, res, res0, ground_std, n,
                                         len(planes), tol)
        checks.append(check)
        if opts.fit_time:
            off = float(p[4])
            checks.append(Check('time-offset', f'camera {off:+.1f} ms (± {std[4]:.1f}) after the '
                                'LiDAR', f'{tol.time_offset_ms} ms',
                                'pass' if abs(off) <= tol.time_offset_ms else 'fail',
                                {'camera_late_ms': off, 'std_ms': float(std[4])}))
    if rig.has('right') and n >= tol.min_cones:
        checks.append(_stereo(ds, model, p, pairs, tol))
    if opts.curve is not None:
        checks.append(curve_check(ds, opts.curve, tol))
    return CalibReport(str(opts.dataset), checks, tol, corrected)


def _stereo(ds: Dataset, model: Model, p: np.ndarray, pairs: list, tol: Tolerances) -> Check:
    st = stereo_check(ds, model, p, pairs)
    if st['n_cones'] < 10:
        return Check('stereo', f'{st["n_cones"]} cones matched', '>= 10 cones', 'cannot-tell',
                     st)
    dy = st['vertical_disparity_px']
    scale = 100 * (st['stereo_over_lidar_depth'] - 1)
    ok = dy <= tol.vertical_disparity_px and abs(scale) <= tol.stereo_scale_pct
    return Check('stereo', f'vertical disparity {dy:.2f} px; stereo depth {scale:+.1f} % of '
                 f'LiDAR', f'{tol.vertical_disparity_px} px, {tol.stereo_scale_pct} %',
                 'pass' if ok else 'fail', st)
