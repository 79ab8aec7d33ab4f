"""``fsai fit-curve`` and ``fsai eval-depth``: Table 1 on any dataset."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.common import EvalError, odometry_interpolator, time_blocks, write_atomic
from fsai_tools.geometry import camera_range, optical_depth
from fsai_tools.metrics.depth import BINS, by_distance, judgement_scores, relative_errors, summarize
from fsai_tools.pipelines.depth import PAPER_NAMES, TIERS, build_tiers
from fsai_tools.pipelines.depth.base import KP_COLS, FrameInput
from fsai_tools.pipelines.depth.curve import Curve, fit_curve, load_curve
from fsai_tools.metrics.matching import match_detections

BAD_OCCLUSION = 0.1
DEFAULT_TIERS = tuple(t for t in TIERS if t != 'recorded')


def true_bad(lab: pd.DataFrame) -> np.ndarray:
    """Bad cones by the truth: knocked over, truncated or occluded by 10 % or more."""
    occ = lab['occluded'].fillna(0.0).to_numpy()
    return (lab['knocked_over'].to_numpy() | lab['truncated'].to_numpy() | (occ >= BAD_OCCLUSION))


def usable_labels(ds: Dataset) -> pd.DataFrame:
    """Labels with a box and a true position, with true range and optical depth added."""
    rig = ds.rig
    if rig is None or rig.left is None:
        msg = f'{ds.root}: the dataset has no left camera calibration (rig.yaml)'
        raise EvalError(msg)
    lab = ds.labels
    lab = lab[lab[['x1', 'y1', 'x2', 'y2', 'pos_x', 'pos_y']].notna().all(axis=1)].copy()
    xy = lab[['pos_x', 'pos_y']].to_numpy(float)
    lab['true_range'] = camera_range(rig.left.T_base_cam, xy)
    lab['true_z'] = optical_depth(rig.left.T_base_cam, np.column_stack([xy, np.zeros(len(xy))]))
    lab['bad'] = true_bad(lab)
    t = ds.frames.set_index('frame')['t_ns']
    lab['t_ns'] = t.reindex(lab['frame']).to_numpy()
    return lab


# ---------------------------------------------------------------------------- fit-curve

@dataclass
class CurveReport:
    """What fit-curve found."""

    curve: Curve
    n_train: int
    n_heldout: int
    heldout: dict[str, Any]
    points: pd.DataFrame = field(repr=False)


def curve_points(lab: pd.DataFrame) -> pd.DataFrame:
    """Upright, fully visible cones: box height and optical depth."""
    vis = lab['visible_fraction'].fillna(1.0)
    sel = lab[~lab['knocked_over'] & ~lab['truncated'] & (vis >= 0.99)
              & (lab['occluded'].fillna(0.0) <= 0.01)].copy()
    sel['h'] = sel['y2'] - sel['y1']
    return sel


def run_fit_curve(dataset: Path, by_class: bool = False, n_blocks: int = 6) -> CurveReport:
    """Fit on even time blocks, report the relative error on the odd (held-out) blocks."""
    ds = Dataset(dataset)
    lab = usable_labels(ds)
    pts = curve_points(lab)
    if (pts['h'] <= 0).any():
        bad = pts[pts['h'] <= 0].iloc[0]
        raise EvalError(f'{dataset}: label {int(bad["label"])} (frame {int(bad["frame"])}) has a '
                        'non-positive box height; fix the labels')
    block = time_blocks(pts['t_ns'].to_numpy(), n_blocks)
    train = pts[block % 2 == 0]
    test = pts[block % 2 == 1]
    if len(test) < 5:
        train, test = pts, pts.iloc[0:0]
    try:
        curve, extra = fit_curve(train['h'], train['true_z'], train['cls'], ds.rig.left,
                                 by_class=by_class)
    except Exception as err:  # DepthError: name the dataset
        raise EvalError(f'{dataset}: {err}') from None
    pts['split'] = np.where(block % 2 == 0, 'train', 'heldout') if len(test) else 'train'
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
    box_noise_px: float = 1.0
    keypoint_noise_px: float = 1.0
    seed: int = 0
    force: bool = False
    progress: bool = True
    max_frames: int | None = None
    workers: int | None = None        # processes (default: the cores, at most 4)
    min_score: float = 0.25           # detections scored lower are dropped


def _gt_boxes(lab: pd.DataFrame, opts: DepthOptions) -> pd.DataFrame:
    """Ground-truth boxes with the documented detector-like pixel noise."""
    rng = np.random.default_rng(opts.seed)
    b = lab.copy()
    b['box_id'] = b['label'].astype(int)
    if opts.box_noise_px > 0:
        noise = rng.normal(0, opts.box_noise_px, (len(b), 4))
        b[['x1', 'y1', 'x2', 'y2']] = b[['x1', 'y1', 'x2', 'y2']].to_numpy() + noise
    if opts.keypoint_noise_px > 0:
        b[KP_COLS] = b[KP_COLS].to_numpy() + rng.normal(0, opts.keypoint_noise_px,
                                                        (len(b), len(KP_COLS)))
    return b


def _load_curve(opts: DepthOptions, ds: Dataset, lab: pd.DataFrame) -> tuple[Curve | None, str, pd.DataFrame]:
    needs = {'mono-bbox', 'mono-stereo', '3-tier'} & set(opts.tiers)
    if opts.curve is not None:
        curve = load_curve(opts.curve)
        try:
            curve.check_camera(ds.rig.left, str(opts.curve))
        except Exception as err:
            raise EvalError(str(err)) from None
        return curve, f'curve from {opts.curve}', lab
    if not needs:
        return None, 'no curve needed', lab
    block = time_blocks(lab['t_ns'].to_numpy())
    fit_set = curve_points(lab[block % 2 == 0])
    try:
        curve, _ = fit_curve(fit_set['h'], fit_set['true_z'], fit_set['cls'], ds.rig.left)
    except Exception as err:
        raise EvalError(f'{opts.dataset}: {err}') from None
    note = (f'no --curve given: fitted z = {curve.small.a:.4g} h^{curve.small.b:.4g} on '
            f'{len(fit_set)} cones of the even time blocks; the evaluation uses the odd blocks only')
    return curve, note, lab[block % 2 == 1]


def run_eval_depth(opts: DepthOptions) -> dict[str, Any]:
    """Run every tier on every labelled cone; write the run folder; return table1 rows."""
    t_start = time.perf_counter()
    ds = Dataset(opts.dataset)
    lab_all = usable_labels(ds)
    if lab_all.empty:
        raise EvalError(f'{opts.dataset}: no label has both a box and a true position')
    curve, curve_note, lab = _load_curve(opts, ds, lab_all)
    recorded = None
    if 'recorded' in opts.tiers:
        p = ds.root / 'recorded_cones.parquet'
        if not p.is_file():
            raise EvalError(f'{opts.dataset}: tier recorded needs the car\'s recorded cones, '
                            'which this dataset does not have')
        recorded = pd.read_parquet(p)
    tiers = build_tiers(list(opts.tiers), curve, recorded)
    if opts.max_frames is not None:
        keep = sorted(lab['frame'].unique())[:opts.max_frames]
        lab = lab[lab['frame'].isin(keep)]
    detection_counts = {}
    if opts.boxes == 'gt':
        boxes = _gt_boxes(lab, opts)
        boxes['label_match'] = boxes['label']
    else:
        det = _read_detections(Path(opts.boxes), ds)
        det = det[det['frame'].isin(lab['frame'].unique()) & (det['score'] >= opts.min_score)]
        if det.empty:
            raise EvalError(f'{opts.boxes}: no detection scored {opts.min_score:g} or more in the '
                            'evaluated frames; lower --min-score or check the detector')
        boxes, detection_counts = match_detections(det, lab)
    if opts.keypoints != 'gt':
        boxes = predict_keypoints(ds, boxes, Path(opts.keypoints), opts.progress)
    frame_ids = sorted(boxes['frame'].unique())
    job = _Job(str(opts.dataset), list(opts.tiers), curve, recorded)
    chunks = [frame_ids[i:i + 6] for i in range(0, len(frame_ids), 6)]
    tasks = [(c, boxes[boxes['frame'].isin(c)]) for c in chunks]
    rows: list[dict[str, Any]] = []
    timing = {t.name: 0.0 for t in tiers}
    workers = opts.workers or min(os.cpu_count() or 1, 4)
    bar = tqdm(total=len(frame_ids), desc='eval-depth', unit='frame', disable=not opts.progress,
               leave=False)
    if workers > 1 and len(chunks) > 1:
        ctx = mp.get_context('spawn')
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(job,)) as pool:
            for r, tm, n in pool.map(_run_chunk, tasks):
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
    est = pd.DataFrame(rows)
    result = _score(est, lab, boxes, ds, opts, curve_note, detection_counts, timing,
                    len(frame_ids))
    result['wall_s'] = round(time.perf_counter() - t_start, 2)

    def build(tmp: Path) -> None:
        from fsai_tools.report import write_table1

        est.to_parquet(tmp / 'estimates.parquet', index=False)
        write_table1(tmp, result, est)
        if curve is not None:
            curve.save(tmp / 'curve.json')

    write_atomic(opts.out, opts.force, build)
    return result


@dataclass
class _Job:
    """What a worker needs to run the tiers on frames."""

    dataset: str
    tiers: list[str]
    curve: Curve | None
    recorded: pd.DataFrame | None


_WORKER: dict[str, Any] = {}


def _init_worker(job: _Job) -> None:
    import cv2

    cv2.setNumThreads(1)
    ds = Dataset(job.dataset)
    _WORKER.update(ds=ds, tiers=build_tiers(job.tiers, job.curve, job.recorded),
                   frames=ds.frames.set_index('frame'), pose_at=odometry_interpolator(ds.odometry))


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
        for tier in tiers:
            t0 = time.perf_counter()
            key = ('tier', tier.name)
            ests = inp.cache[key] if key in inp.cache else tier.estimate(inp)
            inp.cache[key] = ests
            timing[tier.name] += time.perf_counter() - t0
            for b, e in zip(fb.itertuples(), ests):
                rows.append({'frame': int(f), 'box_id': int(b.box_id),
                             'label': int(b.label_match), 'tier': tier.name, 'x': e.x, 'y': e.y,
                             'z': e.z, 'reason': e.reason, 'via': e.extra.get('via', ''),
                             'judged_bad': e.extra.get('judged_bad', np.nan)})
    return rows, timing, len(frame_ids)


def predict_keypoints(ds: Dataset, boxes: pd.DataFrame, weights: Path,
                      progress: bool = True) -> pd.DataFrame:
    """The boxes with RekTNet's keypoints (image pixels) in place of any they had."""
    from fsai_tools.pipelines.keypoints.infer import KeypointModel

    model = KeypointModel(weights)
    out = boxes.copy()
    kp = np.full((len(out), len(KP_COLS)), np.nan)
    pos = {ix: i for i, ix in enumerate(out.index)}
    for f, g in tqdm(out.groupby('frame'), desc='keypoints', disable=not progress, leave=False):
        pred = model.predict(ds.load_image(int(f), 'left'),
                             g[['x1', 'y1', 'x2', 'y2']].to_numpy(float))
        kp[[pos[ix] for ix in g.index]] = pred.reshape(len(g), -1)
    out[KP_COLS] = kp
    return out


