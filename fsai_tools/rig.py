"""Sensor rig calibration: cameras, the stereo pair, the LiDAR and their mounting poses.

A rig holds up to two cameras (``left``, ``right``) and one LiDAR, each with its pose on
``base_link`` (``T_base_<sensor>``, the sensor frame expressed in base_link; camera poses
are of the *optical* frame). Derived: the stereo extrinsic ``T_left_right``, the baseline
and the LiDAR-to-camera extrinsic ``T_cam_lidar``. Stored as YAML (``rig.yaml``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fsai_tools.errors import FsaiError
from fsai_tools.geometry import (R_OPTICAL_BODY, invert_T, make_T, matrix_to_quat, matrix_to_rpy,
                                 quat_to_matrix, rpy_to_matrix)

SCHEMA = 'fsai-rig/1'
DISTORTION_MODELS = ('plumb_bob', 'rational_polynomial', 'equidistant', 'none')


class RigError(FsaiError):
    """A rig file or a bag's calibration is unusable."""


@dataclass
class Camera:
    """A pinhole camera with its distortion and its optical frame's pose on base_link."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = 'plumb_bob'
    T_base_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    frame_id: str = ''

    @property
    def fx(self) -> float:
        """Focal length in x (pixels)."""
        return float(self.K[0, 0])


@dataclass
class Lidar:
    """A LiDAR and its pose on base_link."""

    T_base_lidar: np.ndarray
    model: str = 'VLP16'
    frame_id: str = 'velodyne'


@dataclass
class Rig:
    """Cameras and LiDAR of one car; any sensor may be missing."""

    name: str = 'rig'
    left: Camera | None = None
    right: Camera | None = None
    lidar: Lidar | None = None

    @property
    def T_left_right(self) -> np.ndarray:
        """Right optical frame expressed in the left optical frame."""
        self.require('left', 'right')
        return invert_T(self.left.T_base_cam) @ self.right.T_base_cam

    @property
    def baseline(self) -> float:
        """Stereo baseline in metres."""
        return float(np.linalg.norm(self.T_left_right[:3, 3]))

    @property
    def T_cam_lidar(self) -> np.ndarray:
        """LiDAR frame expressed in the left optical frame."""
        self.require('left', 'lidar')
        return invert_T(self.left.T_base_cam) @ self.lidar.T_base_lidar

    def has(self, *sensors: str) -> bool:
        """Whether every named sensor ('left', 'right', 'lidar') is present."""
        return all(getattr(self, s) is not None for s in sensors)

    def require(self, *sensors: str) -> None:
        """Raise a clear RigError naming the missing sensor."""
        for s in sensors:
            if getattr(self, s) is None:
                msg = f'rig {self.name!r} has no {s} sensor; this step needs it (give --rig with one)'
                raise RigError(msg)

    def check_image_size(self, which: str, width: int, height: int, source: str) -> None:
        """Refuse images whose size differs from the calibration."""
        cam = getattr(self, which)
        if cam is not None and (cam.width, cam.height) != (width, height):
            msg = (f'{source}: {which} images are {width}x{height} but rig {self.name!r} is calibrated '
                   f'for {cam.width}x{cam.height}; give --rig with the matching calibration')
            raise RigError(msg)


def mount_pose(x: float, y: float, z: float, roll_deg: float = 0.0, pitch_deg: float = 0.0,
               yaw_deg: float = 0.0, optical: bool = False) -> np.ndarray:
    """T_base_sensor for a sensor at (x, y, z) with body roll/pitch/yaw (degrees).

    ``optical=True`` returns the pose of the camera's optical frame (z forward).
    """
    r = rpy_to_matrix(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
    if optical:
        r = r @ R_OPTICAL_BODY.T
    return make_T(r, [x, y, z])


def default_rig() -> Rig:
    """A ZED 2i at HD720 (fx 530, baseline 0.12 m) on the main hoop and a VLP16 on the nose."""
    k = np.array([[530.0, 0.0, 640.0], [0.0, 530.0, 360.0], [0.0, 0.0, 1.0]])
    t_left = mount_pose(0.40, 0.06, 1.05, pitch_deg=2.0, optical=True)
    t_right = t_left @ make_T(np.eye(3), [0.12, 0.0, 0.0])
    return Rig(
        name='zed2i-hd720-vlp16',
        left=Camera(1280, 720, k.copy(), np.zeros(5), 'plumb_bob', t_left,
                    'zed_left_camera_optical_frame'),
        right=Camera(1280, 720, k.copy(), np.zeros(5), 'plumb_bob', t_right,
                     'zed_right_camera_optical_frame'),
        lidar=Lidar(mount_pose(1.60, 0.0, 0.40), 'VLP16', 'velodyne'),
    )


# --------------------------------------------------------------------------- YAML

def _pose_to_yaml(t: np.ndarray) -> dict[str, Any]:
    roll, pitch, yaw = matrix_to_rpy(t[:3, :3])
    return {'translation': [round(float(v), 6) for v in t[:3, 3]],
            'rotation_xyzw': [round(float(v), 9) for v in matrix_to_quat(t[:3, :3])],
            'rpy_deg_info': [round(math.degrees(a), 4) for a in (roll, pitch, yaw)]}


def _camera_to_yaml(cam: Camera) -> dict[str, Any]:
    return {'frame_id': cam.frame_id, 'width': cam.width, 'height': cam.height,
            'K': [float(v) for v in cam.K.ravel()], 'distortion_model': cam.distortion_model,
            'D': [float(v) for v in cam.D], 'T_base_cam': _pose_to_yaml(cam.T_base_cam)}


def rig_to_dict(rig: Rig) -> dict[str, Any]:
    """The YAML mapping of a rig."""
    out: dict[str, Any] = {'schema': SCHEMA, 'name': rig.name, 'cameras': {}}
    for which in ('left', 'right'):
        cam = getattr(rig, which)
        if cam is not None:
            out['cameras'][which] = _camera_to_yaml(cam)
    if rig.has('left', 'right'):
        out['stereo_baseline_m_info'] = round(rig.baseline, 6)
    if rig.lidar is not None:
        out['lidar'] = {'frame_id': rig.lidar.frame_id, 'model': rig.lidar.model,
                        'T_base_lidar': _pose_to_yaml(rig.lidar.T_base_lidar)}
    return out


def save_rig(rig: Rig, path: Path) -> None:
    """Write a rig as YAML."""
    Path(path).write_text(yaml.safe_dump(rig_to_dict(rig), sort_keys=False))


def _numbers(value: Any, n: int, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        arr = np.array([])
    if arr.size != n or not np.all(np.isfinite(arr)):
        msg = f'{key}: expected {n} finite numbers, got {value!r}'
        raise RigError(msg)
    return arr


def _pose_from_yaml(node: Any, key: str) -> np.ndarray:
    if not isinstance(node, dict) or 'translation' not in node:
        msg = f'{key}: expected a mapping with translation and rotation_xyzw (or rpy_deg)'
        raise RigError(msg)
    t = _numbers(node['translation'], 3, f'{key}.translation')
    if 'rotation_xyzw' in node:
        q = _numbers(node['rotation_xyzw'], 4, f'{key}.rotation_xyzw')
        if abs(np.linalg.norm(q) - 1.0) > 1e-3:
            msg = f'{key}.rotation_xyzw: quaternion norm is {np.linalg.norm(q):.4f}, expected 1'
            raise RigError(msg)
        r = quat_to_matrix(q)
    elif 'rpy_deg' in node:
        rpy = np.radians(_numbers(node['rpy_deg'], 3, f'{key}.rpy_deg'))
        r = rpy_to_matrix(*rpy)
    else:
        msg = f'{key}: missing rotation_xyzw (quaternion x, y, z, w) or rpy_deg'
        raise RigError(msg)
    return make_T(r, t)


def _camera_from_yaml(node: Any, key: str) -> Camera:
    if not isinstance(node, dict):
        msg = f'{key}: expected a mapping'
        raise RigError(msg)
    for req in ('width', 'height', 'K', 'T_base_cam'):
        if req not in node:
            msg = f'{key}.{req}: missing'
            raise RigError(msg)
    w, h = node['width'], node['height']
    if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
        msg = f'{key}.width/height: expected positive integers, got {w!r} x {h!r}'
        raise RigError(msg)
    k = _numbers(node['K'], 9, f'{key}.K').reshape(3, 3)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        msg = f'{key}.K: focal lengths must be positive, got fx={k[0, 0]} fy={k[1, 1]}'
        raise RigError(msg)
    model = node.get('distortion_model', 'plumb_bob')
    if model not in DISTORTION_MODELS:
        msg = f'{key}.distortion_model: {model!r} is not one of {", ".join(DISTORTION_MODELS)}'
        raise RigError(msg)
    d_raw = node.get('D', [])
    try:
        d = np.asarray(d_raw if d_raw is not None else [], dtype=float).ravel()
    except (TypeError, ValueError):
        msg = f'{key}.D: distortion coefficients must be numbers, got {d_raw!r}'
        raise RigError(msg) from None
    if not np.all(np.isfinite(d)):
        msg = f'{key}.D: distortion coefficients must be finite'
        raise RigError(msg)
    return Camera(w, h, k, d, model, _pose_from_yaml(node['T_base_cam'], f'{key}.T_base_cam'),
                  str(node.get('frame_id', '')))


def rig_from_dict(data: Any, source: str = 'rig') -> Rig:
    """Build and validate a rig from its YAML mapping; errors name the bad key."""
    try:
        if not isinstance(data, dict):
            msg = 'expected a YAML mapping at the top level'
            raise RigError(msg)
        schema = data.get('schema', SCHEMA)
        if schema != SCHEMA:
            msg = f'schema: {schema!r} is not supported (expected {SCHEMA})'
            raise RigError(msg)
        cams = data.get('cameras', {}) or {}
        if not isinstance(cams, dict):
            msg = 'cameras: expected a mapping with left and/or right'
            raise RigError(msg)
        unknown = set(cams) - {'left', 'right'}
        if unknown:
            msg = f'cameras.{sorted(unknown)[0]}: unknown camera (expected left, right)'
            raise RigError(msg)
        rig = Rig(name=str(data.get('name', Path(source).stem)))
        for which in ('left', 'right'):
            if which in cams:
                setattr(rig, which, _camera_from_yaml(cams[which], f'cameras.{which}'))
        if rig.right is not None and rig.left is None:
            msg = 'cameras.right: a right camera needs a left camera'
            raise RigError(msg)
        if data.get('lidar') is not None:
            node = data['lidar']
            if not isinstance(node, dict) or 'T_base_lidar' not in node:
                msg = 'lidar.T_base_lidar: missing'
                raise RigError(msg)
            rig.lidar = Lidar(_pose_from_yaml(node['T_base_lidar'], 'lidar.T_base_lidar'),
                              str(node.get('model', 'VLP16')), str(node.get('frame_id', 'velodyne')))
        if rig.has('left', 'right') and rig.baseline < 1e-3:
            msg = 'cameras.right.T_base_cam: the stereo baseline is zero'
            raise RigError(msg)
    except RigError as err:
        raise RigError(f'{source}: {err}') from None
    return rig


def load_rig(path: Path | str) -> Rig:
    """Read and validate a rig YAML file."""
    path = Path(path)
    if not path.is_file():
        msg = f'{path}: rig file not found'
        raise RigError(msg)
    try:
        data = yaml.safe_load(path.read_text())
    except UnicodeDecodeError:
        msg = f'{path}: not a text file; a rig is a YAML file (fsai-rig/1)'
        raise RigError(msg) from None
    except yaml.YAMLError as err:
        msg = f'{path}: not valid YAML ({str(err).splitlines()[0]})'
        raise RigError(msg) from None
    return rig_from_dict(data, str(path))


def camera_from_info(info: Any, T_base_cam: np.ndarray, frame_id: str) -> Camera:
    """A Camera from a deserialized sensor_msgs/CameraInfo (ROS1 or ROS2 field names)."""
    k = np.asarray(getattr(info, 'k', None) if hasattr(info, 'k') else info.K, dtype=float)
    d = np.asarray(getattr(info, 'd', None) if hasattr(info, 'd') else info.D, dtype=float)
    model = info.distortion_model or 'plumb_bob'
    if model not in DISTORTION_MODELS:
        model = 'plumb_bob' if d.size in (4, 5) else 'rational_polynomial'
    return Camera(int(info.width), int(info.height), k.reshape(3, 3), d, model, T_base_cam, frame_id)


def baseline_from_info(info_right: Any) -> float:
    """Stereo baseline from the right camera's projection matrix, P[3] = -fx * baseline."""
    p = np.asarray(info_right.p if hasattr(info_right, 'p') else info_right.P, dtype=float)
    return float(-p[3] / p[0]) if p[0] else 0.0


def with_mounts(rig: Rig, left: np.ndarray | None = None, lidar: np.ndarray | None = None) -> Rig:
    """A copy of the rig with other mounting poses (the right camera follows the left)."""
    out = replace(rig)
    if left is not None and rig.left is not None:
        rel = rig.T_left_right if rig.right is not None else None
        out.left = replace(rig.left, T_base_cam=left)
        if rel is not None:
            out.right = replace(rig.right, T_base_cam=left @ rel)
    if lidar is not None and rig.lidar is not None:
        out.lidar = replace(rig.lidar, T_base_lidar=lidar)
    return out
