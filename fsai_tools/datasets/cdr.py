"""Direct CDR readers for the messages a bag holds by the thousand (odometry, compressed images).

rosbags' generic deserializer builds a Python object per nested field (an Odometry is a dozen
objects and two covariance arrays); ingest needs a stamp and a few numbers, or a JPEG's bytes
as they lie in the chunk. These readers take exactly that from little-endian CDR (ROS 2) and
return None for anything they are not sure of (big-endian, a cut or oversized message), which
the caller then hands to rosbags, whose errors are the ones reported.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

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
    fin = math.isfinite
    if not (fin(q[0]) and fin(q[1]) and fin(q[2]) and fin(q[3])) or \
            q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] < 1e-18:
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


def flat_fields(fielddefs: dict[str, Any], name: str) -> tuple[tuple[str, str, int], ...] | None:
    """A message type's fields in a typestore as (name, type, n): n the length of a fixed
    array, -1 for a sequence, 0 for one value; None if the store lacks it or a field nests
    arrays of messages in a way the direct readers do not read."""
    try:
        out = []
        for fname, (node, spec) in fielddefs[name][1]:
            kind = node.name
            if kind == 'BASE':
                out.append((fname, spec[0], 0))
            elif kind == 'NAME':
                out.append((fname, spec, 0))
            elif kind in ('ARRAY', 'SEQUENCE'):
                inner = spec[0][1][0] if spec[0][0].name == 'BASE' else spec[0][1]
                out.append((fname, inner, spec[1] if kind == 'ARRAY' else -1))
            else:
                return None
        return tuple(out)
    except (KeyError, IndexError, TypeError, AttributeError):
        return None


def label_fields(fielddefs: dict[str, Any]) -> tuple[tuple[str, str, int], ...] | None:
    """A typestore's ConeLabel fields as (name, type, array length), to compare with
    :data:`LABEL_FIELDS`; None if the store lacks the array or its layout differs."""
    if (flat_fields(fielddefs, mt.LABEL_ARRAY) != _LABEL_ARRAY_FIELDS
            or flat_fields(fielddefs, 'geometry_msgs/msg/Point') != _POINT_FIELDS
            or not _header_ok(fielddefs)):
        return None
    return flat_fields(fielddefs, 'fsai_msgs/msg/ConeLabel')


def _header_ok(fielddefs: dict[str, Any]) -> bool:
    return (flat_fields(fielddefs, 'std_msgs/msg/Header') == (
        ('stamp', 'builtin_interfaces/msg/Time', 0), ('frame_id', 'string', 0))
        and flat_fields(fielddefs, 'builtin_interfaces/msg/Time') == (
            ('sec', 'int32', 0), ('nanosec', 'uint32', 0)))


_LABEL_ARRAY_FIELDS = (('header', 'std_msgs/msg/Header', 0),
                       ('labels', 'fsai_msgs/msg/ConeLabel', -1))
_POINT_FIELDS = (('x', 'float64', 0), ('y', 'float64', 0), ('z', 'float64', 0))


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


# ---------------------------------------------------------------- clouds, camera infos, cones

@dataclass(slots=True)
class Stamp:
    """builtin_interfaces/Time."""

    sec: int
    nanosec: int


@dataclass(slots=True)
class Header:
    """std_msgs/Header, as rosbags' message has it."""

    stamp: Stamp
    frame_id: str


@dataclass(slots=True)
class PointField:
    """sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int


@dataclass(slots=True)
class Cloud:
    """sensor_msgs/PointCloud2 with its data as a view of the bag's bytes (what
    :func:`decode.cloud_array` reads)."""

    header: Header
    height: int
    width: int
    fields: list[PointField]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: np.ndarray
    is_dense: bool


@dataclass(slots=True)
class Roi:
    """sensor_msgs/RegionOfInterest."""

    x_offset: int
    y_offset: int
    height: int
    width: int
    do_rectify: bool


@dataclass(slots=True)
class CameraInfo:
    """sensor_msgs/CameraInfo (what :func:`rig.camera_from_info` reads)."""

    header: Header
    height: int
    width: int
    distortion_model: str
    d: np.ndarray
    k: np.ndarray
    r: np.ndarray
    p: np.ndarray
    binning_x: int
    binning_y: int
    roi: Roi


@dataclass(slots=True)
class ConeRows:
    """An EUFS ConeArrayWithCovariance as ingest keeps it: its header and the (class, x, y)
    of its cones in :func:`decode.cone_array_rows`' order."""

    header: Header
    rows: list[tuple[str, float, float]]


