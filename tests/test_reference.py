"""fsai reference: the GTSAM batch graph on synthetic data, and the whole command on a
short simulated run (map error gate, derived dataset layout, refusals)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from fsai_tools.cli import cli, main
from fsai_tools.geometry import se2_apply, se2_between, se2_compose, world_to_vehicle
from fsai_tools.pipelines.reference.association import align_2d, changed, renumber
from fsai_tools.pipelines.reference.solver import ReferenceConfig, solve_reference


def _loop(n: int = 240, radius: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """Poses once round a circle and cones either side of it."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    poses = np.column_stack([radius * np.cos(a), radius * np.sin(a), a + np.pi / 2])
    b = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    cones = np.vstack([np.column_stack([r * np.cos(b), r * np.sin(b)])
                       for r in (radius - 1.75, radius + 1.75)])
    return poses, cones


def _sightings(poses: np.ndarray, cones: np.ndarray, rng: np.random.Generator,
               sigma: float = 0.02) -> list[np.ndarray]:
    out = []
    for p in poses:
        v = world_to_vehicle(p, cones)
        keep = (v[:, 0] > 0) & (np.hypot(v[:, 0], v[:, 1]) < 10)
        out.append(v[keep] + rng.normal(0, sigma, (int(keep.sum()), 2)))
    return out


def test_align_2d_recovers_a_rigid_motion() -> None:
    rng = np.random.default_rng(0)
    src = rng.uniform(-5, 5, (6, 2))
    t = np.array([0.3, -0.2, 0.1])
    assert np.allclose(align_2d(src, se2_apply(t, src)), t)


def test_batch_graph_closes_the_loop_of_a_drifting_odometry() -> None:
    """Odometry with a 3 % scale error and a heading bias drifts by metres over the lap;
    the solved trajectory and map land within centimetres of the truth."""
    rng = np.random.default_rng(1)
    poses, cones = _loop()
    steps = se2_between(poses[:-1], poses[1:])
    biased = steps * [1.03, 1.03, 1.0] + [0.0, 0.0, 0.002]
    odo = [poses[0]]
    for s in biased:
        odo.append(se2_compose(odo[-1], s))
    odo = np.array(odo)
    assert np.linalg.norm(odo[-1, :2] - poses[-1, :2]) > 1.0
    res = solve_reference(poses[0], biased, 10.0, _sightings(poses, cones, rng),
                          ReferenceConfig())
    sol = res.solution
    ate = np.sqrt(np.mean(np.sum((sol.poses[:, :2] - poses[:, :2]) ** 2, axis=1)))
    assert ate < 0.05
    assert len(sol.landmarks) == len(cones)
    d = np.linalg.norm(sol.landmarks[:, None] - cones[None], axis=2).min(axis=1)
    assert np.median(d) < 0.03
    assert res.converged
    assert np.all(np.isfinite(sol.landmark_cov)) and np.all(sol.landmark_cov[:, 0, 0] > 0)


def test_landmarks_seen_too_rarely_are_dropped() -> None:
    rng = np.random.default_rng(2)
    poses, cones = _loop(60)
    sights = _sightings(poses, cones, rng)
    sights[10] = np.vstack([sights[10], [[4.0, 8.5]]])      # a one-off false cone
    steps = se2_between(poses[:-1], poses[1:])
    res = solve_reference(poses[0], steps, 10.0, sights, ReferenceConfig(min_sightings=3))
    assert res.dropped_landmarks >= 1
    assert res.assoc.counts().min() >= 3


def test_changed_counts_reassigned_sightings() -> None:
    from fsai_tools.pipelines.reference.association import Association

    a = renumber(Association([np.array([0, 1]), np.array([1, 0])], np.zeros((2, 2))))
    b = renumber(Association([np.array([0, 1]), np.array([0, 1])], np.zeros((2, 2))))
    assert changed(a, a) == 0 and changed(a, b) == 2


