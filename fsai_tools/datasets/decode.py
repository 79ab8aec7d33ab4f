"""Turning deserialized ROS messages and image payloads into numpy data.

Images are decoded only after their header's size is checked (:func:`decode_bounded`).
"""

from __future__ import annotations

import os
import struct
from functools import lru_cache
from pathlib import Path

import numpy as np

from fsai_tools.datasets.cdr import pose_values
from fsai_tools.errors import FsaiError
from fsai_tools.geometry import quat_to_matrix

# The stored cloud layout: the velodyne XYZIRT layout, packed (22 bytes a point).
CLOUD_DTYPE = np.dtype([('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('intensity', '<f4'),
                        ('ring', '<u2'), ('time', '<f4')])
# Sweeps decoded from packets (dataset schema 2), and every cloud Dataset.load_cloud returns:
# the above plus which return of its firing each point is (RETURN_TYPES; 0 when unknown).
SWEEP_DTYPE = np.dtype(CLOUD_DTYPE.descr + [('return_type', 'u1')])
RETURN_TYPES = {0: 'single or unknown', 1: 'strongest', 2: 'last', 3: 'strongest and last',
                4: 'second strongest'}

_VLP16 = np.dtype({'names': ['x', 'y', 'z', 'intensity', 'ring', 'time'],
                   'formats': ['<f4'] * 4 + ['<u2', '<f4'], 'offsets': [0, 4, 8, 12, 16, 18],
                   'itemsize': 22})
# sensor_msgs/PointField datatypes
_PF = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
_CHANNELS = {'bgr8': 3, 'rgb8': 3, 'bgra8': 4, 'rgba8': 4, 'mono8': 1, '8UC1': 1, '8UC3': 3,
             '8UC4': 4}


class DecodeError(ValueError):
    """A message whose content is unusable (the caller counts and skips it)."""


def stamp_ns(header: object) -> int:
    """Header stamp in integer nanoseconds (ROS1 and ROS2 field names)."""
    st = header.stamp
    sec = getattr(st, 'sec', None)
    if sec is None:
        sec = st.secs
        nsec = st.nsecs
    else:
        nsec = st.nanosec if hasattr(st, 'nanosec') else st.nsec
    return int(sec) * 1_000_000_000 + int(nsec)


def image_array(msg: object) -> tuple[np.ndarray, str]:
    """A ``sensor_msgs/Image`` as an (h, w[, c]) uint8 view and its encoding."""
    enc = msg.encoding
    if enc not in _CHANNELS:
        msg_ = f'image encoding {enc!r} is not supported (bgr8, rgb8, bgra8, rgba8, mono8)'
        raise DecodeError(msg_)
    ch = _CHANNELS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if h == 0 or w == 0 or data.size < h * step or step < w * ch:
        msg_ = f'image {w}x{h} step {step} does not fit its {data.size} bytes'
        raise DecodeError(msg_)
    arr = data[:h * step].reshape(h, step)[:, :w * ch]
    return (arr.reshape(h, w) if ch == 1 else arr.reshape(h, w, ch)), enc


def to_bgr(arr: np.ndarray, encoding: str) -> np.ndarray:
    """Convert a raw image array of a ROS encoding to BGR (mono stays one channel)."""
    if encoding in ('rgb8',):
        return arr[..., ::-1]
    if encoding in ('bgra8',):
        return arr[..., :3]
    if encoding in ('rgba8',):
        return arr[..., 2::-1]
    return arr


def compressed_kind(data: bytes | memoryview | np.ndarray) -> str | None:
    """'jpg' or 'png' from the payload's magic bytes; None when neither."""
    head = bytes(np.asarray(data[:8], dtype=np.uint8)) if not isinstance(data, bytes) else data[:8]
    if head[:3] == b'\xff\xd8\xff':
        return 'jpg'
    if head[:8] == b'\x89PNG\r\n\x1a\n':
        return 'png'
    return None


@lru_cache(maxsize=64)
def _cloud_dtype(fields: tuple[tuple[str, int, int, int], ...], step: int, big: bool) -> np.dtype:
    order = '>' if big else '<'
    used = [(n, o, d) for n, o, d, c in fields if d in _PF and c == 1]
    return np.dtype({'names': [n for n, _, _ in used],
                     'formats': [order + _PF[d] for _, _, d in used],
                     'offsets': [o for _, o, _ in used], 'itemsize': step})


def cloud_array(msg: object) -> tuple[np.ndarray, int]:
    """A ``sensor_msgs/PointCloud2`` parsed by its fields into :data:`CLOUD_DTYPE`.

    Points with a non-finite coordinate (organized clouds' empty returns) are dropped;
    returns the points and the number dropped. Missing fields are filled with zeros;
    a time field in integer nanoseconds (``t``) is converted to seconds.
    """
    fields = {f.name: f for f in msg.fields}
    for req in ('x', 'y', 'z'):
        if req not in fields:
            msg_ = f'point cloud has no {req!r} field (fields: {", ".join(fields)})'
            raise DecodeError(msg_)
    step = int(msg.point_step)
    dtype = _cloud_dtype(tuple((f.name, f.offset, f.datatype, f.count) for f in msg.fields),
                         step, bool(msg.is_bigendian))
    h, w, row_step = int(msg.height), int(msg.width), int(msg.row_step)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if h * w == 0:
        return np.zeros(0, CLOUD_DTYPE), 0
    if data.size < h * row_step or row_step < w * step:
        msg_ = f'point cloud {w}x{h} with row_step {row_step} does not fit its {data.size} bytes'
        raise DecodeError(msg_)
    if row_step == w * step:
        pts = data[:h * row_step].view(dtype)
    else:
        rows = data[:h * row_step].reshape(h, row_step)[:, :w * step]
        pts = np.ascontiguousarray(rows).view(dtype).ravel()
    if dtype == _VLP16:  # the velodyne layout is the stored layout: no conversion
        if msg.is_dense:
            return pts, 0
        finite = np.isfinite(pts['x']) & np.isfinite(pts['y']) & np.isfinite(pts['z'])
        return (pts if finite.all() else pts[finite]), int((~finite).sum())
    out = np.zeros(pts.size, CLOUD_DTYPE)
    for name in ('x', 'y', 'z', 'intensity', 'ring'):
        if name in pts.dtype.names:
            out[name] = pts[name]
    for tname, scale in (('time', 1.0), ('t', 1e-9), ('timestamp', None)):
        if tname in pts.dtype.names:
            t = pts[tname].astype(np.float64)
            out['time'] = (t - t.min()) if scale is None else t * scale
            break
    finite = np.isfinite(out['x']) & np.isfinite(out['y']) & np.isfinite(out['z'])
    return out[finite], int((~finite).sum())


def as_sweep(pts: np.ndarray, return_type: int = 0) -> np.ndarray:
    """A cloud in :data:`CLOUD_DTYPE` (or already :data:`SWEEP_DTYPE`) as :data:`SWEEP_DTYPE`."""
    if pts.dtype == SWEEP_DTYPE:
        return pts
    out = np.empty(len(pts), SWEEP_DTYPE)
    if pts.dtype in (CLOUD_DTYPE, _VLP16) and pts.flags.c_contiguous:
        # the same packed 22 bytes: one row copy instead of six field copies
        out.view(np.uint8).reshape(-1, SWEEP_DTYPE.itemsize)[:, :22] = \
            pts.view(np.uint8).reshape(-1, 22)
        out['return_type'] = return_type
        return out
    for name in CLOUD_DTYPE.names:
        out[name] = pts[name]
    out['return_type'] = pts['return_type'] if 'return_type' in (pts.dtype.names or ()) \
        else return_type
    return out


def odometry_row(msg: object) -> dict[str, float]:
    """Pose and twist of a ``nav_msgs/Odometry`` (or EUFS ``CarState``) as a flat row."""
    row = pose_row(msg.pose.pose)
    cov = msg.pose.covariance
    tw = msg.twist.twist
    row.update(vx=tw.linear.x, vy=tw.linear.y, wz=tw.angular.z)
    if len(cov) == 36:
        row.update(var_x=float(cov[0]), var_y=float(cov[7]), var_yaw=float(cov[35]))
    return row


def pose_row(pose: object) -> dict[str, float]:
    """A ``geometry_msgs/Pose`` as a flat row with yaw."""
    p, o = pose.position, pose.orientation
    return pose_values(p.x, p.y, p.z, o.x, o.y, o.z, o.w)


def transform_matrix(tf: object) -> np.ndarray:
    """4x4 matrix of a ``geometry_msgs/Transform``."""
    r = tf.rotation
    t = tf.translation
    out = np.eye(4)
    out[:3, :3] = quat_to_matrix(np.array([r.x, r.y, r.z, r.w]))
    out[:3, 3] = [t.x, t.y, t.z]
    return out


def cone_array_rows(msg: object) -> list[tuple[str, float, float]]:
    """(class, x, y) of every cone in an EUFS ``ConeArrayWithCovariance`` (rosbags' message,
    or the rows :func:`cdr.cone_array` read from its bytes)."""
    from fsai_tools.cones import EUFS_ARRAYS
    from fsai_tools.datasets.cdr import ConeRows

    if isinstance(msg, ConeRows):
        return msg.rows

    rows = []
    for cls, attr in EUFS_ARRAYS.items():
        for cone in getattr(msg, attr, []):
            rows.append((cls, float(cone.point.x), float(cone.point.y)))
    return rows


# ---------------------------------------------------------------------- bounded image decoding

MAX_PIXELS_DEFAULT = 50_000_000   # 50 MP: any camera a team runs; a 32000x32000 bomb is 1 GP


class ImageSizeError(FsaiError):
    """An image whose header is unreadable or promises more pixels than allowed."""


class PixelLimitError(FsaiError):
    """``FSAI_MAX_PIXELS`` is not a positive whole number."""

    exit_code = 2


def max_pixels() -> int:
    """The most pixels an image may have before it is decoded (``FSAI_MAX_PIXELS``)."""
    raw = os.environ.get('FSAI_MAX_PIXELS', '')
    try:
        value = int(raw) if raw else MAX_PIXELS_DEFAULT
    except ValueError:
        value = -1
    if value <= 0:
        msg = f'FSAI_MAX_PIXELS={raw!r}: must be a positive whole number of pixels'
        raise PixelLimitError(msg)
    return value


def _jpeg_size(buf: bytes) -> tuple[int, int] | None:
    """(width, height) from the first SOF segment of a JPEG; None when there is none."""
    pos, n = 2, len(buf)
    while pos + 4 <= n:
        if buf[pos] != 0xFF:
            return None
        marker = buf[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # standalone markers
            pos += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan before any frame header
            return None
        (length,) = struct.unpack_from('>H', buf, pos + 2)
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if pos + 9 > n:
                return None
            h, w = struct.unpack_from('>HH', buf, pos + 5)
            return w, h
        if length < 2:
            return None
        pos += 2 + length
    return None


def image_size(data: bytes | memoryview | np.ndarray) -> tuple[str, int, int] | None:
    """(kind, width, height) from a JPEG's SOF, a PNG's IHDR or a BMP's info header.

    Reads a few bytes of the header only (a JPEG's segments are skipped by their lengths);
    None when the payload is none of these formats or its header is cut or malformed.
    """
    if isinstance(data, np.ndarray):
        data = memoryview(np.ascontiguousarray(data, dtype=np.uint8))
    head = bytes(data[:26])
    if head[:3] == b'\xff\xd8\xff':
        # the SOF is normally in the first few kB; EXIF thumbnails can push it to ~64 kB each
        size = _jpeg_size(bytes(data[:1 << 16]))
        if size is None and len(data) > 1 << 16:
            size = _jpeg_size(bytes(data[:1 << 20]))
        return None if size is None else ('jpg', *size)
    if head[:8] == b'\x89PNG\r\n\x1a\n' and head[12:16] == b'IHDR' and len(head) >= 24:
        w, h = struct.unpack_from('>II', head, 16)
        return 'png', w, h
    if head[:2] == b'BM' and len(head) >= 26:
        w, h = struct.unpack_from('<ii', head, 18)
        return 'bmp', w, abs(h)
    return None


def check_size(w: int, h: int, where: str) -> None:
    """Refuse a zero-sized image or one over :func:`max_pixels`."""
    limit = max_pixels()
    if w <= 0 or h <= 0:
        msg = f'{where}: the image header says {w}x{h} pixels'
        raise ImageSizeError(msg)
    if w * h > limit:
        msg = (f'{where}: the image header says {w}x{h} = {w * h / 1e6:.0f} MP, over the '
               f'{limit / 1e6:.0f} MP limit; not decoded (raise FSAI_MAX_PIXELS if it is real)')
        raise ImageSizeError(msg)


def decode_bounded(data: bytes | memoryview | np.ndarray, where: str,
                   expect: tuple[int, int] | None = None,
                   flags: int = -1) -> np.ndarray:
    """Decode a JPEG, PNG or BMP payload after checking its header's size.

    Args:
        data: the encoded bytes.
        where: the file or topic named in a refusal.
        expect: (width, height) the image must have (the rig's camera, its annotation).
        flags: cv2.imdecode flags (default -1, cv2.IMREAD_UNCHANGED).

    Raises:
        ImageSizeError: no readable header, over the pixel limit, another size than
            ``expect``, or undecodable.
    """
    size = image_size(data)
    if size is None:
        msg = f'{where}: not a JPEG, PNG or BMP image (or its header is damaged)'
        raise ImageSizeError(msg)
    _, w, h = size
    check_size(w, h, where)
    if expect is not None and (w, h) != tuple(expect):
        msg = f'{where}: {w}x{h} pixels, but {expect[0]}x{expect[1]} expected'
        raise ImageSizeError(msg)
    import cv2  # (a third of a second to import: not paid by ingest, which decodes nothing)

    img = cv2.imdecode(np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray)
                       else data.ravel(), flags)
    if img is None:
        msg = f'{where}: cannot be decoded as an image'
        raise ImageSizeError(msg)
    if (img.shape[1], img.shape[0]) not in ((w, h), (h, w)):  # (h, w): EXIF orientation
        msg = f'{where}: decodes to {img.shape[1]}x{img.shape[0]}, its header says {w}x{h}'
        raise ImageSizeError(msg)
    return img


def file_image_size(path: Path, limit: bool = True) -> tuple[int, int]:
    """(width, height) of an image file from its header, checked against the pixel limit
    unless ``limit`` is False."""
    try:
        with Path(path).open('rb') as fh:
            head = fh.read(1 << 20)
    except OSError as err:
        msg = f'{path}: cannot be read ({err.strerror})'
        raise ImageSizeError(msg) from None
    size = image_size(head)
    if size is None:
        msg = f'{path}: not a JPEG, PNG or BMP image (or its header is damaged)'
        raise ImageSizeError(msg)
    if limit:
        check_size(size[1], size[2], str(path))
    return size[1], size[2]


def npy_shape(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of a .npy file from its header, checked against the file's size."""
    try:
        with Path(path).open('rb') as fh:
            version = np.lib.format.read_magic(fh)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)
            shape, _, dtype = read(fh)
            offset = fh.tell()
    except (OSError, ValueError, SyntaxError) as err:
        msg = f'{path}: not a readable .npy array ({err})'
        raise ImageSizeError(msg) from None
    need = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    have = Path(path).stat().st_size
    if dtype.hasobject or have < need:
        msg = (f'{path}: its header promises {"x".join(map(str, shape))} {dtype} '
               f'({need} bytes) but the file has {have}')
        raise ImageSizeError(msg)
    return tuple(shape), dtype
