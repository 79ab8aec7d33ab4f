"""SLAM robustness: every variant on tracks and odometry it was not tuned on.

The grid: the three bundled closed tracks (small_track, FSDS_Training, peanut) and three
random tracks (random:101, random:202, random:303), seeds 1-3, 60 s each, recorded with
``fsai simulate --no-cameras`` at the simulator's default odometry bias and at twice it
(``--odom-bias-scale 2``). Every run's noise model is fitted on another seed's run of the
same track and bias (``--noise-from``), so the whole run is scored. Variants: all of the
registry, plus the 3-state EKF (``--no-bias-states``) as ``ekf-jcbb-3state`` for comparison,
and ekf-jcbb once more with cones 5x noisier in bearing (1 deg, the earlier default) as
``ekf-jcbb-brg1deg``: there the ATE is set by the cones, not the odometry (see the report).
Cones: ``--cones gt`` at eval-slam's defaults (range 0.15 m, bearing 0.2 deg, 10 % missed,
0.3 false per frame, up to 20 m).

Also: kf-slam's ATE against the bias horizon H that turns a bias magnitude into white noise
(``noise.white_bias``), on the first runs of the grid; ekf-jcbb's and kf-slam's against the
cones' bearing noise with and without odometry bias; and kf-slam on odometry corrected by
ekf-jcbb's own bias estimates (``--odometry-study``: what bias states outside kf-slam
would give it).

Writes reports/slam_robustness.{json,md,png}; datasets are cached under --work.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/slam_robustness.py
    .venv/bin/python benchmarks/slam_robustness.py --quick     # 2 tracks x 1 seed, 30 s
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.evals.slam import SlamOptions, run_eval_slam
from fsai_tools.pipelines.slam import VARIANTS
from fsai_tools.pipelines.slam import variants as slam_variants
from fsai_tools.pipelines.slam.base import SlamInputs, SlamResult
from fsai_tools.pipelines.slam.errors import VariantUnavailable
from fsai_tools.pipelines.slam.noise import mrpt_odometry
from fsai_tools.pipelines.slam.odometry import corrected_odometry

ROOT = Path(__file__).resolve().parents[1]
TRACKS = ('small_track', 'FSDS_Training', 'peanut', 'random:101', 'random:202', 'random:303')
SEEDS = (1, 2, 3)
BIAS = (1.0, 2.0)
HORIZONS = (3.0, 10.0, 30.0, 100.0)
BEARINGS = (1.0, 0.5, 0.2, 0.1)
STRESS_BEARING_DEG = 1.0   # the earlier default, 5x the default: ekf-jcbb only


def dataset(work: Path, track: str, seed: int, bias: float, seconds: float) -> Path:
    """Simulate (no cameras) and ingest one run, cached."""
    name = f'{track.replace(":", "")}-s{seed}-b{bias:g}-{seconds:g}s'
    ds = work / name / 'dataset'
    if (ds / 'dataset.json').is_file():
        return ds
    simulate(SimOptions(track=track, out=work / name / 'bag', seed=seed, duration=seconds,
                        laps=20, no_cameras=True, odom_bias_scale=bias, force=True,
                        progress=False))
    ingest([work / name / 'bag'], IngestOptions(out=ds, force=True, progress=False))
    return ds


def run_of(work: Path, track: str, seed: int, bias: float, seconds: float,
           seeds: tuple[int, ...] = SEEDS) -> tuple[str, Path, Path]:
    """A run's tag, its dataset, and the run its noise is fitted on (the next seed's)."""
    nxt = seeds[(seeds.index(seed) + 1) % len(seeds)]
    return (f'{track.replace(":", "")}-s{seed}-b{bias:g}',
            dataset(work, track, seed, bias, seconds), dataset(work, track, nxt, bias, seconds))


def evaluate(work: Path, ds: Path, other: Path, tag: str) -> list[dict]:
    """Every variant, then the 3-state EKF, with the noise fitted on ``other``."""
    rows = []
    for bias_states, names, suffix in ((True, VARIANTS, ''), (False, ('ekf-jcbb',), '-3state')):
        names = tuple(v for v in names if v != 'recorded')
        out = work / 'eval' / f'{tag}{suffix}'
        res = run_eval_slam(SlamOptions(ds, out, variants=names, noise_from=other,
                                        bias_states=bias_states, force=True))
        for r in res['rows']:
            rows.append({**r, 'variant': r['variant'] + suffix, 'run': tag})
        for v, why in res['skipped_variants'].items():
            rows.append({'variant': v + suffix, 'run': tag, 'skipped': why})
    res = run_eval_slam(SlamOptions(ds, work / 'eval' / f'{tag}-brg1deg', variants=('ekf-jcbb',),
                                    noise_from=other, bearing_noise_deg=STRESS_BEARING_DEG,
                                    force=True))
    rows += [{**r, 'variant': 'ekf-jcbb-brg1deg', 'run': tag} for r in res['rows']]
    return rows


def horizon_study(work: Path, runs: list[tuple[str, Path, Path]]) -> list[dict]:
    """kf-slam's ATE for each bias horizon H (the other settings as in the grid)."""
    from fsai_tools.pipelines.slam.noise import NoiseModel

    out = []
    for tag, ds, other in runs:
        base = work / 'eval' / f'{tag}-h'
        res = run_eval_slam(SlamOptions(ds, base, variants=('ekf-jcbb',), noise_from=other,
                                        force=True))
        model = NoiseModel.load(base / 'noise.yaml')
        for h in HORIZONS:
            m = replace(model, odometry=replace(model.odometry, bias_horizon_s=h))
            path = work / 'eval' / f'{tag}-h{h:g}.yaml'
            m.save(path)
            r = run_eval_slam(SlamOptions(ds, work / 'eval' / f'{tag}-h{h:g}',
                                          variants=('mrpt-jcbb',), noise=str(path), force=True))
            row = r['rows'][0] if r['rows'] else {}
            out.append({'run': tag, 'horizon_s': h, 'ate_rmse_m': row.get('ate_rmse_m'),
                        'ekf_jcbb_ate_m': res['rows'][0]['ate_rmse_m']})
    return out


