"""``fsai simulate --lidar-packets``: VLP-16 packets decoded back onto the simulator's geometry."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree

from fsai_tools.cli import main
from fsai_tools.datasets.bags import BagSource
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.packets import VELODYNE_SCAN, make_decoder
from fsai_tools.datasets.packets.velodyne import (
    LASER_US,
    SEQUENCE_US,
    encode_vlp16_packets,
    laser_of_ring,
)
from fsai_tools.datasets.sim.lidar import (
    AZIMUTHS,
    PACKET_START_CDEG,
    PACKET_STEP_CDEG,
    Lidar,
    LidarConfig,
)
from fsai_tools.datasets.sim.scene import SceneConfig, build_scene, ray_hits
from fsai_tools.datasets.sim.simulate import SimOptions, _Msgs, simulate
from fsai_tools.datasets.sim.track import load_track
from fsai_tools.datasets.sim.vehicle import DriveConfig, drive
from fsai_tools.rig import default_rig

TRACK, SEED, SECONDS = 'random:31', 31, 1.6


def _cast(cones: list, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range along each map-frame ray to the ground or the nearest cone, and the cone hit."""
    with np.errstate(divide='ignore', invalid='ignore'):
        best = np.where(dirs[:, 2] < -1e-6, -origin[:, 2] / dirs[:, 2], np.inf)
    hit = np.full(len(dirs), -1)
    mean = origin.mean(axis=0)
    for i, c in enumerate(cones):
        if np.hypot(*(c.T_map_cone[:2, 3] - mean[:2])) > 60:
            continue
        t_cm = np.linalg.inv(c.T_map_cone)
        t = ray_hits(c.model, origin @ t_cm[:3, :3].T + t_cm[:3, 3], dirs @ t_cm[:3, :3].T)
        closer = t < best
        best = np.where(closer, t, best)
        hit = np.where(closer, i, hit)
    return best, hit


@pytest.fixture(scope='module')
def packet_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp('simpk')
    simulate(SimOptions(track=TRACK, out=d / 'bag', seed=SEED, duration=SECONDS,
                        lidar_packets=True, lidar=LidarConfig(range_sigma=0.0, dropout=0.0),
                        progress=False))
    ingest([d / 'bag'], IngestOptions(out=d / 'ds', progress=False, frames_from='lidar'))
    return d / 'bag', d / 'ds'


def test_writer_and_decoder_round_trip() -> None:
    """One sweep: every decoded point is the simulator's ray hit (within range quantization)."""
    track = load_track('small_track')
    cones = build_scene(track, 4)
    traj = drive(track, 3.0, 1, 4)
    lidar = Lidar(cones, default_rig().lidar.T_base_lidar, LidarConfig(0.0, 0.0), packets=True)
    t0 = int(traj.t_ns[0]) + 10**9
    times = t0 + (np.arange(AZIMUTHS) * SEQUENCE_US * 1e3).astype(np.int64)
    sim = lidar.sweep(traj.pose_at(times), np.random.default_rng(0))
    packets = encode_vlp16_packets(lidar.last_range, lidar.last_intensity, PACKET_START_CDEG,
                                   PACKET_STEP_CDEG, t0)
    assert len(packets) == 75 and all(len(p) == 1206 for _, p in packets)
    sweep = make_decoder(VELODYNE_SCAN, '/v').feed(_Msgs().velodyne_scan(t0, 'velodyne', packets),
                                                   t0)[0]
    got = np.stack([sweep.points[k] for k in 'xyz'], axis=1)
    exp = np.stack([sim[k] for k in 'xyz'], axis=1)
    assert len(got) == len(exp)
    dist, idx = cKDTree(exp).query(got)
    assert dist.max() < 0.003                                  # 2 mm range steps, float32
    assert np.array_equal(sweep.points['ring'], sim['ring'][idx])
    cone = lidar.last_hit_cone[idx] >= 0
    assert cone.sum() > 100 and dist[cone].max() < 0.003
    # each point's time is its firing time: sequence j at j * 55.296 us, laser k 2.304 us later
    laser = laser_of_ring(sim['ring'][idx])
    alpha = -np.degrees(np.arctan2(exp[idx, 1], exp[idx, 0]))     # clockwise azimuth
    col = np.round(((alpha - 180 - laser / 120) % 360) / 0.2) % AZIMUTHS
    expect_t = (col * SEQUENCE_US + laser * LASER_US) * 1e-6
    assert np.abs(sweep.points['time'] - expect_t).max() < 2e-6


