"""Depth tiers on scenes whose answer is known, fit-curve, eval-depth and compare."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fsai_tools.cli import main
from fsai_tools.cones import model_for
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.sim.camera import Renderer, project_keypoints
from fsai_tools.datasets.sim.lidar import AZIMUTHS, Lidar, LidarConfig
from fsai_tools.datasets.sim.scene import SceneCone
from fsai_tools.evals.depth import DepthOptions, run_eval_depth, usable_labels
from fsai_tools.geometry import camera_range, invert_T, make_T, rpy_to_matrix
from fsai_tools.pipelines.depth.base import FrameInput
from fsai_tools.pipelines.depth.curve import Curve, CurveFit, fit_curve, load_curve
from fsai_tools.pipelines.depth.lidar import LidarTier
from fsai_tools.pipelines.depth.mono_bbox import MonoBBoxTier
from fsai_tools.pipelines.depth.mono_pnp import PnPTier
from fsai_tools.pipelines.depth.stereo import StereoTier
from fsai_tools.rig import default_rig

TABLE_FIELDS = {'tier', 'pipeline', 'method', 'variant', 'n', 'n_estimated', 'coverage',
                'avg_error_pct', 'avg_error_pct_excl_outliers', 'median_error_pct', 'pct_lt5',
                'pct_lt10', 'pct_lt20', 'pct_lt5_all', 'pct_lt10_all', 'pct_lt20_all',
                'avg_error_pct_ci95', 'by_distance'}


class _Loader:
    """Serves rendered images and a cloud as a dataset would."""

    def __init__(self, left=None, right=None, cloud=None) -> None:
        self.imgs = {'left': left, 'right': right}
        self.cloud = cloud

    def load_image(self, frame: int, side: str):
        return self.imgs[side]

    def load_cloud(self, frame: int):
        return self.cloud


def _scene(n: int = 10, max_d: float = 10.0) -> list[SceneCone]:
    cones = []
    for k in range(n):
        d = 3.0 + (max_d - 3.0) * k / max(n - 1, 1)
        y = (1.8 if k % 2 else -1.8) + 0.1 * k
        cones.append(SceneCone(k, 'blue' if k % 2 else 'yellow',
                               make_T(rpy_to_matrix(0, 0, 0.4 * k), [d + 0.4, y, 0.0]), False, False))
    return cones


def _boxes(views, cones, cam, t_cam_map, cam_pos, keypoints: bool = True) -> pd.DataFrame:
    rows = []
    for v in views:
        c = cones[v.index]
        row = {'box_id': v.index, 'cls': c.cls, 'x1': v.box[0], 'y1': v.box[1], 'x2': v.box[2],
               'y2': v.box[3], 'pos_x': c.position[0], 'pos_y': c.position[1]}
        kp = project_keypoints(c, cam, t_cam_map, cam_pos) if keypoints else np.full((7, 2), np.nan)
        for i in range(7):
            row[f'kp{i}_u'], row[f'kp{i}_v'] = kp[i]
        rows.append(row)
    return pd.DataFrame(rows)


def _rel(est, boxes, rig) -> np.ndarray:
    truth = boxes.set_index('box_id')
    out = []
    for e in est:
        t = truth.loc[e.box_id, ['pos_x', 'pos_y']].to_numpy(float)
        r_t = camera_range(rig.left.T_base_cam, t)[0]
        r_e = camera_range(rig.left.T_base_cam, np.array([e.x, e.y]))[0] if e.ok else np.nan
        out.append(abs(r_e - r_t) / r_t)
    return np.array(out)


def test_lidar_tiers_within_2_percent_and_centroid_better() -> None:
    rig = default_rig()
    cones = _scene()
    ren = Renderer(cones, 0)
    img, views = ren.render(rig.left, np.eye(4))
    t_cam = invert_T(rig.left.T_base_cam)
    boxes = _boxes(views, cones, rig.left, t_cam, rig.left.T_base_cam[:3, 3])
    lid = Lidar(cones, rig.lidar.T_base_lidar, LidarConfig(range_sigma=0.02))
    cloud = lid.sweep(np.zeros((AZIMUTHS, 3)), np.random.default_rng(0))
    frame = FrameInput(0, 0, rig, boxes, _Loader(img, None, cloud), 0, None)
    e_mean = _rel(LidarTier('mean').estimate(frame), boxes, rig)
    e_cent = _rel(LidarTier('centroid').estimate(frame), boxes, rig)
    near = boxes['pos_x'].to_numpy() < 10.0
    assert np.isfinite(e_mean[near]).sum() >= 6
    assert np.nanmean(e_mean[near]) <= 0.02 and np.nanmean(e_cent[near]) <= 0.02
    assert np.nanmean(e_cent) < np.nanmean(e_mean)


def test_lidar_deskew_removes_the_rolling_sweep() -> None:
    """A car at 8 m/s: without deskew the cones shift by up to 0.8 m over the sweep."""
    from fsai_tools.pipelines.depth.lidar import deskew

    rig = default_rig()
    cones = _scene(6, 9.0)
    times = np.arange(AZIMUTHS) * (0.1e9 / AZIMUTHS)
    poses = np.column_stack([8.0 * times / 1e9, np.zeros(AZIMUTHS), np.zeros(AZIMUTHS)])
    lid = Lidar(cones, rig.lidar.T_base_lidar, LidarConfig(range_sigma=0.0, dropout=0.0))
    cloud = lid.sweep(poses, np.random.default_rng(0))
    hit = lid.last_hit_cone

    def pose_at(t):
        t = np.asarray(t, float)
        return np.column_stack([8.0 * t / 1e9, np.zeros(len(t)), np.zeros(len(t))])

    # the camera fires at the sweep's start; the cones ahead are swept about 50 ms later
    fixed = deskew(cloud, rig.lidar.T_base_lidar, 0, 0, pose_at)
    raw = deskew(cloud, rig.lidar.T_base_lidar, 0, 0, None)
    err_fixed, err_raw = [], []
    for i, c in enumerate(cones):
        sel = hit == i
        if sel.sum() < 3:
            continue
        truth = c.T_map_cone[0, 3]  # the car is at x = 0 at the reference time
        err_fixed.append(abs(fixed[sel, 0].mean() - truth))
        err_raw.append(abs(raw[sel, 0].mean() - truth))
    # what remains is the surface bias of a mean (about pi/4 of the radius)
    assert max(err_fixed) < 0.1 and min(err_raw) > 0.3


def test_pnp_with_exact_keypoints_within_1_percent() -> None:
    rig = default_rig()
    cones = _scene(8, 10.0)
    _, views = Renderer(cones, 0).render(rig.left, np.eye(4))
    boxes = _boxes(views, cones, rig.left, invert_T(rig.left.T_base_cam), rig.left.T_base_cam[:3, 3])
    err = _rel(PnPTier().estimate(FrameInput(0, 0, rig, boxes)), boxes, rig)
    assert np.isfinite(err).all() and err.max() <= 0.01


def test_stereo_depth_is_f_b_over_disparity() -> None:
    rig = default_rig()
    cones = _scene(6, 9.0)
    ren = Renderer(cones, 1)
    left, views = ren.render(rig.left, np.eye(4))
    right, _ = ren.render(rig.right, np.eye(4))
    boxes = _boxes(views, cones, rig.left, invert_T(rig.left.T_base_cam), rig.left.T_base_cam[:3, 3])
    frame = FrameInput(0, 0, rig, boxes, _Loader(left, right))
    est = StereoTier('full', 1).estimate(frame)
    got = 0
    for e, row in zip(est, boxes.itertuples()):
        if not e.ok:
            continue
        d = e.extra['disparity']
        z_feat = rig.left.fx * rig.baseline / d
        assert e.z == pytest.approx(z_feat + 0.6 * model_for(row.cls).body_base_radius)
        # and the disparity is the cone's true one (its depth is within the body's radius)
        z_true = (invert_T(rig.left.T_base_cam) @ np.array([row.pos_x, row.pos_y, 0.15, 1]))[2]
        assert abs(d - rig.left.fx * rig.baseline / z_true) < 0.6 + 0.02 * d
        got += 1
    assert got >= 4


def test_mono_bbox_error_follows_propagation() -> None:
    rig = default_rig()
    a, b = 190.0, -0.99
    curve = Curve(CurveFit(a, b, 100, 0, 0, 0), None, {'width': 1280, 'height': 720, 'fx': 530.0,
                                                       'fy': 530.0})
    rng = np.random.default_rng(0)
    for h in (12.0, 25.0, 50.0):
        z = a * h ** b
        sigma = 1.0
        y1 = 400.0 + rng.normal(0, sigma, 4000)
        y2 = 400.0 + h + rng.normal(0, sigma, 4000)
        boxes = pd.DataFrame({'box_id': np.arange(4000), 'cls': 'blue', 'x1': 600.0, 'x2': 610.0,
                              'y1': y1, 'y2': y2})
        est = MonoBBoxTier(curve).estimate(FrameInput(0, 0, rig, boxes))
        rel = np.array([e.z for e in est]) / z - 1
        predicted = abs(b) * math.sqrt(2) * sigma / h
        assert np.std(rel) == pytest.approx(predicted, rel=0.2)


def test_fit_curve_recovers_the_law_and_refuses_bad_data() -> None:
    from fsai_tools.pipelines.depth.base import DepthError

    rig = default_rig()
    rng = np.random.default_rng(1)
    h = rng.uniform(8, 150, 400)
    z = 0.498 * 720 ** 0.954 * h ** -0.954 * np.exp(rng.normal(0, 0.01, 400))
    z[:20] *= 1.6  # outliers
    curve, extra = fit_curve(h, z, np.array(['blue'] * 400), rig.left)
    assert curve.small.b == pytest.approx(-0.954, abs=0.01)
    assert curve.to_json()['small']['a_normalized_height'] == pytest.approx(0.498, rel=0.03)
    assert curve.small.n_rejected >= 18
    with pytest.raises(DepthError, match='need at least'):
        fit_curve(h[:5], z[:5], np.array(['blue'] * 5), rig.left)
    with pytest.raises(DepthError, match='non-positive'):
        fit_curve(np.r_[h, -1.0], np.r_[z, 3.0], np.array(['blue'] * 401), rig.left)


def test_eval_depth_on_a_simulated_run(sim_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / 'run'
    assert main(['fit-curve', str(sim_dataset), '--out', str(tmp_path / 'curve.json'), '--plot',
                 str(tmp_path / 'curve.png')]) == 0
    assert (tmp_path / 'curve.png').stat().st_size > 1000
    assert main(['eval-depth', str(sim_dataset), '--out', str(out), '--quiet', '--curve',
                 str(tmp_path / 'curve.json'), '--tiers',
                 'lidar,lidar-centroid,mono-bbox,mono-pnp,stereo-slender-top1,mono-stereo,3-tier,'
                 'recorded']) == 0
    rows = json.loads((out / 'table1.json').read_text())
    for r in rows:
        assert TABLE_FIELDS <= set(r)
        assert set(r['by_distance']) == {'0-5', '5-10', '10-15', '15-20', '20+'}
        assert 0 <= r['coverage'] <= 1
    by = {r['tier']: r for r in rows}
    assert by['lidar']['by_distance']['5-10']['avg_error_pct'] < 2
    assert by['3-tier']['coverage'] == 1.0
    assert by['recorded']['n_estimated'] > 0
    for name in ('table1.md', 'table1.tex', 'table1.csv', 'estimates.parquet',
                 'error_vs_distance.png', 'error_hist.png'):
        assert (out / name).is_file(), name
    tex = (out / 'table1.tex').read_text()
    assert r'\toprule' in tex and r'\bottomrule' in tex
    est = pd.read_parquet(out / 'estimates.parquet')
    assert {'frame', 'label', 'tier', 'x', 'y', 'range', 'z', 'reason'} <= set(est.columns)
    assert main(['eval-depth', str(sim_dataset), '--out', str(out), '--quiet']) == 1  # exists


def test_fusion_checks_do_not_regress(sim_dataset: Path, tmp_path: Path) -> None:
    """The fusions' comparison with their parts on the fixed simulated run, against the record."""
    res = run_eval_depth(DepthOptions(sim_dataset, tmp_path / 'run', progress=False))
    held = {f'{c["check"]} @ {c["bin"]}': c['ok'] for c in res['checks']}
    path = Path(__file__).parent / 'data' / 'depth_checks_sim0.json'
    expected = json.loads(path.read_text())
    regressions = [k for k, ok in expected.items() if ok and not held.get(k, False)]
    assert not regressions, regressions
    assert held['lidar leads within LiDAR range @ 5-10']


