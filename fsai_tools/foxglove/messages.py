"""Foxglove SDK messages built from the toolkit's tables: poses, trajectories, frame
transforms and point clouds (scenes of cones and image annotations are encoded in
:mod:`~fsai_tools.foxglove.wire`). No file I/O here."""

from __future__ import annotations

import math

import numpy as np
from foxglove import messages as fm

from fsai_tools.geometry import matrix_to_quat

MAP_FRAME = 'map'
BASE_FRAME = 'base_link'


def stamp(t_ns: int) -> fm.Timestamp:
    """A message timestamp from ns since the epoch."""
    t = int(t_ns)
    return fm.Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000)


def error_colour(rel_error: float) -> tuple[float, float, float, float]:
    """RGBA: green under 5 %, yellow under 10 %, orange under 20 %, red above (Table 1's bins)."""
    for lim, rgb in ((0.05, (0.1, 0.85, 0.1)), (0.10, (0.95, 0.85, 0.1)), (0.20, (1.0, 0.55, 0.0))):
        if rel_error < lim:
            return (*rgb, 1.0)
    return (0.95, 0.1, 0.1, 1.0)


def yaw_quat(yaw: float) -> fm.Quaternion:
    """The rotation about z by yaw."""
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> fm.Pose:
    """A planar pose."""
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)),
                   orientation=yaw_quat(float(yaw)))


def transform(t_ns: int, parent: str, child: str, matrix: np.ndarray) -> fm.FrameTransform:
    """``T_parent_child`` (4x4) as a FrameTransform."""
    q = matrix_to_quat(np.asarray(matrix, float)[:3, :3])
    t = np.asarray(matrix, float)[:3, 3]
    return fm.FrameTransform(timestamp=stamp(t_ns), parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=t[0], y=t[1], z=t[2]),
                             rotation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def planar_transform(t_ns: int, parent: str, child: str, x: float, y: float,
                     yaw: float) -> fm.FrameTransform:
    """A planar pose as a FrameTransform."""
    return fm.FrameTransform(timestamp=stamp(t_ns), parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=float(x), y=float(y), z=0.0),
                             rotation=yaw_quat(float(yaw)))


def poses_in_frame(t_ns: int, xy_yaw: np.ndarray, frame_id: str = MAP_FRAME) -> fm.PosesInFrame:
    """A trajectory (n, 3: x, y, yaw) as PosesInFrame."""
    arr = np.asarray(xy_yaw, float).reshape(-1, 3)
    return fm.PosesInFrame(timestamp=stamp(t_ns), frame_id=frame_id,
                           poses=[pose(x, y, yaw) for x, y, yaw in arr])


_T = fm.PackedElementFieldNumericType
_NUMERIC = {'f4': _T.Float32, 'f8': _T.Float64, 'u1': _T.Uint8, 'i1': _T.Int8, 'u2': _T.Uint16,
            'i2': _T.Int16, 'u4': _T.Uint32, 'i4': _T.Int32}


def point_cloud(sweep: np.ndarray, t_ns: int, frame_id: str) -> fm.PointCloud:
    """A structured sweep array (x, y, z, intensity, ring, time, ...) as a PointCloud whose data
    is the array's own bytes (little-endian numeric fields; 64-bit integers are left out)."""
    arr = np.ascontiguousarray(sweep)
    fields = []
    for name, (dt, offset, *_rest) in (arr.dtype.fields or {}).items():
        key = f'{dt.kind}{dt.itemsize}'
        if key in _NUMERIC and dt.byteorder in ('<', '=', '|'):
            fields.append(fm.PackedElementField(name=name, offset=int(offset), type=_NUMERIC[key]))
    return fm.PointCloud(timestamp=stamp(t_ns), frame_id=frame_id, pose=pose(0, 0),
                         point_stride=int(arr.dtype.itemsize), fields=fields,
                         data=arr.tobytes())
