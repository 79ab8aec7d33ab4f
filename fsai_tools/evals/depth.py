"""``fsai fit-curve`` and ``fsai eval-depth``: Table 1 on any dataset."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.datasets.cone_truth import true_bad, usable_labels  # noqa: F401 - evals' API
from fsai_tools.datasets.dataset import Dataset, DatasetError, read_table
from fsai_tools.datasets.splits import N_BLOCKS, held_out
from fsai_tools.evals.common import EvalError, check_run_folder, odometry_interpolator, write_atomic
from fsai_tools.evals.depth_rows import DepthRow
from fsai_tools.geometry import camera_range, wrap_angle
from fsai_tools.metrics.depth import BINS, by_distance, judgement_scores, relative_errors, summarize
from fsai_tools.metrics.matching import match_detections
from fsai_tools.pipelines.depth.base import (
    KP_COLS,
    FrameInput,
    cached_estimates,
    left_camera,
    require_rectified,
)
from fsai_tools.pipelines.depth.curve import Curve, fit_curve, load_curve
from fsai_tools.pipelines.depth.errors import DepthError
from fsai_tools.pipelines.depth.registry import (
    DEFAULT_TIERS,
    FUSIONS,
    REGISTRY,
    build_tiers,
    needs_curve,
    spec,
)
from fsai_tools.progress import progress_bar

# ---------------------------------------------------------------------------- fit-curve

@dataclass
class CurveReport:
    """What fit-curve found."""

    curve: Curve
    n_train: int
    n_heldout: int
    heldout: dict[str, Any]
    points: pd.DataFrame = field(repr=False)

    def to_json(self) -> dict[str, Any]:
        """The fit and the held-out table (what ``fit-curve --json`` writes)."""
        return {'curve': self.curve.to_json(), 'heldout': self.heldout}

    def lines(self) -> list[str]:
        """The human summary fit-curve prints."""
        from fsai_tools.report import _f

        c, js = self.curve, self.curve.to_json()
        out = [f'z = {c.small.a:.4f} * h^{c.small.b:.4f}   (h normalized by image height: '
               f'z = {js["small"]["a_normalized_height"]:.4f} * h^{c.small.b:.4f})',
               f'  fitted on {c.small.n} cones, {c.small.n_rejected} rejected as outliers; '
               f'log residual std {c.small.residual_std_log:.4f}']
        if c.large is not None:
            out.append(f'  large orange: z = {c.large.a:.4f} * h^{c.large.b:.4f} '
                       f'({c.large.n} cones)')
        out += [f'  {k}: z = {v.a:.4f} * h^{v.b:.4f} ({v.n} cones)' for k, v in c.per_class.items()]
        h = self.heldout
        out.append(f'held out ({self.n_heldout} cones): avg error {_f(h["avg_error_pct"])} %, '
                   f'median {_f(h["median_error_pct"])} %, <5 % {_f(h["pct_lt5"], 1)}, <10 % '
                   f'{_f(h["pct_lt10"], 1)}, <20 % {_f(h["pct_lt20"], 1)}')
        out += [f'  {name:>6} m: {b["n"]:5d} cones, avg error {_f(b["avg_error_pct"])} %'
                for name, b in h['by_distance'].items() if b['n']]
        return out


def curve_points(lab: pd.DataFrame) -> pd.DataFrame:
    """Upright, fully visible cones: box height and optical depth."""
    vis = lab['visible_fraction'].fillna(1.0)
    sel = lab[~lab['knocked_over'] & ~lab['truncated'] & (vis >= 0.99)
              & (lab['occluded'].fillna(0.0) <= 0.01)].copy()
    sel['h'] = sel['y2'] - sel['y1']
    return sel


def run_fit_curve(dataset: Path | Dataset, by_class: bool = False, n_blocks: int = N_BLOCKS
                  ) -> CurveReport:
    """Fit on even time blocks, report the relative error on the odd (held-out) blocks."""
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    dataset = ds.root
    lab = usable_labels(ds)
    pts = curve_points(lab)
    if (pts['h'] <= 0).any():
        bad = pts[pts['h'] <= 0].iloc[0]
        raise EvalError(f'{dataset}: label {int(bad["label"])} (frame {int(bad["frame"])}) has a '
                        'non-positive box height; fix the labels')
    held = held_out(pts['t_ns'].to_numpy(), n_blocks)
    train = pts[~held]
    test = pts[held]
    if len(test) < 5:
        train, test = pts, pts.iloc[0:0]
    try:
        curve, extra = fit_curve(train['h'], train['true_z'], train['cls'], left_camera(ds.rig),
                                 by_class=by_class)
    except DepthError as err:  # name the dataset
        raise EvalError(f'{dataset}: {err}') from None
    pts['split'] = np.where(~held, 'train', 'heldout') if len(test) else 'train'
    pts['z_fit'] = [curve.depth(h, c) for h, c in zip(pts['h'], pts['cls'])]
    inl = np.ones(len(pts), bool)
    train_idx = np.nonzero((pts['split'] == 'train').to_numpy())[0]
    inl[train_idx] = extra['inlier'] if len(extra['inlier']) == len(train_idx) else True
    pts['inlier'] = inl
    held = pts[pts['split'] == 'heldout']
    err = relative_errors(held['z_fit'], held['true_z'])
    heldout = {**summarize(err), 'by_distance': by_distance(err, held['true_range'])}
    curve.info = {'dataset': str(dataset), 'split': f'{n_blocks} contiguous time blocks, even '
                  'blocks fitted, odd blocks held out', 'n_train': len(train),
                  'n_heldout': len(held), 'heldout_avg_error_pct': heldout['avg_error_pct']}
    return CurveReport(curve, len(train), len(held), heldout, pts)


def plot_curve(rep: CurveReport, path: Path) -> None:
    """Points, the fitted curve and the residuals."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    p = rep.points
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for split, mk in (('train', 'o'), ('heldout', 's')):
        s = p[p['split'] == split]
        ax.scatter(s['h'], s['true_z'], s=6, marker=mk, alpha=0.5, label=split)
    rej = p[~p['inlier']]
    ax.scatter(rej['h'], rej['true_z'], s=14, facecolors='none', edgecolors='r', label='rejected')
    hh = np.linspace(max(p['h'].min(), 1), p['h'].max(), 200)
    c = rep.curve.small
    ax.plot(hh, c.depth(hh), 'k-', label=f'z = {c.a:.3g} h^{c.b:.3f}')
    ax.set_xlabel('box height h (px)')
    ax.set_ylabel('optical depth z (m)')
    ax.legend()
    ax.set_title('monocular depth curve')
    ax2.scatter(p['true_z'], 100 * (p['z_fit'] - p['true_z']) / p['true_z'], s=5, alpha=0.5)
    ax2.axhline(0, color='k', lw=0.8)
    ax2.set_xlabel('true z (m)')
    ax2.set_ylabel('residual (%)')
    ax2.set_title('residuals')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------- eval-depth