def test_detections_are_matched_and_false_ones_counted(sim_dataset: Path, tmp_path: Path) -> None:
    ds = Dataset(sim_dataset)
    lab = usable_labels(ds)
    rng = np.random.default_rng(0)
    det = lab[['frame', 'cls', 'x1', 'y1', 'x2', 'y2']].copy()
    det = det.sample(frac=0.9, random_state=0)           # 10 % missed
    det[['x1', 'y1', 'x2', 'y2']] += rng.normal(0, 0.5, (len(det), 4))
    det['score'] = rng.uniform(0.5, 1.0, len(det))
    false = pd.DataFrame({'frame': lab['frame'].iloc[:15].to_numpy(), 'cls': 'blue',
                          'x1': 5.0, 'y1': 5.0, 'x2': 25.0, 'y2': 30.0, 'score': 0.3})
    det = pd.concat([det, false], ignore_index=True)
    det['det_id'] = np.arange(len(det))
    det.to_parquet(tmp_path / 'detections.parquet')
    res = run_eval_depth(DepthOptions(sim_dataset, tmp_path / 'run', tiers=('lidar', 'mono-pnp'),
                                      boxes=str(tmp_path / 'detections.parquet'), progress=False))
    d = res['detections']
    assert d['false_detections'] == 15
    assert d['missed_cones'] == len(lab) - int(0.9 * len(lab) + 0.5)
    row = next(r for r in res['rows'] if r['tier'] == 'lidar')
    assert row['n'] == len(lab)
    assert row['missing_reasons']['no box (missed by the detector)'] == d['missed_cones']


