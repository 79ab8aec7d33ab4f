"""``fsai reference``: a derived dataset whose truth is the car's own sensors.

LiDAR cone sightings of every sweep (the LiDAR tier's segmentation) and the odometry go
into one GTSAM batch factor graph (:mod:`fsai_tools.pipelines.reference`); the solved map
and trajectory, with their marginal sigmas, become the derived dataset's ``map.csv``,
``reference_map.parquet``, true pose columns and ``truth`` odometry rows, and its camera
labels (projected map cones, the detector's box where one matches). Frames, images and
clouds are hardlinked from the parent (copied only across filesystems); the parent is
never changed.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools import __version__
from fsai_tools.cones import CLASSES
from fsai_tools.datasets.dataset import (
    ODOM_COLUMNS,
    SCHEMA_VERSION,
    Dataset,
    DatasetError,
    normalize_labels,
)
from fsai_tools.datasets.mapcsv import write_map
from fsai_tools.errors import UsageError
from fsai_tools.geometry import (
    interpolate_poses,
    se2_apply,
    se2_between,
    se2_compose,
    se2_inverse,
    world_to_vehicle,
)
from fsai_tools.outputs import atomic_output, check_output
from fsai_tools.pipelines.depth.lidar import LidarConfig
from fsai_tools.pipelines.reference.graph import SightingNoise
from fsai_tools.pipelines.reference.knocked import (
    KNOCKED_TOP_M,
    MIN_NEAR,
    MIN_SPAN_M,
    NEAR_M,
    TOP_PERCENTILE,
    KnockedOver,
    knocked_over,
)
from fsai_tools.pipelines.reference.labels import colour_votes, match_detections, project_cones
from fsai_tools.pipelines.reference.sightings import Sightings, empty_sightings, sweep_sightings
from fsai_tools.pipelines.reference.solver import (
    ReferenceConfig,
    ReferenceResult,
    loop_closures,
    sigma_of,
    solve_reference,
)
from fsai_tools.pipelines.slam.noise import NoiseModel

LABEL_SOURCE = 'reference'
DET_CONF = 0.25               # the detector's boxes used for colour votes and label boxes
DET_IOU = 0.45                # their NMS threshold
EXTRA_LABEL_COLUMNS = ['pos_sigma', 'box_source']
MAP_COLUMNS = ['cone_id', 'class', 'x', 'y', 'cov_xx', 'cov_xy', 'cov_yy', 'n_sightings',
               'knocked_over', 'top_m']


@dataclass
class ReferenceOptions:
    """What ``fsai reference`` was asked to do."""

    dataset: Path
    out: Path
    noise: str = 'auto'               # auto (defaults + sighting noise from the residuals) | YAML
    min_sightings: int = 3
    detector: str = 'yolov5n-fs'      # weights for boxes and colour, or 'none'
    detector_every: int = 10          # the detector runs on every n-th camera frame
    backend: str = 'auto'             # the detector on onnxruntime where installed, else torch
    detections: Path | None = None    # a fsai detect run of the default detector to reuse
    max_label_range: float = 40.0     # m
    max_rounds: int = 8
    gnss: bool = True                 # GNSS fixes as position factors, where the dataset has them
    force: bool = False
    progress: bool = True


@dataclass
class Timing:
    """Seconds per phase."""

    segmentation: float = 0.0
    association: float = 0.0
    solve: float = 0.0
    detector: float = 0.0             # its own wall time, beside segmentation and solve
    detector_wait: float = 0.0        # how long the labels waited for it after the solve
    labels: float = 0.0
    write: float = 0.0
    total: float = 0.0


@dataclass
class _Run:
    frames: pd.DataFrame
    t_ns: np.ndarray
    odo: np.ndarray
    sightings: list[np.ndarray]
    result: ReferenceResult
    poses: np.ndarray
    pose_cov: np.ndarray
    landmarks: np.ndarray
    landmark_cov: np.ndarray
    knocked: KnockedOver
    timing: Timing = field(default_factory=Timing)


def _require(ds: Dataset) -> None:
    """Refuse in one line a dataset without LiDAR or odometry."""
    rig = ds.rig
    clouds = ds.frames['cloud'].fillna('') != ''
    if rig is None or rig.lidar is None or not clouds.any():
        lidar = 'no LiDAR in its rig.yaml' if rig is None or rig.lidar is None else 'no cloud'
        raise DatasetError(f'{ds.root}: fsai reference needs LiDAR sweeps, and this dataset has '
                           f'{lidar}; ingest a recording with its LiDAR topic (--lidar)')
    odo = ds.odometry
    if not len(odo) or int((odo['source'] == 'odom').sum()) < 2:
        raise DatasetError(f'{ds.root}: fsai reference needs the car\'s odometry, and this '
                           'dataset has none (no odom rows in odometry.parquet); ingest the '
                           'recording with its odometry topic (--odom)')


def _noise(opts: ReferenceOptions) -> tuple[NoiseModel, SightingNoise | None]:
    if opts.noise == 'auto':
        return NoiseModel(), None
    model = NoiseModel.load(Path(opts.noise))
    m = model.measurement
    return model, SightingNoise(m.range_std_m, math.radians(m.bearing_std_deg), 0.0)


def _pose_at(ds: Dataset, source: str) -> Callable[[np.ndarray], np.ndarray] | None:
    odo = ds.odometry
    sel = odo[odo['source'] == source].sort_values('t_ns')
    if not len(sel):
        return None
    t, x, y, yaw = (sel[c].to_numpy() for c in ('t_ns', 'x', 'y', 'yaw'))
    return lambda tq: interpolate_poses(np.asarray(tq, np.int64), t, x, y, yaw,
                                        max_gap_ns=1_000_000_000)


def _gnss(ds: Dataset, t_ns: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]] | None:
    """GNSS fixes (odometry rows of source ``gnss``, in the odometry's frame, with a reported
    covariance > 0) at the nearest sweep within 50 ms.

    Ingest does not write such rows yet: it keeps a NavSatFix as a truth pose in its own
    local ENU frame and drops its covariance, and neither may enter a graph anchored at the
    first odometry pose (a derived dataset's truth rows are the reference itself). So today
    no fix enters the graph; the factor is built and tested on rows made for it."""
    tr = ds.odometry[ds.odometry['source'] == 'gnss']
    if 'var_x' not in tr or not len(tr) or ds.meta.get('derived_from'):
        return None
    ok = np.isfinite(tr[['x', 'y', 'var_x', 'var_y']].to_numpy(float)).all(axis=1)
    tr = tr[ok & (tr['var_x'].to_numpy(float) > 0) & (tr['var_y'].to_numpy(float) > 0)]
    out = {}
    for row in tr.itertuples():
        i = int(np.argmin(np.abs(t_ns - row.t_ns)))
        if abs(int(t_ns[i]) - int(row.t_ns)) <= 50_000_000:
            out[i] = (np.array([row.x, row.y]), np.diag([row.var_x, row.var_y]))
    return out or None


def _frames_in_span(ds: Dataset) -> pd.DataFrame:
    """The frames inside the odometry's time span, in time order: one pose per sweep."""
    pose_at = _pose_at(ds, 'odom')
    assert pose_at is not None
    frames = ds.frames.sort_values('t_ns').reset_index(drop=True)
    odo = pose_at(frames['t_ns'].to_numpy())
    out: pd.DataFrame = frames[np.isfinite(odo).all(axis=1)].reset_index(drop=True)
    return out


def _camera_frames(frames: pd.DataFrame) -> list[int]:
    """The frames (in time order) that have a left image."""
    return [int(f) for f, left in zip(frames['frame'], frames['left'])
            if isinstance(left, str) and left]


def _solve(ds: Dataset, opts: ReferenceOptions, log: Callable[[str], None]) -> _Run:
    from fsai_tools.progress import progress_bar

    rig = ds.rig
    assert rig is not None and rig.lidar is not None
    pose_at = _pose_at(ds, 'odom')
    assert pose_at is not None
    frames = _frames_in_span(ds)
    if len(frames) < 2:
        raise DatasetError(f'{ds.root}: no two frames lie inside the odometry\'s time span; '
                           'fsai reference needs odometry over the recording')
    t_ns = frames['t_ns'].to_numpy()
    odo = pose_at(t_ns)
    timing = Timing()
    t0 = time.perf_counter()
    cfg = LidarConfig()
    sightings = []
    full: list[Sightings] = []
    for row in progress_bar(list(frames.itertuples()), desc='segment', enabled=opts.progress,
                            unit='sweep'):
        cloud = ds.load_cloud(int(row.frame)) if isinstance(row.cloud, str) and row.cloud else None
        if cloud is None:
            sightings.append(np.zeros((0, 2)))
            full.append(empty_sightings())
            continue
        dt = row.dt_cloud_ms if np.isfinite(row.dt_cloud_ms) else 0.0
        s = sweep_sightings(cloud, rig.lidar.T_base_lidar, int(row.t_ns + dt * 1e6),
                            int(row.t_ns), pose_at, cfg)
        sightings.append(s.xy)
        full.append(s)
    timing.segmentation = time.perf_counter() - t0
    model, sn = _noise(opts)
    steps = se2_between(odo[:-1], odo[1:])
    hz = float(1e9 / np.median(np.diff(t_ns)))
    rcfg = ReferenceConfig(opts.min_sightings, opts.max_rounds, model, sn)
    res = solve_reference(odo[0], steps, hz, sightings, rcfg,
                          _gnss(ds, t_ns) if opts.gnss else None, log)
    timing.association = res.seconds['association']
    timing.solve = res.seconds['solve'] + res.seconds['marginals']
    sol = res.solution
    # the frame: the first pose is the parent's true first pose where it has one
    # (eval-slam's filters start there too), else odometry's
    poses, lms, pc, lc = sol.poses, sol.landmarks, sol.pose_cov, sol.landmark_cov
    truth_at = _pose_at(ds, 'truth')
    if truth_at is not None and not _gnss(ds, t_ns):
        first = truth_at(t_ns[:1])[0]
        if np.isfinite(first).all():
            g = se2_compose(first, se2_inverse(poses[0]))
            poses = se2_compose(np.broadcast_to(g, poses.shape), poses)
            lms = se2_apply(g, lms) if len(lms) else lms
            c, s = math.cos(g[2]), math.sin(g[2])
            r3 = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            pc = r3 @ pc @ r3.T
            lc = r3[:2, :2] @ lc @ r3[:2, :2].T
    ko = knocked_over(len(lms), res.assoc.assign, [np.hypot(s.xy[:, 0], s.xy[:, 1]) for s in full],
                      [s.height for s in full],
                      [(s.axis if s.axis is not None else np.zeros(len(s.xy))) + poses[i, 2]
                       for i, s in enumerate(full)],
                      [s.spread if s.spread is not None else np.zeros(len(s.xy)) for s in full])
    return _Run(frames, t_ns, odo, sightings, res, poses, pc, lms, lc, ko, timing)


def _wants_detections(ds: Dataset, opts: ReferenceOptions) -> bool:
    """Whether the labels step will use detections (a camera and a detector)."""
    rig = ds.rig
    return (opts.detector != 'none' or opts.detections is not None) and rig is not None \
        and rig.left is not None and not ds.lidar_only


def _detections(ds: Dataset, opts: ReferenceOptions, frames: list[int]
                ) -> dict[int, np.ndarray] | None:
    """Per frame (n, 6) x1 y1 x2 y2 score class of the detector at conf 0.25, or None.

    With ``opts.detections`` the frames of that ``fsai detect`` run (checked to be of this
    dataset and of the default detector, :func:`load_detections`), else the detector (on
    ``opts.backend``) on ``frames``."""
    if opts.detections is not None:
        return load_detections(ds, Path(opts.detections))
    if opts.detector == 'none':
        return None
    from fsai_tools.pipelines.detection.data import as_bgr
    from fsai_tools.pipelines.detection.infer import Detector, InferConfig
    from fsai_tools.pipelines.keypoints.infer import resolve_backend
    from fsai_tools.weights import resolve

    det = Detector(resolve(opts.detector), InferConfig(conf=DET_CONF, iou=DET_IOU),
                   resolve_backend(opts.backend))
    table = det.frames(lambda f: as_bgr(ds.load_image(f)), frames, False)
    out = {f: np.zeros((0, 6)) for f in frames}
    for f, g in table.groupby('frame'):
        out[int(f)] = g[['x1', 'y1', 'x2', 'y2', 'score', 'cls']].to_numpy()
    return out


def load_detections(ds: Dataset, run: Path) -> dict[int, np.ndarray]:
    """The detections of a ``fsai detect`` run, as :func:`_detections` gives them.

    The run must be of this dataset (detect.json's ``dataset``) and of the default detector
    at its own image size (the same weights file, by its hash); its boxes are kept from
    score :data:`DET_CONF` and class-aware NMS at :data:`DET_IOU` is applied again (a detect
    run keeps boxes from conf 0.001 with NMS at 0.6). Its frames are those it wrote a
    ``labels/<frame>.txt`` for (a frame without boxes has no row in detections.parquet).
    """
    import torch

    from fsai_tools.pipelines.detection.nms import batched_nms
    from fsai_tools.pipelines.detection.onnx import weights_hash
    from fsai_tools.weights import DEFAULT_DETECTOR, resolve

    meta_path, table = run / 'detect.json', run / 'detections.parquet'
    if not meta_path.is_file() or not table.is_file():
        raise UsageError(f'--detections {run}: not a fsai detect run (no detect.json and '
                         'detections.parquet there); run fsai detect DATASET --out RUN first')
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError:
        raise UsageError(f'--detections {run}: detect.json is not JSON; run fsai detect '
                         'again') from None
    if Path(str(meta.get('dataset', ''))).resolve() != Path(ds.root).resolve():
        raise UsageError(f'--detections {run}: its detections are of {meta.get("dataset")}, '
                         f'not of {ds.root}; run fsai detect on this dataset')
    default = resolve(DEFAULT_DETECTOR)
    weights = Path(str(meta.get('weights', '')))
    same = weights.is_file() and default.is_file() and \
        weights_hash(weights) == weights_hash(default)
    if not same:
        raise UsageError(f'--detections {run}: made with {weights}, not the default detector '
                         f'{DEFAULT_DETECTOR} ({default}); rerun fsai detect without --weights '
                         'or leave --detections out')
    from fsai_tools.pipelines.detection.checkpoint import load_weights

    _, wmeta = load_weights(default)
    want = int(wmeta.get('imgsz') or 640)
    if int(meta.get('imgsz', -1)) != want or float(meta.get('conf', 1.0)) > DET_CONF:
        raise UsageError(f'--detections {run}: made at image size {meta.get("imgsz")} and conf '
                         f'{meta.get("conf")}; the reference needs the default detector at '
                         f'{want} and conf <= {DET_CONF}: rerun fsai detect without --imgsz '
                         'and --conf')
    frames = sorted(int(p.stem) for p in (run / 'labels').glob('*.txt') if p.stem.isdigit())
    d = pd.read_parquet(table)
    d = d[d['score'] >= DET_CONF]
    out = {f: np.zeros((0, 6)) for f in frames}
    for f in np.unique(d['frame'].to_numpy(int)):
        g = d[d['frame'] == f]
        v = g[['x1', 'y1', 'x2', 'y2', 'score']].to_numpy(float)
        c = np.array([_class_index(x) for x in g['cls']], float)
        k = batched_nms(torch.from_numpy(v[:, :4].copy()), torch.from_numpy(v[:, 4].copy()),
                        torch.from_numpy(c), DET_IOU).numpy()
        out[int(f)] = np.column_stack([v[k], c[k]])
    return out


def _class_index(v: object) -> int:
    if isinstance(v, str):
        return CLASSES.index(v) if v in CLASSES else len(CLASSES) - 1
    return int(v)  # type: ignore[call-overload]


def _labels(ds: Dataset, run: _Run, opts: ReferenceOptions,
            dets: dict[int, np.ndarray] | None) -> tuple[pd.DataFrame, list[str], dict[str, Any]]:
    """Label rows for every camera frame, and the map's colours by vote."""
    rig = ds.rig
    assert rig is not None
    cam = rig.left
    m = len(run.landmarks)
    votes = np.zeros((m, len(CLASSES)))
    stats: dict[str, Any] = {'frames_with_detections': 0, 'detector': opts.detector,
                             'detections_from': str(opts.detections) if opts.detections
                             else 'the detector, run now'}
    if cam is None or ds.lidar_only or m == 0:
        stats['colour'] = 'no camera' if cam is None or ds.lidar_only else 'no map'
        return normalize_labels([]), ['unknown'] * m, stats
    frames = _camera_frames(run.frames)
    t0 = time.perf_counter()
    index = {int(f): i for i, f in enumerate(run.frames['frame'])}
    lm_sigma2 = (run.landmark_cov[:, 0, 0] + run.landmark_cov[:, 1, 1]) / 2
    # first pass: projections and colour votes
    per_frame = []
    ko = np.asarray(run.knocked.knocked, bool)
    for f in frames:
        i = index[f]
        xy = world_to_vehicle(run.poses[i], run.landmarks)
        # a knocked-over cone lies along its clusters' long axis; where none was elongated,
        # across the line of sight (its widest box)
        lying = np.where(np.asarray(run.knocked.yaw_known, bool), run.knocked.yaw - run.poses[i, 2],
                         np.arctan2(xy[:, 1], xy[:, 0]) + np.pi / 2)
        lying = np.where(ko, lying, np.nan)
        proj = project_cones(cam, ['blue'] * m, xy, opts.max_label_range, lying)
        d = dets.get(f, np.zeros((0, 6))) if dets is not None else np.zeros((0, 6))
        boxes = np.array([p.box for p in proj]).reshape(-1, 4)
        if len(d):
            stats['frames_with_detections'] += 1
            v = colour_votes(boxes, d[:, :4])
            for p, k in zip(proj, v):
                if k >= 0 and p.visible_fraction >= 0.5:
                    votes[p.index, _class_index(d[k, 5])] += float(d[k, 4])
        per_frame.append((f, i, xy, proj, d, lying))
    colour = [CLASSES[int(np.argmax(v))] if v.sum() > 0 else 'unknown' for v in votes]
    # large orange cones are taller: project them with their own model
    rows: list[dict[str, Any]] = []
    for f, i, xy, proj, d, lying in per_frame:
        if any(colour[p.index] == 'large_orange' for p in proj):
            proj = project_cones(cam, colour, xy, opts.max_label_range, lying)
        boxes = np.array([p.box for p in proj]).reshape(-1, 4)
        match = match_detections(boxes, d[:, :4]) if len(d) else np.full(len(proj), -1)
        pose_s2 = (run.pose_cov[i, 0, 0] + run.pose_cov[i, 1, 1]) / 2
        for p, k in zip(proj, match):
            box = d[k, :4] if k >= 0 else p.box
            rows.append({'frame': f, 'cls': colour[p.index], 'x1': box[0], 'y1': box[1],
                         'x2': box[2], 'y2': box[3], 'pos_x': xy[p.index, 0],
                         'pos_y': xy[p.index, 1], 'pos_z': 0.0, 'cone_id': p.index,
                         'visible_fraction': p.visible_fraction,
                         'knocked_over': bool(ko[p.index]),
                         'truncated': p.truncated, 'occluded': 1.0 - p.visible_fraction,
                         'displaced': False, 'source': LABEL_SOURCE,
                         'pos_sigma': math.sqrt(max(lm_sigma2[p.index] + pose_s2, 0.0)),
                         'box_source': 'detector' if k >= 0 else 'projected'})
    lab = normalize_labels(rows)
    for c in EXTRA_LABEL_COLUMNS:
        lab[c] = [r[c] for r in rows] if rows else pd.Series(dtype=float if c == 'pos_sigma'
                                                              else object)
    run.timing.labels = time.perf_counter() - t0
    top = votes.max(axis=1)
    tot = votes.sum(axis=1)
    stats['vote_weight_per_voted_cone'] = float(np.median(tot[tot > 0])) if (tot > 0).any() \
        else 0.0
    stats['cones_voted'] = int((tot > 0).sum())
    stats['cones_unknown'] = int((tot == 0).sum())
    stats['median_vote_agreement'] = float(np.median(top[tot > 0] / tot[tot > 0])) \
        if (tot > 0).any() else float('nan')
    stats['cones_with_disagreeing_votes'] = int(((tot > 0) & (top < tot)).sum())
    stats['labels_detector_box'] = int((lab['box_source'] == 'detector').sum()) if len(lab) else 0
    stats['labels_projected_box'] = int((lab['box_source'] == 'projected').sum()) if len(lab) else 0
    return lab, colour, stats


def _odometry_rows(ds: Dataset, run: _Run) -> pd.DataFrame:
    """The parent's odom rows, and the reference at odometry rate as the truth rows: the
    correction reference (-) odometry at the sweeps, interpolated, applied to odometry."""
    odo = ds.odometry
    keep = odo[odo['source'] != 'truth']
    o = odo[odo['source'] == 'odom'].sort_values('t_ns')
    t = o['t_ns'].to_numpy()
    op = o[['x', 'y', 'yaw']].to_numpy(float)
    corr = se2_compose(run.poses, se2_inverse(run.odo))        # map <- odom at each sweep
    ci = interpolate_poses(t, run.t_ns, *corr.T, max_gap_ns=10**18)
    inside = np.isfinite(ci).all(axis=1)
    ref = se2_compose(ci[inside], op[inside])
    var = interpolate_poses(t[inside], run.t_ns, run.pose_cov[:, 0, 0], run.pose_cov[:, 1, 1],
                            run.pose_cov[:, 2, 2], max_gap_ns=10**18)
    truth = pd.DataFrame({'t_ns': t[inside], 'source': 'truth', 'x': ref[:, 0], 'y': ref[:, 1],
                          'z': 0.0, 'qx': 0.0, 'qy': 0.0, 'qz': np.sin(ref[:, 2] / 2),
                          'qw': np.cos(ref[:, 2] / 2), 'yaw': ref[:, 2], 'var_x': var[:, 0],
                          'var_y': var[:, 1], 'var_yaw': var[:, 2]})
    out = pd.concat([keep.reindex(columns=ODOM_COLUMNS), truth.reindex(columns=ODOM_COLUMNS)],
                    ignore_index=True)
    return out.sort_values(['source', 't_ns'], kind='stable').reset_index(drop=True)


def _frames(ds: Dataset, run: _Run) -> pd.DataFrame:
    """The parent's frames with the reference pose as the true pose, and its sigmas."""
    fr = ds.frames.copy()
    idx = {int(f): i for i, f in enumerate(run.frames['frame'])}
    sel = np.array([idx.get(int(f), -1) for f in fr['frame']])
    ok = sel >= 0
    for k, c in enumerate(('true_x', 'true_y', 'true_yaw')):
        fr[c] = np.where(ok, run.poses[np.maximum(sel, 0), k], np.nan)
    for k, c in enumerate(('ref_sigma_x', 'ref_sigma_y', 'ref_sigma_yaw')):
        fr[c] = np.where(ok, np.sqrt(run.pose_cov[np.maximum(sel, 0), k, k]), np.nan)
    return fr


def _link_files(src: Path, dst: Path, rels: list[str]) -> str:
    """Hardlink each file (copied where the filesystem refuses a link); how they got there."""
    how = 'hardlink'
    for rel in rels:
        target = dst / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src / rel, target)
        except OSError:
            shutil.copy2(src / rel, target)
            how = 'copy'
    return how