def bearing_study(work: Path, runs: list[tuple[str, int, float]], seconds: float) -> list[dict]:
    """ekf-jcbb's and mrpt-jcbb's ATE against the cones' bearing sigma, with the run's odometry
    bias and with none (``--odom-bias-scale 0``).

    If the EKF's ATE does not move when the odometry bias is removed but follows the bearing
    sigma, it is set by what the cones tell, not by the odometry; kf-slam's gap to the EKF at
    bias 0 against the run's bias shows what its missing bias states cost. Runs are
    (track, seed, bias); each run's noise is fitted on the next seed's run at the same bias.
    """
    out = []
    for track, seed, bias in runs:
        tag = run_of(work, track, seed, bias, seconds)[0]
        for b in (bias, 0.0):
            _, d, o = run_of(work, track, seed, b, seconds)
            for brg in BEARINGS:
                r = run_eval_slam(SlamOptions(d, work / 'eval' / f'{tag}-x{b:g}-brg{brg:g}',
                                              variants=('ekf-jcbb', 'mrpt-jcbb'), noise_from=o,
                                              bearing_noise_deg=brg, force=True))
                ate = {row['variant']: row['ate_rmse_m'] for row in r['rows']}
                out.append({'run': tag, 'odom_bias_scale': b, 'bearing_deg': brg,
                            'ate_rmse_m': ate.get('ekf-jcbb'),
                            'mrpt_jcbb_ate_m': ate.get('mrpt-jcbb')})
    return out


