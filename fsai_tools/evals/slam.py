"""``fsai eval-slam``: every SLAM variant on the same observations, scored against the truth."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import Dataset, DatasetError, read_table
from fsai_tools.datasets.export import tum_lines
from fsai_tools.datasets.mapcsv import read_map, write_map
from fsai_tools.errors import UsageError
from fsai_tools.evals.common import EvalError, check_run_folder, write_atomic
from fsai_tools.geometry import interpolate_poses, wrap_angle
from fsai_tools.metrics import mapping, trajectory
from fsai_tools.pipelines.slam.base import RecordedOutput, SlamInputs, SlamResult
from fsai_tools.pipelines.slam.errors import VariantUnavailable
from fsai_tools.pipelines.slam.noise import (
    FIT_SHARE,
    AssociationSettings,
    MeasurementNoise,
    NoiseModel,
    fit_measurement,
    fit_odometry,
)
from fsai_tools.pipelines.slam.runner import Frame
from fsai_tools.pipelines.slam.variants import REGISTRY


@dataclass
class SlamOptions:
    """What eval-slam was asked to do."""

    dataset: Path
    out: Path
    variants: tuple[str, ...] | None = None
    cones: str = 'gt'
    cones_tier: str = '3-tier'
    range_noise: float = 0.15        # m, for --cones gt
    bearing_noise_deg: float = 0.2   # 2x the worst tier's measured bearing error (docs/slam.md)
    miss_rate: float = 0.1
    false_per_frame: float = 0.3
    max_range: float = 20.0
    latency_ms: float = 0.0
    schedule: str = 'parallel'
    seed: int = 0
    force: bool = False
    mrpt_timeout_s: float = 300.0
    noise: str = 'auto'              # auto (fit on the first 20 %, or on noise_from) | a YAML
    noise_from: Path | None = None   # fit the odometry noise on this dataset's whole run
    bias_states: bool = True         # False: the 3-state EKF (no scale / gyro-bias states)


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


@dataclass
class SlamRow:
    """One variant's scores: a row of slam.json and of the SLAM table."""

    variant: str
    ate_rmse_m: float
    ate_rmse_aligned_m: float
    rpe_rmse_m: float
    map_rmse_m: float
    n_landmarks: int
    n_true_cones: int
    n_missed: int
    n_observed_cones: int
    n_missed_observed: int
    n_duplicates: int
    n_spurious: int
    colour_accuracy: float
    assoc_precision: float
    assoc_recall: float
    runtime_s: float
    realtime_factor: float
    n_poses_scored: int
    nees_in_bounds_share: float = float('nan')
    """Share of scored steps whose pose NEES lies in its 95 % chi-square(3) bounds."""
    landmarks_confirmed: int = 0
    map_rmse_confirmed_m: float = float('nan')
    duplicates_confirmed: int = 0
    """The confirmed map (landmarks seen at least twice; the EKF's map is all confirmed)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Variant-specific fields (the EKF's update times, kf-slam's time-out), in row order."""

    def to_json(self) -> dict[str, Any]:
        """The row as slam.json writes it (the extra fields after the common ones)."""
        row = {f.name: getattr(self, f.name) for f in fields(self) if f.name != 'extra'}
        return {**row, **self.extra}


