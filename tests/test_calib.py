"""calib-check against the simulator's faults: a stale rig and a camera-LiDAR time offset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fsai_tools.cli import main
from fsai_tools.geometry import invert_T, matrix_to_rpy
from fsai_tools.rig import default_rig, load_rig, mount_pose, save_rig, with_mounts


@pytest.fixture(scope='module')
def remounted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """A recording whose advertised rig is stale: LiDAR turned and moved, camera raised."""
    d = tmp_path_factory.mktemp('remount')
    rig = default_rig()
    lidar = mount_pose(1.63, -0.02, 0.43, roll_deg=1.0, pitch_deg=-1.0, yaw_deg=2.0)
    cam = rig.left.T_base_cam.copy()
    cam[2, 3] += 0.04
    save_rig(with_mounts(rig, left=cam, lidar=lidar), d / 'stale.yaml')
    assert main(['simulate', '--out', str(d / 'bag'), '--seed', '1', '--duration', '12',
                 '--advertise-rig', str(d / 'stale.yaml'), '--time-offset-ms', '30',
                 '--quiet']) == 0
    assert main(['ingest', str(d / 'bag'), '--out', str(d / 'ds'), '--tolerance-ms', '60',
                 '--quiet']) == 0
    return d / 'ds', rig.lidar.T_base_lidar @ invert_T(lidar)


def test_stale_rig_is_flagged_and_the_correction_recovers_it(remounted, tmp_path: Path) -> None:
    ds, truth = remounted
    rc = main(['calib-check', str(ds), '--json', str(tmp_path / 'c.json'), '--write-rig',
               str(tmp_path / 'fixed.yaml')])
    assert rc == 1
    res = json.loads((tmp_path / 'c.json').read_text())
    assert res['overall'] == 'fail'
    checks = {c['name']: c for c in res['checks']}
    lc = checks['lidar-camera']
    assert lc['status'] == 'fail' and checks['time-offset']['status'] == 'fail'
    rpy_true = np.degrees(matrix_to_rpy(truth[:3, :3]))
    assert np.abs(np.array(lc['detail']['rotation_rpy_deg']) - rpy_true).max() <= 0.3
    assert np.abs(np.array(lc['detail']['translation_cm']) - 100 * truth[:3, 3]).max() <= 1.5
    assert lc['detail']['camera_height_cm'] == pytest.approx(-4.0, abs=1.5)
    assert checks['time-offset']['detail']['camera_late_ms'] == pytest.approx(30.0, abs=5.0)
    fixed = load_rig(tmp_path / 'fixed.yaml')
    assert np.allclose(fixed.lidar.T_base_lidar, default_rig().lidar.T_base_lidar, atol=0.02)


def test_an_unperturbed_recording_passes(sim_dataset: Path, tmp_path: Path) -> None:
    assert main(['calib-check', str(sim_dataset), '--json', str(tmp_path / 'c.json')]) == 0
    res = json.loads((tmp_path / 'c.json').read_text())
    assert res['overall'] == 'pass'
    assert {c['name'] for c in res['checks']} >= {'lidar-camera', 'time-offset', 'stereo'}


def test_too_few_cones_cannot_tell(sim_dataset: Path) -> None:
    assert main(['calib-check', str(sim_dataset), '--min-cones', '100000']) == 3


def test_curve_drift(sim_dataset: Path, tmp_path: Path) -> None:
    from fsai_tools.pipelines.depth.curve import load_curve

    assert main(['fit-curve', str(sim_dataset), '--out', str(tmp_path / 'curve.json')]) == 0
    assert main(['calib-check', str(sim_dataset), '--curve', str(tmp_path / 'curve.json')]) == 0
    c = load_curve(tmp_path / 'curve.json')
    c.small.a *= 1.15   # the camera moved: the old curve reads 15 % long
    c.save(tmp_path / 'stale.json')
    assert main(['calib-check', str(sim_dataset), '--curve', str(tmp_path / 'stale.json'),
                 '--json', str(tmp_path / 'r.json')]) == 1
    res = json.loads((tmp_path / 'r.json').read_text())
    drift = next(x for x in res['checks'] if x['name'] == 'mono-curve')
    assert drift['status'] == 'fail' and drift['detail']['stored_avg_error_pct'] > 10


def test_combined_faults_with_a_clock_offset_beyond_ingest_tolerance(tmp_path: Path) -> None:
    """LiDAR turned 1.7 deg and moved 4.1 cm, camera stamps 60 ms late (over ingest's 20 ms
    default): ingest warns and keeps the nearest sweeps, calib-check finds all three faults."""
    import pandas as pd

    from fsai_tools.datasets.ingest import IngestOptions, ingest

    rig = default_rig()
    lidar = mount_pose(1.63, 0.02, 0.42, roll_deg=0.8, yaw_deg=-1.5)
    save_rig(with_mounts(rig, lidar=lidar), tmp_path / 'stale.yaml')
    assert main(['simulate', '--track', 'random:41', '--out', str(tmp_path / 'bag'), '--seed',
                 '4', '--duration', '9', '--advertise-rig', str(tmp_path / 'stale.yaml'),
                 '--time-offset-ms', '60', '--quiet']) == 0
    report = ingest([tmp_path / 'bag'], IngestOptions(out=tmp_path / 'ds', progress=False))
    # at 10 Hz the sweep nearest a 60 ms late image is the next one, 40 ms after it
    warning = next(n for n in report.notes if 'LiDAR cloud' in n)
    assert '--tolerance-ms 20' in warning and '+40.' in warning
    frames = pd.read_parquet(tmp_path / 'ds' / 'frames.parquet')
    assert (frames['cloud'] == '').all() and not frames['cloud_in_tolerance'].any()
    assert frames['dt_nearest_cloud_ms'].between(35, 45).mean() > 0.9

    rc = main(['calib-check', str(tmp_path / 'ds'), '--json', str(tmp_path / 'c.json')])
    assert rc == 1
    res = json.loads((tmp_path / 'c.json').read_text())
    checks = {c['name']: c for c in res['checks']}
    lc = checks['lidar-camera']['detail']
    assert checks['lidar-camera']['status'] == 'fail' and checks['time-offset']['status'] == 'fail'
    truth = rig.lidar.T_base_lidar @ invert_T(lidar)
    assert np.abs(np.array(lc['rotation_rpy_deg'])
                  - np.degrees(matrix_to_rpy(truth[:3, :3]))).max() <= 0.3
    assert np.abs(np.array(lc['translation_cm']) - 100 * truth[:3, 3]).max() <= 1.5
    assert checks['time-offset']['detail']['camera_late_ms'] == pytest.approx(60.0, abs=5.0)


def test_the_report_is_typed() -> None:
    from fsai_tools.evals.calib import CalibReport, Check, Tolerances

    rep = CalibReport('d', [Check('a', '1', '2', 'pass'), Check('b', '1', '2', 'cannot-tell')],
                      Tolerances())
    assert rep.overall == 'cannot-tell' and rep.exit_code == 3
    rep.checks.append(Check('c', '1', '2', 'fail'))
    js = rep.to_json()
    assert js['overall'] == 'fail' and rep.exit_code == 1 and js['corrected_rig'] is None
    assert [c['status'] for c in js['checks']] == ['pass', 'cannot-tell', 'fail']
    assert json.loads(json.dumps(js)) == js