def test_bad_input(sim_dataset: Path, tmp_path: Path) -> None:
    rig = default_rig()
    boxes = pd.DataFrame({'box_id': [0, 1, 2], 'cls': 'blue', 'x1': [-50.0, 100.0, 2000.0],
                          'y1': [300.0, 300.0, 300.0], 'x2': [-10.0, 120.0, 2100.0],
                          'y2': [340.0, 300.0, 340.0]})
    curve = Curve(CurveFit(190, -1, 10, 0, 0, 0), None, {'width': 1280, 'height': 720,
                                                         'fx': 530.0, 'fy': 530.0})
    est = MonoBBoxTier(curve).estimate(FrameInput(0, 0, rig, boxes))
    assert [e.reason for e in est] == ['box outside the image', 'zero-size box',
                                       'box outside the image']
    est = LidarTier().estimate(FrameInput(0, 0, rig, boxes, _Loader(None, None, None)))
    assert all(e.reason == 'frame has no cloud' for e in est)
    other = Curve(CurveFit(190, -1, 10, 0, 0, 0), None, {'width': 640, 'height': 360, 'fx': 265.0,
                                                         'fy': 265.0})
    other.save(tmp_path / 'other.json')
    assert main(['eval-depth', str(sim_dataset), '--out', str(tmp_path / 'x'), '--curve',
                 str(tmp_path / 'other.json'), '--quiet']) == 1
    assert not (tmp_path / 'x').exists()
    (tmp_path / 'junk.json').write_text('{"a": 1}')
    from fsai_tools.pipelines.depth.base import DepthError
    with pytest.raises(DepthError, match='not a curve file'):
        load_curve(tmp_path / 'junk.json')
    # an unknown tier is refused by the option's type: bad usage (2), before anything runs
    assert main(['eval-depth', str(sim_dataset), '--out', str(tmp_path / 'y'), '--tiers',
                 'lidar,warp-drive']) == 2


