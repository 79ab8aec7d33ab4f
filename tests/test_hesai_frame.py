"""Hesai clouds in the Hesai driver frame: crafted packets, a simulated Pandar40P mounted with
a real yaw in /tf_static, datasets ingested in fsai's old frame."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from bagfactory import pandar_scan
from scipy.spatial import cKDTree

from fsai_tools.cli import main
from fsai_tools.datasets.bags import BagSource
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.msgtypes import PANDAR_SCAN
from fsai_tools.datasets.packets import HESAI_FRAME, OLD_HESAI_FRAME, VELODYNE_FRAME, make_decoder
from fsai_tools.datasets.packets import pandar as pd40
from fsai_tools.datasets.sim.lidar import LidarConfig
from fsai_tools.datasets.sim.scene import SceneConfig, _levels, build_scene, ray_hits
from fsai_tools.datasets.sim.simulate import SimOptions, pandar_rig, simulate
from fsai_tools.datasets.sim.track import load_track
from fsai_tools.datasets.sim.vehicle import DriveConfig, drive
from fsai_tools.geometry import transform_points, world_to_vehicle
from fsai_tools.rig import Lidar, default_rig, mount_pose

TRACK, SEED, SECONDS = 'random:43', 43, 1.0
MOUNT = (1.2, 0.3, 0.5, 90.0)            # x, y, z (m), yaw (deg) of the Pandar40P on base_link
REAL = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'real-lidar'


def test_crafted_packet_azimuth_0_is_y_and_90_is_x(tmp_path: Path) -> None:
    """One return of a laser without angle corrections: azimuth 0 -> (0, r, 0), 90 -> (r, 0, 0)."""
    el = np.linspace(15.0, -25.0, 40)
    el[0] = 0.0                                   # laser 1: elevation 0, azimuth offset 0
    az = np.full(40, -1.042)
    az[0] = 0.0
    csv = tmp_path / 'cal.csv'
    pd40.write_calibration(pd40.PandarCalibration(el, az, 'test'), csv)
    r = 12.34
    dist = np.zeros((10, 40))
    dist[0, 0] = dist[1, 0] = dist[2, 0] = r       # blocks at azimuth 0, 90 and 225 deg
    block_az = np.array([0, 9000, 22500] + [100 * k for k in range(7)])
    pkt = pd40.encode_packet(block_az, dist, np.full((10, 40), 50))
    scan = pandar_scan([pkt], 10**18, frame_id='hesai_top')
    sweeps = make_decoder(PANDAR_SCAN, '/pandar_packets', csv).feed(scan, 0)
    pts = sweeps[0].points
    assert sweeps[0].frame_id == 'hesai_top' and len(pts) == 3
    got = np.stack([pts[k] for k in 'xyz'], axis=1).astype(float)
    s = np.sqrt(0.5)
    exp = np.array([[0.0, r, 0.0], [r, 0.0, 0.0], [-r * s, -r * s, 0.0]])
    assert np.abs(got - exp).max() < 1e-4, got


@pytest.mark.skipif(not REAL.is_dir(), reason=f'{REAL} is absent')
def test_real_pandar40p_is_the_old_sweep_turned_90_deg() -> None:
    """On the real recording the driver-frame sweep is fsai's old sweep turned +90 deg about z
    (the turn under which the old sweeps matched nebula's cloud of the same packets)."""
    cal = pd40.PandarCalibration.read(REAL / 'Pandar40P.csv')
    with BagSource([REAL / 'nebula_pandar40p']) as src:
        msg = next(iter(src.messages(list(src.topics)))).msg
    raw = np.stack([np.asarray(p.data, np.uint8)[:p.size] for p in msg.packets])
    pts, _, block_az = pd40.decode_packets(raw, np.zeros(len(raw)), cal)
    laser = np.argsort(cal.ring)[pts['ring']]
    a = np.radians(block_az / 100.0 + cal.azimuth_deg[laser])
    xy = np.hypot(pts['x'].astype(float), pts['y'])
    old = np.stack([xy * np.cos(a), -xy * np.sin(a)], axis=1)      # x to azimuth 0
    turned = old @ np.array([[0.0, -1.0], [1.0, 0.0]]).T           # +90 deg about z
    assert np.abs(turned - np.stack([pts['x'], pts['y']], axis=1)).max() < 1e-4


def _cast(cones: list, origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Range along map-frame rays to the ground or the nearest cone (the simulator's cones
    within 60 m of the sweep's ``centre``)."""
    with np.errstate(divide='ignore', invalid='ignore'):
        best = np.where(dirs[:, 2] < -1e-6, -origin[:, 2] / dirs[:, 2], np.inf)
    for c in cones:
        if np.hypot(*(c.T_map_cone[:2, 3] - centre[:2])) >= 60:
            continue
        t_cm = np.linalg.inv(c.T_map_cone)
        best = np.minimum(best, ray_hits(c.model, origin @ t_cm[:3, :3].T + t_cm[:3, 3],
                                         dirs @ t_cm[:3, :3].T))
    return best


@pytest.fixture(scope='module')
def pandar_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """simulate --lidar-packets --lidar-model pandar40p with the LiDAR yawed 90 deg in the rig
    (so in /tf_static), noise-free, upright cones; ingested LiDAR-only by the CLI."""
    d = tmp_path_factory.mktemp('hesai')
    rig = default_rig()
    x, y, z, yaw = MOUNT
    rig.lidar = Lidar(mount_pose(x, y, z, yaw_deg=yaw), 'Pandar40P', 'pandar_top')
    simulate(SimOptions(track=TRACK, out=d / 'bag', seed=SEED, duration=SECONDS,
                        rig=pandar_rig(rig, default_mount=False), lidar_packets=True,
                        lidar_model='pandar40p', lidar=LidarConfig(range_sigma=0.0, dropout=0.0),
                        scene=SceneConfig(knocked_share=0.0, displaced_share=0.0),
                        progress=False))
    assert main(['ingest', str(d / 'bag'), '--out', str(d / 'ds'), '--frames-from', 'lidar',
                 '--lidar-calibration', str(d / 'bag' / 'Pandar40P.csv'), '--quiet']) == 0
    return d


def _base_link_hits(ds: Dataset, frame: int, turn_deg: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sweep's points in base_link (through the dataset's tf mounting), their firing times
    and ranges; ``turn_deg`` first turns the cloud about z (a wrong frame)."""
    c = ds.load_cloud(frame)
    p = np.stack([c[k] for k in 'xyz'], axis=1).astype(float)
    t = np.radians(turn_deg)
    p[:, :2] = p[:, :2] @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]).T
    t_ns = int(ds.frames.loc[ds.frames['frame'] == frame, 't_ns'].iloc[0]) + np.round(
        c['time'].astype(float) * 1e9).astype(np.int64)
    # the simulator casts a block's 40 lasers at the block's time; the decoder puts each at
    # its own firing time, up to 55 us earlier (Hesai's table): cast at the block's time
    cal = pd40.nominal_calibration()
    t_ns += np.round(pd40.FIRING_US[np.argsort(cal.ring)[c['ring']]] * 1e3).astype(np.int64)
    return transform_points(ds.rig.lidar.T_base_lidar, p), t_ns, np.linalg.norm(p, axis=1)


def scene_check(ds: Dataset, track_name: str, seed: int, seconds: float, frames: list[int]
                ) -> dict:
    """Every decoded ray against the simulated scene (map frame, through the dataset's tf
    and the true pose), and each cone's points against its true surface in base_link."""
    track = load_track(track_name)
    cones = build_scene(track, seed, SceneConfig(knocked_share=0.0, displaced_share=0.0))
    traj = drive(track, seconds, 1, seed, DriveConfig())
    world = np.array([c.position for c in cones])[:, :2]
    cls_of = np.array([c.cls for c in cones])
    res = {'sweeps': len(frames), 'rays': 0, 'off_scene': 0, 'unexplained': 0,
           'cone_points': 0, 'worst_cone_error_m': 0.0, 'old_frame_cone_share': 0.0}
    for f in frames:
        for turn in (0.0, -90.0):           # -90: the old frame, which must not fit
            p_b, t_ns, rng = _base_link_hits(ds, int(f), turn)
            pose = traj.pose_at(t_ns)
            if turn == 0.0:                 # every ray ends on the scene (map frame, ray cast)
                c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
                rot = np.zeros((len(t_ns), 3, 3))
                rot[:, 0, 0], rot[:, 0, 1], rot[:, 2, 2] = c, -s, 1
                rot[:, 1, 0], rot[:, 1, 1] = s, c
                origin_b = ds.rig.lidar.T_base_lidar[:3, 3]
                d_b = (p_b - origin_b) / rng[:, None]
                origin = np.einsum('nij,j->ni', rot, origin_b)
                origin[:, :2] += pose[:, :2]
                d_map = np.einsum('nij,nj->ni', rot, d_b)
                centre = origin.mean(axis=0)
                bad = np.nonzero(np.abs(_cast(cones, origin, d_map, centre) - rng) > 0.01)[0]
                # a ray grazing a cone's silhouette may flip between hit and miss with the
                # float32 rounding of the point: it must match within a 1 mm sideways nudge
                for k in bad:
                    side = np.cross(d_map[k], [0.0, 0.0, 1.0])
                    side *= 0.001 / max(rng[k], 1.0) / np.linalg.norm(side)
                    alt = _cast(cones, np.repeat(origin[k:k + 1], 2, axis=0),
                                np.array([d_map[k] - side, d_map[k] + side]), centre)
                    res['unexplained'] += int(np.abs(alt - rng[k]).min() >= 0.01)
                res['rays'] += len(rng)
                res['off_scene'] += len(bad)
            # the nearest true cone, in base_link at each point's firing time: the point's
            # distance from its axis is the cone's radius at the point's height
            up = p_b[:, 2] > 0.03                               # off the ground
            p_up, pose_up = p_b[up], pose[up]
            c, s = np.cos(pose_up[:, 2]), np.sin(pose_up[:, 2])
            p_map = pose_up[:, :2] + np.stack([c * p_up[:, 0] - s * p_up[:, 1],
                                               s * p_up[:, 0] + c * p_up[:, 1]], axis=1)
            k = cKDTree(world).query(p_map)[1]
            axis = world_to_vehicle(pose_up, world[k])          # the cone's axis in base_link
            dist = np.hypot(*(p_up[:, :2] - axis).T)
            err = np.full(len(p_up), np.inf)
            for cls in set(cls_of[np.unique(k)]):
                lv_z, lv_r, _ = _levels(cones[int(np.nonzero(cls_of == cls)[0][0])].model)
                sel = (cls_of[k] == cls) & (p_up[:, 2] > lv_z[0] + 0.01) & (p_up[:, 2] < lv_z[-1])
                err[sel] = np.abs(dist[sel] - np.interp(p_up[sel, 2], lv_z, lv_r))
            hit = np.isfinite(err) & (dist < 0.5)               # on a cone's body
            if turn == 0.0:
                res['cone_points'] += int(hit.sum())
                res['worst_cone_error_m'] = max(res['worst_cone_error_m'],
                                                float(err[hit].max()) if hit.any() else 0.0)
            elif hit.any():
                res['old_frame_cone_share'] = max(res['old_frame_cone_share'],
                                                  float((err[hit] < 0.02).mean()))
    res['rays_within_1cm'] = 1 - res['off_scene'] / max(res['rays'], 1)
    return res


def test_tf_mounting_puts_simulated_cones_at_their_true_place(pandar_run: Path) -> None:
    """The yaw in /tf_static applies unchanged: every decoded point lands on the ground or a
    cone, and each cone's points on its true surface in base_link within 2 cm."""
    ds = Dataset(pandar_run / 'ds')
    assert ds.meta['cloud_frame'] == HESAI_FRAME and ds.cloud_frame_note() is None
    assert ds.rig.lidar.frame_id == 'pandar_top' and ds.rig.lidar.model == 'Pandar40P'
    x, y, z, yaw = MOUNT
    assert np.allclose(ds.rig.lidar.T_base_lidar, mount_pose(x, y, z, yaw_deg=yaw), atol=1e-6)
    res = scene_check(ds, TRACK, SEED, SECONDS, [0, 6])
    assert res['unexplained'] == 0 and res['rays_within_1cm'] > 0.999, res
    assert res['cone_points'] > 300 and res['worst_cone_error_m'] < 0.02, res
    assert res['old_frame_cone_share'] < 0.5, res      # the old frame puts the cones elsewhere


def test_cli_default_pandar_mount_and_refusals(tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    """Without --rig the Pandar40P faces forward (yaw -90 in /tf_static); a Pandar cloud
    without packets and an unknown model are refused in one line."""
    lid = pandar_rig(default_rig(), default_mount=True).lidar
    assert lid.frame_id == 'hesai' and lid.model == 'Pandar40P'
    # the Hesai frame's +y (azimuth 0) points along base_link's +x
    assert np.allclose(lid.T_base_lidar[:3, :3] @ [0, 1, 0], [1, 0, 0], atol=1e-9)
    assert main(['simulate', '--out', str(tmp_path / 'a'), '--lidar-model', 'pandar40p',
                 '--duration', '1', '--quiet']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'add --lidar-packets' in err[0]
    assert main(['simulate', '--out', str(tmp_path / 'b'), '--lidar-packets', '--lidar-model',
                 'hdl64', '--quiet']) == 2
    assert not (tmp_path / 'a').exists() and not (tmp_path / 'b').exists()


def _as_old(src: Path, dst: Path) -> None:
    """The dataset as an fsai before cloud_frame wrote it: no key, sweeps x to azimuth 0."""
    shutil.copytree(src, dst)
    meta = json.loads((dst / 'dataset.json').read_text())
    del meta['cloud_frame']
    (dst / 'dataset.json').write_text(json.dumps(meta, indent=2))
    for f in (dst / 'clouds').iterdir():
        a = np.load(f)
        x = a['x'].copy()
        a['x'], a['y'] = a['y'], -x                 # turned -90 deg about z
        np.save(f, a)


def test_old_frame_datasets_are_read_and_named(pandar_run: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    new, old = pandar_run / 'ds', tmp_path / 'old'
    _as_old(new, old)
    ds_new, ds_old = Dataset(new), Dataset(old)
    assert ds_old.cloud_frame == OLD_HESAI_FRAME and ds_new.cloud_frame == HESAI_FRAME
    for f in (0, 4):
        a, b = ds_new.load_cloud(f), ds_old.load_cloud(f)
        assert all(np.array_equal(a[k], b[k]) for k in ('x', 'y', 'z', 'ring'))
    capsys.readouterr()
    for args in (['show', str(old), '--frames', '0', '--out', str(tmp_path / 'look')],
                 ['eval-depth', str(old), '--out', str(tmp_path / 'ev'), '--max-frames', '4',
                  '--quiet']):
        assert main(args) == 0
        err = [ln for ln in capsys.readouterr().err.splitlines() if 'azimuth 0' in ln]
        assert len(err) == 1 and str(old) in err[0] and 'ingest the recording again' in err[0]
    # the same run on the dataset in the driver frame: the same table, no note
    assert main(['eval-depth', str(new), '--out', str(tmp_path / 'ev_new'), '--max-frames', '4',
                 '--quiet']) == 0
    assert 'azimuth 0' not in capsys.readouterr().err
    rows = [json.loads((tmp_path / d / 'table1.json').read_text()) for d in ('ev', 'ev_new')]
    assert [r['avg_error_pct'] for r in rows[0]] == [r['avg_error_pct'] for r in rows[1]]
    # an old camera-bag dataset recorded a VLP16 model for any packets: 40 rings name a Hesai
    meta = json.loads((old / 'dataset.json').read_text())
    meta['topics']['lidar'] = '/sensing/lidar/top/packets'
    (old / 'rig.yaml').write_text((old / 'rig.yaml').read_text().replace('Pandar40P', 'VLP16'))
    (old / 'dataset.json').write_text(json.dumps(meta))
    assert Dataset(old).cloud_frame == VELODYNE_FRAME      # up to ring 27: the lasers above 0
    first = old / 'clouds' / '000000.npy'                  # deg see nothing in the simulator
    a = np.load(first)
    a['ring'][:50] = 36                                    # a real scene: the +8 deg laser
    np.save(first, a)
    assert Dataset(old).cloud_frame == OLD_HESAI_FRAME
    # an old Velodyne packet dataset (16 rings) needs no turn
    for f in (old / 'clouds').iterdir():
        a = np.load(f)
        a['ring'] %= 16
        np.save(f, a)
    assert Dataset(old).cloud_frame == VELODYNE_FRAME and Dataset(old).cloud_frame_note() is None
