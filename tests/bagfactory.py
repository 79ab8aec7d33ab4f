"""Small real bags for the tests, written with rosbags' writers (and mcap_ros2's)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from fsai_tools.datasets.decode import CLOUD_DTYPE
from fsai_tools.datasets.msgtypes import typestore
from fsai_tools.geometry import matrix_to_quat
from fsai_tools.rig import Camera, Rig, default_rig

W, H = 320, 180


def small_rig() -> Rig:
    """The default rig's mounts with a 320x180 camera (fx 132.5)."""
    rig = default_rig()
    k = np.array([[132.5, 0, 160.0], [0, 132.5, 90.0], [0, 0, 1]])
    rig.left = Camera(W, H, k, np.zeros(5), 'plumb_bob', rig.left.T_base_cam, rig.left.frame_id)
    rig.right = Camera(W, H, k.copy(), np.zeros(5), 'plumb_bob', rig.right.T_base_cam,
                       rig.right.frame_id)
    rig.name = 'small'
    return rig


def _jpeg(i: int) -> np.ndarray:
    img = np.full((H, W, 3), 90, np.uint8)
    cv2.circle(img, (40 + (i * 7) % 240, 90), 20, (20, 120, 250), -1)
    return cv2.imencode('.jpg', img)[1].ravel()