def test_compare_flags_a_real_change(sim_dataset: Path, tmp_path: Path) -> None:
    for name, noise in (('a', '0'), ('b', '3')):
        assert main(['eval-depth', str(sim_dataset), '--out', str(tmp_path / name), '--quiet',
                     '--tiers', 'mono-bbox,lidar', '--box-noise-px', noise]) == 0
    assert main(['compare', str(tmp_path / 'a'), str(tmp_path / 'b'), '--json',
                 str(tmp_path / 'c.json')]) == 0
    res = {r['tier']: r for r in json.loads((tmp_path / 'c.json').read_text())['rows']}
    assert res['mono-bbox']['verdict'] == 'worse' and res['mono-bbox']['paired']
    lo, hi = res['mono-bbox']['avg_error_pct_change_ci95']
    assert lo > 0 and lo <= res['mono-bbox']['avg_error_pct_change'] <= hi
    assert main(['compare', str(tmp_path / 'a'), str(tmp_path / 'a')]) == 0


def test_the_registry_builds_every_tier_and_its_fusions_from_their_parts() -> None:
    from fsai_tools.errors import FsaiError
    from fsai_tools.pipelines.depth.registry import (
        DEFAULT_TIERS,
        FUSIONS,
        REGISTRY,
        TIER_NAMES,
        build_tiers,
        spec,
    )

    curve = Curve(CurveFit(600.0, -1.0, 10, 0, 0.0, 0.0), None, {})
    tiers = build_tiers(TIER_NAMES, curve, pd.DataFrame({'frame': [], 'cls': [], 'x': [],
                                                         'y': []}))
    assert [t.name for t in tiers] == list(TIER_NAMES)
    by = dict(zip(TIER_NAMES, tiers))
    for name, parts in FUSIONS.items():
        assert all(p in REGISTRY for p in parts)
        # a fusion shares its parts' objects (so a frame computes each part once)
        assert [id(getattr(by[name], a)) for a in vars(by[name])] == [id(by[p]) for p in parts]
        assert REGISTRY[name].needs_curve >= any(REGISTRY[p].needs_curve for p in parts)
    assert 'recorded' not in DEFAULT_TIERS and set(DEFAULT_TIERS) < set(TIER_NAMES)
    with pytest.raises(FsaiError, match='needs a depth curve'):
        build_tiers(['3-tier'])
    with pytest.raises(FsaiError, match="unknown tier 'sonar'; tiers: lidar, "):
        spec('sonar')


