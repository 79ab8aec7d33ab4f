"""Planning and control benchmark. Writes reports/planning.{json,md} and
reports/control.{json,md} with figures.

- planning: on every bundled closed track and on random:SEED tracks no test uses,
  Delaunay against cone pairs (n_midpoints), Delaunay's deviation from the centre line,
  minimum curvature against the Delaunay centre line (max curvature, lap time at the same
  limits); planning time per call (global methods, and the online planner);
- control: the gain search (Stanley k x k_s, Pure Pursuit k x L_fc) on tuning tracks,
  checked on held-out tracks; trackdrive and skidpad for both controllers at the default
  profile (the paper's Stanley vs Pure Pursuit table); simulated seconds per wall second
  for each controller on one core; online planning with 10 % of the cones removed and 5 %
  with the wrong colour on random tracks.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/control.py [--part planning|control|all]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import time
from pathlib import Path

import numpy as np

from fsai_tools.evals.control import ControlOptions, cones_hit, perceived_cones, run_eval_control
from fsai_tools.evals.plan import boundaries_of, load_cone_map, plot_plan, run_plan
from fsai_tools.pipelines.control.closed_loop import ControlParams, drive_loop
from fsai_tools.pipelines.control.pure_pursuit import PurePursuitGains
from fsai_tools.pipelines.control.stanley import StanleyGains
from fsai_tools.pipelines.planning.local import LocalPlanner
from fsai_tools.pipelines.planning.planner import PlanParams, plan_path

ROOT = Path(__file__).resolve().parents[1]
REPORTS = ROOT / 'reports'
LOOPS = ['small_track', 'FSDS_Training', 'peanut']
RANDOM = [f'random:{s}' for s in range(200, 210)]
TUNE = ['small_track', 'peanut', 'random:300']
HELD_OUT = ['FSDS_Training', 'random:301', 'random:302']
STANLEY_GRID = {'k': [0.5, 1.0, 2.0, 4.0], 'k_soft': [0.5, 1.0, 2.0, 4.0]}
PP_GRID = {'k': [0.1, 0.15, 0.3, 0.5], 'l_fc': [1.0, 1.5, 2.0, 3.0]}


def _median_ms(fn: object, n: int = 5) -> float:
    """Median CPU time of this process per call (ms): what one core spends, however
    loaded the shared machine is."""
    ts = []
    for _ in range(n):
        t0 = time.process_time()
        fn()  # type: ignore[operator]
        ts.append(time.process_time() - t0)
    return round(1000 * float(np.median(ts)), 2)


def planning() -> dict:
    """The claims table and planning time per call."""
    rows = []
    for spec in LOOPS + RANDOM:
        cm = load_cone_map(spec)
        res = {m: run_plan(cm, PlanParams(method=m)) for m in ('delaunay', 'pairs',
                                                               'min-curvature')}
        d, p, mc = (res[m].summary for m in ('delaunay', 'pairs', 'min-curvature'))
        rows.append({
            'track': spec, 'n_delaunay': d['n_midpoints'], 'n_pairs': p['n_midpoints'],
            'ratio': round(d['n_midpoints'] / max(p['n_midpoints'], 1), 2),
            'delaunay_mean_dev_m': d['mean_centre_dev_m'],
            'delaunay_max_dev_m': d['max_centre_dev_m'],
            'pairs_mean_dev_m': p['mean_centre_dev_m'],
            'centre_max_k': d['max_curvature_radpm'], 'mincurv_max_k': mc['max_curvature_radpm'],
            'centre_lap_s': d['lap_time_s'], 'mincurv_lap_s': mc['lap_time_s'],
            'mincurv_inside': mc['inside_track_share'],
            **{f'ms_{m.replace("-", "_")}': _median_ms(
                lambda m=m, cm=cm: plan_path(cm.xy, cm.cls, cm.start, PlanParams(method=m)))
               for m in ('delaunay', 'pairs', 'min-curvature')},
        })
        print(rows[-1], flush=True)
        if spec == 'small_track':
            for m, r in res.items():
                plot_plan(r, REPORTS / f'planning_{m}.png')
    cm = load_cone_map('FSDS_Training')
    lp = LocalPlanner(cm.xy, cm.cls, seed=0)
    log = drive_loop(None, cm.start, 1, ControlParams(), local=lp)
    local_ms = 1000 * np.array(log.plan_wall_s)
    return {'rows': rows, 'local_plan_ms': {'median': round(float(np.median(local_ms)), 2),
                                            'p95': round(float(np.percentile(local_ms, 95)), 2),
                                            'calls': len(local_ms)}}


def planning_markdown(res: dict) -> str:
    """reports/planning.md."""
    rows = res['rows']
    lines = ['# Planning on cone maps', '',
             'Produced by `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/control.py --part '
             'planning`. Every bundled closed track and ten `random:SEED` tracks that no test '
             'uses. `n` is the midpoints on the path before smoothing or resampling; the '
             'deviation is from the line equidistant from the blue and yellow boundaries '
             '(|d_blue - d_yellow| / 2, from the cones alone); lap times at the same limits '
             '(6 m/s² lateral, 3 m/s² acceleration, 5 m/s² braking, 12 m/s).', '',
             '| track | n Delaunay | n pairs | ratio | Delaunay mean / max dev (m) | pairs '
             'mean dev (m) | max k centre → min-curv (rad/m) | lap centre → min-curv (s) | '
             'ms Delaunay / pairs / min-curv |',
             '|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append(
            f'| {r["track"]} | {r["n_delaunay"]} | {r["n_pairs"]} | {r["ratio"]:.2f} | '
            f'{r["delaunay_mean_dev_m"]:.3f} / {r["delaunay_max_dev_m"]:.3f} | '
            f'{r["pairs_mean_dev_m"]:.3f} | {r["centre_max_k"]:.3f} → {r["mincurv_max_k"]:.3f} '
            f'| {r["centre_lap_s"]:.2f} → {r["mincurv_lap_s"]:.2f} | {r["ms_delaunay"]:.1f} / '
            f'{r["ms_pairs"]:.1f} / {r["ms_min_curvature"]:.0f} |')
    ratio = np.array([r['ratio'] for r in rows])
    dev = np.array([r['delaunay_mean_dev_m'] for r in rows])
    k_ok = sum(r['mincurv_max_k'] < r['centre_max_k'] for r in rows)
    t_ok = sum(r['mincurv_lap_s'] < r['centre_lap_s'] for r in rows)
    gain = np.array([1 - r['mincurv_lap_s'] / r['centre_lap_s'] for r in rows])
    lp = res['local_plan_ms']
    lines += ['', '## Claims', '',
              f'- Delaunay gives {ratio.mean():.2f}x the waypoints of the cone-pair method '
              f'(range {ratio.min():.2f}-{ratio.max():.2f}); the paper says about 2x.',
              f'- Delaunay mean deviation from the centre line: at most {dev.max():.3f} m '
              f'(goal <= 0.10 m) on all {len(rows)} tracks.',
              f'- Minimum curvature lowers the max curvature on {k_ok} of {len(rows)} tracks and '
              f'the lap time on {t_ok} of {len(rows)} (by {100 * gain.mean():.1f} % on average, '
              f'{100 * gain.min():.1f}-{100 * gain.max():.1f} %), inside the track with the '
              'car\'s width and a 0.25 m margin.',
              f'- Online planning (FSDS_Training, cones in view): {lp["median"]:.1f} ms a call '
              f'of wall clock (95th percentile {lp["p95"]:.1f} ms, {lp["calls"]} calls); the '
              'global planners\' times in the table are CPU time per call (median of 5).', '',
              '![Delaunay](planning_delaunay.png) ![pairs](planning_pairs.png) '
              '![min-curvature](planning_min-curvature.png)']
    return '\n'.join(lines) + '\n'


def _score(spec: str, prm: ControlParams, laps: int = 2) -> dict:
    run = run_eval_control(spec, ControlOptions(controllers=(prm.controller,), laps=laps,
                                                params=prm))
    r = run.rows[0]
    return {'completed': r['completed'], 'cones_hit': r['cones_hit'],
            'off_course': r['off_course'], 'mean_abs_cte_m': r['mean_abs_cte_m'],
            'lap_s': r['lap_times_s'][-1] if r['lap_times_s'] else None}


def gain_search() -> dict:
    """Every grid point on the tuning tracks; the best completes with no cone and the least
    mean |CTE|, then it is checked on held-out tracks."""
    out: dict = {}
    base = ControlParams()
    for name, grid, field in (('stanley', STANLEY_GRID, 'stanley'),
                              ('pure-pursuit', PP_GRID, 'pure_pursuit')):
        cls = StanleyGains if name == 'stanley' else PurePursuitGains
        trials = []
        for values in itertools.product(*grid.values()):
            gains = cls(**dict(zip(grid, values)))
            prm = dataclasses.replace(base, controller=name, **{field: gains})
            scores = [_score(s, prm) for s in TUNE]
            ok = all(s['completed'] and s['cones_hit'] == 0 and s['off_course'] == 0
                     for s in scores)
            trials.append({'gains': dict(zip(grid, values)), 'ok': ok,
                           'mean_abs_cte_m': round(float(np.mean(
                               [s['mean_abs_cte_m'] for s in scores])), 4)})
            print(name, trials[-1], flush=True)
        best = min((t for t in trials if t['ok']), key=lambda t: t['mean_abs_cte_m'])
        prm = dataclasses.replace(base, controller=name, **{field: cls(**best['gains'])})
        held = {s: _score(s, prm) for s in HELD_OUT}
        out[name] = {'grid': grid, 'trials': trials, 'best': best, 'held_out': held}
    return out


def speed() -> dict:
    """Simulated seconds per second of wall clock and of this process's CPU time (what one
    core gives when the machine is shared), each controller on the map's path and with
    online planning; the simulator's own 200 Hz vehicle loop (sim/vehicle.py drive) in the
    same run as the baseline."""
    from fsai_tools.datasets.sim.track import load_track
    from fsai_tools.datasets.sim.vehicle import drive

    rows = []
    for spec in ('FSDS_Training', 'small_track'):
        cm = load_cone_map(spec)
        path = run_plan(cm).path
        w0, c0 = time.perf_counter(), time.process_time()
        traj = drive(load_track(spec), None, 3, 0)
        base_wall, base_cpu = time.perf_counter() - w0, time.process_time() - c0
        sim_base = (traj.t_ns[-1] - traj.t_ns[0]) / 1e9
        for name in ('stanley', 'pure-pursuit'):
            c0 = time.process_time()
            log = drive_loop(path, cm.start, 3, ControlParams(controller=name))
            cpu = time.process_time() - c0
            lp = LocalPlanner(cm.xy, cm.cls, seed=0)
            c0 = time.process_time()
            loc = drive_loop(None, cm.start, 1, ControlParams(controller=name), local=lp)
            cpu_loc = time.process_time() - c0
            sim = float(log.t[-1])
            rows.append({'map': spec, 'controller': name, 'sim_s': round(sim, 1),
                         'wall_s': round(log.wall_s, 3), 'cpu_s': round(cpu, 3),
                         'x_real_time_wall': round(sim / log.wall_s, 1),
                         'x_real_time_cpu': round(sim / cpu, 1),
                         'x_real_time_online_cpu': round(float(loc.t[-1]) / cpu_loc, 1),
                         'sim_vehicle_x_real_time_wall': round(sim_base / base_wall, 1),
                         'sim_vehicle_x_real_time_cpu': round(sim_base / base_cpu, 1)})
            print(rows[-1], flush=True)
    return rows


def control() -> dict:
    """Gain search, the events side by side, speed, robustness (at the package defaults,
    which the search is to confirm: it reports whether its best equals them)."""
    res: dict = {'gain_search': gain_search()}
    base = ControlParams()
    res['defaults_are_best'] = {
        'stanley': res['gain_search']['stanley']['best']['gains'] == vars(base.stanley),
        'pure-pursuit': (res['gain_search']['pure-pursuit']['best']['gains']
                         == vars(base.pure_pursuit))}
    print(res['defaults_are_best'], flush=True)
    events = []
    for spec, kw in (('FSDS_Training', {'laps': 3}), ('small_track', {'laps': 3}),
                     ('peanut', {'laps': 3}), ('skidpad', {}), ('acceleration', {}),
                     ('FSDS_Training', {'laps': 3, 'params': ControlParams(
                         vehicle=dataclasses.replace(ControlParams().vehicle,
                                                     model='dynamic'))})):
        run = run_eval_control(spec, ControlOptions(**kw))
        for r in run.rows:
            events.append({'map': spec, 'model': run.settings['vehicle']['model'], **r})
            print(events[-1], flush=True)
    res['events'] = events
    res['speed'] = speed()
    robust = []
    for seed in range(400, 412):
        cm = load_cone_map(f'random:{seed}')
        bnd = boundaries_of(cm)
        xy, cls = perceived_cones(cm, 0.1, 0.05, seed)
        for name in ('stanley', 'pure-pursuit'):
            lp = LocalPlanner(xy, cls, seed=seed)
            log = drive_loop(None, cm.start, 1, ControlParams(controller=name), local=lp)
            ins = log.plan_step_inside(bnd.inside)
            robust.append({'track': f'random:{seed}', 'controller': name,
                           'completed': log.completed, 'steps': len(ins),
                           'inside_share': round(float(ins.mean()), 4),
                           'failed_calls': log.plan_failures,
                           'cones_hit': cones_hit(log, cm, 1.53)})
            print(robust[-1], flush=True)
    res['robustness'] = robust
    return res


def control_markdown(res: dict) -> str:
    """reports/control.md."""
    gs = res['gain_search']
    lines = ['# Control', '',
             'Produced by `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/control.py --part '
             'control` (one core). Kinematic bicycle (ADS-DV wheelbase 1.53 m, ±21°, 60°/s, '
             '50 ms delay) unless the model says dynamic; default speed profile (6 m/s² '
             'lateral, 3 m/s² acceleration, 5 m/s² braking, 12 m/s); trackdrive lap 1 planned '
             'online from the cones in view, laps 2-3 on the Delaunay path of the true map.',
             '', '## Gain search', '',
             f'Grid on {", ".join(TUNE)} (2 laps each); the best completes with no cone hit '
             'and no off-course and has the least mean |CTE|; then checked on '
             f'{", ".join(HELD_OUT)}.', '']
    for name, g in gs.items():
        lines.append(f'**{name}** best {g["best"]["gains"]} (mean |CTE| '
                     f'{g["best"]["mean_abs_cte_m"]:.3f} m on the tuning tracks); held out: ' +
                     '; '.join(f'{s}: {"completed" if v["completed"] else "not completed"}, '
                               f'{v["cones_hit"]} cones, |CTE| {v["mean_abs_cte_m"]:.3f} m'
                               for s, v in g['held_out'].items()))
        lines.append('')
        lines.append('| gains | no cone, completed | mean abs CTE (m) |')
        lines.append('|---|---|---|')
        for t in g['trials']:
            lines.append(f'| {t["gains"]} | {"yes" if t["ok"] else "no"} | '
                         f'{t["mean_abs_cte_m"]:.3f} |')
        lines.append('')
    lines += [f'The package defaults equal the best of the search: {res["defaults_are_best"]}.',
              '', '## Stanley against Pure Pursuit', '',
              '| map | model | controller | completed | lap times (s) | mean abs CTE (m) | '
              'max abs CTE (m) | RMS heading (°) | cones | off course |',
              '|---|---|---|---|---|---|---|---|---|---|']
    for r in res['events']:
        lines.append(f'| {r["map"]} | {r["model"]} | {r["controller"]} | '
                     f'{"yes" if r["completed"] else "no"} | '
                     f'{", ".join(f"{t:.2f}" for t in r["lap_times_s"])} | '
                     f'{r["mean_abs_cte_m"]:.3f} | {r["max_abs_cte_m"]:.3f} | '
                     f'{r["rms_heading_err_deg"]:.2f} | {r["cones_hit"]} | {r["off_course"]} |')
    lines += ['', 'The paper: mean |CTE| 0.33 m (Stanley) and 0.27 m (Pure Pursuit) on FSDS.',
              '', '## Speed (one core)', '',
              'Simulated seconds per second of this process\'s CPU time (one core, whatever '
              'else the shared machine runs) and of wall clock; baseline in the same run: the '
              'simulator\'s own 200 Hz vehicle loop (`fsai_tools/datasets/sim/vehicle.py` '
              '`drive`, pure pursuit on its path, no delay or rate limit).', '',
              '| map | controller | simulated s | x real time (CPU) | x real time (wall) | '
              'online planning, x real time (CPU) | simulator loop, x real time (CPU / wall) |',
              '|---|---|---|---|---|---|---|']
    for r in res['speed']:
        lines.append(f'| {r["map"]} | {r["controller"]} | {r["sim_s"]} | '
                     f'{r["x_real_time_cpu"]:.0f} | {r["x_real_time_wall"]:.0f} | '
                     f'{r["x_real_time_online_cpu"]:.0f} | '
                     f'{r["sim_vehicle_x_real_time_cpu"]:.0f} / '
                     f'{r["sim_vehicle_x_real_time_wall"]:.0f} |')
    rb = res['robustness']
    share = np.array([r['inside_share'] for r in rb])
    lines += ['', 'Goal: at least 50x real time per controller on the map path.', '',
              '## Online planning, 10 % of the cones removed, 5 % with the wrong colour', '',
              f'One autocross lap planned online (5 Hz) on {len(rb) // 2} random tracks. Steps '
              f'with the followed path inside the track: mean {100 * share.mean():.2f} %, '
              f'worst {100 * share.min():.1f} %; {int((share >= 0.99).sum())} of {len(rb)} runs '
              'at 99 % or more (goal 99 %).', '',
              '| track | controller | completed | steps | inside (%) | failed calls | cones hit |',
              '|---|---|---|---|---|---|---|']
    for r in rb:
        lines.append(f'| {r["track"]} | {r["controller"]} | {"yes" if r["completed"] else "no"}'
                     f' | {r["steps"]} | {100 * r["inside_share"]:.1f} | {r["failed_calls"]} | '
                     f'{r["cones_hit"]} |')
    lines += ['', '![driven](control_driven.png) ![cte](control_cte.png)']
    return '\n'.join(lines) + '\n'


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--part', choices=['planning', 'control', 'speed', 'all'], default='all',
                    help='speed: rerun only the speed section of reports/control.*')
    args = ap.parse_args()
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    REPORTS.mkdir(exist_ok=True)
    if args.part in ('planning', 'all'):
        res = planning()
        (REPORTS / 'planning.json').write_text(json.dumps(res, indent=2, default=float))
        (REPORTS / 'planning.md').write_text(planning_markdown(res))
    if args.part == 'speed':
        res = json.loads((REPORTS / 'control.json').read_text())
        res['speed'] = speed()
        (REPORTS / 'control.json').write_text(json.dumps(res, indent=2, default=float))
        (REPORTS / 'control.md').write_text(control_markdown(res))
    if args.part in ('control', 'all'):
        res = control()
        (REPORTS / 'control.json').write_text(json.dumps(res, indent=2, default=float))
        (REPORTS / 'control.md').write_text(control_markdown(res))
        import shutil
        import tempfile

        from fsai_tools.evals.control import plot_control
        run = run_eval_control('FSDS_Training', ControlOptions(laps=2))
        with tempfile.TemporaryDirectory() as tmp:
            plot_control(run, Path(tmp))
            shutil.copy(Path(tmp) / 'driven.png', REPORTS / 'control_driven.png')
            shutil.copy(Path(tmp) / 'cte.png', REPORTS / 'control_cte.png')


if __name__ == '__main__':
    main()
