"""``fsai eval-control``: drive an event closed-loop with each controller on a path
planned from the truth or a SLAM map, and judge cones hit and off-course against the
true cones."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from fsai_tools.cones import LARGE_SIZE, SMALL_SIZE
from fsai_tools.evals.plan import ConeMap, boundaries_of, load_cone_map, run_plan
from fsai_tools.outputs import check_output, write_atomic
from fsai_tools.pipelines.control import ControlError
from fsai_tools.pipelines.control.closed_loop import (
    ControlParams,
    DriveLog,
    drive_acceleration,
    drive_loop,
    drive_skidpad,
)
from fsai_tools.pipelines.control.vehicle import OVERHANG, TRACK, WIDTH
from fsai_tools.pipelines.planning import PlanningError
from fsai_tools.pipelines.planning.local import LocalPlanner, SensorModel, local_plan_params
from fsai_tools.pipelines.planning.planner import PlanParams
from fsai_tools.pipelines.planning.skidpad import skidpad_layout

ROW_FIELDS = ('controller', 'event', 'completed', 'lap_times_s', 'mean_abs_cte_m',
              'max_abs_cte_m', 'rms_heading_err_deg', 'cones_hit', 'off_course', 'penalty_s')


@dataclass
class ControlOptions:
    """What ``fsai eval-control`` was asked."""

    controllers: tuple[str, ...] = ('stanley', 'pure-pursuit')
    event: str | None = None               # default from the map: skidpad, acceleration, trackdrive
    laps: int | None = None                # trackdrive 10, autocross 1
    plan_from: str = 'truth'
    method: str = 'delaunay'
    local: bool = False                    # every lap planned online
    sensor: SensorModel = field(default_factory=SensorModel)
    remove_share: float = 0.0              # of the cones the car can see
    wrong_colour_share: float = 0.0
    cone_penalty_s: float = 2.0
    off_course_penalty_s: float = 10.0
    seed: int = 0
    params: ControlParams = field(default_factory=ControlParams)


@dataclass
class ControlRun:
    """Rows, logs and settings of one eval-control run."""

    truth: ConeMap
    rows: list[dict]
    logs: dict[str, DriveLog]
    settings: dict
    path_xy: np.ndarray | None
    local_stats: dict[str, dict] = field(default_factory=dict)


def perceived_cones(truth: ConeMap, remove: float, wrong: float, seed: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The cones the car can perceive: a seeded share removed, another share of blue and
    yellow cones given the other colour."""
    rng = np.random.default_rng(seed)
    xy, cls = truth.xy.copy(), truth.cls.copy()
    keep = rng.random(len(xy)) >= remove
    flip = (rng.random(len(xy)) < wrong) & np.isin(cls, ('blue', 'yellow'))
    cls[flip] = np.where(cls[flip] == 'blue', 'yellow', 'blue')
    return xy[keep], cls[keep]


def cones_hit(log: DriveLog, truth: ConeMap, wheelbase: float) -> int:
    """True cones inside the car's footprint (plus the cone's base) at any step."""
    if len(log.t) == 0:
        return 0
    half = wheelbase / 2
    cx = log.x + half * np.cos(log.yaw)
    cy = log.y + half * np.sin(log.yaw)
    tree = cKDTree(np.stack([cx, cy], axis=1))
    hx = wheelbase / 2 + OVERHANG
    hit = 0
    for (px, py), c in zip(truth.xy, truth.cls):
        r = (LARGE_SIZE if c == 'large_orange' else SMALL_SIZE)[0] / 2
        idx = tree.query_ball_point((px, py), math.hypot(hx, WIDTH / 2) + r)
        if not idx:
            continue
        idx = np.array(idx)
        dx, dy = px - cx[idx], py - cy[idx]
        c_, s_ = np.cos(log.yaw[idx]), np.sin(log.yaw[idx])
        lx, ly = c_ * dx + s_ * dy, -s_ * dx + c_ * dy
        if np.any((np.abs(lx) <= hx + r) & (np.abs(ly) <= WIDTH / 2 + r)):
            hit += 1
    return hit


def off_course_episodes(log: DriveLog, on_track: object, wheelbase: float) -> int:
    """Times the car went off course: all four wheels off the track."""
    if len(log.t) == 0:
        return 0
    c, s = np.cos(log.yaw), np.sin(log.yaw)
    wheels = []
    for ax in (0.0, wheelbase):
        for side in (-TRACK / 2, TRACK / 2):
            wheels.append(np.stack([log.x + ax * c - side * s, log.y + ax * s + side * c], 1))
    inside = np.stack([on_track(w) for w in wheels], axis=1)   # type: ignore[operator]
    off = ~inside.any(axis=1)
    return int(np.sum(off[1:] & ~off[:-1]) + off[0])


