"""``fsai simulate``: a recording with exact ground truth, written as a rosbag2 (MCAP).

Topics (what the car records, plus truth):
  /zed/zed_node/{left,right}/image_rect_color/compressed   sensor_msgs/CompressedImage (JPEG)
  /zed/zed_node/{left,right}/camera_info                   sensor_msgs/CameraInfo
  /velodyne_points                                         sensor_msgs/PointCloud2 (XYZIRT, 22 B)
  /velodyne_packets  (--lidar-packets, instead)            velodyne_msgs/VelodyneScan (VLP-16)
  /pandar_packets    (--lidar-packets --lidar-model pandar40p) pandar_msgs/PandarScan, with the
                     sensor's angle-correction CSV written beside the bag (Pandar40P.csv)
  /odom                                                    nav_msgs/Odometry, 100 Hz, drifting
  /tf_static                                               mounting poses
  /ground_truth/odom, /ground_truth/track                  true pose (100 Hz) and cone map
  /fsai/labels                                             fsai_msgs/ConeLabelArray per frame
  /perception/cones, /slam/odom   (--stack-output)         a simulated online stack's output

--no-cameras keeps odometry, truth, /tf_static, camera_info and the labels (cone id, class,
base_link position; box and keypoints from projection, no occlusion), writes one constant
grey left JPEG per frame so ingest still makes frames, and drops rendering, the right image
and the LiDAR sweep: a SLAM-only recording at a small fraction of the cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from fsai_tools.progress import progress_bar
from fsai_tools.cones import CLASS_ID, EUFS_ARRAYS
from fsai_tools.datasets.msgtypes import typestore
from fsai_tools.datasets.packets.pandar import BLOCK_US, encode_pandar_packets
from fsai_tools.datasets.packets.velodyne import SEQUENCE_US, encode_vlp16_packets
from fsai_tools.datasets.sim.camera import Renderer
from fsai_tools.datasets.sim.lidar import (AZIMUTHS, MODELS, PACKET_START_CDEG, PACKET_STEP_CDEG,
                                           PANDAR_START_CDEG, SWEEP_S, Lidar, LidarConfig)
from fsai_tools.datasets.sim.scene import SceneConfig, build_scene
from fsai_tools.datasets.sim.track import load_track
from fsai_tools.datasets.sim.vehicle import DriveConfig, Trajectory, drive
from fsai_tools.errors import FsaiError
from fsai_tools.geometry import make_T, matrix_to_quat, rpy_to_matrix, world_to_vehicle
from fsai_tools.outputs import atomic_output, check_output
from fsai_tools.rig import Rig, default_rig

LEFT_TOPIC = '/zed/zed_node/left/image_rect_color/compressed'
RIGHT_TOPIC = '/zed/zed_node/right/image_rect_color/compressed'
PANDAR_CSV = 'Pandar40P.csv'     # the simulated Pandar40P's angle-correction CSV, in the bag folder
FRAME_HZ = 10.0
ODOM_HZ = 100.0


class SimError(FsaiError):
    """The simulation cannot be run as asked."""


@dataclass
class SimOptions:
    """What to simulate."""

    track: str = 'small_track'
    out: Path = Path('sim_bag')
    seed: int = 0
    duration: float | None = None
    laps: int = 1
    rig: Rig = field(default_factory=default_rig)
    advertise_rig: Rig | None = None
    time_offset_ms: float = 0.0
    stack_output: bool = False
    motion_blur: bool = False
    jpeg_quality: int = 90
    force: bool = False
    progress: bool = True
    scene: SceneConfig = field(default_factory=SceneConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    lidar_packets: bool = False       # VLP-16 packets on /velodyne_packets instead of clouds
    lidar_model: str = 'vlp16'        # 'pandar40p': Hesai packets on /pandar_packets (with packets)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    start_ns: int | None = None      # the recording's start (ns since the epoch; default 2023-11-14)
    inputs: tuple[Path, ...] = ()     # files read (rig YAMLs): the output may not touch them
    # --no-cameras: no rendering, no right image, no LiDAR; labels from geometry alone and a
    # constant grey left image per frame (so ingest still makes frames); for SLAM runs
    no_cameras: bool = False
    odom_bias_scale: float = 1.0    # scales the odometry's speed-scale error and gyro bias


class _Msgs:
    """Builders of the ROS 2 messages written."""

    def __init__(self) -> None:
        self.ts = typestore()
        self.T = self.ts.types

    def header(self, t_ns: int, frame: str) -> object:
        st = self.T['builtin_interfaces/msg/Time'](sec=int(t_ns // 10**9), nanosec=int(t_ns % 10**9))
        return self.T['std_msgs/msg/Header'](stamp=st, frame_id=frame)

    def point(self, x: float, y: float, z: float = 0.0) -> object:
        return self.T['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=float(z))

    def odom(self, t_ns: int, frame: str, x: float, y: float, yaw: float, v: float, wz: float,
             var: float) -> object:
        g = self.T
        q = g['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        cov = np.zeros(36)
        cov[0] = cov[7] = var
        cov[35] = var / 10
        pose = g['geometry_msgs/msg/PoseWithCovariance'](
            pose=g['geometry_msgs/msg/Pose'](position=self.point(x, y), orientation=q),
            covariance=cov)
        v3 = g['geometry_msgs/msg/Vector3']
        twist = g['geometry_msgs/msg/TwistWithCovariance'](
            twist=g['geometry_msgs/msg/Twist'](linear=v3(x=float(v), y=0.0, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=float(wz))),
            covariance=np.zeros(36))
        return g['nav_msgs/msg/Odometry'](header=self.header(t_ns, frame), child_frame_id='base_link',
                                          pose=pose, twist=twist)

    def info(self, t_ns: int, cam, baseline: float) -> object:
        k = cam.K.ravel().astype(float)
        p = np.array([k[0], 0, k[2], -k[0] * baseline, 0, k[4], k[5], 0, 0, 0, 1, 0], float)
        roi = self.T['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                         width=0, do_rectify=False)
        return self.T['sensor_msgs/msg/CameraInfo'](
            header=self.header(t_ns, cam.frame_id), height=cam.height, width=cam.width,
            distortion_model=cam.distortion_model, d=np.asarray(cam.D, float), k=k,
            r=np.eye(3).ravel(), p=p, binning_x=0, binning_y=0, roi=roi)

    def tf_static(self, t_ns: int, rig: Rig) -> object:
        g = self.T
        items = []
        sensors = [(rig.left.frame_id, rig.left.T_base_cam)]
        if rig.right is not None:
            sensors.append((rig.right.frame_id, rig.right.T_base_cam))
        if rig.lidar is not None:
            sensors.append((rig.lidar.frame_id, rig.lidar.T_base_lidar))
        for child, t in sensors:
            q = matrix_to_quat(t[:3, :3])
            tr = g['geometry_msgs/msg/Transform'](
                translation=g['geometry_msgs/msg/Vector3'](x=t[0, 3], y=t[1, 3], z=t[2, 3]),
                rotation=g['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))
            items.append(g['geometry_msgs/msg/TransformStamped'](
                header=self.header(t_ns, 'base_link'), child_frame_id=child, transform=tr))
        return g['tf2_msgs/msg/TFMessage'](transforms=items)

    def cone_array(self, t_ns: int, frame: str, cones: list[tuple[str, float, float]],
                   var: float = 0.0) -> object:
        g = self.T
        arrays: dict[str, list] = {v: [] for v in EUFS_ARRAYS.values()}
        for cls, x, y in cones:
            arrays[EUFS_ARRAYS[cls]].append(g['eufs_msgs/msg/ConeWithCovariance'](
                point=self.point(x, y), covariance=np.array([var, 0.0, 0.0, var])))
        return g['eufs_msgs/msg/ConeArrayWithCovariance'](header=self.header(t_ns, frame), **arrays)

    def cloud(self, t_ns: int, frame: str, pts: np.ndarray) -> object:
        pf = self.T['sensor_msgs/msg/PointField']
        fields = [pf(name=n, offset=o, datatype=d, count=1) for n, o, d in
                  (('x', 0, 7), ('y', 4, 7), ('z', 8, 7), ('intensity', 12, 7), ('ring', 16, 4),
                   ('time', 18, 7))]
        return self.T['sensor_msgs/msg/PointCloud2'](
            header=self.header(t_ns, frame), height=1, width=len(pts), fields=fields,
            is_bigendian=False, point_step=22, row_step=22 * len(pts),
            data=pts.view(np.uint8).reshape(-1), is_dense=True)

    def velodyne_scan(self, t_ns: int, frame: str, packets: list[tuple[int, bytes]]) -> object:
        T = self.T
        pk = [T['velodyne_msgs/msg/VelodynePacket'](
            stamp=T['builtin_interfaces/msg/Time'](sec=int(t // 10**9), nanosec=int(t % 10**9)),
            data=np.frombuffer(data, np.uint8)) for t, data in packets]
        return T['velodyne_msgs/msg/VelodyneScan'](header=self.header(t_ns, frame), packets=pk)

    def pandar_scan(self, t_ns: int, frame: str, packets: list[tuple[int, bytes]]) -> object:
        T = self.T
        pk = []
        for t, data in packets:
            buf = np.zeros(1500, np.uint8)           # PandarPacket.data is uint8[1500]
            buf[:len(data)] = np.frombuffer(data, np.uint8)
            pk.append(T['pandar_msgs/msg/PandarPacket'](
                stamp=T['builtin_interfaces/msg/Time'](sec=int(t // 10**9), nanosec=int(t % 10**9)),
                data=buf, size=len(data)))
        return T['pandar_msgs/msg/PandarScan'](header=self.header(t_ns, frame), packets=pk)

    def image(self, t_ns: int, frame: str, jpeg: np.ndarray) -> object:
        return self.T['sensor_msgs/msg/CompressedImage'](header=self.header(t_ns, frame),
                                                        format='bgr8; jpeg compressed bgr8',
                                                        data=jpeg)


def pandar_rig(rig: Rig, default_mount: bool) -> Rig:
    """The rig with a Pandar40P as its LiDAR: at the rig's LiDAR mounting, or, for the
    default rig, at the VLP16's place turned so that its azimuth 0 (+y of the Hesai frame)
    faces forward (yaw -90 deg, frame ``hesai``)."""
    from dataclasses import replace as dc_replace

    from fsai_tools.rig import Lidar as RigLidar
    from fsai_tools.rig import mount_pose

    if rig.lidar is None:
        return rig
    out = dc_replace(rig)
    if default_mount:
        t = rig.lidar.T_base_lidar[:3, 3]
        out.lidar = RigLidar(mount_pose(float(t[0]), float(t[1]), float(t[2]), yaw_deg=-90.0),
                             'Pandar40P', 'hesai')
    else:
        out.lidar = dc_replace(rig.lidar, model='Pandar40P')
    return out


def _label(msgs: _Msgs, cone, view_l, view_r, pos_vehicle: np.ndarray) -> object:
    nan4, nan14 = np.full(4, np.nan, np.float32), np.full(14, np.nan, np.float32)
    return msgs.T['fsai_msgs/msg/ConeLabel'](
        cone_id=int(cone.cone_id), cone_class=CLASS_ID[cone.cls],
        box_left=view_l.box.astype(np.float32),
        box_right=view_r.box.astype(np.float32) if view_r is not None else nan4,
        keypoints_left=view_l.keypoints.reshape(-1).astype(np.float32),
        keypoints_right=(view_r.keypoints.reshape(-1).astype(np.float32) if view_r is not None
                         else nan14),
        position=msgs.point(pos_vehicle[0], pos_vehicle[1]),
        visible_fraction=float(view_l.visible_fraction), knocked_over=bool(cone.knocked_over),
        truncated=bool(view_l.truncated), displaced=bool(cone.displaced))


@lru_cache(maxsize=4)
def _grey_jpeg(width: int, height: int) -> np.ndarray:
    """The placeholder left image of --no-cameras: one mid-grey JPEG, encoded once."""
    return cv2.imencode('.jpg', np.full((height, width, 3), 128, np.uint8))[1].ravel()


def _pose_T(x: float, y: float, yaw: float) -> np.ndarray:
    return make_T(rpy_to_matrix(0.0, 0.0, yaw), [x, y, 0.0])


def simulate(opts: SimOptions) -> dict[str, object]:
    """Run the simulation and write the bag; returns a summary."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    rig = opts.rig
    rig.require('left')
    if opts.lidar_model not in MODELS:
        msg = f'--lidar-model {opts.lidar_model}: the simulator has {", ".join(MODELS)}'
        raise SimError(msg)
    if opts.lidar_model != 'vlp16' and not opts.lidar_packets:
        msg = (f'--lidar-model {opts.lidar_model}: a simulated Pandar40P is recorded as its '
               'packets; add --lidar-packets')
        raise SimError(msg)
    advertised = opts.advertise_rig or rig
    out = Path(opts.out)
    track_file = Path(opts.track) if Path(opts.track).suffix else None
    inputs = (*opts.inputs, track_file)
    check_output(out, opts.force, inputs, 'dir', SimError)
    track = load_track(opts.track)
    cones = build_scene(track, opts.seed, opts.scene)
    # the same seeded draws times the factor: bias_scale 2 doubles this seed's own bias
    drive_cfg = replace(opts.drive,
                        speed_scale_sigma=opts.drive.speed_scale_sigma * opts.odom_bias_scale,
                        gyro_bias_sigma=opts.drive.gyro_bias_sigma * opts.odom_bias_scale)
    traj: Trajectory = drive(track, opts.duration, opts.laps, opts.seed, drive_cfg,
                             **({} if opts.start_ns is None else {'t0_ns': opts.start_ns}))
    if len(traj.t_ns) < 2:
        msg = f'track {opts.track}: the car did not move; check the track file'
        raise SimError(msg)
    renderer = Renderer(cones, opts.seed)
    lidar = (Lidar(cones, rig.lidar.T_base_lidar, opts.lidar, packets=opts.lidar_packets,
                   model=opts.lidar_model) if rig.lidar is not None else None)
    rng_cam = np.random.default_rng(opts.seed + 1)
    rng_lidar = np.random.default_rng(opts.seed + 2)
    rng_stack = np.random.default_rng(opts.seed + 3)
    m = _Msgs()
    ts = m.ts
    t0, t_end = int(traj.t_ns[0]), int(traj.t_ns[-1])
    frame_dt = int(1e9 / FRAME_HZ)
    frame_times = np.arange(t0 + frame_dt // 2, t_end - int(SWEEP_S * 1e9), frame_dt,
                            dtype=np.int64)
    offset_ns = int(round(opts.time_offset_ms * 1e6))
    world = np.array([c.position for c in cones])
    counts = {'frames': 0, 'labels': 0, 'clouds': 0, 'odometry': 0}
    with atomic_output(out, force=opts.force, inputs=inputs, error=SimError) as tmp:
        # rosbag2 records the storage file's name inside the MCAP: the bag is written in a
        # folder named as the output inside this run's temporary folder, so that its bytes do
        # not depend on the run, and then moved up
        bag = tmp / out.name
        if lidar is not None and opts.lidar_model == 'pandar40p' and not opts.no_cameras:
            from fsai_tools.datasets.packets.pandar import nominal_calibration, write_calibration

            write_calibration(nominal_calibration(), tmp / PANDAR_CSV)
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns: dict[str, object] = {}

            def put(topic: str, typ: str, t_ns: int, msg: object) -> None:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, typ, typestore=ts)
                w.write(conns[topic], int(t_ns), ts.serialize_cdr(msg, typ))

            put('/tf_static', 'tf2_msgs/msg/TFMessage', t0, m.tf_static(t0, advertised))
            put('/ground_truth/track', 'eufs_msgs/msg/ConeArrayWithCovariance', t0,
                m.cone_array(t0, 'map', [(c.cls, *c.position) for c in cones]))
            odo_times = np.arange(t0, t_end, int(1e9 / ODOM_HZ), dtype=np.int64)
            odo_idx = np.searchsorted(traj.t_ns, odo_times)
            slam_drift = np.cumsum(rng_stack.normal(0, 0.002, (len(odo_times), 3)), axis=0)
            events: list[tuple[int, int, int]] = [(int(t), 0, k) for k, t in enumerate(odo_times)]
            events += [(int(t), 1, k) for k, t in enumerate(frame_times)]
            events.sort()
            bar = progress_bar(total=len(frame_times), desc='simulate', unit='frame',
                               enabled=opts.progress)
            for t, kind, k in events:
                if kind == 0:
                    i = min(int(odo_idx[k]), len(traj.t_ns) - 1)
                    put('/odom', 'nav_msgs/msg/Odometry', t, m.odom(
                        t, 'odom', traj.odom_x[i], traj.odom_y[i], traj.odom_yaw[i],
                        traj.odom_v[i], traj.odom_wz[i], 0.01))
                    put('/ground_truth/odom', 'nav_msgs/msg/Odometry', t, m.odom(
                        t, 'map', traj.x[i], traj.y[i], traj.yaw[i], traj.v[i], traj.wz[i], 0.0))
                    if opts.stack_output:
                        d = slam_drift[k]
                        put('/slam/odom', 'nav_msgs/msg/Odometry', t, m.odom(
                            t, 'map', traj.x[i] + d[0], traj.y[i] + d[1], traj.yaw[i] + d[2] / 5,
                            traj.v[i], traj.wz[i], 0.05))
                    counts['odometry'] += 1
                    continue
                _frame(opts, m, put, traj, t, renderer, lidar, cones, world, rng_cam, rng_lidar,
                       rng_stack, advertised, offset_ns, counts)
                bar.update()
            bar.close()
        for part in bag.iterdir():
            part.rename(tmp / part.name)
        bag.rmdir()
    seconds = (t_end - t0) / 1e9
    return {'bag': str(out), 'track': track.name, 'seconds': round(seconds, 2),
            'cones': len(cones), 'knocked_over': sum(c.knocked_over for c in cones),
            'displaced': sum(c.displaced for c in cones), 'lidar_packets': opts.lidar_packets,
            'lidar_model': opts.lidar_model,
            **({'lidar_calibration': str(out / PANDAR_CSV)}
               if (out / PANDAR_CSV).is_file() and opts.lidar_model == 'pandar40p' else {}),
            **counts}


