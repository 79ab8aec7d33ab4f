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


FAST: dict[str, Callable[[memoryview], Any]] = {mt.ODOMETRY: odometry,
                                                 mt.COMPRESSED: compressed_image}