@dataclass
class DepthOptions:
    """What eval-depth was asked to do."""

    dataset: Path
    out: Path
    tiers: tuple[str, ...] = DEFAULT_TIERS
    curve: Path | None = None
    boxes: str = 'gt'
    keypoints: str = 'gt'
    keypoint_backend: str = 'auto'    # RekTNet on onnxruntime where installed, else torch
    box_noise_px: float = 1.0
    keypoint_noise_px: float = 1.0
    seed: int = 0
    force: bool = False
    progress: bool = True
    max_frames: int | None = None
    workers: int | None = None        # processes (default: the cores, at most 4)
    min_score: float = 0.25           # detections scored lower are dropped
    executor: str = 'local'           # frames on a local process pool, or 'ray' (runmany.executors)
    address: str | None = None        # the Ray cluster for executor 'ray'


def _gt_boxes(lab: pd.DataFrame, box_noise_px: float, keypoint_noise_px: float, seed: int
              ) -> pd.DataFrame:
    """Ground-truth boxes with the documented detector-like pixel noise."""
    rng = np.random.default_rng(seed)
    b = lab.copy()
    b['box_id'] = b['label'].astype(int)
    if box_noise_px > 0:
        noise = rng.normal(0, box_noise_px, (len(b), 4))
        b[['x1', 'y1', 'x2', 'y2']] = b[['x1', 'y1', 'x2', 'y2']].to_numpy() + noise
    if keypoint_noise_px > 0:
        b[KP_COLS] = b[KP_COLS].to_numpy() + rng.normal(0, keypoint_noise_px,
                                                        (len(b), len(KP_COLS)))
    return b