def _read_detections(path: Path, ds: Dataset) -> pd.DataFrame:
    if path.is_dir():
        path = path / 'detections.parquet'
    if not path.is_file():
        raise EvalError(f'{path}: no detections file (write one with fsai detect)')
    det = pd.read_parquet(path)
    need = {'frame', 'cls', 'score', 'x1', 'y1', 'x2', 'y2'}
    if not need <= set(det.columns):
        raise EvalError(f'{path}: needs columns {", ".join(sorted(need))}')
    missing = set(det['frame']) - set(ds.frames['frame'])
    if missing:
        raise EvalError(f'{path}: detections for frames the dataset lacks (e.g. {min(missing)})')
    if 'det_id' not in det:
        det['det_id'] = np.arange(len(det))
    for c in KP_COLS:
        if c not in det:
            det[c] = np.nan
    return det


def _score(est: pd.DataFrame, lab: pd.DataFrame, boxes: pd.DataFrame, ds: Dataset,
           opts: DepthOptions, curve_note: str, det_counts: dict, timing: dict,
           n_frames: int) -> dict[str, Any]:
    rig = ds.rig
    truth = lab.set_index('label')
    cam = rig.left.T_base_cam
    matched = est[est['label'] >= 0].copy()
    matched = matched.join(truth[['true_range', 'true_z', 'bad', 'pos_x', 'pos_y', 'cls']],
                           on='label')
    rng_est = camera_range(cam, matched[['x', 'y']].to_numpy(float))
    matched['range'] = rng_est
    matched['rel_error'] = relative_errors(rng_est, matched['true_range'])
    b_est = np.degrees(np.arctan2(matched['y'] - cam[1, 3], matched['x'] - cam[0, 3]))
    b_true = np.degrees(np.arctan2(matched['pos_y'] - cam[1, 3], matched['pos_x'] - cam[0, 3]))
    matched['bearing_error_deg'] = (b_est - b_true + 180) % 360 - 180
    matched['z_error'] = matched['z'] - matched['true_z']
    est['range'] = camera_range(cam, est[['x', 'y']].to_numpy(float))
    est['rel_error'] = np.nan
    est['true_range'] = np.nan
    est.loc[matched.index, 'rel_error'] = matched['rel_error']
    est.loc[matched.index, 'true_range'] = matched['true_range']
    rows = []
    n_missed = 0
    for name in opts.tiers:
        m = matched[matched['tier'] == name]
        # every evaluated label counts: labels no box matched are misses (no estimate)
        per_label = m.groupby('label')['rel_error'].first()
        err = per_label.reindex(lab['label']).to_numpy(float)
        n_missed = int(len(lab) - len(per_label))
        tr = lab['true_range'].to_numpy()
        paper = PAPER_NAMES[name]
        row = {'tier': name, 'pipeline': paper[0], 'method': paper[1], 'variant': paper[2],
               **summarize(err, opts.seed), 'by_distance': by_distance(err, tr, opts.seed)}
        good = ~lab['bad'].to_numpy()
        row['good_cones'] = summarize(err[good], opts.seed)
        row['bad_cones'] = summarize(err[~good], opts.seed)
        reasons = m.loc[m['reason'] != '', 'reason'].value_counts().to_dict()
        if n_missed:
            reasons['no box (missed by the detector)'] = n_missed
        row['missing_reasons'] = reasons
        fin = m[np.isfinite(m['rel_error'])]
        row['bearing_error_deg_mean_abs'] = float(fin['bearing_error_deg'].abs().mean()) if len(fin) else float('nan')
        row['z_error_m_mean'] = float(fin['z_error'].mean()) if len(fin) else float('nan')
        row['z_error_m_std'] = float(fin['z_error'].std()) if len(fin) > 1 else float('nan')
        row['ms_per_frame'] = round(1000 * timing.get(name, 0.0) / max(n_frames, 1), 2)
        if det_counts:     # false detections this tier turned into cones (false map entries)
            fd = est[(est['tier'] == name) & (est['label'] < 0)]
            row['false_detections_estimated'] = int(np.isfinite(fd['x']).sum())
        if name == 'mono-stereo':
            j = m.dropna(subset=['judged_bad'])
            row['bad_cone_judgement'] = judgement_scores(j['judged_bad'].astype(bool),
                                                         j['bad'].astype(bool))
        rows.append(row)
    checks = fusion_checks(rows)
    return {'dataset': str(opts.dataset), 'boxes': opts.boxes, 'keypoints': opts.keypoints,
            'box_noise_px': opts.box_noise_px if opts.boxes == 'gt' else None,
            'keypoint_noise_px': opts.keypoint_noise_px if opts.boxes == 'gt' else None,
            'curve': curve_note, 'n_frames': n_frames, 'n_cones': len(lab),
            'detections': det_counts, 'rows': rows, 'checks': checks}


FUSIONS = {'mono-stereo': ('mono-bbox', 'stereo-slender-top1'),
           '3-tier': ('lidar', 'mono-bbox', 'stereo-slender-top1')}


def fusion_checks(rows: list[dict[str, Any]], margin_pct: float = 2.0) -> list[dict[str, Any]]:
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
                      if t not in ('lidar', 'lidar-centroid', '3-tier', 'recorded')
                      and by[t]['by_distance'][name]['n_estimated'] >= 5}
            best = min(others.values()) if others else math.inf
            out.append({'check': 'lidar leads within LiDAR range', 'bin': name,
                        'ok': bool(lid['avg_error_pct'] <= best),
                        'lidar_avg_error_pct': lid['avg_error_pct'],
                        'best_camera_avg_error_pct': best})
    return out
