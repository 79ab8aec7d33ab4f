"""``fsai eval-slam``: every SLAM variant on the same observations, scored against the truth."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import Dataset, DatasetError, read_table
from fsai_tools.datasets.export import tum_lines
from fsai_tools.datasets.mapcsv import read_map, write_map
from fsai_tools.evals.common import EvalError, check_run_folder, write_atomic
from fsai_tools.geometry import interpolate_poses
from fsai_tools.metrics import mapping, trajectory
from fsai_tools.pipelines.slam import VARIANTS
from fsai_tools.pipelines.slam.ekf import EKFConfig
from fsai_tools.pipelines.slam.mrpt import MrptError, kf_slam_path, install_hint, run_kf_slam
from fsai_tools.pipelines.slam.runner import Frame, compose, run_ekf


@dataclass
class SlamOptions:
    """What eval-slam was asked to do."""

    dataset: Path
    out: Path
    variants: tuple[str, ...] | None = None
    cones: str = 'gt'
    cones_tier: str = '3-tier'
    range_noise: float = 0.15        # m, for --cones gt
    bearing_noise_deg: float = 1.0
    miss_rate: float = 0.1
    false_per_frame: float = 0.3
    max_range: float = 20.0
    latency_ms: float = 0.0
    schedule: str = 'parallel'
    seed: int = 0
    force: bool = False
    mrpt_timeout_s: float = 300.0


def _truth_pose(ds: Dataset) -> tuple[np.ndarray, np.ndarray]:
    odo = ds.odometry
    tru = odo[odo['source'] == 'truth'].sort_values('t_ns') if len(odo) else odo
    if not len(tru):
        raise EvalError(f'{ds.root}: no true pose (ground-truth odometry); eval-slam needs one')
    return tru['t_ns'].to_numpy(), tru[['x', 'y', 'yaw']].to_numpy(float)


def _odometry(ds: Dataset) -> tuple[np.ndarray, np.ndarray]:
    odo = ds.odometry
    o = odo[odo['source'] == 'odom'].sort_values('t_ns') if len(odo) else odo
    if len(o) < 2:
        raise EvalError(f'{ds.root}: no odometry; eval-slam needs the car\'s odometry')
    t = o['t_ns'].to_numpy()
    gaps = np.diff(t)
    if len(gaps) and gaps.max() > 1_000_000_000:
        i = int(np.argmax(gaps))
        raise EvalError(f'{ds.root}: odometry has a {gaps.max() / 1e9:.1f} s gap at '
                        f't={t[i] / 1e9:.3f} s; the filter cannot bridge it')
    return t, o[['x', 'y', 'yaw']].to_numpy(float)


def _observations(ds: Dataset, opts: SlamOptions, cone_map: pd.DataFrame) -> tuple[list[Frame], dict]:
    """Per-frame range-bearing observations in base_link (counts of what was made)."""
    rng = np.random.default_rng(opts.seed)
    frames = ds.frames.sort_values('t_ns')
    counts = {'observations': 0, 'missed': 0, 'false_positives': 0, 'nan_dropped': 0,
              'before_first_pose': 0}
    if opts.cones == 'gt':
        lab = ds.labels[ds.labels[['pos_x', 'pos_y']].notna().all(axis=1)]
        src = lab[['frame', 'pos_x', 'pos_y', 'cls', 'cone_id']].rename(
            columns={'pos_x': 'x', 'pos_y': 'y'})
        noisy = True
    else:
        est = _estimates(ds, opts)
        lab = ds.labels.set_index('label')
        est = est[(est['label'] >= 0) & np.isfinite(est['x'])]
        src = pd.DataFrame({'frame': est['frame'], 'x': est['x'], 'y': est['y'],
                            'cls': lab['cls'].reindex(est['label']).to_numpy(),
                            'cone_id': lab['cone_id'].reindex(est['label']).to_numpy()})
        noisy = False
    by_frame = {f: g for f, g in src.groupby('frame')}
    out = []
    for fr in frames.itertuples():
        g = by_frame.get(fr.frame)
        z, cls, tid = [], [], []
        if g is not None:
            r = np.hypot(g['x'].to_numpy(float), g['y'].to_numpy(float))
            b = np.arctan2(g['y'].to_numpy(float), g['x'].to_numpy(float))
            keep = r <= opts.max_range
            if noisy:
                miss = rng.random(len(r)) < opts.miss_rate
                counts['missed'] += int((keep & miss).sum())
                keep &= ~miss
                r = r + rng.normal(0, opts.range_noise, len(r))
                b = b + rng.normal(0, math.radians(opts.bearing_noise_deg), len(b))
            bad = ~(np.isfinite(r) & np.isfinite(b))
            counts['nan_dropped'] += int((bad & keep).sum())
            keep &= ~bad
            z += list(zip(r[keep], b[keep]))
            cls += list(g['cls'].to_numpy()[keep])
            tid += list(g['cone_id'].to_numpy()[keep])
        if noisy and opts.false_per_frame > 0:
            for _ in range(rng.poisson(opts.false_per_frame)):
                z.append((rng.uniform(2, opts.max_range), rng.uniform(-0.8, 0.8)))
                cls.append(['blue', 'yellow'][int(rng.integers(0, 2))])
                tid.append(-1)
                counts['false_positives'] += 1
        counts['observations'] += len(z)
        out.append(Frame(int(fr.t_ns), np.array(z, float).reshape(-1, 2), np.array(cls),
                         np.array(tid, int)))
    return out, counts


def _estimates(ds: Dataset, opts: SlamOptions) -> pd.DataFrame:
    path = Path(opts.cones)
    if path.suffix == '.parquet' or path.is_dir():
        path = path / 'estimates.parquet' if path.is_dir() else path
        if not path.is_file():
            raise EvalError(f'{path}: no estimates file (write one with fsai eval-depth)')
        try:
            est = read_table(path, {'tier': 'O', 'frame': 'i', 'label': 'i', 'x': 'f', 'y': 'f'},
                             'write it again with fsai eval-depth')
        except DatasetError as err:
            raise EvalError(str(err)) from None
        tiers = list(dict.fromkeys(est['tier']))
        if opts.cones_tier not in tiers:
            raise EvalError(f'--cones-tier {opts.cones_tier}: not in {path} (it has '
                            f'{", ".join(tiers) or "no tier"}); choose one of those')
        return est[est['tier'] == opts.cones_tier]
    # a tier name: the depth layer runs it on the dataset with the default ground-truth boxes
    from fsai_tools.evals.depth import tier_estimates
    from fsai_tools.pipelines.depth.registry import TIER_NAMES
    if opts.cones not in TIER_NAMES:
        raise EvalError(f'--cones {opts.cones}: not gt, a tier ({", ".join(TIER_NAMES)}) or an '
                        'estimates.parquet')
    return tier_estimates(ds, opts.cones)


def _score(name: str, t_est: np.ndarray, est: np.ndarray, truth_t: np.ndarray,
           truth: np.ndarray, lms: np.ndarray, lm_cls: list[str], cone_map: pd.DataFrame,
           assocs: list[dict], runtime: float, duration: float) -> dict[str, Any]:
    i_ref, i_est = trajectory.associate(truth_t / 1e9, t_est / 1e9)
    ref, e = truth[i_ref], est[i_est]
    true_xy = cone_map[['x', 'y']].to_numpy(float)
    ms = mapping.map_scores(lms, lm_cls, true_xy, list(cone_map['cls']))
    lm_to_true = mapping.assign(lms, true_xy)
    true_index = {int(c): i for i, c in enumerate(cone_map['cone_id'])}
    if assocs:
        a = pd.DataFrame(assocs)
        sc = mapping.association_scores(a['landmark'].to_numpy(), a['created'].to_numpy(bool),
                                        a['true_id'].to_numpy(), lm_to_true, true_index)
    else:
        sc = {'assoc_precision': float('nan'), 'assoc_recall': float('nan')}
    observed = {int(a['true_id']) for a in assocs if a['true_id'] >= 0} if assocs else set()
    seen_rows = {true_index[c] for c in observed if c in true_index}
    return {'variant': name,
            'ate_rmse_m': trajectory.stats(trajectory.ape(ref[:, :2], e[:, :2]))['rmse'],
            'ate_rmse_aligned_m': trajectory.stats(trajectory.ape(ref[:, :2], e[:, :2],
                                                                   align=True))['rmse'],
            'rpe_rmse_m': trajectory.stats(trajectory.rpe(ref, e, 1.0))['rmse'],
            'map_rmse_m': ms['map_rmse_m'], 'n_landmarks': ms['n_landmarks'],
            'n_true_cones': int(len(cone_map)), 'n_missed': ms['n_missed'],
            'n_observed_cones': len(seen_rows),
            'n_missed_observed': len(seen_rows - set(lm_to_true.values())),
            'n_duplicates': ms['n_duplicates'], 'n_spurious': ms['n_spurious'],
            'colour_accuracy': ms['colour_accuracy'],
            'assoc_precision': sc['assoc_precision'], 'assoc_recall': sc['assoc_recall'],
            'runtime_s': round(runtime, 3),
            'realtime_factor': round(duration / runtime, 2) if runtime > 0 else float('inf'),
            'n_poses_scored': int(len(i_ref))}


def run_eval_slam(opts: SlamOptions, log=print) -> dict[str, Any]:
    """Run the variants; write slam.json, slam.md, TUM files, maps and figures."""
    inputs = (opts.dataset, opts.cones if Path(opts.cones).exists() else None)
    check_run_folder(opts.out, opts.force, inputs)
    ds = Dataset(opts.dataset)
    if not (ds.root / 'map.csv').is_file():
        raise EvalError(f'{opts.dataset}: no true cone map (map.csv); eval-slam scores maps '
                        'against it')
    cone_map = read_map(ds.root / 'map.csv')
    truth_t, truth = _truth_pose(ds)
    odo_t, odo = _odometry(ds)
    frames, counts = _observations(ds, opts, cone_map)
    first = interpolate_poses(np.array([odo_t[0]]), truth_t, *truth.T)[0]
    if not np.isfinite(first).all():
        first = truth[0]
        counts['before_first_pose'] = int(sum(1 for f in frames if f.t_ns < truth_t[0]))
    frames = [f for f in frames if f.t_ns >= odo_t[0]]
    duration = (odo_t[-1] - odo_t[0]) / 1e9
    variants = list(opts.variants or VARIANTS)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise EvalError(f'unknown variant {unknown[0]!r}; variants: {", ".join(VARIANTS)}')
    rows, runs, skipped = [], {}, {}
    cfg_base = dict(std_range=opts.range_noise if opts.cones == 'gt' else 0.15,
                    std_bearing_deg=opts.bearing_noise_deg if opts.cones == 'gt' else 1.0,
                    max_range=opts.max_range)
    for v in variants:
        if v.startswith('ekf-'):
            cfg = EKFConfig(association=v[4:], **cfg_base)
            run = run_ekf(odo_t, odo, frames, first, cfg, opts.latency_ms, opts.schedule,
                          map_every=10)
            runs[v] = {'t': odo_t, 'pose': run.output, 'lms': run.landmarks,
                       'cov': run.landmark_cov, 'cls': run.landmark_classes, 'run': run}
            row = _score(v, odo_t, run.output, truth_t, truth, run.landmarks,
                         run.landmark_classes, cone_map, run.associations, run.runtime_s,
                         duration)
            row.update(skipped_frames=run.skipped_frames, jcbb_fallbacks=run.fallbacks,
                       max_assoc_ms=round(max(run.assoc_ms, default=0.0), 2),
                       mean_update_ms=round(float(np.mean(run.frame_ms)) if run.frame_ms else 0.0, 3))
            rows.append(row)
        elif v.startswith('mrpt-'):
            if kf_slam_path() is None:
                skipped[v] = install_hint()
                continue
            f_t = np.array([f.t_ns for f in frames])
            f_odo = interpolate_poses(f_t, odo_t, *odo.T)
            try:
                res = run_kf_slam(frames, f_odo, v[5:], cfg_base['std_range'],
                                  cfg_base['std_bearing_deg'], opts.max_range,
                                  timeout_s=opts.mrpt_timeout_s)
            except MrptError as err:
                skipped[v] = str(err)
                continue
            # kf-slam starts at its own origin: put its poses and map in the map frame
            poses = np.array([compose(first, p) for p in res.poses])
            lms = np.array([compose(first, np.array([x, y, 0.0]))[:2] for x, y in res.landmarks]) \
                if len(res.landmarks) else np.zeros((0, 2))
            t_p = f_t[:len(poses)]
            runs[v] = {'t': t_p, 'pose': poses, 'lms': lms, 'cov': None,
                       'cls': res.landmark_classes}
            row = _score(v, t_p, poses, truth_t, truth, lms, res.landmark_classes, cone_map,
                         res.associations, res.runtime_s, duration)
            row['timed_out'] = res.timed_out
            rows.append(row)
        elif v == 'recorded':
            rec = ds.odometry[ds.odometry['source'] == 'recorded'].sort_values('t_ns')
            mp = ds.root / 'recorded_map.csv'
            if not len(rec):
                skipped[v] = 'the dataset has no recorded pose of the car\'s own stack'
                continue
            rm = read_map(mp) if mp.is_file() else pd.DataFrame({'cls': [], 'x': [], 'y': []})
            pose = rec[['x', 'y', 'yaw']].to_numpy(float)
            lms = rm[['x', 'y']].to_numpy(float)
            runs[v] = {'t': rec['t_ns'].to_numpy(), 'pose': pose, 'lms': lms, 'cov': None,
                       'cls': list(rm['cls'])}
            rows.append(_score(v, rec['t_ns'].to_numpy(), pose, truth_t, truth, lms,
                               list(rm['cls']), cone_map, [], float('nan'), duration))
    result = {'dataset': str(opts.dataset), 'cones': opts.cones, 'observations': counts,
              'noise': {'range_m': opts.range_noise, 'bearing_deg': opts.bearing_noise_deg,
                        'miss_rate': opts.miss_rate, 'false_per_frame': opts.false_per_frame,
                        'max_range_m': opts.max_range} if opts.cones == 'gt' else None,
              'latency_ms': opts.latency_ms, 'schedule': opts.schedule,
              'duration_s': round(duration, 2), 'skipped_variants': skipped, 'rows': rows}

    def build(tmp: Path) -> None:
        from fsai_tools.report import slam_figures, slam_markdown

        (tmp / 'slam.json').write_text(json.dumps(rows, indent=2, default=float))
        (tmp / 'summary.json').write_text(json.dumps({k: v for k, v in result.items()
                                                      if k != 'rows'}, indent=2, default=float))
        (tmp / 'slam.md').write_text(slam_markdown(result))
        _write_tum(tmp / 'truth.tum', truth_t, truth)
        for v, r in runs.items():
            _write_tum(tmp / f'{v}.tum', r['t'], r['pose'])
            if len(r['lms']):
                write_map(tmp / f'{v}_map.csv', pd.DataFrame({'cls': r['cls'],
                                                               'x': r['lms'][:, 0],
                                                               'y': r['lms'][:, 1]}))
        slam_figures(tmp, runs, truth_t, truth, cone_map)

    write_atomic(opts.out, opts.force, build, inputs)
    return result


def _write_tum(path: Path, t: np.ndarray, pose: np.ndarray) -> None:
    yaw = pose[:, 2]
    q = np.stack([np.zeros(len(yaw)), np.zeros(len(yaw)), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    path.write_text('\n'.join(tum_lines(t, pose[:, 0], pose[:, 1], np.zeros(len(yaw)), q)) + '\n')
