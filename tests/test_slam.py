"""SLAM: association against brute force, filter consistency, evo agreement, real kf-slam."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from fsai_tools.cli import main
from fsai_tools.datasets.sim.track import load_track
from fsai_tools.datasets.sim.vehicle import drive
from fsai_tools.geometry import se2_apply, se2_between, se2_compose
from fsai_tools.metrics import trajectory
from fsai_tools.pipelines.slam import association as assoc
from fsai_tools.pipelines.slam.ekf import EKFConfig, EKFSlam
from fsai_tools.pipelines.slam.mrpt import MrptError, kf_slam_path, run_kf_slam
from fsai_tools.pipelines.slam.runner import Frame, run_ekf


def _scenario(seed: int, std_r: float, std_b_deg: float, odo_noise: bool = True,
              max_range: float = 15.0):
    """A lap of small_track: true poses at 100 Hz, white-noise odometry, 10 Hz cone frames."""
    rng = np.random.default_rng(seed)
    tr = load_track('small_track')
    traj = drive(tr, 20.0, 1, 0)
    t = traj.t_ns[::2]
    true = traj.pose_at(t)
    cfg = EKFConfig(std_range=std_r, std_bearing_deg=std_b_deg, max_range=max_range)
    ekf = EKFSlam((0, 0, 0), cfg)
    odo = [true[0]]
    for k in range(1, len(t)):
        d = se2_between(true[k - 1], true[k])
        if odo_noise:
            d = d + rng.multivariate_normal(np.zeros(3), ekf.odometry_cov(d))
        odo.append(se2_compose(odo[-1], d))
    odo = np.array(odo)
    cones = tr.cones[['x', 'y']].to_numpy()
    frames = []
    for k in range(0, len(t), 10):
        x, y, yaw = true[k]
        d = cones - [x, y]
        r = np.hypot(d[:, 0], d[:, 1])
        b = (np.arctan2(d[:, 1], d[:, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi
        vis = (r < max_range) & (np.abs(b) < 1.2)
        z = np.stack([r[vis] + rng.normal(0, std_r, vis.sum()),
                      b[vis] + rng.normal(0, math.radians(std_b_deg), vis.sum())], axis=1)
        frames.append(Frame(int(t[k]), z, tr.cones['cls'].to_numpy()[vis], np.nonzero(vis)[0]))
    return t, true, odo, frames, cfg, tr


def _random_case(rng, k: int, n: int):
    """k observations against n landmarks of a small EKF state."""
    ekf = EKFSlam((0, 0, 0), EKFConfig(std_range=0.3, std_bearing_deg=3))
    for _ in range(n):
        z = np.array([rng.uniform(3, 10), rng.uniform(-0.8, 0.8)])
        ekf._add_landmark(z, np.eye(5)[0])
    ekf.P[:3, :3] += np.diag([0.05, 0.05, 0.002])
    zs = []
    for j in rng.permutation(n)[:k]:
        d = ekf.landmarks[j] - ekf.mu[:2]
        zs.append([np.hypot(*d) + rng.normal(0, 0.3), math.atan2(d[1], d[0]) + rng.normal(0, 0.05)])
    nu, d2, joint_S, near = ekf._candidates(np.array(zs))
    return nu, d2, joint_S, ekf._block, ekf.R


def test_jcbb_equals_brute_force() -> None:
    rng = np.random.default_rng(3)
    for _ in range(40):
        k, n = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        nu, d2, joint_S, block, R = _random_case(rng, min(k, n), n)
        res = assoc.jcbb(nu, d2, joint_S)
        fast = assoc.jcbb(nu, d2, joint_S, block=block, R=R)   # incremental Cholesky path
        bf, bf_d2 = assoc.brute_force(nu, d2, joint_S)
        assert not res.fell_back
        assert np.array_equal(fast.assignment, res.assignment)
        assert fast.joint_d2 == pytest.approx(res.joint_d2, rel=1e-9, abs=1e-12)
        assert (res.assignment >= 0).sum() == (bf >= 0).sum()
        assert res.joint_d2 == pytest.approx(bf_d2, abs=1e-9)
        assert np.array_equal(res.assignment, bf)


def test_jcbb_bound_falls_back_and_counts() -> None:
    rng = np.random.default_rng(1)
    nu, d2, joint_S, _, _ = _random_case(rng, 4, 4)
    res = assoc.jcbb(nu, d2, joint_S, max_nodes=2)
    assert res.fell_back
    assert np.array_equal(res.assignment, assoc.nn_mahalanobis(d2))


def test_nn_is_one_to_one_within_the_gate() -> None:
    obs = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0]])
    lms = np.array([[0.05, 0.0], [3.0, 3.0]])
    a = assoc.nn_euclidean(obs, lms, gate_m=1.0)
    assert sorted(a.tolist()) == [-1, -1, 0]


def test_ekf_nees_inside_95_percent_bounds() -> None:
    t, true, odo, frames, cfg, _ = _scenario(0, 0.1, 1.0)
    run = run_ekf(t, odo, frames, true[0], cfg, keep_cov=True)
    err = run.poses - true
    err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
    n = trajectory.nees(err[1:], run.pose_cov[1:])
    lo, hi = chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)
    inside = np.mean((n >= lo) & (n <= hi))
    assert inside >= 0.90, inside


def test_latency_schedules() -> None:
    t, true, odo, frames, cfg, _ = _scenario(1, 0.1, 1.0)
    zero = run_ekf(t, odo, frames, true[0], cfg)
    par = run_ekf(t, odo, frames, true[0], cfg, latency_ms=60, schedule='parallel')
    ser = run_ekf(t, odo, frames, true[0], cfg, latency_ms=60, schedule='serial')
    e = {k: np.hypot(*(r.output[:, :2] - true[:, :2]).T).mean()
         for k, r in (('zero', zero), ('par', par), ('ser', ser))}
    assert np.allclose(zero.poses, par.poses)       # the filter itself is the same
    assert e['zero'] <= e['par'] < e['ser']         # serial publishes stale poses
    slow = run_ekf(t, odo, frames, true[0], cfg, latency_ms=150)
    assert slow.skipped_frames > 0


def test_eval_slam_agrees_with_evo_and_jcbb_beats_nn(sim_dataset: Path, tmp_path: Path) -> None:
    from evo.core import metrics, sync
    from evo.tools import file_interface

    out = tmp_path / 'slam'
    assert main(['eval-slam', str(sim_dataset), '--out', str(out), '--variants',
                 'ekf-nn,ekf-jcbb,recorded', '--range-noise', '0.3', '--bearing-noise', '2']) == 0
    rows = {r['variant']: r for r in json.loads((out / 'slam.json').read_text())}
    fields = {'variant', 'ate_rmse_m', 'ate_rmse_aligned_m', 'rpe_rmse_m', 'map_rmse_m',
              'n_landmarks', 'n_true_cones', 'n_missed', 'n_duplicates', 'colour_accuracy',
              'assoc_precision', 'assoc_recall', 'runtime_s', 'realtime_factor'}
    for r in rows.values():
        assert fields <= set(r)
    ref = file_interface.read_tum_trajectory_file(str(out / 'truth.tum'))
    est = file_interface.read_tum_trajectory_file(str(out / 'ekf-jcbb.tum'))
    ref, est = sync.associate_trajectories(ref, est)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert rows['ekf-jcbb']['ate_rmse_m'] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
    est_a = file_interface.read_tum_trajectory_file(str(out / 'ekf-jcbb.tum'))
    ref_a = file_interface.read_tum_trajectory_file(str(out / 'truth.tum'))
    ref_a, est_a = sync.associate_trajectories(ref_a, est_a)
    est_a.align(ref_a)
    ape_a = metrics.APE(metrics.PoseRelation.translation_part)
    ape_a.process_data((ref_a, est_a))
    assert rows['ekf-jcbb']['ate_rmse_aligned_m'] == pytest.approx(
        ape_a.get_statistic(metrics.StatisticsType.rmse), abs=1e-5)
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.meters,
                      pairs_from_reference=True)
    rpe.process_data((ref, est))
    assert rows['ekf-jcbb']['rpe_rmse_m'] == pytest.approx(rpe.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
    assert rows['ekf-jcbb']['assoc_precision'] >= rows['ekf-nn']['assoc_precision'] + 0.05
    assert rows['ekf-jcbb']['ate_rmse_m'] < 0.5
    j = rows['ekf-jcbb']
    assert abs(j['n_landmarks'] - j['n_observed_cones']) <= 0.2 * j['n_observed_cones']
    assert j['n_missed_observed'] <= 0.1 * j['n_observed_cones']
    assert 'recorded' in rows and rows['recorded']['ate_rmse_m'] < 1.0
    for name in ('slam.md', 'trajectories.png', 'error_over_time.png', 'map_error_vs_cones.png',
                 'ekf-jcbb_map.csv'):
        assert (out / name).is_file(), name


@pytest.mark.skipif(kf_slam_path() is None, reason='kf-slam (Debian mrpt-apps) not installed')
@pytest.mark.parametrize('method', ['nn', 'jcbb'])
def test_real_kf_slam_tracks_and_maps(method: str, tmp_path: Path) -> None:
    t, true, odo, frames, cfg, tr = _scenario(2, 0.02, 0.2, odo_noise=False, max_range=12.0)
    frames = frames[:120]
    f_t = np.array([f.t_ns for f in frames])
    f_true = true[np.searchsorted(t, f_t)]
    res = run_kf_slam(frames, f_true, method, 0.05, 0.3, 12.0, workdir=tmp_path / 'work',
                      timeout_s=200)
    poses = se2_compose(f_true[0], res.poses)
    ate = np.sqrt(np.mean(np.sum((poses[:, :2] - f_true[:len(poses), :2]) ** 2, axis=1)))
    assert ate < 0.15, ate
    lms = se2_apply(f_true[0], res.landmarks)
    seen = np.unique(np.concatenate([f.true_id for f in frames]))
    assert abs(len(lms) - len(seen)) <= 0.1 * len(seen) + 1
    from fsai_tools.metrics.mapping import map_scores
    ms = map_scores(lms, res.landmark_classes, tr.cones[['x', 'y']].to_numpy()[seen],
                    list(tr.cones['cls'].to_numpy()[seen]))
    assert ms['map_rmse_m'] < 0.2 and ms['colour_accuracy'] == 1.0


def _kf_frames(seed: int, n: int, odo_noise: bool
               ) -> tuple[list[Frame], np.ndarray, np.ndarray]:
    """The first n cone frames of a _scenario lap (range 0.05 m, bearing 0.3 deg, up to 12 m)
    with the true and the odometry poses at their stamps, for kf-slam."""
    t, true, odo, frames, cfg, tr = _scenario(seed, 0.05, 0.3, odo_noise=odo_noise,
                                              max_range=12.0)
    frames = frames[:n]
    at = np.searchsorted(t, np.array([f.t_ns for f in frames]))
    return frames, true[at], odo[at]


@pytest.mark.skipif(kf_slam_path() is None, reason='kf-slam (Debian mrpt-apps) not installed')
def test_kf_slam_scalar_updates_are_the_batch_filter(tmp_path: Path) -> None:
    """kfEKFAlaDavison (the toolkit's setting) against kfEKFNaive on the same noisy run."""
    frames, _, f_odo = _kf_frames(5, 100, odo_noise=True)
    out = {}
    for kf in ('kfEKFAlaDavison', 'kfEKFNaive'):
        out[kf] = run_kf_slam(frames, f_odo, 'jcbb', 0.05, 0.3, 12.0, workdir=tmp_path / kf,
                              timeout_s=200, kf_method=kf)
        assert f'method = {kf}' in (tmp_path / kf / 'kf-slam.ini').read_text()
    a, b = out['kfEKFAlaDavison'], out['kfEKFNaive']
    assert len(a.poses) == len(b.poses) and len(a.landmarks) == len(b.landmarks)
    gap = np.hypot(*(a.poses[:, :2] - b.poses[:, :2]).T)
    assert gap.max() < 0.02, gap.max()
    with pytest.raises(MrptError, match='Kalman method'):
        run_kf_slam(frames, f_odo, 'nn', 0.05, 0.3, 12.0, workdir=tmp_path / 'x',
                    kf_method='kfUKF')


def test_corrected_odometry_is_the_ekfs_motion_model(tmp_path: Path) -> None:
    """k = 1, b = 0 gives the odometry back; varying (k, b) give the EKF's own mean poses."""
    from fsai_tools.pipelines.slam.mrpt import write_ini
    from fsai_tools.pipelines.slam.odometry import corrected_odometry

    t, true, odo, frames, cfg, tr = _scenario(7, 0.05, 0.3, odo_noise=True)
    t, odo = t[:800], odo[:800]
    same = corrected_odometry(t, odo, np.tile([1.0, 0.0], (len(t), 1)))
    assert np.abs(same - odo).max() < 1e-9
    rng = np.random.default_rng(0)
    bias = np.stack([1 + 0.01 * np.cumsum(rng.normal(0, 0.1, len(t))) / 30,
                     0.004 * np.sin(np.arange(len(t)) / 50)], axis=1)
    ekf = EKFSlam(tuple(odo[0]), EKFConfig())
    steps, dts = se2_between(odo[:-1], odo[1:]), np.diff(t) / 1e9
    want = [odo[0]]
    for i in range(len(t) - 1):
        ekf.mu[3:5] = bias[i]
        ekf.predict(steps[i], dt=float(dts[i]))
        want.append(ekf.mu[:3].copy())
    got = corrected_odometry(t, odo, bias)
    assert np.abs(got[:, :2] - np.array(want)[:, :2]).max() < 1e-9
    # the runner's per-step record of the bias states ends at the final estimate
    run = run_ekf(t, odo, [f for f in frames if f.t_ns <= t[-1]], true[0], cfg)
    assert run.bias_track is not None and run.bias_track.shape == (len(t), 4)
    assert tuple(run.bias_track[-1, :2]) == run.odometry_bias
    assert (run.bias_track[:, 2:] > 0).all() and run.bias_track[-1, 3] < run.bias_track[0, 3]
    # the Kalman method is checked before kf-slam runs
    with pytest.raises(MrptError, match='Kalman method'):
        write_ini(tmp_path / 'x.ini', tmp_path / 'x.rawlog', tmp_path, 'nn', 0.1, 0.2,
                  kf_method='kfIKF')


@pytest.mark.skipif(kf_slam_path() is None, reason='kf-slam (Debian mrpt-apps) not installed')
def test_kf_slam_takes_each_actions_own_noise(tmp_path: Path) -> None:
    """One action whose odometry is 0.5 m off: a model that says so there lets the cones win."""
    from fsai_tools.pipelines.slam.noise import MrptOdometryModel

    frames, f_true, _ = _kf_frames(6, 70, odo_noise=False)
    f_odo = f_true.copy()
    f_odo[40:, :2] += [0.0, 0.5]            # the increment into frame 40 is 0.5 m wrong
    tight = MrptOdometryModel(0.01, 0.0, 0.001, 0.01, 0.002, 0.0005)
    loose = MrptOdometryModel(0.01, 0.0, 0.001, 0.01, 1.0, 0.0005)
    err = {}
    for name, noise in (('one', tight), ('per-action', [tight] * 40 + [loose] + [tight] * 29)):
        r = run_kf_slam(frames, f_odo, 'nn', 0.05, 0.3, 12.0, noise=noise,
                        workdir=tmp_path / name, timeout_s=200)
        poses = se2_compose(f_true[0], r.poses)
        err[name] = float(np.mean(np.hypot(*(poses[41:60, :2] - f_true[41:60, :2]).T)))
    assert err['per-action'] < err['one'] / 3, err
    with pytest.raises(MrptError, match='odometry noise models for'):
        run_kf_slam(frames, f_odo, 'nn', 0.05, 0.3, 12.0, noise=[tight] * 3,
                    workdir=tmp_path / 'x')


@pytest.mark.skipif(kf_slam_path() is None, reason='kf-slam (Debian mrpt-apps) not installed')
def test_kf_slam_that_finds_nothing_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(MrptError, match='no pose'):
        run_kf_slam([], np.zeros((0, 3)), 'nn', 0.1, 1.0, 20.0, workdir=tmp_path)


def test_bad_input(sim_dataset: Path, tmp_path: Path) -> None:
    import shutil

    import pandas as pd

    bad = tmp_path / 'gap'
    shutil.copytree(sim_dataset, bad)
    odo = pd.read_parquet(bad / 'odometry.parquet')
    keep = ~((odo['source'] == 'odom') & (odo['t_ns'] > odo['t_ns'].min() + 2_000_000_000)
             & (odo['t_ns'] < odo['t_ns'].min() + 4_000_000_000))
    odo[keep].to_parquet(bad / 'odometry.parquet', index=False)
    assert main(['eval-slam', str(bad), '--out', str(tmp_path / 'x'), '--variants', 'ekf-nn']) == 1
    assert not (tmp_path / 'x').exists()
    # NaN ranges are dropped and counted, not fused
    ekf = EKFSlam((0, 0, 0))
    st = ekf.update(np.array([[np.nan, 0.1], [5.0, 0.0]]), np.array(['blue', 'blue']))
    assert st.assignment[0] == -1 and np.isfinite(ekf.mu).all()
    assert main(['eval-slam', str(sim_dataset), '--out', str(tmp_path / 'y'), '--variants',
                 'ekf-warp']) == 2


def test_eval_slam_on_a_depth_tiers_estimates(sim_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / 'slam'
    assert main(['eval-slam', str(sim_dataset), '--out', str(out), '--variants', 'ekf-jcbb',
                 '--cones', 'lidar-centroid']) == 0
    summary = json.loads((out / 'summary.json').read_text())
    row = json.loads((out / 'slam.json').read_text())[0]
    assert summary['observations']['observations'] > 200
    assert row['ate_rmse_m'] < 0.5 and row['assoc_precision'] > 0.9