def test_tier_estimates_are_eval_depths_rows(sim_dataset: Path, tmp_path: Path) -> None:
    """What eval-slam --cones TIER gets: the same rows eval-depth writes for that tier."""
    from fsai_tools.evals.depth import tier_estimates

    est = tier_estimates(Dataset(sim_dataset), 'lidar', workers=1)
    run_eval_depth(DepthOptions(sim_dataset, tmp_path / 'run', tiers=('lidar',), progress=False,
                                workers=1))
    ref = pd.read_parquet(tmp_path / 'run' / 'estimates.parquet')
    assert list(est.columns) == list(ref.columns)
    cols = ['frame', 'label', 'x', 'y', 'rel_error']
    pd.testing.assert_frame_equal(est[cols].reset_index(drop=True), ref[cols], check_dtype=False)
    assert np.isfinite(est['x']).mean() > 0.5


def test_a_new_tier_is_one_class_and_one_registry_entry(sim_dataset: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """docs/architecture.md's worked example: eval-depth runs and reports a tier only the registry names."""
    from fsai_tools.pipelines.depth.base import Estimate
    from fsai_tools.pipelines.depth.registry import REGISTRY, TierSpec

    class FixedTier:               # every cone 8 m straight ahead
        name = 'fixed-8m'

        def estimate(self, frame: FrameInput) -> list[Estimate]:
            return [Estimate(r.box_id, 8.0, 0.0, 8.0) for r in frame.rows]

    monkeypatch.setitem(REGISTRY, 'fixed-8m', TierSpec(
        'fixed-8m', 'Baseline', 'A constant', '8 m', lambda inputs, parts: FixedTier()))
    res = run_eval_depth(DepthOptions(sim_dataset, tmp_path / 'run', tiers=('fixed-8m', 'lidar'),
                                      progress=False, workers=1, max_frames=4))
    rows = json.loads((tmp_path / 'run' / 'table1.json').read_text())
    assert [r['tier'] for r in rows] == ['fixed-8m', 'lidar']
    assert rows[0]['pipeline'] == 'Baseline' and rows[0]['coverage'] == 1.0
    assert json.dumps(res['rows'][0].to_json(), default=float) == json.dumps(rows[0])