def _row(name: str, event: str, log: DriveLog, hit: int, off: int,
         opts: ControlOptions) -> dict:
    cte = np.abs(log.cte)
    return {'controller': name, 'event': event, 'completed': bool(log.completed),
            'lap_times_s': [round(float(t), 3) for t in log.lap_times],
            'mean_abs_cte_m': round(float(cte.mean()), 4) if len(cte) else None,
            'max_abs_cte_m': round(float(cte.max()), 4) if len(cte) else None,
            'rms_heading_err_deg': round(math.degrees(float(np.sqrt(np.mean(
                log.heading_err ** 2)))), 3) if len(cte) else None,
            'cones_hit': hit, 'off_course': off,
            'penalty_s': round(hit * opts.cone_penalty_s + off * opts.off_course_penalty_s, 3)}


def _default_event(kind: str) -> str:
    return {'skidpad': 'skidpad', 'acceleration': 'acceleration'}.get(kind, 'trackdrive')


def run_eval_control(map_spec: str, opts: ControlOptions) -> ControlRun:
    """Drive the event with every controller; one row each."""
    truth = load_cone_map(map_spec)
    plan_src = (truth if opts.plan_from == 'truth'  # read first: refused before any driving
                else load_cone_map(opts.plan_from, start=truth.start))
    event = opts.event or _default_event(truth.kind)
    if (event == 'skidpad') != (truth.kind == 'skidpad'):
        msg = (f'--event {event}: {map_spec} is a {truth.kind} map; use --event '
               f'{_default_event(truth.kind)}')
        raise ControlError(msg)
    laps = opts.laps or (10 if event == 'trackdrive' else 1)
    prm_plan = PlanParams(method=opts.method, limits=opts.params.limits)
    local_prm = local_plan_params(opts.params.limits)
    settings = {'map': str(map_spec), 'event': event, 'laps': laps,
                'plan_from': opts.plan_from, 'method': opts.method, 'local': opts.local,
                'sensor': vars(opts.sensor), 'remove_share': opts.remove_share,
                'wrong_colour_share': opts.wrong_colour_share, 'seed': opts.seed,
                'dt_s': opts.params.dt, 'replan_dt_s': opts.params.replan_dt,
                'limits': vars(opts.params.limits), 'vehicle': vars(opts.params.vehicle),
                'stanley': vars(opts.params.stanley),
                'pure_pursuit': vars(opts.params.pure_pursuit), 'pid': vars(opts.params.pid),
                'cone_penalty_s': opts.cone_penalty_s,
                'off_course_penalty_s': opts.off_course_penalty_s}
    path_xy = None
    if event == 'skidpad':
        src = plan_src
        try:
            layout = skidpad_layout(src.xy, src.cls, truth.start)
            true_layout = skidpad_layout(truth.xy, truth.cls, truth.start)
        except PlanningError as err:
            msg = f'{src.source}: {err}'
            raise PlanningError(msg) from None
        on_track = true_layout.on_track
    else:
        bnd = boundaries_of(truth)
        if bnd is None:
            msg = f'{map_spec}: the true map needs blue and yellow boundaries to judge driving'
            raise ControlError(msg)
        on_track = bnd.inside
        glob = None
        if event in ('trackdrive',) and not opts.local:
            src = plan_src
            plan = run_plan(src, prm_plan, truth)
            if not plan.path.closed:
                msg = (f'{src.source}: the planned path does not close a loop '
                       f'({plan.summary["length_m"]:.0f} m); the map breaks the track')
                raise PlanningError(msg)
            glob = plan.path
            path_xy = glob.xy
            settings['plan'] = plan.summary
    rows, logs, local_stats = [], {}, {}
    seen_xy, seen_cls = perceived_cones(truth, opts.remove_share, opts.wrong_colour_share,
                                        opts.seed)
    for name in opts.controllers:
        prm = ControlParams(**{**vars(opts.params), 'controller': name})
        planner = LocalPlanner(seen_xy, seen_cls, opts.sensor, local_prm, seed=opts.seed)
        if event == 'skidpad':
            log, _ = drive_skidpad(layout, prm)
        elif event == 'acceleration':
            log = drive_acceleration(planner, truth.start, prm)
        else:
            local_laps = laps if (opts.local or event == 'autocross') else 1
            log = drive_loop(glob, truth.start, laps, prm, local=planner,
                             local_laps=local_laps)
        logs[name] = log
        hit = cones_hit(log, truth, prm.vehicle.wheelbase)
        off = off_course_episodes(log, on_track, prm.vehicle.wheelbase)
        rows.append(_row(name, event, log, hit, off, opts))
        if log.plans:
            inside = log.plan_step_inside(on_track)
            local_stats[name] = {
                'calls': len(log.plan_wall_s), 'failures': log.plan_failures,
                'inside_share': round(float(np.mean(inside)), 4),
                'ms_per_call': round(1000 * float(np.mean(log.plan_wall_s)), 3)}
        local_stats.setdefault(name, {})['x_real_time'] = round(
            float(log.t[-1] / max(log.wall_s, 1e-9)) if len(log.t) else 0.0, 1)
        local_stats[name]['reason'] = log.reason
    return ControlRun(truth, rows, logs, settings, path_xy, local_stats)