@pytest.fixture(scope='module')
def detect_run(sim_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fsai detect's default detector (conf 0.001, NMS 0.6) on 2 frames of the short run."""
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.pipelines.detection.infer import detect
    from fsai_tools.weights import DEFAULT_DETECTOR, resolve

    out = tmp_path_factory.mktemp('det') / 'det'
    frames = [int(f) for f in Dataset(sim_dataset).frames['frame'][20:50:20]]
    detect(Dataset(sim_dataset), resolve(DEFAULT_DETECTOR), out, frames=frames, progress=False)
    return out


@pytest.fixture(scope='module')
def referenced(sim_dataset: Path, detect_run: Path,
               tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The short run referenced, reusing the detect run's detections (2 frames)."""
    out = tmp_path_factory.mktemp('ref') / 'ref'
    res = CliRunner().invoke(cli, ['reference', str(sim_dataset), '--out', str(out),
                                   '--detections', str(detect_run), '--quiet'])
    assert res.exit_code == 0, res.output
    return out


def test_short_case_map_error_gate(referenced: Path) -> None:
    """The suite's gate: the reference map of the 8 s small_track run within 0.1 m (median)."""
    rep = json.loads((referenced / 'reference.json').read_text())
    m = rep['scores']['map']
    assert m['error_median_m'] is not None and m['error_median_m'] <= 0.1
    assert m['found_share'] >= 0.9
    assert rep['scores']['trajectory']['ate_rmse_m'] <= 0.1


def test_derived_dataset_layout(referenced: Path, sim_dataset: Path, detect_run: Path) -> None:
    from fsai_tools.datasets.dataset import Dataset

    ds = Dataset(referenced)
    meta = ds.meta
    assert meta['derived_from'] == str(sim_dataset.resolve())
    assert meta['reference']['median_map_sigma_m'] > 0
    # frames shared, not copied
    rel = ds.frames['left'].iloc[0]
    assert (referenced / rel).stat().st_ino == (sim_dataset / rel).stat().st_ino
    lab = ds.labels
    assert len(lab) and (lab['source'] == 'reference').all()
    raw = pd.read_parquet(referenced / 'labels.parquet')
    assert {'pos_sigma', 'box_source'} <= set(raw.columns)
    # the detector's boxes only on the frames of the reused detect run
    det_frames = {int(p.stem) for p in (detect_run / 'labels').glob('*.txt')}
    assert set(raw.loc[raw['box_source'] == 'detector', 'frame']) <= det_frames
    assert set(raw.loc[~raw['frame'].isin(det_frames), 'box_source']) == {'projected'}
    assert meta['reference']['options']['detections'] == str(detect_run)
    mp = pd.read_parquet(referenced / 'reference_map.parquet')
    assert list(mp.columns) == ['cone_id', 'class', 'x', 'y', 'cov_xx', 'cov_xy', 'cov_yy',
                                'n_sightings', 'knocked_over', 'top_m']
    assert (mp['n_sightings'] >= 3).all()
    csv = pd.read_csv(referenced / 'map.csv')
    assert list(csv.columns) == ['tag', 'x', 'y', 'direction', 'x_variance', 'y_variance',
                                 'xy_covariance']
    assert np.allclose(csv['x_variance'], mp['cov_xx'])
    tr = ds.odometry[ds.odometry['source'] == 'truth']
    assert len(tr) and tr['var_x'].notna().all()
    assert ds.frames['ref_sigma_x'].notna().any()
    assert (referenced / 'reference.md').is_file() and (referenced / 'reference.png').is_file()
    # the parent still holds its own truth
    assert (Dataset(sim_dataset).labels['source'] != 'reference').all()


def test_knocked_over_cones_are_flagged_and_drawn_lying(referenced: Path,
                                                        sim_dataset: Path) -> None:
    """The simulator's knocked-over cones of the short run (seed 0) are the cones the
    reference flags from their LiDAR tops, and their label boxes are a lying cone's."""
    from scipy.spatial import cKDTree

    from fsai_tools.datasets.mapcsv import read_map

    truth = pd.read_parquet(sim_dataset / 'labels.parquet')
    tm = read_map(sim_dataset / 'map.csv')
    ref = pd.read_parquet(referenced / 'reference_map.parquet')
    d, j = cKDTree(np.column_stack([tm['x'], tm['y']])).query(ref[['x', 'y']].to_numpy())
    assert d.max() < 0.5
    knocked = set(truth.loc[truth['knocked_over'], 'cone_id'].astype(int))
    judged = ref['top_m'].notna().to_numpy()
    want = np.array([int(k) in knocked for k in j])
    assert want[judged].sum() >= 1                 # the run holds a judged knocked-over cone
    assert (ref['knocked_over'].to_numpy(bool) == (want & judged)).all()
    lab = pd.read_parquet(referenced / 'labels.parquet')
    assert set(lab.loc[lab['knocked_over'], 'cone_id']) <= set(ref.index[ref['knocked_over']])
    # a lying small cone's box is wider than tall, a standing one's taller than wide
    proj = lab[(lab['box_source'] == 'projected') & ~lab['truncated'] & (lab['occluded'] < 0.1)]
    hw = (proj['y2'] - proj['y1']) / (proj['x2'] - proj['x1'])
    assert hw[proj['knocked_over']].median() < 1.0 < hw[~proj['knocked_over']].median()


def test_fit_curve_runs_on_the_derived_dataset(referenced: Path) -> None:
    res = CliRunner().invoke(cli, ['fit-curve', str(referenced)])
    assert res.exit_code == 0, res.output


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_refuses_a_dataset_without_odometry(sim_dataset: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    d = _copy(sim_dataset, tmp_path / 'noodom')
    odo = pd.read_parquet(d / 'odometry.parquet')
    odo[odo['source'] != 'odom'].to_parquet(d / 'odometry.parquet', index=False)
    assert main(['reference', str(d), '--out', str(tmp_path / 'r'), '--quiet']) == 1
    err = capsys.readouterr().err
    assert 'odometry' in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / 'r').exists()


def test_refuses_a_dataset_without_lidar(sim_dataset: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    d = _copy(sim_dataset, tmp_path / 'nolidar')
    fr = pd.read_parquet(d / 'frames.parquet')
    fr['cloud'] = ''
    fr.to_parquet(d / 'frames.parquet', index=False)
    assert main(['reference', str(d), '--out', str(tmp_path / 'r'), '--quiet']) == 1
    err = capsys.readouterr().err
    assert 'LiDAR' in err and len(err.strip().splitlines()) == 1


def test_evaluations_say_their_truth_is_the_reference(referenced: Path, tmp_path: Path) -> None:
    from fsai_tools.evals.depth import DepthOptions, run_eval_depth
    from fsai_tools.evals.slam import SlamOptions, run_eval_slam

    run_eval_depth(DepthOptions(referenced, tmp_path / 'depth', tiers=('lidar', 'mono-bbox'),
                                progress=False, workers=1))
    rows = {r['tier']: r for r in json.loads((tmp_path / 'depth' / 'table1.json').read_text())}
    assert rows['lidar']['reference_derived'] is True
    assert rows['mono-bbox']['reference_derived'] is False
    md = (tmp_path / 'depth' / 'table1.md').read_text()
    assert 'LiDAR reference' in md and 'reference_derived' in md
    assert 'reference' in (tmp_path / 'depth' / 'table1.tex').read_text()
    res = run_eval_slam(SlamOptions(referenced, tmp_path / 'slam', variants=('ekf-nn',)))
    assert res['truth']['kind'] == 'lidar-reference'
    assert 'cannot be told apart' in (tmp_path / 'slam' / 'slam.md').read_text()
    assert np.isfinite(res['rows'][0]['ate_rmse_m'])


def test_eval_detect_leaves_out_frames_whose_boxes_the_detector_drew(referenced: Path,
                                                                     tmp_path: Path) -> None:
    from fsai_tools.evals.detect import run_eval_detect

    d = _copy(referenced, tmp_path / 'ref')
    lab = pd.read_parquet(d / 'labels.parquet')
    first = int(lab['frame'].min())
    lab.loc[lab['frame'] == first, 'box_source'] = 'detector'
    lab.to_parquet(d / 'labels.parquet', index=False)
    det = lab[['frame', 'cls', 'x1', 'y1', 'x2', 'y2']].assign(score=0.9)
    frames = sorted(lab['frame'].unique())[:4]
    res = run_eval_detect(d, det, frames=frames)
    assert 'projected cone model' in res['reference_boxes']
    assert res['n_labels'] == int((lab['frame'].isin(frames[1:])).sum())


def test_gnss_fixes_enter_as_position_factors() -> None:
    """A GNSS fix with its covariance pulls a drifting dead-reckoned pose to it."""
    from fsai_tools.pipelines.reference.graph import (
        GraphInput,
        SightingNoise,
        odometry_sigmas,
        solve,
    )
    from fsai_tools.pipelines.slam.noise import NoiseModel

    n = 50
    true = np.column_stack([np.arange(n) * 1.0, np.zeros(n), np.zeros(n)])
    steps = se2_between(true[:-1], true[1:]) * [1.05, 1.0, 1.0]     # 5 % too long
    sig = odometry_sigmas(NoiseModel(), steps, 10.0)
    empty = [np.zeros((0, 2))] * n
    gnss = {i: (true[i, :2], np.eye(2) * 0.02 ** 2) for i in range(0, n, 5)}
    init = np.cumsum(np.vstack([true[:1], steps]), axis=0)
    noise = SightingNoise(0.02, 0.0, 0.02)
    assign = [np.zeros(0, int)] * n
    free = solve(GraphInput(true[0], steps, sig, empty), assign, init, np.zeros((0, 2)), noise)
    fixed = solve(GraphInput(true[0], steps, sig, empty, gnss), assign, init, np.zeros((0, 2)),
                  noise)
    assert abs(free.poses[-1, 0] - true[-1, 0]) > 2.0
    # at the last fix (pose 45) within its sigma; after it, 4 steps of 5 % too long
    assert abs(fixed.poses[45, 0] - true[45, 0]) < 0.05
    assert abs(fixed.poses[-1, 0] - true[-1, 0]) < 0.25


def _ar1(n: int, rho: float, rng: np.random.Generator) -> np.ndarray:
    e = np.zeros(n)
    e[0] = rng.normal()
    for i in range(1, n):
        e[i] = rho * e[i - 1] + np.sqrt(1 - rho ** 2) * rng.normal()
    return e


def test_correlation_time_of_ar1_and_white_residuals() -> None:
    """tau = (1 + rho) / (1 - rho) for AR(1) sightings of a cone, 1 for white ones."""
    from fsai_tools.pipelines.reference.solver import correlation_time

    rng = np.random.default_rng(5)
    sweeps = np.tile(np.arange(200), 30)
    cones = np.repeat(np.arange(30), 200)
    res = np.column_stack([np.concatenate([_ar1(200, 0.5, rng) for _ in range(30)]),
                           rng.normal(size=6000)])
    tau = correlation_time(res, sweeps, cones)
    assert abs(tau[0] - 3.0) < 0.6
    assert tau[1] < 1.15


def test_pose_sigma_covers_the_error_of_correlated_sightings() -> None:
    """Each cone's sighting errors correlated over many sweeps (a slowly varying fit error,
    as the LiDAR's): with the sighting sigma inflated by the residuals' correlation time the
    poses' NEES lies in its 95 % bounds on most poses (0.88 measured; 0.54 with the lag-1
    correlation alone, tau = 1 + 2 rho_1)."""
    from fsai_tools.geometry import wrap_angle
    from fsai_tools.metrics.trajectory import nees_in_bounds_share

    rng = np.random.default_rng(3)
    poses, cones = _loop(240)
    n = len(poses)

    def fit_error() -> np.ndarray:     # 40 % of the variance slow (rho 0.85), the rest white
        return 0.02 * (np.sqrt(0.4) * _ar1(n, 0.85, rng) + np.sqrt(0.6) * rng.normal(size=n))

    err = {j: np.column_stack([fit_error(), fit_error()]) for j in range(len(cones))}
    sights = []
    for i, p in enumerate(poses):
        v = world_to_vehicle(p, cones)
        keep = np.nonzero((v[:, 0] > 0) & (np.hypot(v[:, 0], v[:, 1]) < 10))[0]
        sights.append(v[keep] + np.array([err[j][i] for j in keep]).reshape(-1, 2))
    steps = se2_between(poses[:-1], poses[1:])
    res = solve_reference(poses[0], steps, 10.0, sights, ReferenceConfig())
    e = res.solution.poses - poses
    e[:, 2] = wrap_angle(e[:, 2])
    share = nees_in_bounds_share(e[1:], res.solution.pose_cov[1:])
    assert share >= 0.8, share


def test_a_detect_run_gives_the_boxes_the_detector_gives(sim_dataset: Path,
                                                          detect_run: Path) -> None:
    """Reused detections (score >= 0.25, NMS 0.45 again) are the boxes the reference's own
    detector run (conf 0.25, NMS 0.45) finds on the same frames."""
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.evals.reference import (
        ReferenceOptions,
        _class_index,
        _detections,
        load_detections,
    )

    ds = Dataset(sim_dataset)
    reused = load_detections(ds, detect_run)
    own = _detections(ds, ReferenceOptions(sim_dataset, Path('unused'), backend='torch'),
                      sorted(reused))
    assert own is not None and sorted(own) == sorted(reused) and len(reused) == 2
    assert sum(len(v) for v in reused.values()) > 0
    for f in reused:
        a = reused[f].astype(float)
        b = np.column_stack([own[f][:, :5].astype(float),
                             [_class_index(c) for c in own[f][:, 5]]]).reshape(-1, 6)
        assert a.shape == b.shape, f
        assert np.allclose(a[np.lexsort(a.T[::-1])], b[np.lexsort(b.T[::-1])], atol=0.05)


def test_refuses_detections_of_another_dataset_or_detector(
        sim_dataset: Path, detect_run: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    other = _copy(detect_run, tmp_path / 'other')
    meta = json.loads((other / 'detect.json').read_text())
    (other / 'detect.json').write_text(json.dumps(dict(meta, dataset=str(tmp_path))))
    weights = _copy(detect_run, tmp_path / 'weights')
    (weights / 'detect.json').write_text(json.dumps(dict(meta, weights=str(tmp_path / 'w.pt'))))
    (tmp_path / 'empty').mkdir()
    for run, word in ((other, 'not of'), (weights, 'default detector'),
                      (tmp_path / 'empty', 'not a fsai detect run')):
        assert main(['reference', str(sim_dataset), '--out', str(tmp_path / 'r'),
                     '--detections', str(run), '--quiet']) == 2
        err = capsys.readouterr().err
        assert word in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / 'r').exists()
