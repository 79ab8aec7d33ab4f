"""Protobuf wire encoding of the Foxglove messages the export writes by the thousand (scenes of
cones, image annotations), vectorised with numpy.

A cone, a box or a point has a fixed size on the wire when every field is written (proto3
parsers accept explicit zeros), so n of them are one structured array filled column by column
and written with ``tobytes``: no Python object per cone. Field numbers are those of Foxglove's
schemas (``foxglove.SceneUpdate``, ``foxglove.ImageAnnotations``), which the file carries; the
tests decode every message with those schemas.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

# LinePrimitive.Type and PointsAnnotation.Type values
LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2
ANN_POINTS, ANN_LINE_LOOP = 1, 2


_SMALL = [bytes((i,)) for i in range(128)]


def varint(n: int) -> bytes:
    """An unsigned varint."""
    n = int(n)
    if n < 128:
        return _SMALL[n]
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def key(field: int, wire_type: int) -> bytes:
    """A field's key."""
    return varint(field << 3 | wire_type)


def sub(field: int, payload: bytes) -> bytes:
    """A length-delimited field (a message, a string or bytes)."""
    return key(field, 2) + varint(len(payload)) + payload


def f64(field: int, value: float) -> bytes:
    """A double field."""
    return key(field, 1) + struct.pack('<d', float(value))


def vint(field: int, value: int) -> bytes:
    """A varint field (integers, bools, enums)."""
    return key(field, 0) + varint(int(value))


def fixed32(field: int, value: int) -> bytes:
    """A fixed32 field (Foxglove's sizes, strides and offsets)."""
    return key(field, 5) + struct.pack('<I', int(value))