@dataclass(frozen=True)
class CorrectedMrpt:
    """mrpt-jcbb on odometry corrected by ekf-jcbb's causal scale and gyro-bias estimates.

    ``residual`` says what bias kf-slam still allows for: ``white`` none (the noise model's
    white noise only); ``sigma`` the EKF's current sigma of k and b (at most the noise model's
    magnitudes), turned into white noise over the same horizon H as for raw odometry.
    """

    name: str
    residual: str
    description: str = "mrpt-jcbb on odometry corrected by ekf-jcbb's bias estimates"

    def run(self, inputs: SlamInputs) -> SlamResult:
        """Run ekf-jcbb, correct the odometry with its estimates, run kf-slam on that."""
        if not inputs.bias_states:
            raise VariantUnavailable(f'{self.name} needs the EKF with bias states')
        run = slam_variants.REGISTRY['ekf-jcbb'].run(inputs).run
        assert run is not None and run.bias_track is not None
        track = run.bias_track
        o = inputs.noise.odometry
        f_t = np.array([f.t_ns for f in inputs.frames])
        hz = 1e9 / float(np.median(np.diff(f_t)))
        # action j is the increment from frame j - 1 to j: the sigma as it stood at frame j - 1
        at = np.clip(np.searchsorted(inputs.odo_t, f_t, side='right') - 1, 0, len(track) - 1)
        at = np.r_[at[:1], at[:-1]]
        if self.residual == 'white':
            sk, sb = np.zeros(len(at)), np.zeros(len(at))
        else:
            sk = np.minimum(track[at, 2], o.scale_error_abs)
            sb = np.minimum(track[at, 3], o.gyro_bias_abs_rad_s)
        models = [mrpt_odometry(replace(o, scale_error_abs=float(a), gyro_bias_abs_rad_s=float(b)),
                                hz) for a, b in zip(sk, sb)]
        odo = corrected_odometry(inputs.odo_t, inputs.odo, track)
        return slam_variants.MrptVariant(self.name, 'jcbb', '').run_with(
            replace(inputs, odo=odo), models)


ODOMETRY_STUDY = (CorrectedMrpt('mrpt-jcbb-corr-white', 'white'),
                  CorrectedMrpt('mrpt-jcbb-corr-sigma', 'sigma'))
STUDY_NAMES = ('ekf-jcbb', 'mrpt-jcbb') + tuple(v.name for v in ODOMETRY_STUDY)
STUDY_TIMEOUT_S = 120.0


def odometry_study(work: Path, runs: list[tuple[str, Path, Path]],
                   timeout_s: float = STUDY_TIMEOUT_S) -> list[dict]:
    """ekf-jcbb, mrpt-jcbb and kf-slam on corrected odometry (``ODOMETRY_STUDY``) per run;
    a variant that passed ``timeout_s`` is listed in the row's ``timed_out``."""
    names = STUDY_NAMES
    slam_variants.REGISTRY.update({v.name: v for v in ODOMETRY_STUDY})
    out = []
    try:
        for tag, ds, other in runs:
            r = run_eval_slam(SlamOptions(ds, work / 'eval' / f'{tag}-odo', variants=names,
                                          noise_from=other, mrpt_timeout_s=timeout_s,
                                          force=True))
            ate = {row['variant']: row['ate_rmse_m'] for row in r['rows']}
            out.append({'run': tag, **{v: ate.get(v) for v in names},
                        'skipped': sorted(r['skipped_variants']),
                        'timed_out': sorted(row['variant'] for row in r['rows']
                                            if row.get('timed_out'))})
            print(f'{tag}: ' + ', '.join(f'{v} {a:.3f}' for v, a in ate.items()), flush=True)
    finally:
        for v in ODOMETRY_STUDY:
            slam_variants.REGISTRY.pop(v.name, None)
    return out