_U8 = struct.Struct('<B')
_T = TypeVar('_T')
_CLOUD_FIELDS = (('header', 'std_msgs/msg/Header', 0), ('height', 'uint32', 0),
                 ('width', 'uint32', 0), ('fields', 'sensor_msgs/msg/PointField', -1),
                 ('is_bigendian', 'bool', 0), ('point_step', 'uint32', 0),
                 ('row_step', 'uint32', 0), ('data', 'uint8', -1), ('is_dense', 'bool', 0))
_POINT_FIELD_FIELDS = (('name', 'string', 0), ('offset', 'uint32', 0), ('datatype', 'uint8', 0),
                       ('count', 'uint32', 0))
_INFO_FIELDS = (('header', 'std_msgs/msg/Header', 0), ('height', 'uint32', 0),
                ('width', 'uint32', 0), ('distortion_model', 'string', 0),
                ('d', 'float64', -1), ('k', 'float64', 9), ('r', 'float64', 9),
                ('p', 'float64', 12), ('binning_x', 'uint32', 0), ('binning_y', 'uint32', 0),
                ('roi', 'sensor_msgs/msg/RegionOfInterest', 0))
_ROI_FIELDS = (('x_offset', 'uint32', 0), ('y_offset', 'uint32', 0), ('height', 'uint32', 0),
               ('width', 'uint32', 0), ('do_rectify', 'bool', 0))
_CONE_ARRAYS = ('blue_cones', 'yellow_cones', 'orange_cones', 'big_orange_cones',
                'unknown_color_cones')
_CONES_FIELDS = (('header', 'std_msgs/msg/Header', 0),
                 *((a, 'eufs_msgs/msg/ConeWithCovariance', -1) for a in _CONE_ARRAYS))
_CONE_FIELDS = (('point', 'geometry_msgs/msg/Point', 0), ('covariance', 'float64', 4))


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    """A CDR string at ``pos`` (4-aligned first) and the position after it."""
    start = (pos + 3) & ~3
    end = _string_end(buf, start)
    return bytes(buf[start + 4:end - 1]).decode(), end


def _u32(buf: memoryview, pos: int) -> tuple[int, int]:
    pos = (pos + 3) & ~3
    return _U32.unpack_from(buf, pos)[0], pos + 4


def _doubles(buf: memoryview, pos: int, n: int) -> tuple[np.ndarray, int]:
    pos = (pos + 7) & ~7 if n else pos
    if pos + 8 * n > len(buf):
        raise ValueError('past the end')
    return np.frombuffer(buf, '<f8', n, pos).copy(), pos + 8 * n


def _head(buf: memoryview) -> tuple[Header, int]:
    sec, nsec = _STAMP.unpack_from(buf, 0)
    frame, pos = _string(buf, 8)
    return Header(Stamp(sec, nsec), frame), pos


def _declining(parse: Callable[[memoryview], _T | None]) -> Callable[[memoryview], _T | None]:
    """A direct reader from ``parse(payload)``: None (rosbags reads the message instead) where
    the payload is not little-endian CDR or does not parse as the definition read here."""

    @functools.wraps(parse)
    def read(raw: memoryview) -> _T | None:
        buf = _payload(raw)
        if buf is None:
            return None
        try:
            return parse(buf)
        except (struct.error, ValueError, UnicodeDecodeError):
            return None

    return read