@lru_cache(maxsize=4096)
def timestamp(field: int, t_ns: int) -> bytes:
    """A google.protobuf.Timestamp field from ns since the epoch."""
    t = int(t_ns)
    return sub(field, vint(1, t // 1_000_000_000) + vint(2, t % 1_000_000_000))


def colour(field: int, rgba: Sequence[float]) -> bytes:
    """A foxglove.Color field."""
    return sub(field, b''.join(f64(i + 1, v) for i, v in enumerate(rgba)))


class _Record:
    """A fixed-size repeated field: constant bytes with slots, as a numpy dtype. A slot is a
    double (its name) or a run of bytes (its name and length)."""

    def __init__(self, field: int, parts: Sequence[bytes | str | tuple[str, int]]) -> None:
        body = sum(8 if isinstance(p, str) else p[1] if isinstance(p, tuple) else len(p)
                   for p in parts)
        head = key(field, 2) + varint(body)
        names, formats, offsets, template = [], [], [], bytearray(head)
        for p in parts:
            if isinstance(p, (str, tuple)):
                name, fmt, size = (p, '<f8', 8) if isinstance(p, str) else (p[0], f'S{p[1]}',
                                                                            p[1])
                names.append(name)
                formats.append(fmt)
                offsets.append(len(template))
                template += bytes(size)
            else:
                template += p
        self.size = len(template)
        self.template = np.frombuffer(bytes(template), np.uint8)
        self.dtype = np.dtype({'names': names, 'formats': formats,
                               'offsets': offsets, 'itemsize': self.size})

    def encode(self, n: int, **columns: np.ndarray | float | bytes) -> bytes:
        """n records with the named doubles set (arrays of n, or one value for all)."""
        if n == 0:
            return b''
        arr = np.empty(n, self.dtype)
        arr.view(np.uint8).reshape(n, self.size)[:] = self.template
        for name, values in columns.items():
            arr[name] = values
        return arr.tobytes()


def _vec(field: int, prefix: str, axes: str) -> list[bytes | str]:
    parts: list[bytes | str] = [key(field, 2) + varint(9 * len(axes))]
    for i, a in enumerate(axes):
        parts += [key(i + 1, 1), f'{prefix}{a}']
    return parts


# SceneEntity.cylinders (10): pose (position, orientation), size, bottom/top scale, colour
_CYLINDER = _Record(10, [
    key(1, 2) + varint(2 + 27 + 2 + 36), *_vec(1, 'p', 'xyz'), *_vec(2, 'q', 'xyzw'),
    *_vec(2, 's', 'xyz'), key(3, 1), 'bottom', key(4, 1), 'top', *_vec(5, 'c', 'rgba')])
# LinePrimitive.points (5) and .colors (7)
_POINT3 = _Record(5, [key(1, 1), 'x', key(2, 1), 'y', key(3, 1), 'z'])
_LINE_COLOUR = _Record(7, [key(1, 1), 'r', key(2, 1), 'g', key(3, 1), 'b', key(4, 1), 'a'])
# ImageAnnotations.points (2): a box (line loop of 4 points) and the 7 keypoints
_BOX = _Record(2, [vint(2, ANN_LINE_LOOP)]
               + [x for i in range(4) for x in (key(3, 2) + varint(18), key(1, 1),
                                                f'u{i}', key(2, 1), f'v{i}')]
               + _vec(4, 'c', 'rgba') + [key(7, 1), 'w'])
_KEYPOINTS = _Record(2, [vint(2, ANN_POINTS)]
                     + [x for i in range(7) for x in (key(3, 2) + varint(18), key(1, 1),
                                                      f'u{i}', key(2, 1), f'v{i}')]
                     + _vec(4, 'c', 'rgba') + _vec(6, 'f', 'rgba') + [key(7, 1), 'w'])


def cylinders(x: np.ndarray, y: np.ndarray, z: np.ndarray, size: np.ndarray,
              quat: np.ndarray, top: np.ndarray, rgba: np.ndarray) -> bytes:
    """Cylinders (cones) of a SceneEntity: centres (x, y, z), sizes (n, 3), orientations
    (n, 4: x, y, z, w), top scales and colours (n, 4)."""
    n = len(x)
    return _CYLINDER.encode(n, px=x, py=y, pz=z, qx=quat[:, 0], qy=quat[:, 1], qz=quat[:, 2],
                            qw=quat[:, 3], sx=size[:, 0], sy=size[:, 1], sz=size[:, 2],
                            bottom=1.0, top=top, cr=rgba[:, 0], cg=rgba[:, 1], cb=rgba[:, 2],
                            ca=rgba[:, 3])


_IDENTITY_POSE = sub(2, sub(1, b'') + sub(2, f64(4, 1.0)))


def points3(xyz: np.ndarray) -> bytes:
    """LinePrimitive.points (5) of points (n, 3), 29 bytes each."""
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    return _POINT3.encode(len(xyz), x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2])


def line_of(kind: int, points: bytes, rgba: Sequence[float], thickness: float,
            colours: np.ndarray | None = None) -> bytes:
    """A SceneEntity.lines (11) field: a LinePrimitive of points already encoded."""
    body = (vint(1, kind) + _IDENTITY_POSE + f64(3, thickness) + vint(4, 0) + points
            + colour(6, rgba))
    if colours is not None and len(colours):
        c = np.asarray(colours, float)
        body += _LINE_COLOUR.encode(len(c), r=c[:, 0], g=c[:, 1], b=c[:, 2], a=c[:, 3])
    return sub(11, body)


def line(kind: int, xyz: np.ndarray, rgba: Sequence[float], thickness: float,
         colours: np.ndarray | None = None) -> bytes:
    """A SceneEntity.lines (11) field: a LinePrimitive through points (n, 3) in metres."""
    return line_of(kind, points3(xyz), rgba, thickness, colours)


def split(buf: bytes, n: int) -> list[bytes]:
    """n equal records of an encoded repeated field, one bytes object each."""
    if n == 0:
        return []
    size = len(buf) // n
    return [buf[i * size:(i + 1) * size] for i in range(n)]


@lru_cache(maxsize=256)
def _entity_head(frame_id: str, ident: str, frame_locked: bool) -> bytes:
    return sub(2, frame_id.encode()) + sub(3, ident.encode()) + vint(5, int(frame_locked))


def entity(t_ns: int, frame_id: str, ident: str, frame_locked: bool, parts: bytes) -> bytes:
    """A SceneUpdate.entities (2) field holding the primitives' encoded fields."""
    body = timestamp(1, t_ns) + _entity_head(frame_id, ident, frame_locked) + parts
    return b'\x12' + varint(len(body)) + body


def boxes(box: np.ndarray, rgba: np.ndarray, thickness: float) -> bytes:
    """ImageAnnotations.points of boxes (n, 4: x1, y1, x2, y2) as line loops."""
    b = np.asarray(box, float).reshape(-1, 4)
    x1, y1, x2, y2 = b.T
    return _BOX.encode(len(b), u0=x1, v0=y1, u1=x2, v1=y1, u2=x2, v2=y2, u3=x1, v3=y2,
                       cr=rgba[:, 0], cg=rgba[:, 1], cb=rgba[:, 2], ca=rgba[:, 3], w=thickness)


def keypoints(kp: np.ndarray, rgba: Sequence[float], size: float) -> bytes:
    """ImageAnnotations.points of 7-keypoint sets (n, 14: u0, v0, ... u6, v6) as dots."""
    k = np.asarray(kp, float).reshape(-1, 14)
    cols = {f'{a}{i}': k[:, 2 * i + j] for i in range(7) for j, a in enumerate('uv')}
    c = {f'{p}{ch}': float(v) for p in 'cf' for ch, v in zip('rgba', rgba)}
    return _KEYPOINTS.encode(len(k), **cols, **c, w=size)


_TEXT_BG = colour(6, (0.0, 0.0, 0.0, 0.6))
@lru_cache(maxsize=64)
def _text_record(length: int) -> _Record:
    """ImageAnnotations.texts (3) with a label of ``length`` bytes."""
    return _Record(3, [key(2, 2) + varint(18), key(1, 1), 'u', key(2, 1), 'v',
                       b'\x1a' + varint(length), ('label', length), key(4, 1), 'size',
                       *_vec(5, 'c', 'rgba'), _TEXT_BG])


def texts(u: np.ndarray, v: np.ndarray, labels: Sequence[str], rgba: np.ndarray,
          size: float) -> tuple[bytes, np.ndarray]:
    """ImageAnnotations.texts (3) fields of labels at pixels (u, v) (their bottom-left
    corners) in colours (n, 4), concatenated in row order, and each one's size in bytes;
    encoded with numpy, one pass per label length."""
    enc = [s.encode() for s in labels]
    n = len(enc)
    if not n:
        return b'', np.zeros(0, np.int64)
    lengths = np.fromiter((len(b) for b in enc), np.int64, n)
    u, v, rgba = np.asarray(u, float), np.asarray(v, float), np.asarray(rgba, float)
    uniq = np.unique(lengths).tolist()
    rec_size = {length: _text_record(length).size for length in uniq}
    sizes = np.array([rec_size[int(x)] for x in lengths.tolist()], np.int64) \
        if len(uniq) > 1 else np.full(n, rec_size[uniq[0]], np.int64)
    # each length's records in one pass, then gathered back into row order
    order = np.argsort(lengths, kind='stable')
    parts = []
    for length in uniq:
        rows = np.flatnonzero(lengths == length)
        rec = _text_record(length)
        parts.append(rec.encode(len(rows), u=u[rows], v=v[rows], size=size, cr=rgba[rows, 0],
                                cg=rgba[rows, 1], cb=rgba[rows, 2], ca=rgba[rows, 3],
                                label=np.array([enc[k] for k in rows.tolist()], f'S{length}')))
    src = np.frombuffer(b''.join(parts), np.uint8)
    src_start = np.empty(n, np.int64)
    src_start[order] = np.concatenate([[0], np.cumsum(sizes[order])[:-1]])
    out_start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    out = src[np.repeat(src_start - out_start, sizes) + np.arange(len(src))]
    return out.tobytes(), sizes


def image_annotations(t_ns: int, points: bytes = b'', texts: bytes = b'') -> bytes:
    """A foxglove.ImageAnnotations message."""
    return timestamp(5, t_ns) + points + texts


# -- the recording's messages: images, calibration, clouds, transforms, trajectories ----------

def string(field: int, value: str) -> bytes:
    """A string field."""
    return sub(field, value.encode())


def doubles(field: int, values: Sequence[float]) -> bytes:
    """A packed repeated double field."""
    v = np.asarray(values, '<f8').ravel()
    return sub(field, v.tobytes())


def bytes_head(field: int, length: int) -> bytes:
    """The key and length of a bytes field whose ``length`` bytes follow (written apart)."""
    return key(field, 2) + varint(length)


def compressed_image_head(t_ns: int, frame_id: str, fmt: str, length: int) -> bytes:
    """A foxglove.CompressedImage up to its data (field 2), whose bytes follow."""
    return timestamp(1, t_ns) + string(4, frame_id) + string(3, fmt) + bytes_head(2, length)


def raw_image(t_ns: int, frame_id: str, width: int, height: int, encoding: str, step: int,
              data: bytes) -> bytes:
    """A foxglove.RawImage."""
    return (timestamp(1, t_ns) + string(7, frame_id) + fixed32(2, width) + fixed32(3, height)
            + string(4, encoding) + fixed32(5, step) + sub(6, data))


def calibration_body(frame_id: str, width: int, height: int, model: str, d: Sequence[float],
                     k: Sequence[float], r: Sequence[float], p: Sequence[float]) -> bytes:
    """A foxglove.CameraCalibration without its timestamp (prepend ``timestamp(1, t)``)."""
    return (string(9, frame_id) + fixed32(2, width) + fixed32(3, height) + string(4, model)
            + doubles(5, d) + doubles(6, k) + doubles(7, r) + doubles(8, p))


def vector3(field: int, x: float, y: float, z: float) -> bytes:
    """A foxglove.Vector3 field."""
    return sub(field, f64(1, x) + f64(2, y) + f64(3, z))


def quaternion(field: int, x: float, y: float, z: float, w: float) -> bytes:
    """A foxglove.Quaternion field."""
    return sub(field, f64(1, x) + f64(2, y) + f64(3, z) + f64(4, w))


def frame_transform(t_ns: int, parent: str, child: str, translation: Sequence[float],
                    rotation: Sequence[float]) -> bytes:
    """A FrameTransforms.transforms (1) field: ``parent`` to ``child`` (rotation x, y, z, w)."""
    return sub(1, timestamp(1, t_ns) + string(2, parent) + string(3, child)
               + vector3(4, *translation) + quaternion(5, *rotation))


_POSE = _Record(3, [*_vec(1, 'p', 'xyz'), *_vec(2, 'q', 'xyzw')])    # PosesInFrame.poses


def poses_in_frame(t_ns: int, frame_id: str, xy_yaw: np.ndarray) -> bytes:
    """A foxglove.PosesInFrame of planar poses (n, 3: x, y, yaw) on the ground."""
    a = np.asarray(xy_yaw, float).reshape(-1, 3)
    half = a[:, 2] / 2
    poses = _POSE.encode(len(a), px=a[:, 0], py=a[:, 1], pz=0.0, qx=0.0, qy=0.0,
                         qz=np.sin(half), qw=np.cos(half))
    return timestamp(1, t_ns) + string(2, frame_id) + poses


# PackedElementFieldNumericType of numpy kinds and sizes (64-bit integers have none)
NUMERIC = {'u1': 1, 'i1': 2, 'u2': 3, 'i2': 4, 'u4': 5, 'i4': 6, 'f4': 7, 'f8': 8}


def point_cloud_head(t_ns: int, frame_id: str, dtype: np.dtype, length: int) -> bytes:
    """A foxglove.PointCloud up to its data (field 6), whose ``length`` bytes follow: points
    of a structured dtype, its little-endian numeric fields named with their offsets."""
    fields = b''
    for name, (dt, offset, *_rest) in (dtype.fields or {}).items():
        code = NUMERIC.get(f'{dt.kind}{dt.itemsize}')
        if code is not None and dt.byteorder in ('<', '=', '|'):
            fields += sub(5, string(1, name) + fixed32(2, int(offset)) + vint(3, code))
    pose = sub(3, vector3(1, 0.0, 0.0, 0.0) + quaternion(2, 0.0, 0.0, 0.0, 1.0))
    return (timestamp(1, t_ns) + string(2, frame_id) + pose + fixed32(4, int(dtype.itemsize))
            + fields + bytes_head(6, length))