def test_simulated_packets_end_to_end_hit_the_geometry(packet_run: tuple[Path, Path]) -> None:
    """simulate --lidar-packets, ingest: each decoded ray ends on the ground or a cone within
    1 cm."""
    bag, ds_path = packet_run
    with BagSource([bag]) as src:
        assert src.topics['/velodyne_packets'].msgtype == VELODYNE_SCAN
        assert '/velodyne_points' not in src.topics
    ds = Dataset(ds_path)
    assert ds.lidar_only and len(ds.frames) >= 10
    track = load_track(TRACK)
    cones = build_scene(track, SEED, SceneConfig())
    traj = drive(track, SECONDS, 1, SEED, DriveConfig())
    t_bl = ds.rig.lidar.T_base_lidar
    n_cone = grazing = total = 0
    for f in ds.frames['frame'][::3]:
        c = ds.load_cloud(int(f))
        t = int(ds.frames.loc[ds.frames['frame'] == f, 't_ns'].iloc[0]) + np.round(
            c['time'].astype(float) * 1e9).astype(np.int64)
        pose = traj.pose_at(t)
        p_l = np.stack([c[k] for k in 'xyz'], axis=1).astype(float)
        rng = np.linalg.norm(p_l, axis=1)
        d_l = p_l / rng[:, None]
        cy, sy = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        rot = np.zeros((len(t), 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = cy, -sy, sy, cy, 1
        r_ml = rot @ t_bl[:3, :3]
        origin = np.einsum('nij,j->ni', rot, t_bl[:3, 3]) + np.column_stack(
            [pose[:, :2], np.zeros(len(t))])
        d_map = np.einsum('nij,nj->ni', r_ml, d_l)
        expect, hit = _cast(cones, origin, d_map)
        err = np.abs(rng - expect)
        bad = np.nonzero(err > 0.01)[0]
        # a ray grazing a cone's silhouette may flip between hit and miss when its direction
        # moves by the float32 rounding of the decoded point: such rays must match within a
        # 1 mm sideways nudge, and be rare
        for k in bad:
            side = np.cross(d_map[k], [0.0, 0.0, 1.0])
            side /= np.linalg.norm(side)
            nudged = [d_map[k] + s * side * 0.001 / max(rng[k], 1.0) for s in (-1, 1)]
            alt, _ = _cast(cones, np.repeat(origin[k:k + 1], 2, axis=0), np.array(nudged))
            assert np.abs(alt - rng[k]).min() < 0.01, (int(f), k, rng[k], expect[k])
        grazing += len(bad)
        total += len(rng)
        n_cone += int((hit >= 0).sum())
    assert grazing <= 1e-4 * total
    assert n_cone > 200


@pytest.fixture(scope='module')
def cli_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fsai simulate --lidar-packets (with the default LiDAR noise), ingested with its cameras."""
    d = tmp_path_factory.mktemp('simcli')
    rc = main(['simulate', '--track', 'acceleration', '--out', str(d / 'bag'), '--seed', '2',
               '--duration', '1.2', '--lidar-packets', '--quiet'])
    assert rc == 0
    return d


def test_simulate_cli_packets_with_camera_frames(cli_run: Path) -> None:
    rep = ingest([cli_run / 'bag'], IngestOptions(out=cli_run / 'ds', progress=False))
    ds = Dataset(cli_run / 'ds')
    assert not ds.lidar_only and rep.topics['lidar'] == '/velodyne_packets'
    assert rep.counts['frames_with_cloud'] == rep.counts['frames'] > 5
    assert rep.counts['packets_decoded'] == 75 * rep.counts['sweeps_decoded']
    assert (ds.frames['dt_cloud_ms'].abs() < 1).all()       # the sweep starts with the image
    assert len(ds.labels) and ds.load_image(0).shape == (720, 1280, 3)
    # camera datasets keep ranging from the left camera
    assert main(['eval-depth', str(cli_run / 'ds'), '--out', str(cli_run / 'cam_eval'),
                 '--tiers', 'lidar', '--max-frames', '3', '--quiet']) == 0
    rows = json.loads((cli_run / 'cam_eval' / 'table1.json').read_text())
    assert rows[0]['range_origin'] == 'left camera'


def test_lidar_only_evaluation(packet_run: tuple[Path, Path], cli_run: Path) -> None:
    """eval-depth on LiDAR-only datasets: table1 ranged from the LiDAR, the detection table."""
    _, ds_path = packet_run
    out = ds_path.parent / 'eval'
    assert main(['eval-depth', str(ds_path), '--out', str(out), '--quiet']) == 0
    rows = json.loads((out / 'table1.json').read_text())
    assert [r['tier'] for r in rows] == ['lidar', 'lidar-centroid']
    assert all(r['range_origin'] == 'lidar' for r in rows)
    for name in ('table1.md', 'table1.tex', 'table1.csv', 'summary.json', 'estimates.parquet',
                 'lidar_detection.csv', 'lidar_detection.png'):
        assert (out / name).is_file(), name
    ds = Dataset(ds_path)
    est = pd.read_parquet(out / 'estimates.parquet')
    o = ds.rig.lidar.T_base_lidar[:2, 3]
    fin = est[np.isfinite(est['x'])]
    assert np.allclose(fin['range'], np.hypot(fin['x'] - o[0], fin['y'] - o[1]))
    lab = ds.labels.set_index('label').loc[est['label']]
    assert np.allclose(est['true_range'], np.hypot(lab['pos_x'] - o[0], lab['pos_y'] - o[1]))
    det = pd.read_csv(out / 'lidar_detection.csv')
    assert list(det.columns) == ['range_bin_m', 'cones_in_view', 'detected', 'detection_rate',
                                 'false_clusters', 'mean_range_error_m', 'mean_bearing_error_deg']
    near = det.iloc[0]
    assert near['cones_in_view'] > 30 and near['detection_rate'] > 0.95
    assert det['false_clusters'].sum() == 0                    # a noise-free sensor, bare ground
    assert det['detected'].sum() == rows[0]['n_estimated']
    # the radius-corrected axis is free of the mean's surface bias
    assert rows[1]['avg_error_pct'] < rows[0]['avg_error_pct'] / 3
    assert rows[1]['avg_error_pct'] < 0.5 and near['mean_range_error_m'] < 0.1
    # with the default range noise the same pipeline on another track and seed, the truth
    # from a surveyed map file (the simulator's map, written as EUFS CSV) and the true pose
    ingest([cli_run / 'bag'], IngestOptions(out=cli_run / 'lid', progress=False,
                                            frames_from='lidar'))
    ingest([cli_run / 'bag'], IngestOptions(out=cli_run / 'lid_map', progress=False,
                                            frames_from='lidar',
                                            map_csv=cli_run / 'lid' / 'map.csv'))
    a, b = Dataset(cli_run / 'lid').labels, Dataset(cli_run / 'lid_map').labels
    assert len(a) > 50 and np.allclose(a[['pos_x', 'pos_y']], b[['pos_x', 'pos_y']])
    assert main(['eval-depth', str(cli_run / 'lid'), '--out', str(cli_run / 'lid_eval'),
                 '--tiers', 'lidar,lidar-centroid', '--quiet']) == 0
    noisy = json.loads((cli_run / 'lid_eval' / 'table1.json').read_text())
    for b in ('5-10', '10-15', '15-20'):     # (the doubled start-line cones merge: 0-5 m)
        assert noisy[0]['by_distance'][b]['coverage'] > 0.85, b
    assert noisy[1]['avg_error_pct'] < 1.0


def test_lidar_only_eval_refusals(packet_run: tuple[Path, Path], tmp_path: Path,
                                  capsys: pytest.CaptureFixture) -> None:
    _, ds_path = packet_run
    assert main(['eval-depth', str(ds_path), '--out', str(tmp_path / 'a'), '--tiers',
                 'lidar,mono-pnp', '--quiet']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'tier mono-pnp needs the left camera' in err[0]
    real = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'real-lidar' / 'nebula_vlp16'
    if real.is_dir():
        ingest([real], IngestOptions(out=tmp_path / 'real', progress=False))
        assert main(['eval-depth', str(tmp_path / 'real'), '--out', str(tmp_path / 'b'),
                     '--quiet']) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and 'no true cone positions' in err[0]
    assert not (tmp_path / 'a').exists() and not (tmp_path / 'b').exists()


def test_show_draws_lidar_only_frames_from_above(packet_run: tuple[Path, Path],
                                                 tmp_path: Path) -> None:
    import cv2

    from fsai_tools.cones import BODY_BGR
    from fsai_tools.overlay import draw_bev

    _, ds_path = packet_run
    assert main(['show', str(ds_path), '--frames', '0,3', '--out', str(tmp_path / 'look')]) == 0
    assert sorted(p.name for p in (tmp_path / 'look').iterdir()) == ['frame_000000.jpg',
                                                                     'frame_000003.jpg']
    ds = Dataset(ds_path)
    img = draw_bev(ds, 0)
    assert img.shape == (900, 900, 3)
    lab = ds.labels[ds.labels['frame'] == 0]
    # every truth cone is drawn in its class colour where it stands (x up, y left, LiDAR centred)
    t_bl = ds.rig.lidar.T_base_lidar
    cl = ds.load_cloud(0)
    flat = np.hypot(cl['x'].astype(float), cl['y'])      # the rig's LiDAR is not rotated
    half = float(np.clip(np.percentile(flat, 98) * 1.05, 5.0, 40.0))
    scale = 900 / (2 * half)
    seen = 0
    for r in lab.itertuples():
        u = int(450 - (r.pos_y - t_bl[1, 3]) * scale)
        v = int(450 - (r.pos_x - t_bl[0, 3]) * scale)
        if 0 <= u < 900 and 0 <= v < 900:
            assert np.abs(img[v, u].astype(int) - BODY_BGR[r.cls]).max() < 40, r
            seen += 1
    assert seen >= 10
    assert (img.reshape(-1, 3) != 24).any(axis=1).sum() > 5000       # points and text drawn
    assert cv2.imread(str(tmp_path / 'look' / 'frame_000003.jpg')).shape == (900, 900, 3)