def _score(name: str, res: SlamResult, truth_t: np.ndarray, truth: np.ndarray,
           cone_map: pd.DataFrame, duration: float, score_from_ns: int = 0) -> SlamRow:
    """Scores of one variant; poses and associations before ``score_from_ns`` are not scored
    (the part of the run the noise model was fitted on). The map is the final one."""
    scored = res.t_ns >= score_from_ns
    i_ref, i_est = trajectory.associate(truth_t / 1e9, res.t_ns[scored] / 1e9)
    ref, e = truth[i_ref], res.poses[scored][i_est]
    lms, runtime = res.landmarks, res.runtime_s
    assocs = [a for a in res.associations if a['t_ns'] >= score_from_ns]
    true_xy = cone_map[['x', 'y']].to_numpy(float)
    ms = mapping.map_scores(lms, res.landmark_classes, true_xy, list(cone_map['cls']))
    conf = np.ones(len(lms), bool) if res.confirmed is None else np.asarray(res.confirmed, bool)
    mc = mapping.map_scores(lms[conf], [c for c, k in zip(res.landmark_classes, conf) if k],
                            true_xy, list(cone_map['cls']))
    nees_share = float('nan')
    if res.pose_cov is not None:
        g = interpolate_poses(res.t_ns, truth_t, *truth.T)
        err = res.poses - g
        err[:, 2] = wrap_angle(err[:, 2])
        ok = scored & np.isfinite(err).all(axis=1)
        ok[0] = False                    # the start pose is given, not estimated
        if ok.any():
            nees_share = trajectory.nees_in_bounds_share(err[ok], res.pose_cov[ok])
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
    return SlamRow(
        variant=name,
        ate_rmse_m=trajectory.stats(trajectory.ape(ref[:, :2], e[:, :2]))['rmse'],
        ate_rmse_aligned_m=trajectory.stats(trajectory.ape(ref[:, :2], e[:, :2],
                                                           align=True))['rmse'],
        rpe_rmse_m=trajectory.stats(trajectory.rpe(ref, e, 1.0))['rmse'],
        map_rmse_m=ms['map_rmse_m'], n_landmarks=int(ms['n_landmarks']),
        n_true_cones=len(cone_map), n_missed=int(ms['n_missed']),
        n_observed_cones=len(seen_rows),
        n_missed_observed=len(seen_rows - set(lm_to_true.values())),
        n_duplicates=int(ms['n_duplicates']), n_spurious=int(ms['n_spurious']),
        colour_accuracy=ms['colour_accuracy'],
        assoc_precision=sc['assoc_precision'], assoc_recall=sc['assoc_recall'],
        runtime_s=round(runtime, 3),
        realtime_factor=round(duration / runtime, 2) if runtime > 0 else float('inf'),
        n_poses_scored=len(i_ref), nees_in_bounds_share=nees_share,
        landmarks_confirmed=int(mc['n_landmarks']), map_rmse_confirmed_m=mc['map_rmse_m'],
        duplicates_confirmed=int(mc['n_duplicates']), extra=dict(res.row_fields))


def _has_truth(ds: Dataset) -> bool:
    odo = ds.odometry
    return bool(len(odo)) and bool((odo['source'] == 'truth').any())


def _noise_model(ds: Dataset, opts: SlamOptions, odo_t: np.ndarray, odo: np.ndarray,
                 truth_t: np.ndarray, truth: np.ndarray, frames: list[Frame]
                 ) -> tuple[NoiseModel, int]:
    """The noise model for this run and the first stamp scored (0: all of it).

    ``--noise FILE``: as saved. ``--noise auto --noise-from D``: odometry noise fitted on all
    of dataset D. ``--noise auto``: fitted on the first 20 % of this run, which is then not
    scored. Measurement noise: for --cones gt the noise eval-slam itself adds; for a tier's
    estimates, fitted on the same window (auto on this run) or 0.15 m / 0.2 deg.
    """
    gt = opts.cones == 'gt'
    if opts.noise != 'auto':
        return NoiseModel.load(Path(opts.noise)), 0
    assoc = AssociationSettings()
    meas = MeasurementNoise(opts.range_noise, opts.bearing_noise_deg) if gt else MeasurementNoise()
    if opts.noise_from is not None:
        other = Dataset(opts.noise_from)
        if not _has_truth(other):
            raise UsageError(f'--noise-from {opts.noise_from}: no true pose to fit the noise '
                             'model on; pass --noise FILE instead')
        o_t, o = _odometry(other)
        g_t, g = _truth_pose(other)
        fit = fit_odometry(o_t, o, interpolate_poses(o_t, g_t, *g.T))
        src: dict[str, Any] = {'fitted_from': str(opts.noise_from),
                               'window_s': [0.0, round(fit.seconds, 3)]}
        score_from = 0
    else:
        t_end = int(odo_t[0] + FIT_SHARE * (odo_t[-1] - odo_t[0]))
        win = odo_t <= t_end
        fit = fit_odometry(odo_t[win], odo[win], interpolate_poses(odo_t[win], truth_t, *truth.T))
        src = {'fitted_from': str(opts.dataset),
               'window_s': [0.0, round((t_end - odo_t[0]) / 1e9, 3)]}
        score_from = t_end + 1
        if not gt:
            z, z_true = _fit_window_observations(ds, frames, t_end)
            meas = fit_measurement(z, z_true) if len(z) >= 20 else meas
    src.update(measured_scale_error=round(fit.measured_scale_error, 6),
               measured_gyro_bias_rad_s=round(fit.measured_gyro_bias_rad_s, 6),
               note='measured values are reported here only; filters get the allowances',
               measurement='eval-slam --range-noise/--bearing-noise' if gt else
               'fitted on the window' if opts.noise_from is None else 'defaults')
    return NoiseModel(fit.noise, meas, assoc, src), score_from


