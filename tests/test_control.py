"""Closed-loop control: the vehicle's actuator limits, Stanley and Pure Pursuit on the
bundled tracks at the default speed profile, the skidpad state machine, online planning
with missing and wrongly coloured cones, and the eval-control command."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fsai_tools.evals.control import ROW_FIELDS, ControlOptions, run_eval_control
from fsai_tools.evals.plan import load_cone_map
from fsai_tools.pipelines.control.skidpad import SkidpadMachine
from fsai_tools.pipelines.control.vehicle import Vehicle, VehicleParams
from fsai_tools.pipelines.planning.skidpad import skidpad_layout


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'fsai_tools.cli', *args], capture_output=True,
                          text=True, check=False)


def test_steering_delay_and_rate_limit() -> None:
    car = Vehicle((0.0, 0.0, 0.0), VehicleParams(), dt=0.01, v0=5.0)
    angles = []
    for _ in range(60):
        car.step(math.radians(30), 0.0)
        angles.append(car.steer)
    angles = np.degrees(angles)
    assert np.all(angles[:5] == 0)                      # 50 ms of delay
    assert np.allclose(np.diff(angles[5:25]), 0.6)      # 60 deg/s at 100 Hz
    assert angles[-1] == pytest.approx(21.0)            # the ADS-DV's limit


def test_dynamic_bicycle_close_to_kinematic_at_low_lateral_acceleration() -> None:
    radii = {}
    for model in ('kinematic', 'dynamic'):
        car = Vehicle((0.0, 0.0, 0.0), VehicleParams(model=model, delay=0.0), dt=0.01, v0=5.0)
        for _ in range(600):
            car.step(math.radians(3.0), 0.0)
        radii[model] = car.v / car.r
    assert radii['kinematic'] == pytest.approx(1.53 / math.tan(math.radians(3.0)), rel=1e-3)
    assert radii['dynamic'] == pytest.approx(radii['kinematic'], rel=0.15)


@pytest.mark.parametrize('spec', ['small_track', 'FSDS_Training', 'peanut'])
def test_trackdrive_both_controllers_zero_cones(spec: str) -> None:
    run = run_eval_control(spec, ControlOptions(laps=2))
    assert [r['controller'] for r in run.rows] == ['stanley', 'pure-pursuit']
    for r in run.rows:
        assert r['completed'] and r['cones_hit'] == 0 and r['off_course'] == 0, r
        assert len(r['lap_times_s']) == 2
        assert r['mean_abs_cte_m'] < 0.3
    plan_lap = run.settings['plan']['lap_time_s']
    for r in run.rows:                  # lap 2 on the map, at the default profile
        assert r['lap_times_s'][1] == pytest.approx(plan_lap, rel=0.05)
    assert run.settings['limits'] == {'a_lat': 6.0, 'a_acc': 3.0, 'a_brake': 5.0, 'v_max': 12.0}


def test_skidpad_state_machine_order_and_timed_laps() -> None:
    run = run_eval_control('skidpad', ControlOptions())
    cm = load_cone_map('skidpad')
    lay = skidpad_layout(cm.xy, cm.cls, cm.start)
    lap = 2 * math.pi * lay.radius / math.sqrt(6.0 * lay.radius)
    for r in run.rows:
        assert r['completed'] and r['cones_hit'] == 0 and r['off_course'] == 0, r
        assert len(r['lap_times_s']) == 2
        assert r['lap_times_s'] == pytest.approx([lap, lap], rel=0.05)


def test_skidpad_machine_counts_two_laps_per_circle() -> None:
    cm = load_cone_map('skidpad')
    lay = skidpad_layout(cm.xy, cm.cls, cm.start)
    m = SkidpadMachine(lay)
    t = 0.0
    seq = [lay.entry()] + [lay.circle('right')] * 3 + [lay.circle('left')] * 3 + [lay.exit()]
    states = []
    for part in seq:
        for x, y in part:
            if m.update(x, y, t):
                states.append(m.state)
            t += 0.1
            if m.state == 'exit' and not states[-1:] == ['exit']:
                break
    assert states[:3] == ['right', 'left', 'exit']
    laps = m.lap_times()
    assert len(laps['right']) >= 2 and len(laps['left']) >= 2
    n = len(lay.circle('right'))
    assert laps['right'][1] == pytest.approx(0.1 * n, abs=0.25)


def test_local_planning_robust_to_missing_and_recoloured_cones() -> None:
    """10 % of the cones removed and 5 % with the wrong colour: the online plans keep the
    car's path inside the track on at least 99 % of the planning steps."""
    run = run_eval_control('random:104', ControlOptions(
        controllers=('stanley',), event='autocross', remove_share=0.1,
        wrong_colour_share=0.05, seed=3))
    st = run.local_stats['stanley']
    assert st['calls'] > 80
    assert st['inside_share'] >= 0.99, st
    assert run.rows[0]['completed']