@_declining
def point_cloud(buf: memoryview) -> Cloud | None:
    """A PointCloud2 with its data as a view of ``raw``, or None."""
    header, pos = _head(buf)
    height, pos = _u32(buf, pos)
    width, pos = _u32(buf, pos)
    n, pos = _u32(buf, pos)
    if n > 1000:
        return None
    fields = []
    for _ in range(n):
        name, pos = _string(buf, pos)
        offset, pos = _u32(buf, pos)
        (datatype,) = _U8.unpack_from(buf, pos)
        count, pos = _u32(buf, pos + 1)
        fields.append(PointField(name, offset, datatype, count))
    (big,) = _U8.unpack_from(buf, pos)
    point_step, pos = _u32(buf, pos + 1)
    row_step, pos = _u32(buf, pos)
    size, pos = _u32(buf, pos)
    if not _whole(buf, pos + size + 1):
        return None
    data = np.frombuffer(buf, np.uint8, size, pos)
    (dense,) = _U8.unpack_from(buf, pos + size)
    return Cloud(header, height, width, fields, bool(big), point_step, row_step, data,
                 bool(dense))


@_declining
def camera_info(buf: memoryview) -> CameraInfo | None:
    """A CameraInfo, or None."""
    header, pos = _head(buf)
    height, pos = _u32(buf, pos)
    width, pos = _u32(buf, pos)
    model, pos = _string(buf, pos)
    n, pos = _u32(buf, pos)
    if n > 1000:
        return None
    d, pos = _doubles(buf, pos, n)
    k, pos = _doubles(buf, pos, 9)
    r, pos = _doubles(buf, pos, 9)
    p, pos = _doubles(buf, pos, 12)
    bx, pos = _u32(buf, pos)
    by, pos = _u32(buf, pos)
    roi = [0] * 4
    for i in range(4):
        roi[i], pos = _u32(buf, pos)
    if not _whole(buf, pos + 1):
        return None
    (rect,) = _U8.unpack_from(buf, pos)
    return CameraInfo(header, height, width, model, d, k, r, p, bx, by,
                      Roi(roi[0], roi[1], roi[2], roi[3], bool(rect)))


@_declining
def cone_array(buf: memoryview) -> ConeRows | None:
    """An EUFS ConeArrayWithCovariance as its (class, x, y) rows, or None."""
    from fsai_tools.cones import EUFS_ARRAYS

    header, pos = _head(buf)
    xy: dict[str, np.ndarray] = {}
    for attr in _CONE_ARRAYS:
        n, pos = _u32(buf, pos)
        if n > 1_000_000:
            return None
        vals, pos = _doubles(buf, pos, 7 * n)      # point x, y, z and 4 covariances
        xy[attr] = vals.reshape(n, 7)[:, :2]
    if not _whole(buf, pos):
        return None
    rows = [(cls, float(x), float(y)) for cls, attr in EUFS_ARRAYS.items()
            for x, y in xy.get(attr, np.zeros((0, 2))).tolist()]
    return ConeRows(header, rows)


def checked_readers(fielddefs: dict[str, Any]) -> dict[str, Callable[[memoryview], Any]]:
    """The direct readers of the messages this typestore defines as they are read here."""
    out: dict[str, Callable[[memoryview], Any]] = {}
    if not _header_ok(fielddefs):
        return out
    f = fielddefs
    if label_fields(f) == LABEL_FIELDS:
        out[mt.LABEL_ARRAY] = cone_labels
    if (flat_fields(f, mt.CLOUD) == _CLOUD_FIELDS
            and flat_fields(f, 'sensor_msgs/msg/PointField') == _POINT_FIELD_FIELDS):
        out[mt.CLOUD] = point_cloud
    if (flat_fields(f, mt.CAMERA_INFO) == _INFO_FIELDS
            and flat_fields(f, 'sensor_msgs/msg/RegionOfInterest') == _ROI_FIELDS):
        out[mt.CAMERA_INFO] = camera_info
    if (flat_fields(f, mt.CONE_ARRAY) == _CONES_FIELDS
            and flat_fields(f, 'eufs_msgs/msg/ConeWithCovariance') == _CONE_FIELDS
            and flat_fields(f, 'geometry_msgs/msg/Point') == _POINT_FIELDS):
        out[mt.CONE_ARRAY] = cone_array
    return out


FAST: dict[str, Callable[[memoryview], Any]] = {mt.ODOMETRY: odometry,
                                                 mt.COMPRESSED: compressed_image}
