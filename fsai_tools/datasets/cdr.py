"""Direct CDR readers for the messages a bag holds by the thousand (odometry, compressed images).

rosbags' generic deserializer builds a Python object per nested field (an Odometry is a dozen
objects and two covariance arrays); ingest needs a stamp and a few numbers, or a JPEG's bytes
as they lie in the chunk. These readers take exactly that from little-endian CDR (ROS 2) and
return None for anything they are not sure of (big-endian, a cut or oversized message), which
the caller then hands to rosbags, whose errors are the ones reported.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fsai_tools.datasets import msgtypes as mt
from fsai_tools.geometry import yaw_of_quat

_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_POSE = struct.Struct('<7d')
_D = struct.Struct('<d')
_TWIST = struct.Struct('<6d')
_ODOM_TAIL = struct.Struct('<49d')    # pose 7, its covariance 36, twist 6
_NAN = math.nan


# odometry.parquet's value columns, in order: what a pose row holds besides t_ns and source
ODOM_VALUES = ('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw', 'yaw', 'vx', 'vy', 'wz', 'var_x', 'var_y',
               'var_yaw')


@dataclass(slots=True)
class OdometryRow:
    """A ``nav_msgs/Odometry`` as ingest keeps it: header stamp and the row's values
    (:data:`ODOM_VALUES`)."""

    stamp_ns: int
    values: tuple[float, ...]

    @property
    def row(self) -> dict[str, float]:
        """The flat pose row, as :func:`decode.odometry_row` gives it."""
        return dict(zip(ODOM_VALUES, self.values))


@dataclass(slots=True)
class CompressedBytes:
    """A ``sensor_msgs/CompressedImage``: header stamp, format and the payload (a view)."""

    stamp_ns: int
    format: str
    data: memoryview


def pose_values(px: float, py: float, pz: float, qx: float, qy: float, qz: float, qw: float
                ) -> dict[str, float]:
    """A pose as ingest's flat row with yaw (a non-finite or zero quaternion reads as identity)."""
    q = (qx, qy, qz, qw)
    if not all(math.isfinite(v) for v in q) or qx * qx + qy * qy + qz * qz + qw * qw < 1e-18:
        q = (0.0, 0.0, 0.0, 1.0)
    return {'x': px, 'y': py, 'z': pz, 'qx': q[0], 'qy': q[1], 'qz': q[2], 'qw': q[3],
            'yaw': yaw_of_quat(q), 'vx': _NAN, 'vy': _NAN, 'wz': _NAN, 'var_x': _NAN,
            'var_y': _NAN, 'var_yaw': _NAN}


def _string_end(buf: memoryview, pos: int) -> int:
    """Position after a CDR string starting (4-aligned) at ``pos``."""
    pos = (pos + 3) & ~3
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if n == 0 or end > len(buf) or buf[end - 1] != 0:
        raise ValueError('string past the end or without its NUL')
    return end


def _header(buf: memoryview) -> tuple[int, int]:
    """(stamp ns, position after the header) of a std_msgs/Header at the payload's start."""
    sec, nsec = _STAMP.unpack_from(buf, 0)
    return sec * 1_000_000_000 + nsec, _string_end(buf, 8)


def _payload(raw: memoryview) -> memoryview | None:
    """The CDR payload after its encapsulation header, if little-endian."""
    if len(raw) < 12 or raw[0] != 0 or raw[1] != 1:
        return None
    return raw[4:]


def _whole(buf: memoryview, end: int) -> bool:
    """Whether a message ends at ``end`` (rosbags' check: at most 3 bytes of padding)."""
    return end <= len(buf) and end + 3 >= len(buf)


def odometry(raw: memoryview) -> OdometryRow | None:
    """Stamp and pose row of an Odometry (as :func:`decode.odometry_row`), or None."""
    buf = _payload(raw)
    if buf is None:
        return None
    try:
        t, pos = _header(buf)
        pos = (_string_end(buf, pos) + 7) & ~7          # child_frame_id, then 8-aligned
        end = pos + 85 * 8       # pose 7, covariance 36, twist 6, covariance 36 doubles
        if not _whole(buf, end):
            return None
        v = _ODOM_TAIL.unpack_from(buf, pos)
    except (struct.error, ValueError):
        return None
    q = v[3:7]
    if not all(math.isfinite(c) for c in q) or q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + \
            q[3] * q[3] < 1e-18:
        q = (0.0, 0.0, 0.0, 1.0)
    return OdometryRow(t, (v[0], v[1], v[2], *q, yaw_of_quat(q), v[43], v[44], v[48], v[7],
                           v[14], v[42]))


def compressed_image(raw: memoryview) -> CompressedBytes | None:
    """Stamp, format and payload view of a CompressedImage, or None."""
    buf = _payload(raw)
    if buf is None:
        return None
    try:
        t, pos = _header(buf)
        fmt_start = (pos + 3) & ~3
        pos = _string_end(buf, pos)
        fmt = bytes(buf[fmt_start + 4:pos - 1]).decode()
        pos = (pos + 3) & ~3
        (n,) = _U32.unpack_from(buf, pos)
    except (struct.error, ValueError):
        return None
    start = pos + 4
    if not _whole(buf, start + n):
        return None
    return CompressedBytes(t, fmt, buf[start:start + n])