def _fit_window_observations(ds: Dataset, frames: list[Frame], t_end: int
                             ) -> tuple[np.ndarray, np.ndarray]:
    """(range, bearing) observed and true for known cones in frames up to t_end."""
    lab = ds.labels[ds.labels[['pos_x', 'pos_y']].notna().all(axis=1)]
    fr = ds.frames.set_index('t_ns')['frame']
    truth = {(int(a), int(b)): (x, y) for a, b, x, y in
             zip(lab['frame'], lab['cone_id'], lab['pos_x'], lab['pos_y'])}
    z, zt = [], []
    for f in frames:
        if f.t_ns > t_end or f.t_ns not in fr.index:
            continue
        k = int(fr.loc[f.t_ns]) if np.ndim(fr.loc[f.t_ns]) == 0 else int(fr.loc[f.t_ns].iloc[0])
        for (r, b), tid in zip(f.z, f.true_id):
            xy = truth.get((k, int(tid)))
            if xy is not None:
                z.append((r, b))
                zt.append((math.hypot(*xy), math.atan2(xy[1], xy[0])))
    return np.array(z, float).reshape(-1, 2), np.array(zt, float).reshape(-1, 2)


def _recorded(ds: Dataset) -> RecordedOutput | None:
    """The car's own recorded pose and saved map, if the dataset has them."""
    rec = ds.odometry[ds.odometry['source'] == 'recorded'].sort_values('t_ns') \
        if len(ds.odometry) else ds.odometry
    if not len(rec):
        return None
    mp = ds.root / 'recorded_map.csv'
    rm = read_map(mp) if mp.is_file() else pd.DataFrame({'cls': [], 'x': [], 'y': []})
    return RecordedOutput(rec['t_ns'].to_numpy(), rec[['x', 'y', 'yaw']].to_numpy(float),
                          rm[['x', 'y']].to_numpy(float), list(rm['cls']))


def run_eval_slam(opts: SlamOptions, log=print) -> dict[str, Any]:
    """Run the variants; write slam.json, slam.md, TUM files, maps and figures."""
    read = (opts.dataset, opts.cones if Path(opts.cones).exists() else None,
            opts.noise if opts.noise != 'auto' else None, opts.noise_from)
    check_run_folder(opts.out, opts.force, read)
    ds = Dataset(opts.dataset)
    if not (ds.root / 'map.csv').is_file():
        raise EvalError(f'{opts.dataset}: no true cone map (map.csv); eval-slam scores maps '
                        'against it')
    cone_map = read_map(ds.root / 'map.csv')
    if opts.noise == 'auto' and opts.noise_from is None and not _has_truth(ds):
        raise UsageError(f'{opts.dataset}: no true pose to fit the noise model on (--noise '
                         'auto); pass --noise FILE (a noise.yaml, e.g. from another run)')
    truth_t, truth = _truth_pose(ds)
    odo_t, odo = _odometry(ds)
    frames, counts = _observations(ds, opts, cone_map)
    first = interpolate_poses(np.array([odo_t[0]]), truth_t, *truth.T)[0]
    if not np.isfinite(first).all():
        first = truth[0]
        counts['before_first_pose'] = int(sum(1 for f in frames if f.t_ns < truth_t[0]))
    frames = [f for f in frames if f.t_ns >= odo_t[0]]
    duration = (odo_t[-1] - odo_t[0]) / 1e9
    variants = list(opts.variants or REGISTRY)
    unknown = [v for v in variants if v not in REGISTRY]
    if unknown:
        raise EvalError(f'unknown variant {unknown[0]!r}; variants: {", ".join(REGISTRY)}')
    gt = opts.cones == 'gt'
    model, score_from = _noise_model(ds, opts, odo_t, odo, truth_t, truth, frames)
    inputs = SlamInputs(odo_t, odo, frames, first, max_range=opts.max_range, noise=model,
                        bias_states=opts.bias_states, latency_ms=opts.latency_ms,
                        schedule=opts.schedule, mrpt_timeout_s=opts.mrpt_timeout_s,
                        recorded=_recorded(ds))
    rows: list[SlamRow] = []
    results: dict[str, SlamResult] = {}
    skipped: dict[str, str] = {}
    for v in variants:
        try:
            res = REGISTRY[v].run(inputs)
        except VariantUnavailable as err:
            skipped[v] = str(err)
            continue
        results[v] = res
        rows.append(_score(v, res, truth_t, truth, cone_map, duration, score_from))
    result = {'dataset': str(opts.dataset), 'cones': opts.cones, 'observations': counts,
              'noise': {'range_m': opts.range_noise, 'bearing_deg': opts.bearing_noise_deg,
                        'miss_rate': opts.miss_rate, 'false_per_frame': opts.false_per_frame,
                        'max_range_m': opts.max_range} if gt else None,
              'latency_ms': opts.latency_ms, 'schedule': opts.schedule,
              'duration_s': round(duration, 2), 'skipped_variants': skipped,
              'scored_from_s': round((score_from - odo_t[0]) / 1e9, 3) if score_from else 0.0,
              'bias_states': opts.bias_states, 'noise_model': model.to_json(),
              'rows': [r.to_json() for r in rows]}
    from fsai_tools.evals.reference_report import reference_truth
    if reference_truth(ds.meta) is not None:
        result['truth'] = reference_truth(ds.meta)

    def build(tmp: Path) -> None:
        from fsai_tools.report import slam_figures, slam_markdown

        (tmp / 'slam.json').write_text(json.dumps(result['rows'], indent=2, default=float))
        (tmp / 'summary.json').write_text(json.dumps({k: v for k, v in result.items()
                                                      if k != 'rows'}, indent=2, default=float))
        (tmp / 'slam.md').write_text(slam_markdown(result))
        model.save(tmp / 'noise.yaml')
        _write_tum(tmp / 'truth.tum', truth_t, truth)
        for v, r in results.items():
            # only the scored poses: evo_ape / evo_rpe on these files give slam.json's values
            keep = r.t_ns >= score_from
            _write_tum(tmp / f'{v}.tum', r.t_ns[keep], r.poses[keep])
            if len(r.landmarks):
                conf = np.ones(len(r.landmarks), bool) if r.confirmed is None else r.confirmed
                for suffix, keep in (('', np.ones(len(r.landmarks), bool)), ('_confirmed', conf)):
                    write_map(tmp / f'{v}_map{suffix}.csv', pd.DataFrame(
                        {'cls': [c for c, k in zip(r.landmark_classes, keep) if k],
                         'x': r.landmarks[keep, 0], 'y': r.landmarks[keep, 1]}))
            hist = map_history(r)
            if hist is not None:
                hist.to_parquet(tmp / f'{v}_map_history.parquet', index=False)
        slam_figures(tmp, results, truth_t, truth, cone_map)

    write_atomic(opts.out, opts.force, build, inputs=read)
    return result