def run_reference(opts: ReferenceOptions, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Build the derived dataset; returns reference.json's content."""
    start = time.perf_counter()
    cpu0 = time.process_time()
    check_output(Path(opts.out), opts.force, [opts.dataset], 'dir', DatasetError)
    if opts.min_sightings < 1:
        raise UsageError(f'--min-sightings {opts.min_sightings}: must be at least 1')
    if opts.detections is not None and opts.detector != ReferenceOptions.detector:
        raise UsageError(f'--detections reuses the default detector\'s boxes: leave --detector '
                         f'{opts.detector} out, or --detections out to run {opts.detector}')
    ds = Dataset(opts.dataset)
    _require(ds)
    dets: dict[int, np.ndarray] | None = None
    det_s = 0.0
    if opts.detections is not None and _wants_detections(ds, opts):
        t0 = time.perf_counter()
        dets = load_detections(ds, Path(opts.detections))
        det_s = time.perf_counter() - t0
    pending = None
    if opts.detections is None and _wants_detections(ds, opts):
        # the detector needs no pose: it runs in a second thread beside the segmentation
        # and the solve (onnxruntime and torch release the GIL), on the frames chosen now
        from concurrent.futures import ThreadPoolExecutor

        cam = _camera_frames(_frames_in_span(ds))[::max(1, opts.detector_every)]
        pool = ThreadPoolExecutor(1)

        def job() -> tuple[dict[int, np.ndarray] | None, float]:
            t = time.perf_counter()
            return _detections(ds, opts, cam), time.perf_counter() - t

        pending = pool.submit(job)
    try:
        run = _solve(ds, opts, lambda s: log(f'  {s}') if opts.progress else None)
        if pending is not None:
            t0 = time.perf_counter()
            dets, det_s = pending.result()
            run.timing.detector_wait = time.perf_counter() - t0
    finally:
        if pending is not None:
            pending.cancel()
            pool.shutdown(wait=True)
    run.timing.detector = det_s
    labels, colour, colour_stats = _labels(ds, run, opts, dets)
    counts = run.result.assoc.counts()
    cones = pd.DataFrame({'cone_id': np.arange(len(run.landmarks)), 'class': colour,
                          'x': run.landmarks[:, 0] if len(run.landmarks) else [],
                          'y': run.landmarks[:, 1] if len(run.landmarks) else [],
                          'cov_xx': run.landmark_cov[:, 0, 0], 'cov_xy': run.landmark_cov[:, 0, 1],
                          'cov_yy': run.landmark_cov[:, 1, 1], 'n_sightings': counts,
                          'knocked_over': np.asarray(run.knocked.knocked, bool),
                          'top_m': run.knocked.top_m})
    from fsai_tools.evals.reference_report import score, write_report

    summary = _summary(opts, run, cones, colour_stats, labels)
    summary['scores'] = score(ds, run.t_ns, run.poses, run.pose_cov, cones, labels,
                              run.sightings)
    t0 = time.perf_counter()
    with atomic_output(opts.out, opts.force, [opts.dataset], 'dir', DatasetError) as tmp:
        rels = [r for c in ('left', 'right', 'cloud', 'nearest_cloud') if c in ds.frames
                for r in ds.frames[c].dropna().unique() if isinstance(r, str) and r]
        summary['files_shared_by'] = _link_files(ds.root, tmp, sorted(set(rels)))
        if (ds.root / 'rig.yaml').is_file():
            shutil.copy2(ds.root / 'rig.yaml', tmp / 'rig.yaml')
        _frames(ds, run).to_parquet(tmp / 'frames.parquet', index=False)
        labels.to_parquet(tmp / 'labels.parquet', index=False)
        _odometry_rows(ds, run).to_parquet(tmp / 'odometry.parquet', index=False)
        write_map(tmp / 'map.csv', pd.DataFrame({
            'cls': cones['class'], 'x': cones['x'], 'y': cones['y'],
            'x_variance': cones['cov_xx'], 'y_variance': cones['cov_yy'],
            'xy_covariance': cones['cov_xy']}))
        cones.to_parquet(tmp / 'reference_map.parquet', index=False)
        meta = {k: v for k, v in ds.meta.items() if k not in ('schema_version', 'tool')}
        meta.update({'schema_version': SCHEMA_VERSION, 'tool': f'fsai-tools {__version__}',
                     'derived_from': str(Path(opts.dataset).resolve()),
                     'truth': ['reference: LiDAR cones and odometry, GTSAM batch graph '
                               '(fsai reference)'],
                     'reference': {'options': summary['options'],
                                   'median_map_sigma_m': summary['map']['sigma_median_m'],
                                   'median_pose_sigma_m': summary['trajectory']['sigma_median_m'],
                                   'label_columns': EXTRA_LABEL_COLUMNS}})
        meta['counts'] = dict(meta.get('counts', {}), labels=len(labels))
        run.timing.write = time.perf_counter() - t0
        run.timing.total = time.perf_counter() - start
        summary['timing_s'] = {k: round(v, 3) for k, v in asdict(run.timing).items()}
        # the machine may be shared: the process's own CPU time beside the wall time
        summary['timing_s']['cpu'] = round(time.process_time() - cpu0, 3)
        (tmp / 'dataset.json').write_text(json.dumps(meta, indent=2, default=str))
        write_report(tmp, summary, run.t_ns, run.poses, run.pose_cov, cones, ds)
    return summary


def _stats(v: np.ndarray) -> dict[str, float]:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {'median': float('nan'), 'p95': float('nan')}
    return {'median': float(np.median(v)), 'p95': float(np.percentile(v, 95))}


def _summary(opts: ReferenceOptions, run: _Run, cones: pd.DataFrame, colour: dict[str, Any],
             labels: pd.DataFrame) -> dict[str, Any]:
    res = run.result
    ms = _stats(sigma_of(run.landmark_cov)) if len(cones) else _stats(np.zeros(0))
    ps = _stats(sigma_of(run.pose_cov))
    n_sight = int(sum(len(s) for s in run.sightings))
    n_assoc = int(sum(int((a >= 0).sum()) for a in res.assoc.assign))
    t_s = (run.t_ns - run.t_ns[0]) / 1e9
    yaw_sig = np.degrees(np.sqrt(run.pose_cov[:, 2, 2]))
    sn = res.sighting_noise
    return {
        'dataset': str(opts.dataset), 'out': str(opts.out),
        'options': {'noise': opts.noise, 'min_sightings': opts.min_sightings,
                    'detector': opts.detector,
                    'detector_every': opts.detector_every,
                    'detections': str(opts.detections) if opts.detections else None,
                    'max_label_range_m': opts.max_label_range,
                    'max_rounds': opts.max_rounds, 'gnss': opts.gnss,
                    'lidar_config': asdict(LidarConfig())},
        'sweeps': len(run.t_ns), 'duration_s': round(float(t_s[-1]), 3),
        'sightings': n_sight, 'sightings_in_map': n_assoc,
        'sighting_noise': {'range_m': sn.range_m, 'bearing_rad': sn.bearing_rad,
                           'position_m': sn.position_m,
                           'source': 'fitted on the residuals' if opts.noise == 'auto'
                           else opts.noise},
        'association': {'rounds': len(res.changes), 'changed_per_round': res.changes,
                        'converged': res.converged,
                        'dropped_landmarks_below_min_sightings': res.dropped_landmarks,
                        'loop_closures': loop_closures(res.assoc.assign, t_s)},
        'residuals_m': {'range': _stats(np.abs(res.residual_rt[:, 0])),
                        'tangential': _stats(np.abs(res.residual_rt[:, 1])),
                        'position': _stats(res.residual_xy)},
        'graph': {'error_before': res.solution.error_before,
                  'error_after': res.solution.error_after,
                  'iterations': res.solution.iterations},
        'map': {'cones': len(cones), 'knocked_over': int(cones['knocked_over'].sum()),
                'knocked_rule': (f'{TOP_PERCENTILE:g}th percentile of the cluster tops within '
                                 f'{NEAR_M:g} m (at least {MIN_NEAR}, over {MIN_SPAN_M:g} m of '
                                 f'range) below {KNOCKED_TOP_M} m'),
                'sightings_per_cone': _stats(cones['n_sightings']),
                'sigma_median_m': ms['median'], 'sigma_p95_m': ms['p95'],
                'classes': {c: int((cones['class'] == c).sum()) for c in CLASSES}},
        'trajectory': {'poses': len(run.poses), 'sigma_median_m': ps['median'],
                       'sigma_p95_m': ps['p95'], 'yaw_sigma_median_deg': _stats(yaw_sig)['median']},
        'colour': colour,
        'labels': {'rows': len(labels), 'frames': int(labels['frame'].nunique()) if len(labels)
                   else 0},
    }