def control_markdown(run: ControlRun) -> str:
    """control.md: the rows side by side, in the paper's style."""
    s = run.settings
    lines = ['# Control', '',
             f'Map `{s["map"]}`, event {s["event"]}, {s["laps"]} lap(s); path planned from '
             f'{s["plan_from"]} ({s["method"]}); '
             + ('every lap planned online from the cones in view.' if s['local'] else
                ('lap 1 planned online from the cones in view, then the map.'
                 if s['event'] == 'trackdrive' else '')),
             f'Speed profile: lateral {s["limits"]["a_lat"]} m/s², acceleration '
             f'{s["limits"]["a_acc"]} m/s², braking {s["limits"]["a_brake"]} m/s², top '
             f'{s["limits"]["v_max"]} m/s. Vehicle: {s["vehicle"]["model"]} bicycle, '
             f'steering ±{math.degrees(s["vehicle"]["max_steer"]):.0f}° at '
             f'{math.degrees(s["vehicle"]["steer_rate"]):.0f}°/s, delay '
             f'{1000 * s["vehicle"]["delay"]:.0f} ms.', '',
             '| Controller | event | completed | lap times (s) | mean abs CTE (m) | '
             'max abs CTE (m) | RMS heading error (°) | cones hit | off course | penalty (s) |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in run.rows:
        laps = ', '.join(f'{t:.2f}' for t in r['lap_times_s']) or '–'
        num = [('–' if r[k] is None else f'{r[k]:.{d}f}') for k, d in
               (('mean_abs_cte_m', 3), ('max_abs_cte_m', 3), ('rms_heading_err_deg', 2))]
        lines.append(f'| {r["controller"]} | {r["event"]} | {"yes" if r["completed"] else "no"}'
                     f' | {laps} | {" | ".join(num)} | {r["cones_hit"]} | {r["off_course"]} | '
                     f'{r["penalty_s"]:.0f} |')
    lines += ['', f'Stanley: k = {s["stanley"]["k"]}, softening k_s = {s["stanley"]["k_soft"]} '
              f'm/s, on the front axle. Pure Pursuit: look-ahead {s["pure_pursuit"]["k"]} s '
              f'x v + {s["pure_pursuit"]["l_fc"]} m. CTE is measured at the middle of the '
              'wheelbase against the path being followed. Penalties: '
              f'{s["cone_penalty_s"]:g} s a cone, {s["off_course_penalty_s"]:g} s an '
              'off-course (all four wheels off the track). The paper: mean |CTE| 0.33 m '
              '(Stanley) and 0.27 m (Pure Pursuit) on FSDS.']
    for name, st in run.local_stats.items():
        if 'calls' in st:
            lines.append(f'- {name}: {st["calls"]} local plans ({st["failures"]} failed, '
                         f'previous kept), {100 * st["inside_share"]:.1f} % inside the track, '
                         f'{st["ms_per_call"]:.1f} ms a plan; {st["x_real_time"]:.0f}x real time')
        else:
            lines.append(f'- {name}: {st["x_real_time"]:.0f}x real time')
    return '\n'.join(lines) + '\n'


def plot_control(run: ControlRun, out: Path) -> None:
    """driven.png (the driven line over the cones, coloured by |CTE|) and cte.png."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    colours = {'blue': 'tab:blue', 'yellow': 'gold', 'orange': 'tab:orange',
               'large_orange': 'darkorange', 'unknown': 'grey'}
    names = list(run.logs)
    vmax = max(float(np.abs(lg.cte).max()) for lg in run.logs.values() if len(lg.t)) or 1.0
    fig, axes = plt.subplots(1, len(names), figsize=(6.5 * len(names), 6), squeeze=False)
    for ax, name in zip(axes[0], names):
        lg = run.logs[name]
        for c, g in run.truth.cones.groupby('cls'):
            ax.scatter(g['x'], g['y'], s=8, color=colours.get(str(c), 'k'), zorder=3)
        if run.path_xy is not None:
            ax.plot(run.path_xy[:, 0], run.path_xy[:, 1], color='0.7', lw=0.8, zorder=1)
        sc = ax.scatter(lg.x, lg.y, c=np.abs(lg.cte), s=1.5, cmap='magma_r', vmin=0,
                        vmax=vmax, zorder=2)
        ax.set_aspect('equal')
        ax.set_title(f'{name}: mean |CTE| {np.abs(lg.cte).mean():.3f} m')
        fig.colorbar(sc, ax=ax, shrink=0.7, label='|CTE| (m)')
    fig.tight_layout()
    fig.savefig(out / 'driven.png', dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for name in names:
        lg = run.logs[name]
        dist = np.concatenate([[0], np.cumsum(np.hypot(np.diff(lg.x), np.diff(lg.y)))])
        ax.plot(dist, lg.cte, lw=0.7, label=name)
    ax.set_xlabel('distance driven (m)')
    ax.set_ylabel('cross-track error (m), + left')
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / 'cte.png', dpi=100)
    plt.close(fig)


def check_control_out(out: Path, force: bool, inputs: Iterable[Path | str | None] = ()) -> None:
    """Refuse the run folder before any driving (exists without --force, overlaps an input)."""
    check_output(Path(out), force, inputs, 'dir', ControlError)


def control_result(run: ControlRun) -> dict:
    """The run as ``--json`` writes it: the rows and the settings (with per-run stats)."""
    return {'rows': run.rows, 'settings': {**run.settings, 'runs': run.local_stats}}


def write_control(run: ControlRun, out: Path, force: bool,
                  inputs: Iterable[Path | str | None] = ()) -> Path:
    """control.json, control.md, settings.json, driven.csv, driven.png, cte.png."""
    def build(tmp: Path) -> None:
        (tmp / 'control.json').write_text(json.dumps({'rows': run.rows}, indent=2))
        (tmp / 'settings.json').write_text(json.dumps(
            {**run.settings, 'runs': run.local_stats}, indent=2, default=float))
        (tmp / 'control.md').write_text(control_markdown(run))
        frames = [pd.DataFrame({'controller': n, 't_s': lg.t, 'x_m': lg.x, 'y_m': lg.y,
                                'yaw_rad': lg.yaw, 'v_mps': lg.v, 'steer_rad': lg.steer,
                                'cte_m': lg.cte, 'local_plan': lg.local})
                  for n, lg in run.logs.items()]
        pd.concat(frames).round(5).to_csv(tmp / 'driven.csv', index=False)
        plot_control(run, tmp)

    return write_atomic(Path(out), force, build, ControlError, inputs)


def demo_drive(dataset: Path, slam_dir: Path, slam_rows: list[dict], out: Path,
               laps: int = 2) -> list[str]:
    """``fsai demo``'s planning and control: plan and drive on the true map and on the
    best SLAM variant's map (fewest duplicate landmarks, then least map RMSE: duplicates
    break a track's boundaries), judged on the true cones; writes
    ``out/{truth,VARIANT}/`` (plan and control runs) and returns the lines to print."""
    from fsai_tools.evals.plan import write_plan

    maps = [r for r in slam_rows if (slam_dir / f'{r["variant"]}_map.csv').is_file()
            and np.isfinite(r.get('map_rmse_m', np.nan))]
    sources = [('truth', 'truth')]
    if maps:
        best = min(maps, key=lambda r: (r.get('n_duplicates', 0), r['map_rmse_m']))['variant']
        sources.append((best, str(slam_dir / f'{best}_map.csv')))
    truth = load_cone_map(dataset)
    lines = ['| map planned on | n midpoints | centre dev. mean / max (m) | planned lap (s) | '
             'controller | completed | lap 2 (s) | mean abs CTE (m) | cones hit |',
             '|---|---|---|---|---|---|---|---|---|']
    for name, src in sources:
        cmap = truth if src == 'truth' else load_cone_map(src, start=truth.start)
        try:
            plan = run_plan(cmap, PlanParams(), truth)
            write_plan(plan, out / name / 'plan', force=True)
            run = run_eval_control(str(dataset), ControlOptions(laps=laps, plan_from=src))
        except (PlanningError, ControlError) as err:
            why = str(err).replace(str(slam_dir), 'slam')   # not the demo's temporary folder
            lines.append(f'| {name} | – | – | – | – | no: {why} | – | – | – |')
            continue
        write_control(run, out / name / 'control', force=True)
        s = plan.summary
        for r in run.rows:
            lap2 = f'{r["lap_times_s"][1]:.2f}' if len(r['lap_times_s']) > 1 else '–'
            lines.append(f'| {name} | {s["n_midpoints"]} | {s["mean_centre_dev_m"]:.3f} / '
                         f'{s["max_centre_dev_m"]:.3f} | {s["lap_time_s"]:.2f} | '
                         f'{r["controller"]} | {"yes" if r["completed"] else "no"} | {lap2} | '
                         f'{r["mean_abs_cte_m"]:.3f} | {r["cones_hit"]} |')
    (out / 'drive.md').write_text('# Planning and control on the true and the SLAM map\n\n'
                                  + '\n'.join(lines) + '\n')
    return lines