def summarise(rows: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """Per bias level and variant: ATE median/max, association, duplicates, NEES, runtime."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for b in BIAS:
        key = f'bias x{b:g}'
        out[key] = {}
        # a run kf-slam did not finish within its timeout has a partial trajectory: left out
        sel = [r for r in rows if r.get('bias') == b and 'skipped' not in r
               and not r.get('timed_out')]
        for v in dict.fromkeys(r['variant'] for r in sel):
            g = [r for r in sel if r['variant'] == v]

            def arr(k: str, g: list[dict] = g) -> np.ndarray:
                return np.array([r.get(k, math.nan) for r in g], float)

            out[key][v] = {
                'runs': len(g), 'ate_median_m': float(np.nanmedian(arr('ate_rmse_m'))),
                'ate_max_m': float(np.nanmax(arr('ate_rmse_m'))),
                'assoc_precision': float(np.nanmean(arr('assoc_precision'))),
                'assoc_recall': float(np.nanmean(arr('assoc_recall'))),
                'duplicates': float(np.nanmean(arr('n_duplicates'))),
                'duplicates_confirmed': float(np.nanmean(arr('duplicates_confirmed'))),
                'nees_in_bounds_share': float(np.nanmedian(arr('nees_in_bounds_share')))
                if np.isfinite(arr('nees_in_bounds_share')).any() else math.nan,
                'nees_runs_ge_90pct': int(np.sum(arr('nees_in_bounds_share') >= 0.9)),
                'runtime_s': float(np.nanmean(arr('runtime_s')))}
    return out


def markdown(summary: dict, rows: list[dict], horizons: list[dict], meta: dict,
             bearings: list[dict] | None = None, odometry: list[dict] | None = None) -> str:
    """The report."""
    lines = ['# SLAM robustness', '',
             f'{meta["runs"]} of {meta.get("runs_planned", meta["runs"])} runs: tracks {", ".join(meta["tracks"])}; seeds '
             f'{", ".join(map(str, meta["seeds"]))}; {meta["seconds"]:g} s each; '
             'odometry bias x1 (the simulator\'s default) and x2; noise fitted on another '
             'seed\'s run (`--noise-from`); cones `--cones gt` at eval-slam\'s defaults (range '
             'σ 0.15 m, bearing σ 0.2°). `ekf-jcbb-3state`: the EKF without bias states; '
             '`ekf-jcbb-brg1deg`: ekf-jcbb with bearing σ 1° (the earlier default). '
             f'Wall time {meta["wall_s"]:.0f} s'
             + (f' ({meta["processes"]} processes in parallel, on a shared 2-core machine)'
                if meta.get('processes') else '') + '.', '',
             'Command: `OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python '
             'benchmarks/slam_robustness.py`', '']
    for key, by_v in summary.items():
        lines += [f'## {key}', '',
                  '| variant | runs | ATE median (m) | ATE max (m) | assoc. P | assoc. R | '
                  'dup. raw | dup. confirmed | NEES in bounds (median) | runs NEES >= 90 % | '
                  'runtime (s) |', '|---|---|---|---|---|---|---|---|---|---|---|']
        for v, s in by_v.items():
            lines.append(f'| {v} | {s["runs"]} | {s["ate_median_m"]:.3f} | {s["ate_max_m"]:.3f} | '
                         f'{s["assoc_precision"]:.3f} | {s["assoc_recall"]:.3f} | '
                         f'{s["duplicates"]:.1f} | {s["duplicates_confirmed"]:.1f} | '
                         f'{s["nees_in_bounds_share"]:.2f} | {s["nees_runs_ge_90pct"]} | '
                         f'{s["runtime_s"]:.2f} |')
        lines.append('')
    d = summary.get('bias x1', {})
    if 'ekf-jcbb' in d and 'mrpt-jcbb' in d:
        e, m = d['ekf-jcbb'], d['mrpt-jcbb']
        # the ratio over the runs both finished (kf-slam's JCBB can pass its timeout)
        ate = {(r['run'], r['variant']): r['ate_rmse_m'] for r in rows
               if r.get('bias') == BIAS[0] and 'skipped' not in r and not r.get('timed_out')}
        both = sorted({run for run, v in ate if v == 'mrpt-jcbb' and (run, 'ekf-jcbb') in ate})
        pe = float(np.median([ate[(r, 'ekf-jcbb')] for r in both]))
        pm = float(np.median([ate[(r, 'mrpt-jcbb')] for r in both]))
        checks = [('ekf-jcbb ATE median <= 0.15 m', e['ate_median_m'] <= 0.15),
                  ('ekf-jcbb ATE max <= 0.4 m', e['ate_max_m'] <= 0.4),
                  (f'mrpt-jcbb median within 1.5x of ekf-jcbb (the {len(both)} runs both '
                   f'finished: {pm:.3f} against {pe:.3f} m, {pm / pe:.2f}x)', pm <= 1.5 * pe)]
        lines += ['## Must hold (default odometry)', '']
        lines += [f'- {"PASS" if ok else "FAIL"}: {name}' for name, ok in checks]
        if 'ekf-jcbb-3state' in d:
            t = d['ekf-jcbb-3state']
            lines.append(f'- for scale: mrpt-jcbb median {m["ate_median_m"]:.3f} m against '
                         f'{t["ate_median_m"]:.3f} m for the EKF without bias states '
                         '(kf-slam has none either: its state is pose and landmarks), '
                         f'{e["ate_median_m"]:.3f} m with them')
        lines.append('')
    if horizons:
        lines += ['## kf-slam against the bias horizon H', '',
                  'mrpt-jcbb ATE (m) with the bias magnitude turned into white noise over H '
                  '(`bias_horizon_s`); ekf-jcbb on the same run for scale.', '',
                  '| run | ekf-jcbb | ' + ' | '.join(f'H = {h:g} s' for h in HORIZONS) + ' |',
                  '|---|---|' + '---|' * len(HORIZONS)]
        for run in dict.fromkeys(h['run'] for h in horizons):
            hs = [h for h in horizons if h['run'] == run]
            lines.append(f'| {run} | {hs[0]["ekf_jcbb_ate_m"]:.3f} | ' + ' | '.join(
                f'{h["ate_rmse_m"]:.3f}' if h['ate_rmse_m'] is not None else '–' for h in hs)
                + ' |')
        lines.append('')
    if bearings:
        lines += ['## ekf-jcbb and mrpt-jcbb against the cones\' bearing noise', '',
                  'ATE (m) with the run\'s odometry bias and with none (`--odom-bias-scale 0`), '
                  'same tracks and seeds, cones otherwise at the defaults: where the two EKF rows '
                  'agree the error comes from the cones, not the odometry; kf-slam\'s rows at no '
                  'bias show what its missing bias states cost it.', '',
                  '| run | odometry bias | variant | ' + ' | '.join(f'{b:g}°' for b in BEARINGS)
                  + ' |', '|---|---|---|' + '---|' * len(BEARINGS)]

        def cell(v: float | None) -> str:
            return f'{v:.3f}' if v is not None else '–'

        for run in dict.fromkeys(b['run'] for b in bearings):
            for x in dict.fromkeys(b['odom_bias_scale'] for b in bearings if b['run'] == run):
                g = [b for b in bearings if b['run'] == run and b['odom_bias_scale'] == x]
                lines.append(f'| {run} | x{x:g} | ekf-jcbb | '
                             + ' | '.join(cell(b['ate_rmse_m']) for b in g) + ' |')
                lines.append(f'| {run} | x{x:g} | mrpt-jcbb | '
                             + ' | '.join(cell(b.get('mrpt_jcbb_ate_m')) for b in g) + ' |')
        lines.append('')
    if odometry:
        names = STUDY_NAMES
        lines += ['## kf-slam on odometry corrected by the EKF\'s bias estimates', '',
                  'ATE (m), default odometry bias. `-corr-*`: mrpt-jcbb on the odometry '
                  're-integrated with ekf-jcbb\'s scale and gyro-bias estimates as they stood '
                  'before each step (causal, from the same cones; no true value); `white`: '
                  'kf-slam then allows for no bias; `sigma`: for the EKF\'s current sigma of '
                  'the two (at most the noise model\'s magnitudes) over H. This is what bias '
                  'states outside kf-slam would give it; it is not MRPT alone, so it is a '
                  'study, not a variant. kf-slam\'s timeout here is '
                  f'{STUDY_TIMEOUT_S:g} s; "partial": it did not finish, and the run is left '
                  'out of the medians, which are over the runs every column finished.', '',
                  '| run | ' + ' | '.join(names) + ' |', '|---|' + '---|' * len(names)]

        def done(o: dict, v: str) -> bool:
            return o.get(v) is not None and v not in o.get('timed_out', [])

        for o in odometry:
            lines.append(f'| {o["run"]} | ' + ' | '.join(
                f'{o[v]:.3f}' if done(o, v) else ('partial' if o.get(v) is not None else '–')
                for v in names) + ' |')
        full = [o for o in odometry if all(done(o, v) for v in names)]
        med = [float(np.median([o[v] for o in full])) for v in names] if full else []
        if med:
            lines += [f'| median of the {len(full)} complete runs | '
                      + ' | '.join(f'{m:.3f}' for m in med) + ' |', '']
            lines += [f'- {v}: median {m / med[0]:.2f}x ekf-jcbb\'s' for v, m in
                      zip(names[1:], med[1:])]
        lines.append('')
    worst = sorted((r for r in rows if 'skipped' not in r and r['variant'] == 'ekf-jcbb'),
                   key=lambda r: -r['ate_rmse_m'])[:3]
    lines += ['## Worst ekf-jcbb runs', '']
    lines += [f'- {r["run"]}: ATE {r["ate_rmse_m"]:.3f} m, assoc. P {r["assoc_precision"]:.3f}, '
              f'NEES in bounds {r["nees_in_bounds_share"]:.2f}' for r in worst]
    lines += ['', 'Notes: kf-slam (MRPT 2.5.8) searches association candidates in a kd-tree '
              'over plain (range m, bearing rad) and stops at the first candidate past '
              '6 chi2inv in that space, so with a low chi-square threshold the true match can go '
              'untested and duplicates appear; the toolkit sets data_assoc_IC_chi2_thres '
              '0.999999. kf-slam keeps every unassociated observation as a landmark: '
              '"dup. confirmed" counts duplicates among landmarks seen at least twice.']
    skipped = sorted({(r['variant'], r['skipped']) for r in rows if 'skipped' in r})
    lines += [f'- skipped {v}: {why}' for v, why in skipped]
    partial = sorted(f'{r["variant"]} on {r["run"]}' for r in rows if r.get('timed_out'))
    if partial:
        lines.append('- left out as partial (kf-slam passed its timeout with part of the run '
                     'done): ' + ', '.join(partial))
    return '\n'.join(lines) + '\n'


def save(base: Path, rep: dict) -> str:
    """Write BASE.json (with the summary of its rows), BASE.md and BASE.png of a report;
    returns the markdown."""
    rep['summary'] = summarise(rep['rows'])
    base.with_suffix('.json').write_text(json.dumps(rep, indent=2, default=float))
    md = markdown(rep['summary'], rep['rows'], rep['horizons'], rep['meta'], rep['bearings'],
                  rep.get('odometry'))
    base.with_suffix('.md').write_text(md)
    figure(rep['rows'], base.with_suffix('.png'))
    return md


def figure(rows: list[dict], path: Path) -> None:
    """ATE distribution per variant, default and doubled bias side by side."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    ok = [r for r in rows if 'skipped' not in r]
    names = list(dict.fromkeys(r['variant'] for r in ok))
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for k, b in enumerate(BIAS):
        data = [[r['ate_rmse_m'] for r in ok if r['variant'] == v and r['bias'] == b]
                for v in names]
        pos = np.arange(len(names)) * 3 + k
        ax.boxplot([d or [np.nan] for d in data], positions=pos, widths=0.8,
                   patch_artist=True, boxprops={'facecolor': ('tab:blue', 'tab:orange')[k],
                                                'alpha': 0.5})
        for p, d in zip(pos, data):
            ax.scatter(np.full(len(d), p), d, s=8, c='k', zorder=3)
    ax.set_xticks(np.arange(len(names)) * 3 + 0.5)
    ax.set_xticklabels(names, rotation=25, fontsize=8)
    ax.set_yscale('log')
    ax.set_ylabel('ATE RMSE (m)')
    ax.axhline(0.15, color='grey', ls=':', lw=0.8)
    ax.axhline(0.4, color='grey', ls='--', lw=0.8)
    ax.set_title('ATE per variant: default odometry bias (blue), doubled (orange)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    """Run the grid and write the report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--work', type=Path, default=ROOT / '.bench' / 'slam_robustness')
    ap.add_argument('--quick', action='store_true', help='2 tracks x 1 seed x 30 s')
    ap.add_argument('--out', type=Path, default=ROOT / 'reports')
    ap.add_argument('--bias', type=float, nargs='+', default=list(BIAS),
                    help='odometry bias scales to run (a subset writes slam_robustness_bB.*)')
    ap.add_argument('--tracks', nargs='+', help='a subset of the tracks (with --name)')
    ap.add_argument('--name', help='base name of the report files (default from --bias)')
    ap.add_argument('--bearing-study', type=Path, metavar='JSON',
                    help='run only the bearing study (the first two tracks, seed 1, default '
                    'bias) and put it into this report JSON, rewriting its .md')
    ap.add_argument('--odometry-study', type=Path, metavar='JSON',
                    help='run only the corrected-odometry study (every track and seed, '
                    'default bias) and put it into this report JSON, rewriting its .md')
    ap.add_argument('--render', type=Path, metavar='JSON',
                    help='summarise a report JSON again and rewrite its .md and .png')
    ap.add_argument('--merge', type=Path, nargs='+',
                    help='combine the JSONs of runs split by --bias into slam_robustness.*')
    args = ap.parse_args()
    if args.bearing_study:
        rep = json.loads(args.bearing_study.read_text())
        t0 = time.perf_counter()
        rep['bearings'] = bearing_study(args.work, [(t, SEEDS[0], BIAS[0]) for t in
                                                    rep['meta']['tracks'][:2]],
                                        rep['meta']['seconds'])
        rep['meta']['bearing_study_s'] = time.perf_counter() - t0
        print(save(args.bearing_study.with_suffix(''), rep))
        return
    if args.render:
        print(save(args.render.with_suffix(''), json.loads(args.render.read_text())))
        return
    if args.odometry_study:
        path = args.odometry_study
        rep = json.loads(path.read_text()) if path.is_file() else {}
        t0 = time.perf_counter()
        tracks = tuple(args.tracks or rep.get('meta', {}).get('tracks', TRACKS))
        seconds = rep.get('meta', {}).get('seconds', 60.0)
        rep['odometry'] = odometry_study(args.work, [run_of(args.work, t, s, BIAS[0], seconds)
                                                     for t in tracks for s in SEEDS])
        rep.setdefault('meta', {})['odometry_study_s'] = time.perf_counter() - t0
        if 'rows' in rep:
            print(save(path.with_suffix(''), rep))
        else:
            path.write_text(json.dumps(rep, indent=2, default=float))
        return
    if args.merge:
        parts = [json.loads(p.read_text()) for p in args.merge]
        rows = [r for p in parts for r in p.get('rows', [])]
        horizons = [h for p in parts for h in p.get('horizons', [])]
        bearings = [b for p in parts for b in p.get('bearings', [])]
        odometry = [o for p in parts for o in p.get('odometry', [])]
        meta = {k: v for p in parts for k, v in p['meta'].items()}
        meta.update(tracks=list(TRACKS), runs=len({r['run'] for r in rows}),
                    runs_planned=len(TRACKS) * len(SEEDS) * len(BIAS), processes=len(parts),
                    wall_s=max(p['meta'].get('wall_s', 0.0) for p in parts))
        print(save(args.out / 'slam_robustness', {
            'meta': meta, 'horizons': horizons,
            'bearings': bearings, 'odometry': odometry, 'rows': rows}))
        return
    tracks, seeds, seconds = (TRACKS[:1] + TRACKS[3:4], SEEDS[:2], 30.0) if args.quick \
        else (TRACKS, SEEDS, 60.0)
    t0 = time.perf_counter()
    rows: list[dict] = []
    first: list[tuple[str, int, float]] = []        # (track, seed, bias) of the studies
    biases = tuple(args.bias)
    if args.tracks:
        tracks = tuple(args.tracks)
    name = 'slam_robustness_quick' if args.quick else 'slam_robustness'
    if biases != BIAS:
        name += '_b' + '_'.join(f'{b:g}' for b in biases)
    name = args.name or name
    args.out.mkdir(parents=True, exist_ok=True)
    total = len(tracks) * len(seeds) * len(biases)

    def write(horizons: list[dict], bearings: list[dict] | None = None) -> None:
        meta = {'tracks': list(tracks), 'seeds': list(seeds), 'seconds': seconds,
                'runs': len({r['run'] for r in rows}), 'runs_planned': total,
                'wall_s': time.perf_counter() - t0}
        save(args.out / name, {'meta': meta, 'horizons': horizons,
                               'bearings': bearings or [], 'rows': rows})

    # default bias over every track first, so a stopped run still has the must-hold grid
    for b in biases:
        for track in tracks:
            for i, s in enumerate(seeds):
                tag, ds, other = run_of(args.work, track, s, b, seconds, seeds)
                t1 = time.perf_counter()
                got = evaluate(args.work, ds, other, tag)
                for r in got:
                    r.update(track=track, seed=s, bias=b)
                rows += got
                ate = {r['variant']: r.get('ate_rmse_m') for r in got}
                print(f'{tag}: ' + ', '.join(f'{v} {a:.3f}' for v, a in ate.items()
                                             if a is not None)
                      + f' ({time.perf_counter() - t1:.0f} s)', flush=True)
                if i == 0 and len(first) < 2:
                    first.append((track, s, b))
                write([])
    horizons = horizon_study(args.work, [run_of(args.work, *r, seconds, seeds) for r in first])
    # the bearing study runs a bias of its own (0) beside the run's: once, at the default bias
    write(horizons, bearing_study(args.work, [r for r in first if r[2] == BIAS[0]], seconds))
    print((args.out / f'{name}.md').read_text())


if __name__ == '__main__':
    main()
