"""LiDAR packets at ingest: the real VLP16 and Pandar40P recordings, the Pandar40P writer,
bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from bagfactory import pandar_scan

from fsai_tools.datasets.bags import BagSource
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.msgtypes import PANDAR_SCAN, VELODYNE_SCAN, typestore
from fsai_tools.datasets.packets import PacketError, make_decoder, stamp_ns
from fsai_tools.datasets.packets import pandar as pd40

SHARED = Path(__file__).resolve().parents[2] / 'shared'
REAL = SHARED / 'data' / 'real-lidar'
VLP16_BAG, PANDAR_BAG = REAL / 'nebula_vlp16', REAL / 'nebula_pandar40p'
PANDAR_CSV = REAL / 'Pandar40P.csv'
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f'{REAL} is absent')


def _messages(bag: Path) -> list:
    with BagSource([bag]) as src:
        return [m for m in src.messages(list(src.topics))]


def _xyz(p: np.ndarray) -> np.ndarray:
    return np.stack([p['x'], p['y'], p['z']], axis=1).astype(float)


def _ground(xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """Upward unit normal and height of the ground (the largest plane below the sensor)."""
    low = xyz[xyz[:, 2] < 0]
    o3d.utility.random.seed(0)
    plane, inl = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(low)).segment_plane(
        0.03, 3, 500)
    n = np.asarray(plane[:3]) / np.linalg.norm(plane[:3])
    d = plane[3] / np.linalg.norm(plane[:3])
    if n[2] < 0:
        n, d = -n, -d
    assert len(inl) > 0.2 * len(low)
    return n, -d     # points on the plane have z = height where x = y = 0


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'fsai_tools.cli', *args], capture_output=True,
                          text=True, check=False)


class _Res:
    def __init__(self, rc: int, out: str, err: str) -> None:
        self.returncode, self.stdout, self.stderr = rc, out, err


def _cli(capsys: pytest.CaptureFixture, args: list[str]) -> _Res:
    """The CLI in this process (as the console script runs it), its exit code and output."""
    from fsai_tools.cli import main

    rc = main(args)
    cap = capsys.readouterr()
    return _Res(rc, cap.out, cap.err)


# ---------------------------------------------------------------------- Velodyne (real)

@needs_real
def test_real_vlp16_sweeps_dual_return_and_frame(tmp_path: Path) -> None:
    rep = ingest([VLP16_BAG], IngestOptions(out=tmp_path / 'ds', progress=False))
    ds = Dataset(tmp_path / 'ds')
    assert ds.lidar_only and len(ds.frames) == 4 and rep.counts['bad_packets_skipped'] == 0
    assert ds.meta['schema_version'] == 2 and ds.rig.left is None
    for f in range(4):
        c = ds.load_cloud(f)
        assert 14_000 <= len(c) <= 15_500                      # about 14 800 (dual return)
        kinds = set(np.unique(c['return_type']))
        assert kinds == {1, 2, 3}                               # strongest, last, both
        assert 0 <= c['time'].min() + 1e-5 and c['time'].max() < 0.105   # one 10 Hz turn
        assert set(np.unique(c['ring'])) <= set(range(16))
        n, h = _ground(_xyz(c))
        # REP-103: z up; the bench the sensor stands on is level, 3.3 cm below its origin
        assert n[2] > 0.999 and -0.05 < h < -0.02, (n, h)
    t = ds.frames['t_ns'].to_numpy()
    assert np.allclose(np.diff(t) / 1e6, 100, atol=2)


@needs_real
def test_real_vlp16_streamed_packets_cut_by_azimuth(tmp_path: Path) -> None:
    """The same packets a few per message: sweeps are cut where the azimuth wraps."""
    msgs = _messages(VLP16_BAG)
    ts = typestore()
    scan_t = ts.types[VELODYNE_SCAN]
    whole = make_decoder(VELODYNE_SCAN, '/v')
    n_whole = sum(len(s.points) for m in msgs for s in whole.feed(m.msg, m.t_ns))
    dec = make_decoder(VELODYNE_SCAN, '/v')
    sweeps = []
    for m in msgs:
        pk = list(m.msg.packets)
        for i in range(0, len(pk), 5):
            sweeps += dec.feed(scan_t(header=m.msg.header, packets=pk[i:i + 5]), m.t_ns)
    sweeps += dec.finish()
    assert dec.stream and len(sweeps) in (4, 5)
    assert sum(len(s.points) for s in sweeps) == n_whole       # no point lost at the cuts
    full = [s for s in sweeps if len(s.points) > 14_000]
    assert len(full) >= 3
    for s in full:
        az = np.degrees(np.arctan2(s.points['y'], s.points['x']))
        assert np.ptp(az) > 355                                 # a whole turn each


# ---------------------------------------------------------------------- Pandar40P (real)

@needs_real
def test_real_pandar40p_properties(tmp_path: Path) -> None:
    """Properties a wrong decoder fails, on the real recording."""
    cal = pd40.PandarCalibration.read(PANDAR_CSV)
    msgs = _messages(PANDAR_BAG)
    assert len(msgs) == 4 and msgs[0].msgtype == PANDAR_SCAN
    for m in msgs:
        raw = np.stack([np.asarray(p.data, np.uint8)[:p.size] for p in m.msg.packets])
        st = np.array([stamp_ns(p.stamp) for p in m.msg.packets])
        pts, t_abs, block_az = pd40.decode_packets(raw, (st - st[0]) / 1e9, cal)
        assert 50_000 < len(pts) < 60_000
        xyz = _xyz(pts)
        r = np.linalg.norm(xyz, axis=1)
        assert r.min() >= 0.3 - 1e-4 and r.max() <= 200
        laser = np.argsort(cal.ring)[pts['ring']]      # ring (0 = lowest) back to laser index
        elev = np.degrees(np.arcsin(xyz[:, 2] / r))
        assert np.abs(elev - cal.elevation_deg[laser]).max() < 0.01
        # the Hesai driver frame: the clockwise azimuth from +y (block azimuth + correction)
        bearing = np.degrees(np.arctan2(xyz[:, 0], xyz[:, 1]))
        expect = block_az / 100.0 + cal.azimuth_deg[laser]
        diff = (bearing - expect + 180) % 360 - 180
        assert np.abs(diff).max() < 0.01
        assert set(np.unique(pts['return_type'])) <= {1, 2, 3, 4}
        n, h = _ground(xyz)     # the same bench as the VLP16's: level, 3.5-4.5 cm below
        assert n[2] > 0.999 and -0.06 < h < -0.02, (n, h)
        # firing times: every point within the packets' span, before its packet's stamp
        assert t_abs.min() > -0.001 and t_abs.max() <= (st[-1] - st[0]) / 1e9


@needs_real
def test_real_pandar40p_ingest_and_stream(tmp_path: Path) -> None:
    ingest([PANDAR_BAG], IngestOptions(out=tmp_path / 'ds', progress=False,
                                       lidar_calibration=PANDAR_CSV))
    ds = Dataset(tmp_path / 'ds')
    assert len(ds.frames) == 4 and ds.rig.lidar.model == 'Pandar40P'
    clouds = [ds.load_cloud(f) for f in range(4)]
    assert all(50_000 < len(c) < 60_000 for c in clouds)
    assert set(np.unique(clouds[0]['ring'])) <= set(range(40))
    # the same packets streamed ten per message
    ts = typestore()
    dec = make_decoder(PANDAR_SCAN, '/p', PANDAR_CSV)
    sweeps = []
    for m in _messages(PANDAR_BAG):
        pk = list(m.msg.packets)
        for i in range(0, len(pk), 10):
            sweeps += dec.feed(ts.types[PANDAR_SCAN](header=m.msg.header, packets=pk[i:i + 10]),
                               m.t_ns)
    sweeps += dec.finish()
    assert dec.stream and len(sweeps) in (4, 5)
    assert sum(len(s.points) for s in sweeps) == sum(len(c) for c in clouds)
    for s in sweeps[1:-1]:
        assert 0.095 < s.points['time'].max() < 0.105


# ---------------------------------------------------------------------- Pandar40P writer

def _synthetic_csv(path: Path) -> Path:
    """An angle-correction CSV of 40 lasers (not the real sensor's: the writer test stands
    alone)."""
    el = np.linspace(15.0, -25.0, 40)
    az = np.tile([-1.042, 3.125, -5.208], 14)[:40]
    path.write_text('Laser id,Elevation,Azimuth\n' + ''.join(
        f'{i + 1},{el[i]:.3f},{az[i]:.3f}\n' for i in range(40)))
    return path


@pytest.mark.parametrize('mode', [pd40.STRONGEST, pd40.DUAL])
def test_pandar_writer_round_trip(mode: int, tmp_path: Path) -> None:
    """Known points written in Hesai's layout come back where they were."""
    csv_path = _synthetic_csv(tmp_path / 'cal.csv')
    cal = pd40.PandarCalibration.read(csv_path)
    rng = np.random.default_rng(5)
    n_packets = 36
    az = (np.arange(n_packets * 10) * 20 + 1234) % 36000           # 0.2 deg per block
    if mode == pd40.DUAL:
        az = (np.arange(n_packets * 10) // 2 * 20 + 1234) % 36000
    dist = rng.integers(75, 40_000, (n_packets * 10, 40)) * pd40.DISTANCE_UNIT_M
    dist[rng.random(dist.shape) < 0.1] = 0.0                      # no return
    refl = rng.integers(0, 256, dist.shape)
    raw = [pd40.encode_packet(az[p * 10:(p + 1) * 10], dist[p * 10:(p + 1) * 10],
                              refl[p * 10:(p + 1) * 10], usec=p * 556, return_mode=mode,
                              sequence=p if p % 2 else None) for p in range(n_packets)]
    dec = make_decoder(PANDAR_SCAN, '/p', csv_path)
    msg = pandar_scan(raw, 1_700_000_000_000_000_000)
    sweeps = dec.feed(msg, 0) + dec.finish()
    pts = np.concatenate([s.points for s in sweeps])
    # expected points straight from the layout's definition
    el = np.radians(cal.elevation_deg)[None, :]
    a = np.radians(az[:, None] / 100.0 + cal.azimuth_deg[None, :])
    keep = dist > 0
    if mode == pd40.DUAL:
        same = np.zeros_like(keep)
        same[1::2] = (dist[1::2] == dist[0::2]) & (refl[1::2] == refl[0::2])
        keep &= ~same
    exp = np.stack([dist * np.cos(el) * np.sin(a), dist * np.cos(el) * np.cos(a),
                    dist * np.sin(el)], axis=-1)[keep]
    assert len(pts) == int(keep.sum())
    got = _xyz(pts)
    order_e = np.lexsort(exp.T.round(3))
    order_g = np.lexsort(got.T.round(3))
    assert np.abs(got[order_g] - exp[order_e]).max() < 1e-3
    assert np.array_equal(np.sort(pts['intensity']), np.sort(refl[keep].astype(np.float32)))
    kinds = set(np.unique(pts['return_type']))
    assert kinds == ({1} if mode == pd40.STRONGEST else {1, 2, 3, 4})


def test_pandar_bad_packets_and_calibrations(tmp_path: Path) -> None:
    csv_path = _synthetic_csv(tmp_path / 'cal.csv')
    ok = pd40.encode_packet(np.arange(10) * 20, np.full((10, 40), 5.0), np.full((10, 40), 9))
    cut = ok[:1000]
    msg = pandar_scan([ok, cut + bytes(262), ok], 10**18, sizes=[1262, 1000, 1262])
    with pytest.raises(PacketError, match=r'packet 1 of 3 is truncated \(1000 of 1262 bytes\)'):
        make_decoder(PANDAR_SCAN, '/p', csv_path).feed(msg, 0)
    dec = make_decoder(PANDAR_SCAN, '/p', csv_path, skip_bad=True)
    pts = np.concatenate([s.points for s in dec.feed(msg, 0) + dec.finish()])
    assert dec.stats.bad_packets == 1 and dec.stats.packets == 2 and len(pts) == 800
    other = bytes([0xEE, 0xFF, 64, 6]) + bytes(1190)          # a Pandar64 packet header
    with pytest.raises(PacketError, match='another model .64 lasers'):
        make_decoder(PANDAR_SCAN, '/p', csv_path).feed(pandar_scan([other], 10**18), 0)
    csv64 = tmp_path / 'Pandar64.csv'
    csv64.write_text('Laser id,Elevation,Azimuth\n' + ''.join(
        f'{i},{15 - i * 0.6:.3f},0\n' for i in range(1, 65)))
    with pytest.raises(PacketError, match='64 lasers, a Pandar40P has 40'):
        make_decoder(PANDAR_SCAN, '/p', csv64)
    with pytest.raises(PacketError, match='--lidar-calibration'):
        make_decoder(PANDAR_SCAN, '/p', None)


# ---------------------------------------------------------------------- bad input, end to end

def _write_scan_bag(path: Path, msgtype: str, msgs: list) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/velodyne_packets' if msgtype == VELODYNE_SCAN
                                else '/pandar_packets', msgtype, typestore=ts)
        for t, msg in msgs:
            w.write(conn, t, ts.serialize_cdr(msg, msgtype))