class Msgs:
    """Message builders for one typestore (ROS1 or ROS2 field names)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = typestore(ros1)
        self.T = self.ts.types

    def header(self, t_ns: int, frame: str) -> object:
        st = self.T['builtin_interfaces/msg/Time'](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if self.ros1:
            return self.T['std_msgs/msg/Header'](seq=0, stamp=st, frame_id=frame)
        return self.T['std_msgs/msg/Header'](stamp=st, frame_id=frame)

    def compressed(self, t_ns: int, frame: str, data: np.ndarray) -> object:
        return self.T['sensor_msgs/msg/CompressedImage'](header=self.header(t_ns, frame),
                                                        format='jpeg', data=data)

    def image(self, t_ns: int, frame: str, arr: np.ndarray, enc: str) -> object:
        h, w = arr.shape[:2]
        ch = 1 if arr.ndim == 2 else arr.shape[2]
        return self.T['sensor_msgs/msg/Image'](header=self.header(t_ns, frame), height=h, width=w,
                                              encoding=enc, is_bigendian=0, step=w * ch,
                                              data=arr.reshape(-1))

    def info(self, t_ns: int, frame: str, cam: Camera, baseline: float = 0.0) -> object:
        k = cam.K.ravel()
        p = np.array([k[0], 0, k[2], -k[0] * baseline, 0, k[4], k[5], 0, 0, 0, 1, 0], float)
        roi = self.T['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                         do_rectify=False)
        kw = dict(header=self.header(t_ns, frame), height=cam.height, width=cam.width,
                  distortion_model='plumb_bob', binning_x=0, binning_y=0, roi=roi)
        if self.ros1:
            return self.T['sensor_msgs/msg/CameraInfo'](**kw, D=np.zeros(5), K=k.copy(),
                                                       R=np.eye(3).ravel(), P=p)
        return self.T['sensor_msgs/msg/CameraInfo'](**kw, d=np.zeros(5), k=k.copy(),
                                                   r=np.eye(3).ravel(), p=p)

    def cloud(self, t_ns: int, frame: str, pts: np.ndarray, layout: str = 'xyzirt',
              organized: bool = False) -> object:
        pf = self.T['sensor_msgs/msg/PointField']
        if layout == 'xyzirt':
            dt = np.dtype({'names': ['x', 'y', 'z', 'intensity', 'ring', 'time'],
                           'formats': ['<f4'] * 4 + ['<u2', '<f4'],
                           'offsets': [0, 4, 8, 12, 16, 18], 'itemsize': 22})
            fields = [pf(name=n, offset=o, datatype=d, count=1) for n, o, d in
                      (('x', 0, 7), ('y', 4, 7), ('z', 8, 7), ('intensity', 12, 7),
                       ('ring', 16, 4), ('time', 18, 7))]
        else:  # the older PCL PointXYZIR layout, 32 bytes
            dt = np.dtype({'names': ['x', 'y', 'z', 'intensity', 'ring'],
                           'formats': ['<f4'] * 4 + ['<u2'], 'offsets': [0, 4, 8, 16, 20],
                           'itemsize': 32})
            fields = [pf(name=n, offset=o, datatype=d, count=1) for n, o, d in
                      (('x', 0, 7), ('y', 4, 7), ('z', 8, 7), ('intensity', 16, 7),
                       ('ring', 20, 4))]
        arr = np.zeros(len(pts), dt)
        for name in dt.names:
            arr[name] = pts[name]
        height, width = (len(pts) // 16, 16) if organized else (1, len(pts))
        return self.T['sensor_msgs/msg/PointCloud2'](
            header=self.header(t_ns, frame), height=height, width=width, fields=fields,
            is_bigendian=False, point_step=dt.itemsize, row_step=dt.itemsize * width,
            data=arr.view(np.uint8).reshape(-1), is_dense=not organized)

    def odom(self, t_ns: int, x: float, y: float, yaw: float, frame: str = 'odom') -> object:
        G = self.T
        q = G['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                              w=math.cos(yaw / 2))
        pose = G['geometry_msgs/msg/PoseWithCovariance'](
            pose=G['geometry_msgs/msg/Pose'](position=G['geometry_msgs/msg/Point'](x=x, y=y, z=0.0),
                                             orientation=q), covariance=np.zeros(36))
        v3 = G['geometry_msgs/msg/Vector3']
        twist = G['geometry_msgs/msg/TwistWithCovariance'](
            twist=G['geometry_msgs/msg/Twist'](linear=v3(x=5.0, y=0.0, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        return G['nav_msgs/msg/Odometry'](header=self.header(t_ns, frame),
                                          child_frame_id='base_link', pose=pose, twist=twist)

    def tf_static(self, t_ns: int, rig: Rig) -> object:
        G = self.T
        items = []
        for child, t in ((rig.left.frame_id, rig.left.T_base_cam),
                         (rig.right.frame_id, rig.right.T_base_cam),
                         (rig.lidar.frame_id, rig.lidar.T_base_lidar)):
            q = matrix_to_quat(t[:3, :3])
            tr = G['geometry_msgs/msg/Transform'](
                translation=G['geometry_msgs/msg/Vector3'](x=t[0, 3], y=t[1, 3], z=t[2, 3]),
                rotation=G['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))
            items.append(G['geometry_msgs/msg/TransformStamped'](
                header=self.header(t_ns, 'base_link'), child_frame_id=child, transform=tr))
        return G['tf2_msgs/msg/TFMessage'](transforms=items)

    def cone_array(self, t_ns: int, frame: str, cones: list[tuple[str, float, float]]) -> object:
        G = self.T
        arrays = {k: [] for k in ('blue_cones', 'yellow_cones', 'orange_cones', 'big_orange_cones',
                                  'unknown_color_cones')}
        key = {'blue': 'blue_cones', 'yellow': 'yellow_cones', 'orange': 'orange_cones',
               'large_orange': 'big_orange_cones'}
        for cls, x, y in cones:
            arrays[key.get(cls, 'unknown_color_cones')].append(
                G['eufs_msgs/msg/ConeWithCovariance'](point=G['geometry_msgs/msg/Point'](
                    x=x, y=y, z=0.0), covariance=np.zeros(4)))
        return G['eufs_msgs/msg/ConeArrayWithCovariance'](header=self.header(t_ns, frame), **arrays)


TRACK = [('blue', 5.0, 2.0), ('yellow', 5.0, -2.0), ('blue', 10.0, 2.0), ('yellow', 10.0, -2.0),
         ('large_orange', 15.0, 2.5)]


def scene_points(n_ring: int = 16, n_az: int = 64) -> np.ndarray:
    """A fake sweep: points on a 10 m circle, ring and time set."""
    az = np.linspace(-math.pi, math.pi, n_az, endpoint=False)
    pts = np.zeros(n_ring * n_az, CLOUD_DTYPE)
    pts['x'] = np.repeat(10 * np.cos(az), n_ring)
    pts['y'] = np.repeat(10 * np.sin(az), n_ring)
    pts['z'] = np.tile(np.linspace(-0.3, 0.3, n_ring), n_az)
    pts['intensity'] = 10.0
    pts['ring'] = np.tile(np.arange(n_ring), n_az)
    pts['time'] = np.repeat(np.linspace(0, 0.1, n_az), n_ring)
    return pts


def messages(ros1: bool, n_frames: int = 10, raw: str | None = None, layout: str = 'xyzirt',
             organized: bool = False, cloud_offset_ms: float = 3.0, with_truth: bool = True):
    """(topic, msgtype, t_ns, msg) of a short drive: 10 Hz stereo + cloud, 100 Hz odometry."""
    m = Msgs(ros1)
    rig = small_rig()
    t0 = 1_700_000_000 * 10**9
    out = [('/tf_static', 'tf2_msgs/msg/TFMessage', t0, m.tf_static(t0, rig))]
    if with_truth:
        out.append(('/ground_truth/track', 'eufs_msgs/msg/ConeArrayWithCovariance', t0,
                    m.cone_array(t0, 'map', TRACK)))
    for k in range(n_frames * 10 + 5):
        t = t0 + k * 10_000_000
        x = 0.05 * k
        out.append(('/odom', 'nav_msgs/msg/Odometry', t, m.odom(t, x + 0.01 * k / 10, 0.0, 0.0)))
        if with_truth:
            out.append(('/ground_truth/odom', 'nav_msgs/msg/Odometry', t, m.odom(t, x, 0.0, 0.0)))
    for i in range(n_frames):
        t = t0 + 20_000_000 + i * 100_000_000
        if raw is None:
            left = m.compressed(t, rig.left.frame_id, _jpeg(i))
            right = m.compressed(t, rig.right.frame_id, _jpeg(i + 1))
            itype = 'sensor_msgs/msg/CompressedImage'
            ltopic = '/zed/left/image_rect_color/compressed'
            rtopic = '/zed/right/image_rect_color/compressed'
        else:
            arr = cv2.imdecode(_jpeg(i), cv2.IMREAD_COLOR)
            conv = {'bgr8': arr, 'rgb8': arr[..., ::-1].copy(),
                    'bgra8': cv2.cvtColor(arr, cv2.COLOR_BGR2BGRA),
                    'mono8': cv2.cvtColor(arr, cv2.COLOR_BGR2GRAY)}[raw]
            left = m.image(t, rig.left.frame_id, conv, raw)
            right = m.image(t, rig.right.frame_id, conv, raw)
            itype = 'sensor_msgs/msg/Image'
            ltopic, rtopic = '/zed/left/image_rect_color', '/zed/right/image_rect_color'
        out.append((ltopic, itype, t, left))
        out.append((rtopic, itype, t, right))
        out.append(('/zed/left/camera_info', 'sensor_msgs/msg/CameraInfo', t,
                    m.info(t, rig.left.frame_id, rig.left)))
        out.append(('/zed/right/camera_info', 'sensor_msgs/msg/CameraInfo', t,
                    m.info(t, rig.right.frame_id, rig.right, 0.12)))
        tc = t + int(cloud_offset_ms * 1e6)
        out.append(('/velodyne_points', 'sensor_msgs/msg/PointCloud2', tc,
                    m.cloud(tc, 'velodyne', scene_points(), layout, organized)))
    out.sort(key=lambda item: item[2])
    return out


def write_bag(path: Path, kind: str, msgs: list, ros1: bool | None = None) -> Path:
    """Write messages as 'ros1', 'sqlite3', 'mcap' (rosbags) or 'mcap_ros2' (mcap's writer)."""
    is1 = kind == 'ros1'
    ts = typestore(is1)
    if kind == 'ros1':
        from rosbags.rosbag1 import Writer
        with Writer(path) as w:
            conns = {}
            for topic, typ, t, msg in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, typ, typestore=ts)
                w.write(conns[topic], t, ts.serialize_ros1(msg, typ))
        return path
    if kind in ('sqlite3', 'mcap'):
        from rosbags.rosbag2 import StoragePlugin, Writer
        plugin = StoragePlugin.SQLITE3 if kind == 'sqlite3' else StoragePlugin.MCAP
        with Writer(path, version=9, storage_plugin=plugin) as w:
            conns = {}
            for topic, typ, t, msg in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, typ, typestore=ts)
                w.write(conns[topic], t, ts.serialize_cdr(msg, typ))
        return path
    if kind == 'mcap_ros2':
        from mcap_ros2.writer import Writer as McapWriter
        with path.open('wb') as fh:
            w = McapWriter(fh)
            schemas = {}
            for topic, typ, t, msg in msgs:
                if typ not in schemas:
                    text = ts.generate_msgdef(typ, ros_version=2)[0]
                    schemas[typ] = w.register_msgdef(typ.replace('/msg/', '/'), text)
                w.write_message(topic, schemas[typ], _as_dict(msg), log_time=t, publish_time=t)
            w.finish()
        return path
    raise ValueError(kind)