def _load_curve(opts: DepthOptions, ds: Dataset, lab: pd.DataFrame) -> tuple[Curve | None, str, pd.DataFrame]:
    if opts.curve is not None:
        curve = load_curve(opts.curve)
        try:
            curve.check_camera(left_camera(ds.rig), str(opts.curve))
        except DepthError as err:
            raise EvalError(str(err)) from None
        return curve, f'curve from {opts.curve}', lab
    if not needs_curve(opts.tiers):
        return None, 'no curve needed', lab
    held = held_out(lab['t_ns'].to_numpy())
    fit_set = curve_points(lab[~held])
    try:
        curve, _ = fit_curve(fit_set['h'], fit_set['true_z'], fit_set['cls'], left_camera(ds.rig))
    except DepthError as err:
        raise EvalError(f'{opts.dataset}: {err}') from None
    note = (f'no --curve given: fitted z = {curve.small.a:.4g} h^{curve.small.b:.4g} on '
            f'{len(fit_set)} cones of the even time blocks; the evaluation uses the odd blocks only')
    return curve, note, lab[held]


def eval_depth_lines(res: dict[str, Any], min_score: float) -> list[str]:
    """The human summary eval-depth prints: Table 1, detection counts and the checks."""
    from fsai_tools.report import table1_markdown

    out = table1_markdown(res).split('\n## Average error')[0].rstrip().splitlines()
    if res['detections']:
        d = res['detections']
        out.append(f'detections (score >= {min_score:g}): {d["detections"]}, matched '
                   f'{d["matched"]}, false {d["false_detections"]}, cones missed '
                   f'{d["missed_cones"]}')
    for tier, why in res.get('skipped_tiers', {}).items():
        out.append(f'skipped {tier}: {why}')
    bad = [c for c in res['checks'] if not c['ok']]
    out.append(f'checks: {len(res["checks"]) - len(bad)} of {len(res["checks"])} hold')
    out += [f'  NOT: {c["check"]} in {c["bin"]} m' for c in bad]
    return out


def run_eval_depth(opts: DepthOptions) -> dict[str, Any]:
    """Run every tier on every labelled cone; write the run folder; return table1 rows."""
    t_start = time.perf_counter()
    for name in opts.tiers:
        spec(name)                # an unknown tier is refused before any work
    inputs = (opts.dataset, opts.curve, opts.boxes, opts.keypoints)
    check_run_folder(opts.out, opts.force, inputs)
    ds = Dataset(opts.dataset)
    if ds.lidar_only or any('lidar' in t for t in opts.tiers):
        ds.announce_cloud_frame()   # before the workers start: they inherit the mark
    if ds.lidar_only:  # no camera: the LiDAR's own detections, ranged from the LiDAR
        from fsai_tools.evals.lidar_detection import run_lidar_eval
        return run_lidar_eval(opts, ds)
    lab_all = usable_labels(ds)
    require_rectified(ds.rig, str(ds.root / 'rig.yaml'))
    if lab_all.empty:
        raise EvalError(f'{opts.dataset}: no label has both a box and a true position')
    opts, skipped = _runnable_tiers(opts, ds)
    curve, curve_note, lab = _load_curve(opts, ds, lab_all)
    recorded = _recorded(ds, opts.tiers)
    build_tiers(opts.tiers, curve, recorded)      # refuses a tier that cannot run here
    if opts.max_frames is not None:
        keep = sorted(lab['frame'].unique())[:opts.max_frames]
        lab = lab[lab['frame'].isin(keep)]
    detection_counts = {}
    if opts.boxes == 'gt':
        boxes = _gt_boxes(lab, opts.box_noise_px, opts.keypoint_noise_px, opts.seed)
        boxes['label_match'] = boxes['label']
    else:
        det = _read_detections(Path(opts.boxes), ds)
        det = det[det['frame'].isin(lab['frame'].unique()) & (det['score'] >= opts.min_score)]
        if det.empty:
            raise EvalError(f'{opts.boxes}: no detection scored {opts.min_score:g} or more in the '
                            'evaluated frames; lower --min-score or check the detector')
        boxes, detection_counts = match_detections(det, lab)
    keypoints = None
    if opts.keypoints != 'gt':
        # RekTNet runs in the workers, on each frame's image as the tiers decode it; the
        # weights are loaded here first so that a bad file is refused before any work
        from fsai_tools.pipelines.keypoints.infer import KeypointModel

        model = KeypointModel(Path(opts.keypoints), opts.keypoint_backend)
        keypoints = (str(opts.keypoints), model.backend)
    est, timing, n_frames = _run_tiers(ds, opts.tiers, curve, recorded, boxes, opts.workers,
                                       opts.progress, opts.executor, opts.address, keypoints)
    result = _score(est, lab, boxes, ds, opts, curve_note, detection_counts, timing, n_frames)
    result['skipped_tiers'] = skipped
    result['wall_s'] = round(time.perf_counter() - t_start, 2)
    from fsai_tools.evals.reference_report import reference_truth
    truth = reference_truth(ds.meta)
    if truth is not None:
        # LiDAR rows are scored against a reference made from the same LiDAR
        truth['reference_derived_tiers'] = [t for t in opts.tiers if REGISTRY[t].uses_lidar]
        result['truth'] = truth

    def build(tmp: Path) -> None:
        from fsai_tools.report import write_table1

        est.to_parquet(tmp / 'estimates.parquet', index=False)
        write_table1(tmp, result, est)
        if curve is not None:
            curve.save(tmp / 'curve.json')

    write_atomic(opts.out, opts.force, build, inputs)
    return result


