"""fsai demo's side lane (a second process for the one-core steps) and its profile table, and
eval-depth's RekTNet run in the frame workers: the same results as in one process."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pandas as pd
import pytest

from fsai_tools.demo_side import StepTimes, calib_check, cpu_seconds, side_lane
from fsai_tools.errors import FsaiError
from fsai_tools.evals.calib import CalibOptions, run_calib_check
from fsai_tools.evals.depth import DepthOptions, run_eval_depth, run_fit_curve
from fsai_tools.weights import SHIPPED, WEIGHTS_DIR


def test_side_lane_calib_check_equals_the_call_in_process(sim_dataset: Path,
                                                          tmp_path: Path) -> None:
    run_fit_curve(sim_dataset).curve.save(tmp_path / 'curve.json')
    with side_lane() as side:
        res = side.result(side.submit(calib_check, sim_dataset, tmp_path))
    here = run_calib_check(CalibOptions(sim_dataset, curve=tmp_path / 'curve.json')).to_json()
    here.pop('corrected_rig')
    there = json.loads((tmp_path / 'calib.json').read_text())
    assert there == json.loads(json.dumps(here, default=float))
    assert res.lines[1] == 'calib-check (the rig the run was recorded with):'
    assert res.lines[-1] == f'  overall: {here["overall"]}'
    assert [t.name for t in side.times] == ['calib-check']
    assert side.times[0].lane == 'side' and side.times[0].cpu_s > 0


def test_side_lane_error_reaches_the_main_line_as_the_toolkit_error(tmp_path: Path) -> None:
    missing = tmp_path / 'no-dataset'
    with pytest.raises(FsaiError) as err, side_lane() as side:
        side.result(side.submit(calib_check, missing, tmp_path))
    assert str(missing) in str(err.value)
    assert '\n' not in str(err.value)


def test_side_lane_stops_its_worker_when_the_main_line_fails() -> None:
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match='main line failed'), side_lane() as side:
        side.submit(time.sleep, 60)
        workers = list(side._pool._processes.values())
        raise RuntimeError('main line failed')
    for p in workers:
        p.join(10)
        assert not p.is_alive()
    assert workers and time.perf_counter() - t0 < 30   # not the 60 s the side step wanted


def test_step_times_table_has_wall_cpu_and_lane() -> None:
    st = StepTimes()
    c0 = cpu_seconds()
    with st.step('busy'):
        t_end = time.process_time() + 0.3
        while time.process_time() < t_end:
            pass
    assert st.times[0].cpu_s >= 0.25
    assert cpu_seconds() - c0 >= 0.25
    lines = st.lines(1.0, 0.5)
    assert lines[0] == '| step | lane | wall s | CPU s |'
    assert lines[2].startswith('| busy | main |')
    assert lines[-2].startswith('| total | | 1.0 | 0.5 |')
    assert '0.50 cores busy' in lines[-1]


def test_rektnet_in_the_frame_workers_gives_the_estimates_of_one_process(
        sim_dataset: Path, tmp_path: Path) -> None:
    weights = WEIGHTS_DIR / SHIPPED['rektnet-sim']
    if not weights.is_file():
        pytest.skip(f'no shipped RekTNet weights in {WEIGHTS_DIR}')
    est = {}
    for workers in (1, 2):          # 7 frames: two chunks, so 2 workers run a process pool
        out = tmp_path / f'w{workers}'
        run_eval_depth(DepthOptions(sim_dataset, out, tiers=('mono-pnp',),
                                    keypoints=str(weights), max_frames=7, workers=workers,
                                    progress=False))
        est[workers] = pd.read_parquet(out / 'estimates.parquet')
    assert len(est[1]) > 20
    assert est[1]['x'].notna().sum() > 10
    pd.testing.assert_frame_equal(est[1], est[2], check_exact=True)