# fsai_msgs/ConeLabel as the simulator writes it (msgtypes.CUSTOM_MSGS), field by field
LABEL_FIELDS = (('cone_id', 'int32', 0), ('cone_class', 'uint8', 0), ('box_left', 'float32', 4),
                ('box_right', 'float32', 4), ('keypoints_left', 'float32', 14),
                ('keypoints_right', 'float32', 14), ('position', 'geometry_msgs/msg/Point', 0),
                ('visible_fraction', 'float32', 0), ('knocked_over', 'bool', 0),
                ('truncated', 'bool', 0), ('displaced', 'bool', 0))
_LABEL_NAMES = ['cone_id', 'cone_class', 'box_left', 'box_right', 'keypoints_left',
                'keypoints_right', 'x', 'y', 'z', 'visible_fraction', 'knocked_over',
                'truncated', 'displaced']
_LABEL_FORMATS = ['<i4', 'u1', ('<f4', 4), ('<f4', 4), ('<f4', 14), ('<f4', 14), '<f8', '<f8',
                  '<f8', '<f4', 'u1', 'u1', 'u1']
# A label whose start is 8-aligned in the payload: the position's doubles follow the
# keypoints directly (184 bytes, and the next label is 8-aligned again); one 4 bytes past:
# 4 bytes of padding before the position (188 bytes, the next one 8-aligned).
_LABEL_AT_8 = np.dtype({'names': _LABEL_NAMES, 'formats': _LABEL_FORMATS, 'itemsize': 184,
                        'offsets': [0, 4, 8, 24, 40, 96, 152, 160, 168, 176, 180, 181, 182]})
_LABEL_AT_4 = np.dtype({'names': _LABEL_NAMES, 'formats': _LABEL_FORMATS, 'itemsize': 188,
                        'offsets': [0, 4, 8, 24, 40, 96, 156, 164, 172, 180, 184, 185, 186]})
LABEL_DTYPE = np.dtype(list(zip(_LABEL_NAMES, _LABEL_FORMATS)))   # packed: what readers get


@dataclass(slots=True)
class LabelRows:
    """A ``fsai_msgs/ConeLabelArray``: header stamp and its labels as :data:`LABEL_DTYPE`
    rows (position as x, y, z)."""

    stamp_ns: int
    rows: np.ndarray


def label_fields(fielddefs: dict[str, Any]) -> tuple[tuple[str, str, int], ...] | None:
    """A typestore's ConeLabel fields as (name, type, array length), to compare with
    :data:`LABEL_FIELDS`; None if the store lacks the array or a field is not plain."""
    try:
        array = fielddefs[mt.LABEL_ARRAY][1]
        if [(n, d[0].name) for n, d in array] != [('header', 'NAME'), ('labels', 'SEQUENCE')] \
                or array[1][1][1][0][1] != 'fsai_msgs/msg/ConeLabel':
            return None
        point = fielddefs['geometry_msgs/msg/Point'][1]
        if [(n, d[1][0]) for n, d in point] != [('x', 'float64'), ('y', 'float64'),
                                                  ('z', 'float64')]:
            return None
        out = []
        for name, (node, spec) in fielddefs['fsai_msgs/msg/ConeLabel'][1]:
            if node.name == 'BASE':
                out.append((name, spec[0], 0))
            elif node.name == 'ARRAY' and spec[0][0].name == 'BASE':
                out.append((name, spec[0][1][0], spec[1]))
            elif node.name == 'NAME':
                out.append((name, spec, 0))
            else:
                return None
        return tuple(out)
    except (KeyError, IndexError, TypeError, AttributeError):
        return None


def cone_labels(raw: memoryview) -> LabelRows | None:
    """Stamp and label rows of a ConeLabelArray of :data:`LABEL_FIELDS`, or None."""
    buf = _payload(raw)
    if buf is None:
        return None
    try:
        t, pos = _header(buf)
        pos = (pos + 3) & ~3
        (n,) = _U32.unpack_from(buf, pos)
        pos += 4
        first = _LABEL_AT_4 if n and pos % 8 == 4 else _LABEL_AT_8
        size = first.itemsize + (n - 1) * _LABEL_AT_8.itemsize if n else 0
        end = pos + size - 1 if n else pos      # the last label's padding is not written
        if n > 100_000 or not _whole(buf, end):
            return None
        rows = np.empty(n, LABEL_DTYPE)
        if n:
            data = bytes(buf[pos:end]) + b'\0'
            rows[:1] = np.frombuffer(data, first, 1, 0)
            rows[1:] = np.frombuffer(data, _LABEL_AT_8, n - 1, first.itemsize)
    except (struct.error, ValueError):
        return None
    return LabelRows(t, rows)


def label_rows(labels: Any) -> np.ndarray:
    """Labels as :data:`LABEL_DTYPE` rows: those of :func:`cone_labels`, or rosbags'
    ConeLabel messages."""
    if isinstance(labels, np.ndarray):
        return labels
    rows = np.zeros(len(labels), LABEL_DTYPE)
    for i, lab in enumerate(labels):
        p = lab.position
        rows[i] = (lab.cone_id, lab.cone_class, lab.box_left, lab.box_right, lab.keypoints_left,
                   lab.keypoints_right, p.x, p.y, p.z, lab.visible_fraction,
                   lab.knocked_over, lab.truncated, lab.displaced)
    return rows


FAST: dict[str, Callable[[memoryview], Any]] = {mt.ODOMETRY: odometry,
                                                 mt.COMPRESSED: compressed_image}