def _frame(opts: SimOptions, m: _Msgs, put, traj: Trajectory, t: int, renderer: Renderer,
           lidar: Lidar | None, cones, world: np.ndarray, rng_cam, rng_lidar, rng_stack,
           advertised: Rig, offset_ns: int, counts: dict[str, int]) -> None:
    rig = opts.rig
    x, y, yaw = traj.pose_at(np.array([t]))[0]
    t_map_base = _pose_T(x, y, yaw)
    exposure = float(rng_cam.uniform(0.75, 1.25))
    i = min(int(np.searchsorted(traj.t_ns, t)), len(traj.t_ns) - 1)
    blur = 0.0
    if opts.motion_blur:
        blur = abs(traj.wz[i]) * rig.left.fx * 0.01 + traj.v[i] * 0.5
    stamp = t + offset_ns
    quality = [cv2.IMWRITE_JPEG_QUALITY, opts.jpeg_quality]
    if opts.no_cameras:
        views_l = renderer.geometric_views(rig.left, t_map_base)
        jpeg_l = _grey_jpeg(rig.left.width, rig.left.height)
    else:
        img_l, views_l = renderer.render(rig.left, t_map_base, exposure, blur)
        jpeg_l = cv2.imencode('.jpg', img_l, quality)[1].ravel()
    put(LEFT_TOPIC, 'sensor_msgs/msg/CompressedImage', stamp,
        m.image(stamp, rig.left.frame_id, jpeg_l))
    put('/zed/zed_node/left/camera_info', 'sensor_msgs/msg/CameraInfo', stamp,
        m.info(stamp, advertised.left, 0.0))
    views_r = {}
    if rig.right is not None and not opts.no_cameras:
        img_r, vr = renderer.render(rig.right, t_map_base, exposure, blur)
        views_r = {v.index: v for v in vr}
        put(RIGHT_TOPIC, 'sensor_msgs/msg/CompressedImage', stamp,
            m.image(stamp, rig.right.frame_id, cv2.imencode('.jpg', img_r, quality)[1].ravel()))
        put('/zed/zed_node/right/camera_info', 'sensor_msgs/msg/CameraInfo', stamp,
            m.info(stamp, advertised.right or rig.right,
                   advertised.baseline if advertised.right is not None else rig.baseline))
    pos_v = world_to_vehicle((x, y, yaw), world)
    labels = [_label(m, cones[v.index], v, views_r.get(v.index), pos_v[v.index]) for v in views_l]
    put('/fsai/labels', 'fsai_msgs/msg/ConeLabelArray', stamp,
        m.T['fsai_msgs/msg/ConeLabelArray'](header=m.header(stamp, rig.left.frame_id),
                                            labels=labels))
    counts['frames'] += 1
    counts['labels'] += len(labels)
    if lidar is not None and not opts.no_cameras:
        t_sweep = t  # the sweep starts when the camera fires; stamped at its start
        pandar = opts.lidar_model == 'pandar40p'
        seq_ns = ((BLOCK_US if pandar else SEQUENCE_US) * 1e3 if opts.lidar_packets
                  else SWEEP_S * 1e9 / AZIMUTHS)
        times = t_sweep + (np.arange(AZIMUTHS) * seq_ns).astype(np.int64)
        pts = lidar.sweep(traj.pose_at(times), rng_lidar)
        frame_id = advertised.lidar.frame_id if advertised.lidar is not None else 'velodyne'
        if pandar:               # Hesai's packet layout, one scan message a turn
            packets = encode_pandar_packets(lidar.last_range, lidar.last_intensity,
                                            PANDAR_START_CDEG, PACKET_STEP_CDEG, t_sweep)
            put('/pandar_packets', 'pandar_msgs/msg/PandarScan', t_sweep,
                m.pandar_scan(t_sweep, frame_id, packets))
        elif opts.lidar_packets:   # the exact VLP-16 packet layout, one scan message a turn
            packets = encode_vlp16_packets(lidar.last_range, lidar.last_intensity,
                                           PACKET_START_CDEG, PACKET_STEP_CDEG, t_sweep)
            put('/velodyne_packets', 'velodyne_msgs/msg/VelodyneScan', t_sweep,
                m.velodyne_scan(t_sweep, frame_id, packets))
        else:
            put('/velodyne_points', 'sensor_msgs/msg/PointCloud2', t_sweep,
                m.cloud(t_sweep, frame_id, pts))
        counts['clouds'] += 1
    if opts.stack_output:
        seen = []
        for v in views_l:
            px, py = pos_v[v.index]
            if rng_stack.random() < 0.1 or math.hypot(px, py) > 20:
                continue
            r = math.hypot(px, py)
            sigma = 0.05 + 0.02 * r
            seen.append((cones[v.index].cls, px + rng_stack.normal(0, sigma),
                         py + rng_stack.normal(0, sigma)))
        put('/perception/cones', 'eufs_msgs/msg/ConeArrayWithCovariance', stamp,
            m.cone_array(stamp, 'base_link', seen, 0.01))


def summary_lines(summary: dict[str, object]) -> list[str]:
    """The one-line human summary of :func:`simulate`'s result."""
    s = summary
    return [f'wrote {s["bag"]}: {s["seconds"]} s on {s["track"]}, {s["frames"]} stereo frames, '
            f'{s["clouds"]} {"LiDAR packet sweeps" if s.get("lidar_packets") else "clouds"}, '
            f'{s["labels"]} cone labels ({s["cones"]} cones, '
            f'{s["knocked_over"]} knocked over, {s["displaced"]} displaced)'] + (
        [f'  Pandar40P angle corrections: {s["lidar_calibration"]} (ingest with '
         f'--lidar-calibration {s["lidar_calibration"]})'] if s.get('lidar_calibration') else [])
