"""``fsai plan``: load a cone map (dataset, track CSV, SLAM map, bundled or random
track), plan a path on it, score it against the map's own boundaries, write the run."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import ODOM_KINDS, read_json, read_table
from fsai_tools.datasets.mapcsv import MapError, read_map
from fsai_tools.outputs import check_output, write_atomic
from fsai_tools.pipelines.planning import PlanningError
from fsai_tools.pipelines.planning.boundaries import Boundaries
from fsai_tools.pipelines.planning.path import PlannedPath, SpeedLimits, polyline_path
from fsai_tools.pipelines.planning.planner import Plan, PlanParams, plan_path
from fsai_tools.pipelines.planning.skidpad import skidpad_layout


@dataclass
class ConeMap:
    """A cone map and where the car starts on it."""

    name: str
    source: str
    cones: pd.DataFrame                    # cls, x, y
    start: tuple[float, float, float]
    kind: str                              # 'loop', 'skidpad' or 'acceleration'

    @property
    def xy(self) -> np.ndarray:
        """Cone positions (N, 2)."""
        return self.cones[['x', 'y']].to_numpy(float)

    @property
    def cls(self) -> np.ndarray:
        """Cone classes (N,)."""
        return self.cones['cls'].to_numpy(object)


def _kind_of(name: str) -> str:
    low = name.lower()
    return 'skidpad' if 'skidpad' in low else ('acceleration' if 'accel' in low else 'loop')


def _heading_from_cones(cones: pd.DataFrame, xy0: np.ndarray) -> float:
    """Heading at a point with the nearest blue cone on the left, nearest yellow right."""
    pts = {c: cones.loc[cones['cls'] == c, ['x', 'y']].to_numpy(float)
           for c in ('blue', 'yellow')}
    if not len(pts['blue']) or not len(pts['yellow']):
        return 0.0
    b = pts['blue'][np.argmin(np.hypot(*(pts['blue'] - xy0).T))]
    y = pts['yellow'][np.argmin(np.hypot(*(pts['yellow'] - xy0).T))]
    d = b - y
    return math.atan2(-d[0], d[1])


def _start_of(cones: pd.DataFrame) -> tuple[float, float, float]:
    starts = cones.attrs.get('car_start') or []
    if starts:
        x, y, yaw = starts[0]
        return float(x), float(y), float(yaw)
    big = cones.loc[cones['cls'] == 'large_orange', ['x', 'y']].to_numpy(float)
    xy0 = big.mean(axis=0) if len(big) else cones[['x', 'y']].to_numpy(float)[0]
    return float(xy0[0]), float(xy0[1]), _heading_from_cones(cones, xy0)


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return read_map(path)
    except UnicodeDecodeError:
        msg = f'{path}: not a text CSV (binary data); give an EUFS/FSDS track or a SLAM map CSV'
        raise MapError(msg) from None


def load_cone_map(spec: str | Path, start: tuple[float, float, float] | None = None) -> ConeMap:
    """A dataset folder (its true map, the car's first true pose), an EUFS/FSDS CSV or a
    SLAM run's map CSV, a bundled track name or ``random:SEED``."""
    from fsai_tools.datasets.sim.track import BUNDLED, TrackError, load_track

    spec_s = str(spec)
    path = Path(spec_s)
    if spec_s.startswith('random:') or (spec_s in BUNDLED and not path.exists()):
        try:
            tr = load_track(spec_s)
        except TrackError as err:
            raise MapError(str(err)) from None
        return ConeMap(tr.name, spec_s, tr.cones[['cls', 'x', 'y']].copy(), start or tr.start,
                       tr.kind)
    if path.is_dir():
        mp = path / 'map.csv'
        if not (path / 'dataset.json').is_file():
            msg = f'{path}: not a dataset (no dataset.json) nor a map CSV'
            raise MapError(msg)
        if not mp.is_file():
            msg = f'{path}: the dataset has no true map (map.csv); ingest it with --map CSV'
            raise MapError(msg)
        cones = _read_csv(mp)
        meta = read_json(path / 'dataset.json', 'ingest the recording again')
        if not isinstance(meta, dict):
            msg = f'{path / "dataset.json"}: not a dataset description (a JSON object expected)'
            raise MapError(msg)
        sources = meta.get('sources')
        name = (' '.join(str(s) for s in sources) if isinstance(sources, list) else '') or path.name
        if start is None:
            start = _dataset_start(path) or _start_of(cones)
    elif path.is_file():
        cones = _read_csv(path)
        name = path.stem
    else:
        msg = (f'{spec_s}: no such dataset, map CSV, bundled track '
               f'({", ".join(BUNDLED)}) or random:SEED')
        raise MapError(msg)
    if 'lat' in cones:
        msg = f'{path}: a latitude/longitude map; give x, y in metres'
        raise MapError(msg)
    if cones.empty:
        msg = f'{path}: the map has no cones'
        raise MapError(msg)
    cones = cones.reset_index(drop=True)
    st = start or _start_of(cones)
    return ConeMap(path.stem if path.is_file() else path.name, spec_s,
                   cones[['cls', 'x', 'y']].copy(), st, _kind_of(name))


def _dataset_start(root: Path) -> tuple[float, float, float] | None:
    od = root / 'odometry.parquet'
    if not od.is_file():
        return None
    o = read_table(od, ODOM_KINDS, 'ingest the recording again')
    o = o[o['source'] == 'truth'].sort_values('t_ns')
    if o.empty:
        return None
    r = o.iloc[0]
    return float(r['x']), float(r['y']), float(r['yaw'])


@dataclass
class PlanRun:
    """What ``fsai plan`` computed."""

    cmap: ConeMap
    plan: Plan | None
    path: PlannedPath
    summary: dict = field(default_factory=dict)


def boundaries_of(cmap: ConeMap) -> Boundaries | None:
    """The map's blue/yellow boundaries, when it has at least 3 cones of each."""
    cls = cmap.cls
    if (cls == 'blue').sum() < 3 or (cls == 'yellow').sum() < 3:
        return None
    return Boundaries(cmap.xy[cls == 'blue'], cmap.xy[cls == 'yellow'])


def run_plan(cmap: ConeMap, params: PlanParams | None = None,
             truth: ConeMap | None = None) -> PlanRun:
    """Plan on the map (the skidpad's event path on a skidpad) and score the path against
    the boundaries of ``truth`` (default: the map's own)."""
    prm = params or PlanParams()
    try:
        if cmap.kind == 'skidpad':
            lay = skidpad_layout(cmap.xy, cmap.cls, cmap.start)
            path = polyline_path(lay.event_path(laps=1, step=prm.step), False, prm.limits,
                                 v_start=0.0, v_end=0.0)
            plan = None
            method = 'skidpad'
        else:
            plan = plan_path(cmap.xy, cmap.cls, cmap.start, prm)
            path, method = plan.path, prm.method
    except PlanningError as err:
        msg = f'{cmap.source}: {err}'
        raise PlanningError(msg) from None
    summary: dict = {'map': cmap.source, 'kind': cmap.kind, 'method': method,
                     'n_midpoints': plan.n_midpoints if plan else 0,
                     'n_candidate_midpoints': len(plan.midpoints) if plan else 0,
                     'closed': path.closed, 'length_m': round(path.length, 3),
                     'max_curvature_radpm': round(float(np.abs(path.curvature).max()), 4),
                     'lap_time_s': round(path.lap_time(), 3),
                     'start': [round(v, 4) for v in cmap.start],
                     'limits': dict(vars(prm.limits))}
    bnd = boundaries_of(truth or cmap) if cmap.kind != 'skidpad' else None
    if bnd is not None:
        summary['scored_against'] = (truth or cmap).source
        dev = bnd.centre_deviation(path.xy)
        summary['mean_centre_dev_m'] = round(float(dev.mean()), 4)
        summary['max_centre_dev_m'] = round(float(dev.max()), 4)
        summary['inside_track_share'] = round(float(bnd.inside(path.xy).mean()), 4)
    summary['notes'] = plan.notes if plan else []
    return PlanRun(cmap, plan, path, summary)


def path_frame(path: PlannedPath) -> pd.DataFrame:
    """path.csv's columns."""
    return pd.DataFrame({'s_m': path.s, 'x_m': path.xy[:, 0], 'y_m': path.xy[:, 1],
                         'heading_rad': path.heading, 'curvature_radpm': path.curvature,
                         'speed_mps': path.speed}).round(5)


def plot_plan(run: PlanRun, out: Path) -> None:
    """Cones, triangulation (grey), kept midpoints and the path coloured by speed."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    colours = {'blue': 'tab:blue', 'yellow': 'gold', 'orange': 'tab:orange',
               'large_orange': 'darkorange', 'unknown': 'grey'}
    fig, ax = plt.subplots(figsize=(8, 7))
    pl = run.plan
    if pl is not None and len(pl.edges):
        seg = pl.xy[pl.edges]
        for a, b in seg:
            ax.plot([a[0], b[0]], [a[1], b[1]], color='0.85', lw=0.5, zorder=1)
    for c, g in run.cmap.cones.groupby('cls'):
        ax.scatter(g['x'], g['y'], s=12, color=colours.get(str(c), 'k'), zorder=3,
                   edgecolors='k', linewidths=0.3, label=f'{c} ({len(g)})')
    if pl is not None and pl.n_midpoints:
        m = pl.midpoints.xy[pl.order]
        ax.scatter(m[:, 0], m[:, 1], s=5, color='k', zorder=4,
                   label=f'midpoints ({pl.n_midpoints})')
    sc = ax.scatter(run.path.xy[:, 0], run.path.xy[:, 1], c=run.path.speed, s=3,
                    cmap='viridis', zorder=2)
    fig.colorbar(sc, ax=ax, label='speed (m/s)', shrink=0.7)
    ax.plot(*run.cmap.start[:2], marker=(3, 0, math.degrees(run.cmap.start[2]) - 90),
            ms=12, color='red', zorder=5, label='start')
    s = run.summary
    ax.set_title(f'{run.cmap.name}: {s["method"]}, {s["length_m"]:.0f} m, '
                 f'lap {s["lap_time_s"]:.1f} s, max k {s["max_curvature_radpm"]:.3f} rad/m')
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.legend(loc='best', fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def check_plan_out(out: Path, force: bool, inputs: Iterable[Path | str | None] = ()) -> None:
    """Refuse the run folder before any work (exists without --force, overlaps an input)."""
    check_output(Path(out), force, inputs, 'dir', PlanningError)


def write_plan(run: PlanRun, out: Path, force: bool,
               inputs: Iterable[Path | str | None] = ()) -> Path:
    """path.csv, plan.json and plan.png, written atomically (never onto an input)."""
    def build(tmp: Path) -> None:
        path_frame(run.path).to_csv(tmp / 'path.csv', index=False)
        (tmp / 'plan.json').write_text(json.dumps(run.summary, indent=2, default=float))
        plot_plan(run, tmp / 'plan.png')

    return write_atomic(Path(out), force, build, PlanningError, inputs)


def plan_lines(run: PlanRun) -> list[str]:
    """The summary ``fsai plan`` prints."""
    s = run.summary
    lines = [f'{s["map"]}: {s["method"]} path, {"closed loop" if s["closed"] else "open"}, '
             f'{s["length_m"]:.1f} m, {s["n_midpoints"]} midpoints, max curvature '
             f'{s["max_curvature_radpm"]:.3f} rad/m, lap {s["lap_time_s"]:.2f} s at '
             f'a_lat {s["limits"]["a_lat"]} m/s2']
    if 'mean_centre_dev_m' in s:
        lines.append(f'  deviation from the centre line of {s["scored_against"]}: mean '
                     f'{s["mean_centre_dev_m"]:.3f} m, max {s["max_centre_dev_m"]:.3f} m; '
                     f'inside the track {100 * s["inside_track_share"]:.1f} % of points')
    lines += [f'  note: {n}' for n in s['notes']]
    return lines


def default_params(method: str, limits: SpeedLimits | None = None) -> PlanParams:
    """Planning parameters for a method with the given speed limits."""
    return PlanParams(method=method, limits=limits or SpeedLimits())