def tier_needs(name: str) -> set[str]:
    """The sensors a tier reads, its parts' included: 'right' (stereo), 'lidar'."""
    s = spec(name)
    return set(s.sensors).union(*(tier_needs(p) for p in s.combines))


def missing_sensors(ds: Dataset) -> dict[str, str]:
    """Why a sensor's tiers cannot run on this dataset ('right', 'lidar' -> reason)."""
    rig, f = ds.rig, ds.frames
    out = {}
    if rig.right is None or (f['right'].fillna('') == '').all():
        out['right'] = ('no right camera (KITTI: no image_3/)' if ds.meta.get('kind') == 'kitti'
                        else 'no right camera images or calibration')
    if rig.lidar is None or (f['cloud'].fillna('') == '').all():
        out['lidar'] = ('no LiDAR sweeps (KITTI: no velodyne/)' if ds.meta.get('kind') == 'kitti'
                        else 'no LiDAR clouds or extrinsic')
    return out


def _runnable_tiers(opts: DepthOptions, ds: Dataset) -> tuple[DepthOptions, dict[str, str]]:
    """The default tiers less those the data cannot run (tier -> why); a tier asked for by
    name that cannot run is refused in one line."""
    from dataclasses import replace

    missing = missing_sensors(ds)
    why = {t: '; '.join(missing[s] for s in sorted(tier_needs(t)) if s in missing)
           for t in opts.tiers}
    why = {t: w for t, w in why.items() if w}
    if not why:
        return opts, {}
    if tuple(opts.tiers) != tuple(DEFAULT_TIERS):
        t = next(iter(why))
        raise EvalError(f'{ds.root}: tier {t} cannot run: {why[t]}; drop it from --tiers')
    keep = tuple(t for t in opts.tiers if t not in why)
    if not keep:
        raise EvalError(f'{ds.root}: no tier can run ({"; ".join(set(why.values()))})')
    return replace(opts, tiers=keep), why


def _recorded(ds: Dataset, tiers: tuple[str, ...]) -> pd.DataFrame | None:
    """The car's recorded cones when a tier reads them (refused when the dataset lacks them)."""
    if not any(REGISTRY[t].needs_recorded for t in tiers):
        return None
    rec = ds.recorded_cones()
    if rec is None:
        raise EvalError(f'{ds.root}: tier recorded needs the car\'s recorded cones, '
                        'which this dataset does not have')
    return rec


def tier_estimates(ds: Dataset, tier: str, curve: Curve | None = None, *,
                   box_noise_px: float = 1.0, keypoint_noise_px: float = 1.0, seed: int = 0,
                   workers: int | None = None, progress: bool = False) -> pd.DataFrame:
    """One tier on every labelled cone of the dataset, with ground-truth boxes and the
    documented pixel noise: the rows of estimates.parquet (frame, box_id, label, tier, x, y,
    z, reason, via, judged_bad, range, rel_error, true_range).

    A tier that needs the curve and gets none fits it on the whole run (every frame is
    estimated, unlike eval-depth, which then keeps half the run for fitting).
    """
    spec(tier)
    lab = usable_labels(ds)
    require_rectified(ds.rig, str(ds.root / 'rig.yaml'))
    if lab.empty:
        raise EvalError(f'{ds.root}: no label has both a box and a true position')
    if curve is None and needs_curve([tier]):
        curve = run_fit_curve(ds).curve
    boxes = _gt_boxes(lab, box_noise_px, keypoint_noise_px, seed)
    boxes['label_match'] = boxes['label']
    est, _, _ = _run_tiers(ds, (tier,), curve, _recorded(ds, (tier,)), boxes, workers, progress)
    _join_truth(est, lab, ds.rig.left.T_base_cam)
    return est


