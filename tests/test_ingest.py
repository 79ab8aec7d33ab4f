"""fsai ingest on real bags of every format."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from bagfactory import TRACK, messages, scene_points, write_bag

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset

BAGS = ['drive.bag', 'drive_sqlite3', 'drive_mcap', 'drive_mcap_ros2.mcap',
        'drive_sqlite3/drive_sqlite3.db3', 'drive_mcap/drive_mcap.mcap']


@pytest.mark.parametrize('name', BAGS)
def test_every_format_ingests_the_same(bag_dir: Path, tmp_path: Path, name: str) -> None:
    out = tmp_path / 'ds'
    assert main(['ingest', str(bag_dir / name), '--out', str(out), '--quiet']) == 0
    ds = Dataset(out)
    f = ds.frames
    assert len(f) == 10
    assert (f['right'] != '').all() and (f['cloud'] != '').all()
    assert np.allclose(f['dt_cloud_ms'], 3.0)
    rig = ds.rig
    assert rig.left.width == 320 and rig.left.fx == pytest.approx(132.5)
    assert rig.baseline == pytest.approx(0.12, abs=1e-6)
    assert rig.lidar is not None and rig.T_cam_lidar.shape == (4, 4)
    # the true pose at frame 0 is x = 0.1 (2 odometry steps of 5 cm); labels from the map
    assert f['true_x'].iloc[0] == pytest.approx(0.1)
    lab = ds.labels[ds.labels['frame'] == 0].sort_values('cone_id')
    order = ['blue', 'yellow', 'orange', 'large_orange']  # the EUFS message groups by colour
    track = sorted(TRACK, key=lambda c: order.index(c[0]))
    expect = {i: (x - 0.1, y) for i, (_, x, y) in enumerate(track)}
    for r in lab.itertuples():
        assert (r.pos_x, r.pos_y) == pytest.approx(expect[r.cone_id])
    cloud = ds.load_cloud(0)
    ref = scene_points()
    assert np.allclose(cloud['x'], ref['x']) and np.array_equal(cloud['ring'], ref['ring'])
    img = ds.load_image(0)
    assert img.shape == (180, 320, 3)
    assert (out / 'map.csv').is_file()
    meta = json.loads((out / 'dataset.json').read_text())
    assert meta['schema_version'] == 2 and meta['counts']['frames'] == 10


@pytest.mark.parametrize('enc', ['bgr8', 'rgb8', 'bgra8', 'mono8'])
def test_raw_images_kept_without_encoding(tmp_path: Path, enc: str) -> None:
    bag = write_bag(tmp_path / 'raw', 'mcap', messages(False, n_frames=3, raw=enc))
    out = tmp_path / 'ds'
    assert main(['ingest', str(bag), '--out', str(out), '--quiet']) == 0
    ds = Dataset(out)
    assert ds.frames['left'].str.endswith('.npy').all()
    ref = cv2.imdecode(__import__('bagfactory')._jpeg(0), cv2.IMREAD_COLOR)
    img = ds.load_image(0)
    if enc == 'mono8':
        assert np.array_equal(img, cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY))
    else:
        assert np.array_equal(img, ref)


def test_old_32_byte_and_organized_clouds(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / 'old.bag', 'ros1', messages(True, n_frames=2, layout='xyzir32'))
    assert main(['ingest', str(bag), '--out', str(tmp_path / 'a'), '--quiet']) == 0
    c = Dataset(tmp_path / 'a').load_cloud(1)
    ref = scene_points()
    assert np.allclose(c['z'], ref['z']) and np.allclose(c['intensity'], 10.0)
    msgs = messages(False, n_frames=2, organized=True)
    for _, typ, _, m in msgs:  # NaN rows as an organized VLP16 cloud has
        if typ.endswith('PointCloud2'):
            arr = m.data.view(np.uint8).copy()
            pts = arr.view(np.dtype({'names': ['x'], 'formats': ['<f4'], 'offsets': [0],
                                     'itemsize': 22}))
            pts['x'][:32] = np.nan
            m.data = arr
    bag = write_bag(tmp_path / 'org', 'mcap', msgs)
    assert main(['ingest', str(bag), '--out', str(tmp_path / 'b'), '--quiet', '--json',
                 str(tmp_path / 'b.json')]) == 0
    assert len(Dataset(tmp_path / 'b').load_cloud(0)) == len(ref) - 32
    assert json.loads((tmp_path / 'b.json').read_text())['counts']['dropped_nan_points'] == 64


def test_split_recordings_and_mixed_ros_versions_read_as_one(tmp_path: Path) -> None:
    msgs1, msgs2 = messages(True), messages(False)
    half = len(msgs1) // 2
    a = write_bag(tmp_path / 'part1.bag', 'ros1', msgs1[:half])
    b = write_bag(tmp_path / 'part2', 'mcap', msgs2[half:])
    out = tmp_path / 'ds'
    assert main(['ingest', str(a), str(b), '--out', str(out), '--quiet']) == 0
    assert len(Dataset(out).frames) == 10


@pytest.mark.parametrize('kind', ['ros1', 'mcap'])
def test_cut_off_recording_is_recovered(tmp_path: Path, kind: str, capsys) -> None:
    from bagfactory import _jpeg

    bag = write_bag(tmp_path / ('b.bag' if kind == 'ros1' else 'b'), kind,
                    messages(kind == 'ros1', n_frames=30))
    f = bag if kind == 'ros1' else next(bag.glob('*.mcap'))
    data = f.read_bytes()
    cut = int(len(data) * 0.6)
    (tmp_path / f'cut{f.suffix}').write_bytes(data[:cut])
    # left images whose bytes lie wholly before the cut (each JPEG is unique)
    complete = 0
    for i in range(30):
        payload = _jpeg(i).tobytes()
        pos = data.find(payload)
        assert pos > 0
        complete += pos + len(payload) + 64 <= cut
    out = tmp_path / 'ds'
    assert main(['ingest', str(tmp_path / f'cut{f.suffix}'), '--out', str(out), '--quiet']) == 0
    text = capsys.readouterr().out
    assert 'cut short' in text and 'recovered' in text
    n = len(Dataset(out).frames)
    assert complete - 1 <= n <= complete + 1 and n < 30


def test_require_drops_incomplete_frames(tmp_path: Path) -> None:
    msgs = [m for m in messages(False) if not (m[0] == '/velodyne_points' and m[2] % 3 == 0)]
    bag = write_bag(tmp_path / 'b', 'mcap', msgs)
    n_clouds = sum(1 for m in msgs if m[0] == '/velodyne_points')
    assert main(['ingest', str(bag), '--out', str(tmp_path / 'all'), '--quiet']) == 0
    assert main(['ingest', str(bag), '--out', str(tmp_path / 'req'), '--require', 'right,lidar',
                 '--quiet']) == 0
    assert len(Dataset(tmp_path / 'all').frames) == 10
    assert len(Dataset(tmp_path / 'req').frames) == n_clouds < 10


def test_recorded_stack_outputs_are_kept(tmp_path: Path) -> None:
    from bagfactory import Msgs

    m = Msgs(False)
    msgs = messages(False)
    t0 = msgs[0][2]
    for i in range(5):
        t = t0 + 20_000_000 + i * 100_000_000
        msgs.append(('/fusion/cones', 'eufs_msgs/msg/ConeArrayWithCovariance', t,
                     m.cone_array(t, 'base_link', [('blue', 4.9, 2.1)])))
    msgs.append(('/slam/map', 'eufs_msgs/msg/ConeArrayWithCovariance', t0 + 10**9,
                 m.cone_array(t0 + 10**9, 'map', TRACK[:3])))
    msgs.sort(key=lambda x: x[2])
    bag = write_bag(tmp_path / 'b', 'mcap', msgs)
    out = tmp_path / 'ds'
    assert main(['ingest', str(bag), '--out', str(out), '--quiet']) == 0
    rec = pd.read_parquet(out / 'recorded_cones.parquet')
    assert len(rec) == 5 and list(rec['frame']) == [0, 1, 2, 3, 4]
    assert len(pd.read_csv(out / 'recorded_map.csv')) == 3


def test_streaming_sync_memory_is_bounded() -> None:
    from fsai_tools.datasets.sync import FrameSync

    sync = FrameSync(20_000_000)
    released = peak = 0
    for i in range(3000):
        t = i * 100_000_000
        sync.add_left(t, i)
        sync.add('cloud', t + 5_000_000, i)
        released += sum(1 for _ in sync.release(t))
        peak = max(peak, len(sync.pending) + sum(len(q) for q in sync.recent.values()))
    released += sum(1 for _ in sync.release(None))
    assert released == 3000 and peak < 40


def test_gnss_ins_truth_and_a_latitude_longitude_map(tmp_path: Path) -> None:
    """NavSatFix + Imu become the true pose in a local ENU frame; a lat/lon map joins them."""
    import math as m

    from bagfactory import Msgs

    from fsai_tools.geometry import geodetic_to_enu

    g = Msgs(False)
    T = g.T
    msgs = [x for x in messages(False, with_truth=False)]
    lat0, lon0 = 52.0, 5.0
    t0 = msgs[0][2]
    for k in range(110):
        t = t0 + k * 10_000_000
        x_east = 0.05 * k                       # driving east
        lat = lat0
        lon = lon0 + x_east / (111320.0 * m.cos(m.radians(lat0)))
        st = T['sensor_msgs/msg/NavSatStatus'](status=0, service=1)
        fix = T['sensor_msgs/msg/NavSatFix'](header=g.header(t, 'gnss'), status=st, latitude=lat,
                                             longitude=lon, altitude=10.0,
                                             position_covariance=np.zeros(9),
                                             position_covariance_type=0)
        q = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)   # yaw 0 = east (ENU)
        v3 = T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
        imu = T['sensor_msgs/msg/Imu'](header=g.header(t, 'imu'), orientation=q,
                                       orientation_covariance=np.zeros(9), angular_velocity=v3,
                                       angular_velocity_covariance=np.zeros(9),
                                       linear_acceleration=v3,
                                       linear_acceleration_covariance=np.zeros(9))
        msgs += [('/gnss/fix', 'sensor_msgs/msg/NavSatFix', t, fix),
                 ('/ins/imu', 'sensor_msgs/msg/Imu', t, imu)]
    msgs.sort(key=lambda x: x[2])
    bag = write_bag(tmp_path / 'b', 'mcap', msgs)
    # a surveyed cone 6 m east and 2 m north of the first fix
    d_lat = 2.0 / 111320.0
    d_lon = 6.0 / (111320.0 * m.cos(m.radians(lat0)))
    (tmp_path / 'survey.csv').write_text(
        f'tag,latitude,longitude\nblue,{lat0 + d_lat},{lon0 + d_lon}\n')
    out = tmp_path / 'ds'
    assert main(['ingest', str(bag), '--out', str(out), '--map', str(tmp_path / 'survey.csv'),
                 '--quiet']) == 0
    ds = Dataset(out)
    f0 = ds.frames.iloc[0]
    assert f0['true_x'] == pytest.approx(0.1, abs=0.02) and abs(f0['true_y']) < 0.02
    lab = ds.labels[ds.labels['frame'] == 0]
    assert len(lab) == 1
    assert lab['pos_x'].iloc[0] == pytest.approx(6.0 - 0.1, abs=0.05)
    assert lab['pos_y'].iloc[0] == pytest.approx(2.0, abs=0.05)
    e = geodetic_to_enu(np.array([lat0 + d_lat]), np.array([lon0 + d_lon]), np.array([10.0]),
                        (lat0, lon0, 10.0))
    assert e[0, 0] == pytest.approx(6.0, abs=0.05)  # the test builds lat/lon with 111.32 km/deg


def test_static_test_csv(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / 'static_bag', 'mcap', messages(False, with_truth=False))
    (tmp_path / 'static.csv').write_text('class,range_m,bearing_deg\nblue,5.0,10\nyellow,8.0,-5\n')
    out = tmp_path / 'ds'
    assert main(['ingest', str(bag), '--out', str(out), '--static',
                 str(tmp_path / 'static.csv'), '--quiet']) == 0
    lab = Dataset(out).labels
    first = lab[lab['frame'] == 0].sort_values('cone_id')
    assert list(first['cls']) == ['blue', 'yellow']
    assert first['pos_x'].iloc[0] == pytest.approx(5.0 * np.cos(np.radians(10)))
    (tmp_path / 'bad.csv').write_text('class,distance\nblue,5\n')
    assert main(['ingest', str(bag), '--out', str(tmp_path / 'x'), '--static',
                 str(tmp_path / 'bad.csv'), '--quiet']) == 1


def test_each_sweep_is_written_once_and_frames_refer_to_it(tmp_path: Path) -> None:
    """15 Hz cameras and a 10 Hz LiDAR: frames out of tolerance keep their nearest sweep as a
    reference to the one file of that sweep, not a copy; an old dataset with a copy per frame
    still reads the same."""
    from bagfactory import Msgs, _jpeg, small_rig

    m, rig = Msgs(False), small_rig()
    t0 = 1_700_000_000 * 10**9
    msgs = [('/tf_static', 'tf2_msgs/msg/TFMessage', t0, m.tf_static(t0, rig)),
            ('/zed/left/camera_info', 'sensor_msgs/msg/CameraInfo', t0,
             m.info(t0, rig.left.frame_id, rig.left)),
            ('/zed/right/camera_info', 'sensor_msgs/msg/CameraInfo', t0,
             m.info(t0, rig.right.frame_id, rig.right, 0.12))]
    for i in range(30):                         # 2 s of 15 Hz stereo
        t = t0 + 20_000_000 + i * 66_666_667
        for side, frame in (('left', rig.left.frame_id), ('right', rig.right.frame_id)):
            msgs.append((f'/zed/{side}/image_rect_color/compressed',
                         'sensor_msgs/msg/CompressedImage', t, m.compressed(t, frame, _jpeg(i))))
    sweeps = []
    for k in range(20):                         # 2 s of 10 Hz sweeps, each a distinct cloud
        t = t0 + 23_000_000 + k * 100_000_000
        pts = scene_points()
        pts['x'] += k
        sweeps.append(t)
        msgs.append(('/velodyne_points', 'sensor_msgs/msg/PointCloud2', t,
                     m.cloud(t, 'velodyne', pts)))
    msgs.sort(key=lambda item: item[2])
    bag = write_bag(tmp_path / 'bag', 'mcap', msgs)
    out = tmp_path / 'ds'
    assert main(['ingest', str(bag), '--out', str(out), '--quiet']) == 0
    ds = Dataset(out)
    f = ds.frames
    assert len(f) == 30
    assert (~f['cloud_in_tolerance']).sum() > 0     # some frames are out of tolerance
    files = sorted(p.name for p in (out / 'clouds').iterdir())
    used = set(f['cloud'].replace('', np.nan).dropna()) | set(
        f['nearest_cloud'].replace('', np.nan).dropna())
    assert len(files) == len(used) <= len(sweeps)   # one file per sweep used, none per frame
    assert len(set(f['nearest_cloud'])) == len(used)
    for r in f.itertuples():                    # each frame's nearest sweep is the right one
        near = ds.load_cloud(r.frame, nearest=True)
        t_sweep = r.t_ns + round(r.dt_nearest_cloud_ms * 1e6)
        k = int(np.argmin(np.abs(np.array(sweeps) - t_sweep)))
        assert abs(sweeps[k] - t_sweep) < 1000
        assert np.allclose(near['x'], scene_points()['x'] + k)
    # a dataset written before: each out-of-tolerance frame with a copy of its nearest sweep
    old = f.copy()
    for i, r in enumerate(old.itertuples()):
        if not r.cloud_in_tolerance:
            copy = f'clouds/copy{r.frame:06d}.npy'
            (out / copy).write_bytes((out / r.nearest_cloud).read_bytes())
            old.loc[i, 'nearest_cloud'] = copy
    old.to_parquet(out / 'frames.parquet', index=False)
    again = Dataset(out)
    for r in f.itertuples():
        assert np.array_equal(again.load_cloud(r.frame, nearest=True),
                              ds.load_cloud(r.frame, nearest=True))


def test_direct_cdr_readers_match_rosbags_and_decline_what_they_are_unsure_of() -> None:
    """Odometry rows and CompressedImage payloads read from the CDR bytes equal rosbags'
    deserialization; cut, oversized and big-endian messages return None (rosbags then reads
    them, and reports its own error)."""
    from bagfactory import Msgs

    from fsai_tools.datasets import cdr, decode
    from fsai_tools.datasets.msgtypes import typestore

    ts, m = typestore(), Msgs(False)
    odom = m.odom(1_700_000_000_123_456_789, 1.5, -2.25, 0.7, frame='odom_frame_name')
    odom.pose.covariance[[0, 7, 35]] = (0.1, 0.2, 0.3)
    odom.twist.twist.linear.x, odom.twist.twist.angular.z = 3.0, -0.5
    raw = bytes(ts.serialize_cdr(odom, 'nav_msgs/msg/Odometry'))
    got = cdr.odometry(memoryview(raw))
    assert got is not None and got.stamp_ns == decode.stamp_ns(odom.header)
    want = decode.odometry_row(ts.deserialize_cdr(raw, 'nav_msgs/msg/Odometry'))
    assert got.row == pytest.approx(want, nan_ok=True) and got.row['var_yaw'] == 0.3
    jpg = cv2.imencode('.jpg', np.full((20, 30, 3), 90, np.uint8))[1].ravel()
    img = m.compressed(1_700_000_000_5, 'zed_left', jpg)
    raw_img = bytes(ts.serialize_cdr(img, 'sensor_msgs/msg/CompressedImage'))
    c = cdr.compressed_image(memoryview(raw_img))
    assert c is not None and c.format == img.format and bytes(c.data) == jpg.tobytes()
    assert c.stamp_ns == decode.stamp_ns(img.header)
    for bad in (raw[:-30], raw + bytes(16), raw[:10]):
        assert cdr.odometry(memoryview(bad)) is None
    assert cdr.compressed_image(memoryview(raw_img[:-5])) is None
    big = bytes(ts.serialize_cdr(odom, 'nav_msgs/msg/Odometry', little_endian=False))
    assert cdr.odometry(memoryview(big)) is None