def map_history(r: SlamResult) -> pd.DataFrame | None:
    """The map at each measurement step (``VARIANT_map_history.parquet``: t_ns, landmark, cls,
    x, y; one row per landmark the map held then). EKF variants: the landmarks as estimated at
    that step. Others (kf-slam): each final landmark from the step that created it."""
    cols = ['t_ns', 'landmark', 'cls', 'x', 'y']
    cls_all = list(r.landmark_classes)
    parts: list[pd.DataFrame] = []
    if r.run is not None and r.run.map_over_time:
        for t, lm in r.run.map_over_time:
            n = len(lm)
            parts.append(pd.DataFrame({'t_ns': np.full(n, int(t), np.int64),
                                       'landmark': np.arange(n, dtype=np.int64),
                                       'cls': [cls_all[i] if i < len(cls_all) else 'unknown'
                                               for i in range(n)],
                                       'x': lm[:, 0].astype(float), 'y': lm[:, 1].astype(float)}))
    elif r.associations and len(r.landmarks):
        first: dict[int, int] = {}
        for a in r.associations:
            lid, t = int(a.get('landmark', -1)), a.get('t_ns')
            if 0 <= lid < len(r.landmarks) and t is not None:
                first[lid] = min(int(t), first.get(lid, int(t)))
        if not first:
            return None
        ids = np.array(sorted(first, key=lambda i: (first[i], i)), np.int64)
        born = np.array([first[i] for i in ids], np.int64)
        for t in np.unique(born):
            sel = ids[born <= t]
            parts.append(pd.DataFrame({'t_ns': np.full(len(sel), int(t), np.int64),
                                       'landmark': sel, 'cls': [cls_all[i] for i in sel],
                                       'x': r.landmarks[sel, 0], 'y': r.landmarks[sel, 1]}))
    if not parts:
        return None
    return pd.concat(parts, ignore_index=True)[cols]


def _write_tum(path: Path, t: np.ndarray, pose: np.ndarray) -> None:
    yaw = pose[:, 2]
    q = np.stack([np.zeros(len(yaw)), np.zeros(len(yaw)), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    path.write_text('\n'.join(tum_lines(t, pose[:, 0], pose[:, 1], np.zeros(len(yaw)), q)) + '\n')