def _run_tiers(ds: Dataset, names: tuple[str, ...], curve: Curve | None,
               recorded: pd.DataFrame | None, boxes: pd.DataFrame, workers: int | None,
               progress: bool, executor: str = 'local', address: str | None = None,
               keypoints: tuple[str, str] | None = None
               ) -> tuple[pd.DataFrame, dict[str, float], int]:
    """Every tier on every box, frames in chunks over worker processes (or Ray tasks):
    (estimate rows, seconds per tier, frames). With ``keypoints`` (RekTNet weights, backend)
    each frame's boxes get RekTNet's keypoints first, in the worker that runs its tiers."""
    frame_ids = sorted(boxes['frame'].unique())
    job = _Job(str(ds.root), list(names), curve, recorded, keypoints)
    chunks = [frame_ids[i:i + 6] for i in range(0, len(frame_ids), 6)]
    tasks = [(c, boxes[boxes['frame'].isin(c)]) for c in chunks]
    rows: list[dict[str, Any]] = []
    timing = dict.fromkeys(names, 0.0)
    workers = workers or min(os.cpu_count() or 1, 4)
    bar = progress_bar(total=len(frame_ids), desc='eval-depth', unit='frame', enabled=progress)
    if executor == 'ray' or (workers > 1 and len(chunks) > 1):
        from fsai_tools.runmany.executors import frame_map
        # a worker process is one core's worth: RekTNet on one thread in each
        job.threads = 1
        for r, tm, n in frame_map(_run_chunk, tasks, _init_worker, job, workers, executor,
                                  address):
            rows += r
            for k, v in tm.items():
                timing[k] += v
            bar.update(n)
    else:
        _init_worker(job)
        for task in tasks:
            r, tm, n = _run_chunk(task)
            rows += r
            for k, v in tm.items():
                timing[k] += v
            bar.update(n)
    bar.close()
    return pd.DataFrame(rows), timing, len(frame_ids)


@dataclass
class _Job:
    """What a worker needs to run the tiers on frames."""

    dataset: str
    tiers: list[str]
    curve: Curve | None
    recorded: pd.DataFrame | None
    keypoints: tuple[str, str] | None = None    # RekTNet weights and backend, or ground truth
    threads: int | None = None                  # torch's threads in a worker process


_WORKER: dict[str, Any] = {}


def _init_worker(job: _Job) -> None:
    import cv2

    cv2.setNumThreads(1)
    ds = Dataset(job.dataset)
    model = None
    if job.keypoints is not None:
        from fsai_tools.pipelines.keypoints.infer import KeypointModel

        if job.threads is not None:     # a worker process of ours (never the caller's)
            import torch
            torch.set_num_threads(job.threads)   # onnxruntime's session takes torch's count
        model = KeypointModel(Path(job.keypoints[0]), job.keypoints[1])
    _WORKER.update(ds=ds, tiers=build_tiers(job.tiers, job.curve, job.recorded),
                   frames=ds.frames.set_index('frame'), pose_at=odometry_interpolator(ds.odometry),
                   keypoints=model)