@needs_real
def test_velodyne_bad_packets_cli(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    msgs = _messages(VLP16_BAG)
    broken = []
    for k, m in enumerate(msgs):
        pk = list(m.msg.packets)
        if k == 1:
            data = np.asarray(pk[10].data).copy()
            data[700:] = 0                                   # cut off after block 7
            pk[10] = type(pk[10])(stamp=pk[10].stamp, data=data)
        broken.append((m.t_ns, type(m.msg)(header=m.msg.header, packets=pk)))
    _write_scan_bag(tmp_path / 'cut', VELODYNE_SCAN, broken)
    res = _run(['ingest', str(tmp_path / 'cut'), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1
    assert 'packet 10 of 151' in res.stderr and 'block 7' in res.stderr
    assert '--skip-bad' in res.stderr
    assert not (tmp_path / 'ds').exists()
    res = _cli(capsys, ['ingest', str(tmp_path / 'cut'), '--out', str(tmp_path / 'ds'), '--quiet',
                '--skip-bad'])
    assert res.returncode == 0 and 'bad packets skipped: 1' in res.stdout
    assert len(Dataset(tmp_path / 'ds').frames) == 4
    # an unknown model
    odd = []
    for m in msgs[:1]:
        pk = []
        for p in m.msg.packets:
            data = np.asarray(p.data).copy()
            data[1205] = 0x99
            pk.append(type(p)(stamp=p.stamp, data=data))
        odd.append((m.t_ns, type(m.msg)(header=m.msg.header, packets=pk)))
    _write_scan_bag(tmp_path / 'odd', VELODYNE_SCAN, odd)
    res = _cli(capsys, ['ingest', str(tmp_path / 'odd'), '--out', str(tmp_path / 'ds2'), '--quiet'])
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1
    assert 'unknown Velodyne model (product id 0x99' in res.stderr and '--lidar-model' in res.stderr
    res = _cli(capsys, ['ingest', str(tmp_path / 'odd'), '--out', str(tmp_path / 'ds2'), '--quiet',
                '--lidar-model', 'VLP16'])
    assert res.returncode == 1 and 'product id 0x99 (unknown) is not a VLP16' in res.stderr
    res = _cli(capsys, ['ingest', str(VLP16_BAG), '--out', str(tmp_path / 'ds2'), '--quiet',
                '--lidar-model', 'vlp-16'])
    assert res.returncode == 0, res.stderr
    res = _cli(capsys, ['ingest', str(tmp_path / 'odd'), '--out', str(tmp_path / 'ds3'), '--quiet',
                '--lidar-model', 'VLP99'])
    assert res.returncode == 1 and 'unknown Velodyne model; use one of' in res.stderr
    # calibrations of other sensors
    import velodyne_decoder as vd
    vlp32 = Path(vd.__file__).parent / 'calibrations' / 'VLP-32C.yml'
    for cal, words in ((vlp32, 'calibration of 32 lasers'),
                       (PANDAR_CSV, 'not a Velodyne calibration')):
        res = _cli(capsys, ['ingest', str(VLP16_BAG), '--out', str(tmp_path / 'ds4'), '--quiet',
                    '--lidar-calibration', str(cal)])
        assert res.returncode == 1 and words in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    res = _cli(capsys, ['ingest', str(PANDAR_BAG), '--out', str(tmp_path / 'ds5'), '--quiet',
                '--lidar-calibration', str(REAL / 'VLP16.yaml')])
    assert res.returncode == 1 and 'not a Hesai angle-correction CSV' in res.stderr
    assert not (tmp_path / 'ds4').exists() and not (tmp_path / 'ds5').exists()


@needs_real
def test_vlp16_packets_in_a_ros1_bag(tmp_path: Path) -> None:
    """The same scans in a ROS1 bag (definitions embedded, ROS1 header and time) decode alike."""
    from rosbags.rosbag1 import Writer

    ts1 = typestore(ros1=True)
    T = ts1.types
    msgs = _messages(VLP16_BAG)
    with Writer(tmp_path / 'v.bag') as w:
        conn = w.add_connection('/velodyne_packets', VELODYNE_SCAN, typestore=ts1)
        for m in msgs:
            def tm(st: object) -> object:
                return T['builtin_interfaces/msg/Time'](sec=st.sec, nanosec=st.nanosec)
            pk = [T['velodyne_msgs/msg/VelodynePacket'](stamp=tm(p.stamp), data=p.data)
                  for p in m.msg.packets]
            head = T['std_msgs/msg/Header'](seq=0, stamp=tm(m.msg.header.stamp),
                                            frame_id='velodyne')
            w.write(conn, m.t_ns, ts1.serialize_ros1(T[VELODYNE_SCAN](header=head, packets=pk),
                                                     VELODYNE_SCAN))
    ingest([tmp_path / 'v.bag'], IngestOptions(out=tmp_path / 'ds1', progress=False))
    ingest([VLP16_BAG], IngestOptions(out=tmp_path / 'ds2', progress=False))
    a, b = Dataset(tmp_path / 'ds1'), Dataset(tmp_path / 'ds2')
    assert np.array_equal(a.frames['t_ns'], b.frames['t_ns'])
    for f in range(4):
        assert np.array_equal(a.load_cloud(f), b.load_cloud(f))
