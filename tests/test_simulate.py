"""The simulator: exact geometry, determinism, and bags that ingest with no options."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from fsai_tools.cli import main
from fsai_tools.cones import model_for
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.sim.camera import Renderer
from fsai_tools.datasets.sim.lidar import AZIMUTHS, Lidar, LidarConfig
from fsai_tools.datasets.sim.scene import SceneCone, build_scene, ray_hits
from fsai_tools.datasets.sim.track import BUNDLED, load_track, random_track
from fsai_tools.datasets.sim.vehicle import MAX_STEER, TRUTH_HZ, WHEELBASE, drive
from fsai_tools.geometry import invert_T, make_T, rpy_to_matrix, transform_points
from fsai_tools.rig import default_rig


def _cone(cid: int, cls: str, x: float, y: float) -> SceneCone:
    return SceneCone(cid, cls, make_T(rpy_to_matrix(0, 0, 0.3 * cid), [x, y, 0.0]), False, False)


def _row_of_cones() -> list[SceneCone]:
    cones = []
    for k, d in enumerate((4.0, 5.0, 7.0, 9.0, 12.0, 15.0, 18.0, 25.0)):
        side = 1.6 if k % 2 else -1.6
        cones.append(_cone(k, ('blue', 'yellow', 'orange', 'large_orange')[k % 4], d, side))
    return cones


def test_bundled_and_random_tracks() -> None:
    for name in BUNDLED:
        t = load_track(name)
        assert len(t.cones) > 10 and t.length > 50
    t = random_track(3)
    blue = t.cones[t.cones['cls'] == 'blue'][['x', 'y']].to_numpy()
    yellow = t.cones[t.cones['cls'] == 'yellow'][['x', 'y']].to_numpy()
    from scipy.spatial import cKDTree
    width = cKDTree(yellow).query(blue)[0]
    assert width.min() >= 3.0
    for side in (blue, yellow):
        gaps = np.hypot(*np.diff(np.vstack([side, side[:1]]), axis=0).T)
        assert gaps.max() <= 5.0 + 1e-6
    assert random_track(3).cones.equals(t.cones)


def test_user_csv_without_header(tmp_path: Path) -> None:
    rows = [f'{c},{x},{y},0,0,0,0' for c, x, y in
            [('blue', x, 2.0) for x in range(0, 60, 4)]
            + [('yellow', x, -2.0) for x in range(0, 60, 4)]]
    (tmp_path / 'straight.csv').write_text('\n'.join(rows))
    t = load_track(str(tmp_path / 'straight.csv'))
    assert len(t.cones) == 30 and t.cones['cone_id'].tolist() == list(range(30))


def test_vehicle_limits_and_events() -> None:
    track = load_track('small_track')
    tr = drive(track, None, 1, seed=1)
    dt = np.diff(tr.t_ns) / 1e9
    assert np.allclose(dt, 1 / TRUTH_HZ)
    limit = np.abs(tr.v) * math.tan(MAX_STEER) / WHEELBASE + 1e-9
    assert (np.abs(tr.wz) <= limit).all()
    # stays on the centreline and drifts in odometry, differently per seed
    from scipy.spatial import cKDTree
    assert cKDTree(track.path).query(np.column_stack([tr.x, tr.y]))[0].max() < 0.6
    drift = np.hypot(tr.x - tr.odom_x, tr.y - tr.odom_y)[-1]
    assert 0.02 < drift < 5
    assert not np.allclose(drive(track, None, 1, seed=2).odom_x[-100:], tr.odom_x[-100:])
    skid = drive(load_track('skidpad'), None, 1, seed=0)
    turn = np.unwrap(skid.yaw)
    i_mid = int(np.argmin(turn))  # right laps first: yaw goes down by two turns, then up
    assert turn[i_mid] - turn[0] == pytest.approx(-4 * math.pi, abs=0.6)
    assert turn[-1] - turn[i_mid] == pytest.approx(4 * math.pi, abs=0.6)


def test_lidar_hits_lie_on_the_cone_surface() -> None:
    cone = _cone(0, 'blue', 5.0 + 1.6, 0.0)  # 5 m ahead of the LiDAR on the nose (x = 1.6)
    rig = default_rig()
    lid = Lidar([cone], rig.lidar.T_base_lidar, LidarConfig(range_sigma=0.03, dropout=0.0))
    pts = lid.sweep(np.zeros((AZIMUTHS, 3)), np.random.default_rng(0))
    on = lid.last_hit_cone == 0
    xyz = np.stack([pts['x'], pts['y'], pts['z']], axis=1)[on].astype(float)
    assert on.sum() >= 6 and len(set(pts["ring"][on])) >= 2
    local = transform_points(invert_T(cone.T_map_cone) @ rig.lidar.T_base_lidar, xyz)
    m = model_for('blue')
    body = local[:, 2] > m.plate_thickness + 0.01
    r = np.hypot(local[body, 0], local[body, 1])
    # distance to the surface is the ray's noise projected onto the surface normal: within 3 sigma
    resid = r - m.body_radius(local[body, 2])
    assert np.abs(resid).max() < 0.09 and abs(resid.mean()) < 0.015


def test_rings_on_far_cones() -> None:
    cones = _row_of_cones()
    rig = default_rig()
    lid = Lidar(cones, rig.lidar.T_base_lidar, LidarConfig(range_sigma=0.0, dropout=0.0))
    pts = lid.sweep(np.zeros((AZIMUTHS, 3)), np.random.default_rng(0))
    lidar_x = rig.lidar.T_base_lidar[0, 3]
    for i, c in enumerate(cones):
        rings = set(pts['ring'][lid.last_hit_cone == i])
        dist = math.hypot(c.T_map_cone[0, 3] - lidar_x, c.T_map_cone[1, 3])
        if dist > 10.5 and c.cls != 'large_orange':
            assert len(rings) < 2, (dist, rings)
        if dist < 4.5:
            assert len(rings) >= 2, (dist, rings)


def test_ray_hits_brute_force_window() -> None:
    track = load_track('small_track')
    cones = build_scene(track, 0)
    rig = default_rig()
    lid = Lidar(cones, rig.lidar.T_base_lidar)
    tr = drive(track, 3.0, 1, 0)
    poses = tr.pose_at(tr.t_ns[-1] - np.arange(AZIMUTHS)[::-1] * 55_555)
    a = lid.sweep(poses, np.random.default_rng(1))
    b = lid.sweep(poses, np.random.default_rng(1), brute_force=True)
    assert np.array_equal(a, b)
    o = np.array([[-3.0, 0.0, 0.1]])
    assert ray_hits(model_for('yellow'), o, np.array([[1.0, 0, 0]]))[0] == pytest.approx(
        3.0 - float(model_for('yellow').body_radius(0.1)), abs=1e-9)


def _jpeg(img: np.ndarray) -> np.ndarray:
    return cv2.imdecode(cv2.imencode('.jpg', img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1],
                        cv2.IMREAD_COLOR).astype(int)


def test_boxes_match_each_cones_own_pixels_in_the_jpeg() -> None:
    cones = _row_of_cones()
    ren = Renderer(cones, 0)
    rig = default_rig()
    pose = np.eye(4)
    full, views = ren.render(rig.left, pose)
    checked = 0
    for v in views:
        if v.visible_fraction < 0.999 or v.truncated:
            continue
        without, _ = ren.render(rig.left, pose, skip=frozenset({v.index}))
        # only this cone was removed, so every pixel that changed is one of its own
        diff = np.abs(_jpeg(full) - _jpeg(without)).max(axis=2) > 24
        ys, xs = np.nonzero(diff)
        own = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
        assert np.abs(own - v.box).max() <= 2.0, (v.index, own, v.box)
        checked += 1
    assert checked >= 5


def test_occlusion_and_truncation_flags() -> None:
    rig = default_rig()
    front = _cone(0, 'blue', 6.0, 0.06)
    behind = _cone(1, 'yellow', 7.0, 0.1)
    edge = _cone(2, 'orange', 4.0, 4.4)
    _, views = Renderer([front, behind, edge], 0).render(rig.left, np.eye(4))
    v = {x.index: x for x in views}
    assert v[0].visible_fraction > 0.99 and not v[0].truncated
    assert v[1].visible_fraction < 0.9
    assert v[2].truncated


def test_sift_disparity_on_a_cone_matches_the_truth() -> None:
    rig = default_rig()
    cone = _cone(0, 'orange', 6.0, 0.2)
    ren = Renderer([cone], 0)
    left, vl = ren.render(rig.left, np.eye(4))
    ids_l = ren.last_ids.copy()
    right, _ = ren.render(rig.right, np.eye(4))
    left, right = _jpeg(left).astype(np.uint8), _jpeg(right).astype(np.uint8)
    sift = cv2.SIFT_create()
    x1, y1, x2, y2 = vl[0].box.astype(int)
    pad = 25
    win = (slice(max(y1 - pad, 0), y2 + pad), slice(max(x1 - 60, 0), x2 + pad))
    kl, dl = sift.detectAndCompute(cv2.cvtColor(left[win], cv2.COLOR_BGR2GRAY), None)
    kr, dr = sift.detectAndCompute(cv2.cvtColor(right[win], cv2.COLOR_BGR2GRAY), None)
    matches = cv2.BFMatcher().knnMatch(dl, dr, k=2)
    disp = []
    for pair in matches:
        if len(pair) < 2 or pair[0].distance > 0.8 * pair[1].distance:
            continue
        pl, pr = kl[pair[0].queryIdx].pt, kr[pair[0].trainIdx].pt
        u, v = int(pl[0]) + win[1].start, int(pl[1]) + win[0].start
        if abs(pl[1] - pr[1]) <= 1.0 and ids_l[v, u] == 1:
            disp.append(pl[0] - pr[0])
    assert len(disp) >= 3
    t_cam = invert_T(rig.left.T_base_cam)
    z = transform_points(t_cam, np.array([[6.0, 0.2, 0.15]]))[0, 2]
    true = rig.left.fx * rig.baseline / z
    assert abs(np.median(disp) - true) <= 0.5, (np.median(disp), true)


def test_same_seed_same_messages_and_ingest_without_options(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    for name in ('a', 'b'):
        assert main(['simulate', '--track', 'small_track', '--out', str(tmp_path / name),
                     '--seed', '3', '--duration', '2', '--quiet', '--stack-output']) == 0
    raws = []
    for name in ('a', 'b'):
        with AnyReader([tmp_path / name]) as r:
            raws.append([(c.topic, t, bytes(raw)) for c, t, raw in r.messages()])
    assert raws[0] == raws[1] and len(raws[0]) > 200
    assert main(['simulate', '--track', 'small_track', '--out', str(tmp_path / 'c'),
                 '--seed', '4', '--duration', '2', '--quiet']) == 0
    with AnyReader([tmp_path / 'c']) as r:
        other = [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]
    assert other != raws[0]
    assert main(['ingest', str(tmp_path / 'a'), '--out', str(tmp_path / 'ds'), '--quiet']) == 0
    ds = Dataset(tmp_path / 'ds')
    lab = ds.labels
    assert len(ds.frames) == 19 and len(lab) > 50
    assert (lab['source'] == 'bag').all() and lab['x1'].notna().all()
    upright = lab[~lab['knocked_over']]
    assert upright['kp0_u'].notna().all()
    assert (ds.root / 'recorded_cones.parquet').is_file()
    assert (ds.odometry['source'] == 'recorded').any()
    # labels point at map cones: the vehicle-frame position maps to the world map position
    cones = pd.read_csv(ds.root / 'map.csv')
    f = ds.frames.set_index('frame')
    r = lab.iloc[0]
    x, y, yaw = f.loc[r['frame'], ['true_x', 'true_y', 'true_yaw']]
    wx = x + math.cos(yaw) * r['pos_x'] - math.sin(yaw) * r['pos_y']
    wy = y + math.sin(yaw) * r['pos_x'] + math.cos(yaw) * r['pos_y']
    assert np.hypot(cones['x'] - wx, cones['y'] - wy).min() < 0.01


def test_faults_stale_rig_and_time_offset(tmp_path: Path) -> None:
    from fsai_tools.rig import mount_pose, save_rig, with_mounts

    rig = default_rig()
    stale = with_mounts(rig, lidar=mount_pose(1.6, 0.03, 0.4, yaw_deg=2.0))
    save_rig(stale, tmp_path / 'stale.yaml')
    assert main(['simulate', '--out', str(tmp_path / 'bag'), '--duration', '2', '--quiet',
                 '--advertise-rig', str(tmp_path / 'stale.yaml'), '--time-offset-ms', '30']) == 0
    assert main(['ingest', str(tmp_path / 'bag'), '--out', str(tmp_path / 'ds'), '--quiet',
                 '--tolerance-ms', '50']) == 0
    ds = Dataset(tmp_path / 'ds')
    assert np.allclose(ds.rig.lidar.T_base_lidar, stale.lidar.T_base_lidar, atol=1e-6)
    assert np.allclose(ds.frames['dt_cloud_ms'], -30.0, atol=0.01)