def _run_chunk(task: tuple[list[int], pd.DataFrame]) -> tuple[list[dict], dict[str, float], int]:
    """Run every tier on a few frames (in a worker process or in this one)."""
    frame_ids, boxes = task
    ds, tiers, frames = _WORKER['ds'], _WORKER['tiers'], _WORKER['frames']
    rows: list[dict[str, Any]] = []
    timing = {t.name: 0.0 for t in tiers}
    for f in frame_ids:
        fb = boxes[boxes['frame'] == f].reset_index(drop=True)
        fr = frames.loc[f]
        dt = fr['dt_cloud_ms']
        inp = FrameInput(int(f), int(fr['t_ns']), ds.rig, fb, ds,
                         None if not np.isfinite(dt) else int(round(dt * 1e6)), _WORKER['pose_at'])
        if _WORKER['keypoints'] is not None and len(fb):
            # on the left image the tiers read next (decoded once for both)
            fb = fb.copy()
            fb[KP_COLS] = frame_keypoints(_WORKER['keypoints'], inp.left, fb)
            inp.boxes = fb
        # the two columns a row takes, read once a frame (itertuples per tier cost more
        # than most tiers: it reads every column of the labels)
        ids = [int(v) for v in fb['box_id'].to_numpy()]
        matches = [int(v) for v in fb['label_match'].to_numpy()]
        for tier in tiers:
            t0 = time.perf_counter()
            ests = cached_estimates(inp, tier)
            timing[tier.name] += time.perf_counter() - t0
            for box_id, label, e in zip(ids, matches, ests):
                rows.append({'frame': int(f), 'box_id': box_id, 'label': label,
                             'tier': tier.name, 'x': e.x, 'y': e.y,
                             'z': e.z, 'reason': e.reason, 'via': e.extra.get('via', ''),
                             'judged_bad': e.extra.get('judged_bad', np.nan)})
    return rows, timing, len(frame_ids)


def frame_keypoints(model: Any, image: np.ndarray, boxes: pd.DataFrame) -> np.ndarray:
    """(n, 14) RekTNet keypoints (KP_COLS order, image pixels) of one image's n boxes, in one
    batch (a :class:`~fsai_tools.pipelines.keypoints.infer.KeypointModel`)."""
    pred: np.ndarray = model.predict(image, boxes[['x1', 'y1', 'x2', 'y2']].to_numpy(float))
    return pred.reshape(len(boxes), -1)


def _read_detections(path: Path, ds: Dataset) -> pd.DataFrame:
    if path.is_dir():
        path = path / 'detections.parquet'
    if not path.is_file():
        raise EvalError(f'{path}: no detections file (write one with fsai detect)')
    kinds = {'frame': 'i', 'cls': 'O', 'score': 'f', 'x1': 'f', 'y1': 'f', 'x2': 'f', 'y2': 'f'}
    try:
        det = read_table(path, kinds, 'write it again with fsai detect')
    except DatasetError as err:
        raise EvalError(str(err)) from None
    if not np.isfinite(det[['score', 'x1', 'y1', 'x2', 'y2']].to_numpy(float)).all():
        raise EvalError(f'{path}: a detection box or score is not finite; write it again with '
                        'fsai detect')
    missing = set(det['frame']) - set(ds.frames['frame'])
    if missing:
        raise EvalError(f'{path}: detections for frames the dataset lacks (e.g. {min(missing)})')
    if 'det_id' not in det:
        det['det_id'] = np.arange(len(det))
    for c in KP_COLS:
        if c not in det:
            det[c] = np.nan
    return det


def _join_truth(est: pd.DataFrame, lab: pd.DataFrame, cam: np.ndarray) -> pd.DataFrame:
    """Adds range, rel_error and true_range to the estimate rows (in place); returns the
    rows of labelled cones joined with their truth, bearing and z errors."""
    truth = lab.set_index('label')
    matched = est[est['label'] >= 0].copy()
    matched = matched.join(truth[['true_range', 'true_z', 'bad', 'pos_x', 'pos_y', 'cls']],
                           on='label')
    rng_est = camera_range(cam, matched[['x', 'y']].to_numpy(float))
    matched['range'] = rng_est
    matched['rel_error'] = relative_errors(rng_est, matched['true_range'])
    b_est = np.degrees(np.arctan2(matched['y'] - cam[1, 3], matched['x'] - cam[0, 3]))
    b_true = np.degrees(np.arctan2(matched['pos_y'] - cam[1, 3], matched['pos_x'] - cam[0, 3]))
    matched['bearing_error_deg'] = wrap_angle(b_est - b_true, 180.0)
    matched['z_error'] = matched['z'] - matched['true_z']
    est['range'] = camera_range(cam, est[['x', 'y']].to_numpy(float))
    est['rel_error'] = np.nan
    est['true_range'] = np.nan
    est.loc[matched.index, 'rel_error'] = matched['rel_error']
    est.loc[matched.index, 'true_range'] = matched['true_range']
    return matched