def _as_dict(obj):
    """A rosbags message as the nested dicts and lists mcap_ros2 encodes."""
    if isinstance(obj, np.ndarray):
        return obj.tobytes() if obj.dtype == np.uint8 else obj.tolist()
    if isinstance(obj, list):
        return [_as_dict(x) for x in obj]
    if hasattr(obj, '__dataclass_fields__'):
        return {k: _as_dict(getattr(obj, k)) for k in obj.__dataclass_fields__
                if k != '__msgtype__'}
    return obj


def pandar_scan(packets: list[bytes], t0_ns: int, sizes: list[int] | None = None,
                frame_id: str = 'hesai') -> object:
    """A pandar_msgs/PandarScan of these UDP payloads (one every 555.6 us from ``t0_ns``;
    ``sizes`` overrides the packets' declared sizes)."""
    from fsai_tools.datasets.msgtypes import PANDAR_SCAN

    T = typestore().types
    pk = []
    for i, data in enumerate(packets):
        t = t0_ns + i * 555_600
        buf = np.zeros(1500, np.uint8)
        buf[:len(data)] = np.frombuffer(data, np.uint8)
        pk.append(T['pandar_msgs/msg/PandarPacket'](
            stamp=T['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9), data=buf,
            size=(sizes[i] if sizes else len(data))))
    head = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=t0_ns // 10**9, nanosec=t0_ns % 10**9), frame_id=frame_id)
    return T[PANDAR_SCAN](header=head, packets=pk)
