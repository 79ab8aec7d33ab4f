"""``fsai reference`` on simulated 60 s recordings whose truth is known: the must-holds of
its issue, measured, and the time split into segmentation, association and solve.

Tracks and seeds no test uses, the simulator's default odometry bias and sensor noise.
Each case is simulated and ingested once into ``--work`` (reused), referenced, and (unless
``--quick``) the evaluations are run twice, against the truth and against the reference:
fit-curve's held-out error, eval-depth's camera tiers, eval-slam's EKF variants.
Writes reports/reference.{json,md}.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reference.py
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reference.py --quick --cases random:701:1
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reference.py --quick --reuse-detections

``--reuse-detections`` also times ``fsai reference --detections RUN`` on a ``fsai detect``
run of the default detector over the same frames (made once into ``--work``, not timed).
Each run records the machine's load average beside its wall and process CPU time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from fsai_tools.metrics import trajectory

ROOT = Path(__file__).resolve().parents[1]
CASES = ['random:701:1', 'random:702:1', 'FSDS_Training:77']
CAMERA_TIERS = ('mono-bbox', 'stereo-slender-top1')
# mono-pnp needs keypoints, which reference labels do not have: it is scored with RekTNet's
# keypoints (the shipped rektnet-sim) on both datasets, the same model against both truths
PNP = 'mono-pnp (rektnet-sim keypoints)'
SLAM_VARIANTS = ('ekf-nn', 'ekf-jcbb')


def _dataset(case: str, work: Path, duration: float) -> Path:
    from fsai_tools.datasets.ingest import IngestOptions, ingest
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate

    track, seed = case.rsplit(':', 1)
    d = work / case.replace(':', '_')
    if not (d / 'dataset' / 'dataset.json').is_file():
        simulate(SimOptions(track=track, out=d / 'bag', seed=int(seed), duration=duration,
                            laps=10, force=True, progress=False))
        ingest([d / 'bag'], IngestOptions(out=d / 'dataset', force=True, progress=False))
    return d


def _evals(parent: Path, ref: Path, d: Path, quick_frames: int | None, tag: str = ''
           ) -> dict[str, Any]:
    from fsai_tools.evals.depth import DepthOptions, run_eval_depth, run_fit_curve
    from fsai_tools.evals.slam import SlamOptions, run_eval_slam

    out: dict[str, Any] = {}
    fc = {k: run_fit_curve(p).heldout['avg_error_pct'] for k, p in (('truth', parent),
                                                                   ('reference', ref))}
    out['fit_curve_heldout_pct'] = fc
    depth = {}
    for k, p in (('truth', parent), ('reference', ref)):
        r = run_eval_depth(DepthOptions(p, d / f'depth-{k}{tag}', tiers=CAMERA_TIERS, force=True,
                                        progress=False, max_frames=quick_frames))
        depth[k] = {row['tier']: {'avg_error_pct': row['avg_error_pct'],
                                  'pct_lt10_all': row['pct_lt10_all'], 'n': row['n']}
                    for row in r['rows']}
    from fsai_tools.weights import resolve

    for k, p in (('truth', parent), ('reference', ref)):
        r = run_eval_depth(DepthOptions(p, d / f'depth-kp-{k}{tag}', tiers=('mono-pnp',),
                                        keypoints=str(resolve('rektnet-sim')), force=True,
                                        progress=False, max_frames=quick_frames))
        for row in r['rows']:
            depth[k][PNP] = {'avg_error_pct': row['avg_error_pct'],
                             'pct_lt10_all': row['pct_lt10_all'], 'n': row['n']}
    out['depth'] = depth
    slam = {}
    for k, p in (('truth', parent), ('reference', ref)):
        r = run_eval_slam(SlamOptions(p, d / f'slam-{k}{tag}', variants=SLAM_VARIANTS, force=True))
        slam[k] = {row['variant']: row['ate_rmse_m'] for row in r['rows']}
    out['slam_ate_m'] = slam
    # the same trajectories (eval-slam on the parent) scored against both truths: what the
    # reference's own error does to a SLAM score, without rerunning the filters
    same: dict[str, dict[str, float]] = {'truth': {}, 'reference': {}}
    for k, p in (('truth', parent), ('reference', ref)):
        t_ref, x_ref = _truth_rows(p)
        for v in SLAM_VARIANTS:
            tum = np.loadtxt(d / f'slam-truth{tag}' / f'{v}.tum', ndmin=2)
            i_ref, i_est = trajectory.associate(t_ref / 1e9, tum[:, 0])
            same[k][v] = trajectory.stats(trajectory.ape(x_ref[i_ref], tum[i_est, 1:3]))['rmse']
    out['slam_same_run_ate_m'] = same
    return out


def _with_detections(d: Path, tag: str) -> dict[str, Any]:
    """fsai reference --detections on a fsai detect run (the default detector on the frames
    the reference would run it on), timed; the detect run itself is made once, untimed."""
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.evals.reference import (
        ReferenceOptions,
        _camera_frames,
        _frames_in_span,
        run_reference,
    )
    from fsai_tools.pipelines.detection.infer import detect
    from fsai_tools.weights import DEFAULT_DETECTOR, resolve

    run = d / 'detect-default'
    if not (run / 'detect.json').is_file():
        ds = Dataset(d / 'dataset')
        frames = _camera_frames(_frames_in_span(ds))[::ReferenceOptions.detector_every]
        detect(ds, resolve(DEFAULT_DETECTOR), run, frames=frames, progress=False)
    load0 = os.getloadavg()[0]
    ref = run_reference(ReferenceOptions(d / 'dataset', d / f'ref-det{tag}', force=True,
                                         progress=False, detections=run), log=lambda s: None)
    return {'timing_s': ref['timing_s'], 'scores': ref['scores'],
            'load_average': [round(load0, 2), round(os.getloadavg()[0], 2)]}


def _truth_rows(ds_path: Path) -> tuple[np.ndarray, np.ndarray]:
    import pandas as pd

    odo = pd.read_parquet(ds_path / 'odometry.parquet')
    tr = odo[odo['source'] == 'truth'].sort_values('t_ns')
    return tr['t_ns'].to_numpy(), tr[['x', 'y']].to_numpy(float)


def _checks(case: dict[str, Any]) -> list[dict[str, Any]]:
    s = case['reference']['scores']
    m, t, lab = s['map'], s['trajectory'], s.get('labels', {})
    ch = [('map error median <= 0.05 m', m['error_median_m'], m['error_median_m'] <= 0.05),
          ('map error p95 <= 0.15 m', m['error_p95_m'], m['error_p95_m'] <= 0.15),
          ('cones found >= 95 %', m['found_share'], m['found_share'] >= 0.95),
          ('spurious <= 2 %', m['spurious_share'], m['spurious_share'] <= 0.02),
          ('colour accuracy >= 0.97', m['colour_accuracy'], (m['colour_accuracy'] or 0) >= 0.97),
          ('ATE <= 0.05 m', t['ate_rmse_m'], t['ate_rmse_m'] <= 0.05),
          ('pose NEES in bounds >= 90 %', t['nees_in_bounds_share'],
           (t['nees_in_bounds_share'] or 0) >= 0.9),
          ('labels present >= 90 %', lab.get('present_share'),
           (lab.get('present_share') or 0) >= 0.9),
          ('median box IoU >= 0.75', lab.get('box_iou_median'),
           (lab.get('box_iou_median') or 0) >= 0.75),
          ('false labels <= 3 %', lab.get('false_share'), (lab.get('false_share') or 1) <= 0.03),
          ('60 s in <= 60 s (wall, shared machine)', case['reference']['timing_s']['total'],
           case['reference']['timing_s']['total'] <= case['duration_s']),
          ('60 s in <= 60 s (process CPU time)', case['reference']['timing_s']['cpu'],
           case['reference']['timing_s']['cpu'] <= case['duration_s'])]
    if 'with_detections' in case:
        w = case['with_detections']['timing_s']
        ch += [('--detections: 60 s in <= 60 s (wall, shared machine)', w['total'],
                w['total'] <= case['duration_s']),
               ('--detections: 60 s in <= 60 s (process CPU time)', w['cpu'],
                w['cpu'] <= case['duration_s'])]
    if 'ekf_jcbb_ate_m' in case:
        ch.append(('ATE better than ekf-jcbb', case['ekf_jcbb_ate_m'],
                   t['ate_rmse_m'] < case['ekf_jcbb_ate_m']))
    ev = case.get('evals')
    if ev:
        fc = ev['fit_curve_heldout_pct']
        ch.append(('curve held-out within 0.5 points', fc['reference'] - fc['truth'],
                   abs(fc['reference'] - fc['truth']) <= 0.5))
        for tier in ev['depth']['truth']:
            a, b = ev['depth']['truth'][tier], ev['depth']['reference'].get(tier)
            if b is None:
                continue
            d1 = b['avg_error_pct'] - a['avg_error_pct']
            d2 = b['pct_lt10_all'] - a['pct_lt10_all']
            ch.append((f'{tier} avg error within 1 point', d1, abs(d1) <= 1.0))
            ch.append((f'{tier} share < 10 % within 3 points', d2, abs(d2) <= 3.0))
        for key, what in (('slam_same_run_ate_m', 'same run scored against both'),
                          ('slam_ate_m', 'eval-slam rerun on the derived dataset')):
            for v, ate in ev.get(key, {}).get('truth', {}).items():
                r = ev[key]['reference'].get(v)
                if r is None:
                    continue
                ch.append((f'{v} ATE within max(0.03 m, 20 %) ({what})', r - ate,
                           abs(r - ate) <= max(0.03, 0.2 * ate)))
    return [{'check': c, 'value': v, 'ok': bool(ok)} for c, v, ok in ch]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--cases', default=','.join(CASES), help='TRACK:SEED,...')
    ap.add_argument('--work', type=Path, default=Path('/tmp/fsai-bench-reference'))
    ap.add_argument('--duration', type=float, default=60.0)
    ap.add_argument('--quick', action='store_true', help='only fsai reference and ekf-jcbb')
    ap.add_argument('--depth-frames', type=int, default=None,
                    help='eval-depth on the first N labelled frames only')
    ap.add_argument('--out', type=Path, default=ROOT / 'reports' / 'reference')
    ap.add_argument('--reuse-detections', action='store_true',
                    help='also time fsai reference --detections on a fsai detect run')
    ap.add_argument('--tag', default='', help='suffix of the per-case run folders in --work')
    ap.add_argument('--render', type=Path, nargs='+', default=None,
                    help='only re-render: merge these JSON files of earlier runs into --out')
    args = ap.parse_args()
    if args.render:
        cases = [c for p in args.render for c in json.loads(p.read_text())]
        for c in cases:
            c['checks'] = _checks(c)
        args.cases = ','.join(c['case'] for c in cases)
        args.out.with_suffix('.json').write_text(json.dumps(cases, indent=2, default=_num))
        args.out.with_suffix('.md').write_text(markdown(cases, args))
        return
    from fsai_tools.evals.reference import ReferenceOptions, run_reference
    from fsai_tools.evals.slam import SlamOptions, run_eval_slam

    cases = []
    for case in args.cases.split(','):
        d = _dataset(case, args.work, args.duration)
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        ref = run_reference(ReferenceOptions(d / 'dataset', d / f'ref{args.tag}', force=True,
                                             progress=False), log=lambda s: None)
        wall = time.perf_counter() - t0
        row: dict[str, Any] = {'case': case, 'duration_s': ref['duration_s'],
                               'wall_s': round(wall, 2), 'reference': ref,
                               'load_average': [round(load0, 2),
                                                round(os.getloadavg()[0], 2)]}
        if args.reuse_detections:
            row['with_detections'] = _with_detections(d, args.tag)
        jc = run_eval_slam(SlamOptions(d / 'dataset', d / f'slam-jcbb{args.tag}',
                                       variants=('ekf-jcbb',),
                                       force=True))
        row['ekf_jcbb_ate_m'] = jc['rows'][0]['ate_rmse_m']
        if not args.quick:
            row['evals'] = _evals(d / 'dataset', d / f'ref{args.tag}', d, args.depth_frames,
                                  args.tag)
        row['checks'] = _checks(row)
        cases.append(row)
        print(case, json.dumps({c['check']: c['value'] for c in row['checks']}, default=str))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix('.json').write_text(json.dumps(cases, indent=2, default=_num))
    args.out.with_suffix('.md').write_text(markdown(cases, args))


def _num(v: object) -> object:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)


def _f(v: Any) -> str:
    return 'n/a' if v is None else f'{v:.4g}' if isinstance(v, float) else str(v)


def markdown(cases: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """reports/reference.md."""
    if args.render:
        how = ('each case run alone (`OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reference.py '
               '--cases CASE --depth-frames 150 --reuse-detections --out FILE`, or '
               '`--cases CASE --quick --out FILE` where the evaluations did not run), merged '
               'with `--render FILE...`')
    else:
        how = (f'`OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reference.py --cases '
               f'{args.cases}{" --quick" if args.quick else ""}`')
    lines = ['# fsai reference: must-holds on simulated recordings', '',
             f'{how}; {args.duration:.0f} s each, 10 laps allowed, the simulator\'s defaults. '
             'The machine is a 2-core one shared with other jobs (the load average of each '
             'run is in the time table): wall times are upper bounds, the process CPU time is '
             'what one idle core would take.', '']
    names = [c['case'] for c in cases]
    lines += ['| check | ' + ' | '.join(names) + ' |', '|---|' + '---|' * len(names)]
    checks = list(dict.fromkeys(ch['check'] for c in cases for ch in c['checks']))
    for name in checks:
        cells = []
        for c in cases:
            hit = [ch for ch in c['checks'] if ch['check'] == name]
            cells.append(f'{_f(hit[0]["value"])} {"ok" if hit[0]["ok"] else "**missed**"}'
                         if hit else '')
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    keys = list(dict.fromkeys(k for c in cases for k in c['reference']['timing_s']))
    lines += ['', '## Time split (s)', '',
              'detector: its own wall time, in a second thread beside the segmentation and '
              'the solve; detector_wait: what the labels waited for it after the solve; '
              '"--detections": the same case reusing a fsai detect run (loading it is the '
              'detector figure). Load: the 1-minute load average at the start and the end '
              '(2 cores: above 2 the wall times are those of a shared machine).', '',
              '| case | ' + ' | '.join(keys) + ' | load |', '|---|' + '---|' * (len(keys) + 1)]
    for c in cases:
        runs = [('', c['reference']['timing_s'], c.get('load_average'))]
        if 'with_detections' in c:
            w = c['with_detections']
            runs.append((' --detections', w['timing_s'], w.get('load_average')))
        for tag, t, load in runs:
            lines.append(f'| {c["case"]}{tag} | ' + ' | '.join(
                f'{t[k]:.2f}' if k in t else '' for k in keys) + ' | '
                + ('-'.join(f'{v:.1f}' for v in load) if load else 'n/a') + ' |')
    lines += ['', 'ekf-jcbb\'s ATE is eval-slam\'s (--cones gt, noise fitted on the first 20 %, '
              'scored after it); the reference\'s is over the whole run.',
              'Depth tiers: eval-depth on the parent and on the derived dataset (its own labels '
              'and boxes), the first 150 labelled frames. mono-pnp: reference labels have no '
              'keypoints, so both runs take RekTNet\'s (eval-depth --keypoints rektnet-sim, '
              'on each dataset\'s own label boxes): the same keypoint model scored against '
              'both truths.',
              'SLAM: "same run" scores the trajectories of eval-slam on the parent against both '
              'truths (the must-hold: what the reference\'s own error does to an ATE); '
              '"rerun" runs eval-slam on the derived dataset, a different experiment (its '
              'observations come from the reference labels, its noise model is fitted on the '
              'reference poses), reported for what a team would see.', '']
    return '\n'.join(lines)


if __name__ == '__main__':
    main()