def test_eval_control_command(tmp_path: Path) -> None:
    out = tmp_path / 'ctl'
    res = _run(['eval-control', 'small_track', '--out', str(out), '--laps', '2',
                '--controllers', 'pure-pursuit'])
    assert res.returncode == 0, res.stderr
    rows = json.loads((out / 'control.json').read_text())['rows']
    assert len(rows) == 1 and tuple(rows[0]) == ROW_FIELDS
    assert 'pure-pursuit' in (out / 'control.md').read_text()
    for f in ('driven.png', 'cte.png', 'driven.csv', 'settings.json'):
        assert (out / f).stat().st_size > 1000
    bad = _run(['eval-control', 'small_track', '--out', str(tmp_path / 'x'),
                '--controllers', 'mpc'])
    assert bad.returncode == 2 and 'mpc' in bad.stderr and 'Traceback' not in bad.stderr
    empty = tmp_path / 'empty.csv'
    empty.write_text('tag,x,y\n')
    res = _run(['eval-control', str(empty), '--out', str(tmp_path / 'y')])
    assert res.returncode == 1 and str(empty) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / 'y').exists()
    wrong = _run(['eval-control', 'skidpad', '--out', str(tmp_path / 'z'), '--event',
                  'trackdrive'])
    assert wrong.returncode == 1 and '--event skidpad' in wrong.stderr


def test_demo_drive_on_a_dataset_and_a_slam_map(sim_dataset: Path, tmp_path: Path) -> None:
    """The demo's block: plan and drive on the dataset's true map and on the best of the SLAM
    maps (a noisy copy of the truth here), judged on the true cones."""
    from fsai_tools.datasets.mapcsv import read_map, write_map
    from fsai_tools.demo import _name_final_folder
    from fsai_tools.evals.control import demo_drive

    truth = read_map(sim_dataset / 'map.csv')
    rng = np.random.default_rng(5)
    demo = tmp_path / '.demo.tmp-1-abc'     # the demo's folder before its rename
    slam = demo / 'slam'
    slam.mkdir(parents=True)
    noisy = truth.assign(x=truth['x'] + rng.normal(0, 0.1, len(truth)),
                         y=truth['y'] + rng.normal(0, 0.1, len(truth)))
    write_map(slam / 'ekf-test_map.csv', noisy)
    write_map(slam / 'worse_map.csv', noisy.iloc[::2])
    rows = [{'variant': 'worse', 'map_rmse_m': 0.5}, {'variant': 'ekf-test', 'map_rmse_m': 0.1},
            {'variant': 'recorded', 'map_rmse_m': float('nan')}]
    lines = demo_drive(sim_dataset, slam, rows, demo / 'drive')
    body = [ln for ln in lines[2:] if ln.startswith('|')]
    assert [ln.split('|')[1].strip() for ln in body] == ['truth'] * 2 + ['ekf-test'] * 2
    for ln in body:
        cells = [c.strip() for c in ln.split('|')]
        assert cells[6] == 'yes' and cells[-2] == '0', ln
    drive = demo / 'drive'
    assert (drive / 'ekf-test' / 'control' / 'control.json').is_file()
    assert (drive / 'drive.md').is_file()
    # once the demo names its final folder, the reports name the map there
    _name_final_folder(demo, tmp_path / 'final')
    final = str(tmp_path / 'final' / 'slam' / 'ekf-test_map.csv')
    plan = json.loads((drive / 'ekf-test' / 'plan' / 'plan.json').read_text())
    md = (drive / 'ekf-test' / 'control' / 'control.md').read_text()
    assert plan['map'] == final and final in md
    for f in drive.rglob('*'):
        if f.is_file() and f.suffix in ('.json', '.md', '.csv'):
            assert str(slam) + '/' not in f.read_text(), f'{f} names the temporary folder'


def test_demo_reports_name_the_final_folder(tmp_path: Path) -> None:
    """fsai demo writes into a temporary folder, then renames it: text reports that name a
    file inside it are rewritten to the final folder first (binary files are left alone)."""
    from fsai_tools.demo import _name_final_folder

    tmp, out = tmp_path / '.demo.tmp-1-abc', tmp_path / 'demo'
    (tmp / 'depth').mkdir(parents=True)
    (tmp / 'depth' / 'summary.json').write_text(json.dumps({'boxes': str(tmp / 'd.parquet')}))
    (tmp / 'table1.md').write_text(f'boxes: {tmp}/d.parquet\n')
    (tmp / 'x.png').write_bytes(str(tmp).encode())
    _name_final_folder(tmp, out)
    summary = json.loads((tmp / 'depth' / 'summary.json').read_text())
    assert summary['boxes'] == str(out / 'd.parquet')
    assert (tmp / 'table1.md').read_text() == f'boxes: {out}/d.parquet\n'
    assert (tmp / 'x.png').read_bytes() == str(tmp).encode()
