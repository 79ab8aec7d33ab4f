"""Message definitions the toolkit reads or writes beyond the standard ROS ones.

EUFS (``eufs_msgs``) and FSDS (``fs_msgs``) ground truth, the toolkit's own per-frame
label message (``fsai_msgs``) that the simulator writes, and the LiDAR packet messages
(``velodyne_msgs``, ``pandar_msgs``). Registering them lets bags that
carry no embedded definitions still be read.
"""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

CUSTOM_MSGS: dict[str, str] = {
    'eufs_msgs/msg/ConeWithCovariance': 'geometry_msgs/Point point\nfloat64[4] covariance\n',
    'eufs_msgs/msg/ConeArrayWithCovariance': (
        'std_msgs/Header header\n'
        'eufs_msgs/ConeWithCovariance[] blue_cones\n'
        'eufs_msgs/ConeWithCovariance[] yellow_cones\n'
        'eufs_msgs/ConeWithCovariance[] orange_cones\n'
        'eufs_msgs/ConeWithCovariance[] big_orange_cones\n'
        'eufs_msgs/ConeWithCovariance[] unknown_color_cones\n'),
    'eufs_msgs/msg/CarState': (
        'std_msgs/Header header\nstring child_frame_id\n'
        'geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n'
        'geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n'
        'float64 slip_angle\nfloat64 state_of_charge\n'),
    'fs_msgs/msg/Cone': (
        'uint8 BLUE=0\nuint8 YELLOW=1\nuint8 ORANGE_BIG=2\nuint8 ORANGE_SMALL=3\nuint8 UNKNOWN=4\n'
        'geometry_msgs/Point location\nuint8 color\n'),
    'fs_msgs/msg/Track': 'fs_msgs/Cone[] track\n',
    'fsai_msgs/msg/ConeLabel': (
        '# One visible cone in a synchronized stereo frame, written by fsai simulate.\n'
        'int32 cone_id\n'            # index in the track file, -1 unknown
        'uint8 cone_class\n'         # 0 blue, 1 yellow, 2 orange, 3 large_orange, 4 unknown
        'float32[4] box_left\n'      # x1 y1 x2 y2 in left-image pixels, NaN when not in view
        'float32[4] box_right\n'
        'float32[14] keypoints_left\n'   # 7 x (u, v), RekTNet order, NaN when unknown
        'float32[14] keypoints_right\n'
        'geometry_msgs/Point position\n'  # ground point under the axis, base_link frame
        'float32 visible_fraction\n'
        'bool knocked_over\nbool truncated\nbool displaced\n'),
    'fsai_msgs/msg/ConeLabelArray': 'std_msgs/Header header\nfsai_msgs/ConeLabel[] labels\n',
    # LiDAR packets: velodyne_msgs (ros-drivers/velodyne) and pandar_msgs (TIER IV nebula)
    'velodyne_msgs/msg/VelodynePacket': 'builtin_interfaces/Time stamp\nuint8[1206] data\n',
    'velodyne_msgs/msg/VelodyneScan': (
        'std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n'),
    'pandar_msgs/msg/PandarPacket': (
        'builtin_interfaces/Time stamp\nuint8[1500] data\nuint32 size\n'),
    'pandar_msgs/msg/PandarScan': 'std_msgs/Header header\npandar_msgs/PandarPacket[] packets\n',
}

LABEL_ARRAY = 'fsai_msgs/msg/ConeLabelArray'
CONE_ARRAY = 'eufs_msgs/msg/ConeArrayWithCovariance'
CAR_STATE = 'eufs_msgs/msg/CarState'
FSDS_TRACK = 'fs_msgs/msg/Track'

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
CLOUD = 'sensor_msgs/msg/PointCloud2'
ODOMETRY = 'nav_msgs/msg/Odometry'
NAVSAT = 'sensor_msgs/msg/NavSatFix'
IMU = 'sensor_msgs/msg/Imu'
TF = 'tf2_msgs/msg/TFMessage'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_COV_STAMPED = 'geometry_msgs/msg/PoseWithCovarianceStamped'
VELODYNE_SCAN = 'velodyne_msgs/msg/VelodyneScan'
PANDAR_SCAN = 'pandar_msgs/msg/PandarScan'


def register_custom(ts: Typestore) -> Typestore:
    """Register the EUFS, FSDS and fsai message types into a typestore (in place).

    ``tf2_msgs/TFMessage`` is added where the store lacks it (rosbags' Noetic store).
    """
    types = {}
    for name, text in CUSTOM_MSGS.items():
        types.update(get_types_from_msg(text, name))
    if TF not in ts.types:
        types.update(get_types_from_msg('geometry_msgs/TransformStamped[] transforms\n', TF))
    ts.register(types)
    return ts


@cache
def typestore(ros1: bool = False) -> Typestore:
    """The toolkit's typestore: Humble (or Noetic for ROS1) plus the custom messages."""
    return register_custom(get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE))