def _score(est: pd.DataFrame, lab: pd.DataFrame, boxes: pd.DataFrame, ds: Dataset,
           opts: DepthOptions, curve_note: str, det_counts: dict, timing: dict,
           n_frames: int) -> dict[str, Any]:
    matched = _join_truth(est, lab, ds.rig.left.T_base_cam)
    rows: list[DepthRow] = []
    n_missed = 0
    for name in opts.tiers:
        m = matched[matched['tier'] == name]
        # every evaluated label counts: labels no box matched are misses (no estimate)
        per_label = m.groupby('label')['rel_error'].first()
        err = per_label.reindex(lab['label']).to_numpy(float)
        n_missed = int(len(lab) - len(per_label))
        tr = lab['true_range'].to_numpy()
        paper = REGISTRY[name]
        good = ~lab['bad'].to_numpy()
        reasons = m.loc[m['reason'] != '', 'reason'].value_counts().to_dict()
        if n_missed:
            reasons['no box (missed by the detector)'] = n_missed
        fin = m[np.isfinite(m['rel_error'])]
        false_placed = None
        if det_counts:     # false detections this tier turned into cones (false map entries)
            fd = est[(est['tier'] == name) & (est['label'] < 0)]
            false_placed = int(np.isfinite(fd['x']).sum())
        judgement = None
        if m['judged_bad'].notna().any():     # a fusion that judges good and bad cones
            j = m.dropna(subset=['judged_bad'])
            judgement = judgement_scores(j['judged_bad'].astype(bool), j['bad'].astype(bool))
        row = DepthRow(
            name, paper.pipeline, paper.method, paper.variant, summarize(err, opts.seed),
            by_distance(err, tr, opts.seed), summarize(err[good], opts.seed),
            summarize(err[~good], opts.seed), reasons,
            float(fin['bearing_error_deg'].abs().mean()) if len(fin) else float('nan'),
            float(fin['z_error'].mean()) if len(fin) else float('nan'),
            float(fin['z_error'].std()) if len(fin) > 1 else float('nan'),
            round(1000 * timing.get(name, 0.0) / max(n_frames, 1), 2), false_placed, judgement)
        rows.append(row)
    checks = fusion_checks(rows)
    return {'dataset': str(opts.dataset), 'boxes': opts.boxes, 'keypoints': opts.keypoints,
            'box_noise_px': opts.box_noise_px if opts.boxes == 'gt' else None,
            'keypoint_noise_px': opts.keypoint_noise_px if opts.boxes == 'gt' else None,
            'curve': curve_note, 'n_frames': n_frames, 'n_cones': len(lab),
            'detections': det_counts, 'rows': rows, 'checks': checks,
            'range_origin': 'left camera'}


def fusion_checks(rows: list[DepthRow], margin_pct: float = 2.0) -> list[dict[str, Any]]:
    """Per distance bin: is each fusion at least as good as its parts, does LiDAR lead?

    A fusion is at least as good as a part when its share of all cones under 10 % error
    is no lower than the part's (minus a margin for noise, in points).
    """
    by = {r['tier']: r for r in rows}
    out = []
    for fusion, parts in FUSIONS.items():
        if fusion not in by:
            continue
        for _, _, name in BINS:
            f = by[fusion]['by_distance'][name]
            if not f['n']:
                continue
            for p in parts:
                if p not in by:
                    continue
                q = by[p]['by_distance'][name]
                ok = f['pct_lt10_all'] >= q['pct_lt10_all'] - margin_pct
                out.append({'check': f'{fusion} >= {p}', 'bin': name, 'ok': bool(ok),
                            'fusion_pct_lt10_all': f['pct_lt10_all'],
                            'part_pct_lt10_all': q['pct_lt10_all']})
    if 'lidar' in by:
        for lo, _, name in BINS:
            if lo >= 10:
                continue
            lid = by['lidar']['by_distance'][name]
            if lid['n_estimated'] < 5:
                continue
            others = {t: by[t]['by_distance'][name]['avg_error_pct'] for t in by
                      if t in REGISTRY and not REGISTRY[t].uses_lidar
                      and not REGISTRY[t].needs_recorded
                      and by[t]['by_distance'][name]['n_estimated'] >= 5}
            best = min(others.values()) if others else math.inf
            out.append({'check': 'lidar leads within LiDAR range', 'bin': name,
                        'ok': bool(lid['avg_error_pct'] <= best),
                        'lidar_avg_error_pct': lid['avg_error_pct'],
                        'best_camera_avg_error_pct': best})
    return out
