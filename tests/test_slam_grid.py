"""A short version of benchmarks/slam_robustness.py: every variant within 0.5 m ATE.

Runs recorded with ``fsai simulate --no-cameras`` (seconds each) at the simulator's default
odometry, on a bundled track and a random one with seeds no other test uses; the noise model
fitted with ``--noise auto`` (first 20 %, not scored). Also: the bias-state EKF against the
3-state one on doubled odometry bias, the noise model's round trip, and --noise auto's
refusal on a dataset without a true pose.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from fsai_tools.cli import main
from fsai_tools.pipelines.slam.mrpt import kf_slam_path
from fsai_tools.pipelines.slam.noise import NoiseModel, NoiseModelError

GRID = [('small_track', 4, 1.0), ('random:17', 5, 1.0)]
ATE_LIMIT_M = 0.5


def _record(root: Path, track: str, seed: int, bias: float, seconds: float = 16.0) -> Path:
    name = f'{track.replace(":", "")}-{seed}-{bias:g}'
    bag, ds = root / name / 'bag', root / name / 'dataset'
    assert main(['simulate', '--track', track, '--out', str(bag), '--seed', str(seed),
                 '--duration', str(seconds), '--laps', '5', '--no-cameras',
                 '--odom-bias-scale', str(bias), '--quiet']) == 0
    assert main(['ingest', str(bag), '--out', str(ds)]) == 0
    return ds


@pytest.fixture(scope='module')
def grid(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, int, float], Path]:
    root = tmp_path_factory.mktemp('slam-grid')
    return {k: _record(root, *k) for k in GRID + [('small_track', 4, 2.0)]}


@pytest.mark.parametrize('case', GRID, ids=[f'{t}-seed{s}' for t, s, _ in GRID])
def test_every_variant_within_half_a_metre(case: tuple[str, int, float],
                                           grid: dict, tmp_path: Path) -> None:
    out = tmp_path / 'slam'
    assert main(['eval-slam', str(grid[case]), '--out', str(out)]) == 0
    rows = {r['variant']: r for r in json.loads((out / 'slam.json').read_text())}
    expected = {'ekf-nn', 'ekf-nn-maha', 'ekf-jcbb'}
    if kf_slam_path() is not None:
        expected |= {'mrpt-nn', 'mrpt-jcbb'}
    assert expected <= set(rows)
    bad = {v: round(r['ate_rmse_m'], 3) for v, r in rows.items() if r['ate_rmse_m'] > ATE_LIMIT_M}
    assert not bad, f'ATE above {ATE_LIMIT_M} m: {bad}'
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['scored_from_s'] == pytest.approx(0.2 * summary['duration_s'], abs=0.05)
    model = NoiseModel.load(out / 'noise.yaml')
    assert model.association.mrpt_ic_quantile == 0.999999
    # the bias values themselves stay in the model's source notes, not in what filters read
    assert model.odometry.scale_error_std >= 0.02 and model.odometry.gyro_bias_std_rad_s >= 0.01
    for v in ('mrpt-jcbb', 'mrpt-nn'):
        if v in rows:
            r = rows[v]
            assert r['landmarks_confirmed'] <= r['n_landmarks']
            assert (out / f'{v}_map.csv').is_file() and (out / f'{v}_map_confirmed.csv').is_file()
    assert rows['ekf-jcbb']['nees_in_bounds_share'] >= 0.5


def test_ekf_holds_with_five_times_noisier_bearings(grid: dict, tmp_path: Path) -> None:
    """The earlier default (1 deg) stays under test: the harder regime for the filter."""
    out = tmp_path / 'slam'
    assert main(['eval-slam', str(grid[GRID[0]]), '--out', str(out), '--variants', 'ekf-jcbb',
                 '--bearing-noise', '1']) == 0
    row = json.loads((out / 'slam.json').read_text())[0]
    assert row['ate_rmse_m'] < ATE_LIMIT_M and row['nees_in_bounds_share'] >= 0.5
    assert NoiseModel.load(out / 'noise.yaml').measurement.bearing_std_deg == 1.0


def test_bias_states_survive_doubled_bias(grid: dict, tmp_path: Path) -> None:
    ds = grid[('small_track', 4, 2.0)]
    a, b = tmp_path / 'bias', tmp_path / 'plain'
    assert main(['eval-slam', str(ds), '--out', str(a), '--variants', 'ekf-jcbb']) == 0
    assert main(['eval-slam', str(ds), '--out', str(b), '--variants', 'ekf-jcbb',
                 '--noise', str(a / 'noise.yaml'), '--no-bias-states']) == 0
    with_bias = json.loads((a / 'slam.json').read_text())[0]
    plain = json.loads((b / 'slam.json').read_text())[0]
    assert with_bias['ate_rmse_m'] < ATE_LIMIT_M
    assert with_bias['ate_rmse_m'] < plain['ate_rmse_m']
    assert with_bias['nees_in_bounds_share'] >= 0.9
    # --noise FILE: nothing is fitted, the whole run is scored
    assert json.loads((b / 'summary.json').read_text())['scored_from_s'] == 0.0
    # the scale state moved from 1 toward the odometry's true scale error
    assert with_bias['odometry_scale_estimate'] != 1.0


def test_noise_from_another_run_scores_all_of_it(grid: dict, tmp_path: Path) -> None:
    out = tmp_path / 'x'
    assert main(['eval-slam', str(grid[GRID[0]]), '--out', str(out), '--variants', 'ekf-nn',
                 '--noise-from', str(grid[GRID[1]])]) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['scored_from_s'] == 0.0
    assert summary['noise_model']['source']['fitted_from'] == str(grid[GRID[1]])


def test_noise_auto_without_a_true_pose_refuses(grid: dict, tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / 'no-truth'
    shutil.copytree(grid[GRID[0]], bad)
    odo = pd.read_parquet(bad / 'odometry.parquet')
    odo[odo['source'] != 'truth'].to_parquet(bad / 'odometry.parquet', index=False)
    capsys.readouterr()
    assert main(['eval-slam', str(bad), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--noise FILE' in err[0] and 'no true pose' in err[0]
    assert not (tmp_path / 'o').exists()


def test_noise_model_file_round_trip_and_bad_files(grid: dict, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    m = NoiseModel()
    m.save(tmp_path / 'n.yaml')
    back = NoiseModel.load(tmp_path / 'n.yaml')
    assert back.odometry == m.odometry and back.measurement == m.measurement
    (tmp_path / 'bad.yaml').write_text('odometry:\n  xy_std_per_m: -1\n')
    with pytest.raises(NoiseModelError, match='xy_std_per_m'):
        NoiseModel.load(tmp_path / 'bad.yaml')
    # YAML 1.1 reads 1e-4 (no dot) as a string; a hand-edited model may well say it so
    (tmp_path / 'short.yaml').write_text('odometry:\n  gyro_bias_walk_rad_s_per_sqrt_s: 1e-4\n')
    assert NoiseModel.load(tmp_path / 'short.yaml').odometry.gyro_bias_walk_rad_s_per_sqrt_s \
        == pytest.approx(1e-4)
    (tmp_path / 'word.yaml').write_text('measurement:\n  range_std_m: small\n')
    with pytest.raises(NoiseModelError, match="range_std_m = 'small'"):
        NoiseModel.load(tmp_path / 'word.yaml')
    (tmp_path / 'typo.yaml').write_text('odometry:\n  xy_sdt_per_m: 0.1\n')
    with pytest.raises(NoiseModelError, match='unknown key odometry.xy_sdt_per_m'):
        NoiseModel.load(tmp_path / 'typo.yaml')
    capsys.readouterr()
    assert main(['eval-slam', str(grid[GRID[0]]), '--out', str(tmp_path / 'o'), '--noise',
                 str(tmp_path / 'typo.yaml')]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'typo.yaml' in err[0] and 'xy_sdt_per_m' in err[0]
    assert not (tmp_path / 'o').exists()


def test_no_cameras_and_bias_scale_recordings(grid: dict) -> None:
    import numpy as np

    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.geometry import interpolate_poses
    from fsai_tools.pipelines.slam.noise import fit_odometry

    fits = {}
    for bias in (1.0, 2.0):
        ds = Dataset(grid[('small_track', 4, bias)])
        s = ds.summary()
        assert s['frames'] > 100 and s['with_cloud'] == 0 and s['with_right'] == 0
        lab = ds.labels
        assert len(lab) > 10 * s['frames'] and lab[['pos_x', 'pos_y']].notna().all().all()
        img = ds.load_image(int(ds.frames['frame'].iloc[0]))
        assert img is not None and int(img.max()) - int(img.min()) <= 4   # grey placeholder
        assert ds.load_image(int(ds.frames['frame'].iloc[0]), 'right') is None
        odo = ds.odometry
        o = odo[odo['source'] == 'odom'].sort_values('t_ns')
        g = odo[odo['source'] == 'truth'].sort_values('t_ns')
        t = o['t_ns'].to_numpy()
        fits[bias] = fit_odometry(t, o[['x', 'y', 'yaw']].to_numpy(float),
                                  interpolate_poses(t, g['t_ns'].to_numpy(),
                                                    *g[['x', 'y', 'yaw']].to_numpy(float).T))
    # the same seeded draws, doubled
    assert fits[2.0].measured_scale_error == pytest.approx(2 * fits[1.0].measured_scale_error,
                                                           rel=0.15)
    assert fits[2.0].measured_gyro_bias_rad_s == pytest.approx(
        2 * fits[1.0].measured_gyro_bias_rad_s, rel=0.15)
    assert np.isfinite(fits[1.0].noise.xy_std_min_m)
