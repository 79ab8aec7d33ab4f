"""Planning on cone maps: Delaunay vs cone pairs vs minimum curvature, the independent
centre line, the skidpad layout, colour-blind fallback, the plan command and bad maps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fsai_tools.datasets.sim.track import load_track
from fsai_tools.evals.plan import load_cone_map, run_plan
from fsai_tools.pipelines.planning import PlanningError
from fsai_tools.pipelines.planning.boundaries import Boundaries
from fsai_tools.pipelines.planning.planner import PlanParams, plan_path
from fsai_tools.pipelines.planning.skidpad import skidpad_layout

LOOPS = ['small_track', 'FSDS_Training', 'peanut', 'random:11', 'random:2024']


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'fsai_tools.cli', *args], capture_output=True,
                          text=True, check=False)


@pytest.mark.parametrize('spec', LOOPS)
def test_delaunay_pairs_min_curvature(spec: str) -> None:
    cmap = load_cone_map(spec)
    res = {m: run_plan(cmap, PlanParams(method=m)).summary
           for m in ('delaunay', 'pairs', 'min-curvature')}
    d, p, mc = res['delaunay'], res['pairs'], res['min-curvature']
    assert d['closed'] and mc['closed']
    assert d['mean_centre_dev_m'] <= 0.10
    assert d['inside_track_share'] == 1.0 and mc['inside_track_share'] == 1.0
    assert 1.6 <= d['n_midpoints'] / p['n_midpoints'] <= 2.6     # the paper's "about 2x"
    assert mc['max_curvature_radpm'] < d['max_curvature_radpm']
    assert mc['lap_time_s'] < d['lap_time_s']
    assert abs(d['length_m'] - load_track(spec).length) < 0.03 * d['length_m']


def test_centre_line_is_the_generator_centre() -> None:
    """On a random track the cones sit +-1.75 m off the generator's centre: the measure
    puts that centre within a few cm of the equidistant line."""
    tr = load_track('random:77')
    xy, cls = tr.cones[['x', 'y']].to_numpy(float), tr.cones['cls'].to_numpy(object)
    bnd = Boundaries(xy[cls == 'blue'], xy[cls == 'yellow'])
    assert bnd.closed
    assert bnd.centre_deviation(tr.path).mean() < 0.05
    off = tr.path + np.array([0.0, 0.6])
    assert bnd.centre_deviation(off).mean() > 0.3
    assert bnd.inside(tr.path).all()


def test_colour_blind_fallback() -> None:
    tr = load_track('random:5')
    xy = tr.cones[['x', 'y']].to_numpy(float)
    cls = np.where(tr.cones['cls'].isin(['blue', 'yellow']), 'unknown',
                   tr.cones['cls']).astype(object)
    pl = plan_path(xy, cls, tr.start)
    bnd = Boundaries(xy[tr.cones['cls'] == 'blue'], xy[tr.cones['cls'] == 'yellow'])
    assert pl.path.closed and 'colour-blind' in pl.notes[0]
    assert bnd.centre_deviation(pl.path.xy).mean() < 0.15


def test_skidpad_layout() -> None:
    tr = load_track('skidpad')
    lay = skidpad_layout(tr.cones[['x', 'y']].to_numpy(float),
                         tr.cones['cls'].to_numpy(object), tr.start)
    assert abs(lay.radius - 9.125) < 0.3
    assert np.hypot(*lay.crossing) < 0.3
    assert lay.centre_right[0] > 0 > lay.centre_left[0]


def test_plan_command_writes_path(tmp_path: Path) -> None:
    out = tmp_path / 'plan'
    res = _run(['plan', 'small_track', '--out', str(out), '--method', 'min-curvature'])
    assert res.returncode == 0, res.stderr
    path = pd.read_csv(out / 'path.csv')
    assert list(path.columns) == ['s_m', 'x_m', 'y_m', 'heading_rad', 'curvature_radpm',
                                  'speed_mps']
    assert np.hypot(path['x_m'][0] - path['x_m'].iloc[-1],
                    path['y_m'][0] - path['y_m'].iloc[-1]) > 0.05   # first point not repeated
    assert path['speed_mps'].max() <= 12.0 + 1e-9
    lat = path['speed_mps'] ** 2 * path['curvature_radpm'].abs()
    assert lat.max() <= 6.0 + 1e-2        # path.csv is rounded to 1e-5
    js = json.loads((out / 'plan.json').read_text())
    for key in ('method', 'n_midpoints', 'length_m', 'max_curvature_radpm',
                'mean_centre_dev_m', 'max_centre_dev_m'):
        assert key in js
    assert (out / 'plan.png').stat().st_size > 10_000
    again = _run(['plan', 'small_track', '--out', str(out)])
    assert again.returncode == 1 and '--force' in again.stderr


def _bad_maps(tmp: Path) -> dict[str, Path]:
    tr = load_track('small_track').cones
    one = tmp / 'blue_only.csv'
    pd.DataFrame({'tag': 'blue', 'x': tr['x'], 'y': tr['y']}).to_csv(one, index=False)
    empty = tmp / 'no_cones.csv'
    empty.write_text('tag,x,y,direction,x_variance,y_variance,xy_covariance\n'
                     'car_start,0,0,0,0,0,0\n')
    binary = tmp / 'junk.csv'
    binary.write_bytes(bytes(range(256)) * 20)
    return {'one colour': one, 'no cones': empty, 'binary': binary}


def test_bad_maps_one_line(tmp_path: Path) -> None:
    for why, path in _bad_maps(tmp_path).items():
        res = _run(['plan', str(path), '--out', str(tmp_path / 'o')])
        assert res.returncode == 1, why
        assert 'Traceback' not in res.stderr and str(path) in res.stderr, (why, res.stderr)
        assert len(res.stderr.strip().splitlines()) == 1, why
        assert not (tmp_path / 'o').exists()
    with pytest.raises(PlanningError, match='both sides'):
        plan_path(np.array([[0, 1], [1, 1], [2, 1.0]]), np.array(['blue'] * 3), (0, 0, 0))
