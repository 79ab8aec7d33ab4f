"""Rigid transforms, projection and frame conventions (pure numpy, no I/O).

Conventions (REP-103): ``base_link`` x forward, y left, z up, origin on the ground;
camera optical frames z forward, x right, y down. ``T_a_b`` is a 4x4 matrix mapping
points from frame b into frame a. SE(2) poses are ``(..., 3)`` arrays ``(x, y, yaw)``.

Distortion policy: every projection and back-projection here is the pinhole model of
:func:`project` (K only). The toolkit works on rectified images (``image_rect`` topics,
whose ``camera_info`` has ``D`` all zero); a command that needs image geometry refuses a
camera with non-zero ``D`` at its start, with one line naming the camera
(:func:`fsai_tools.pipelines.depth.base.require_rectified`), so no step uses ``D`` on its own.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

#: Array types of the toolkit's numeric code (any shape): float64, integer indices, masks.
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

# Rotation from a camera's body frame (x forward, y left, z up) to its optical frame.
R_OPTICAL_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def quat_to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrix of a unit quaternion given as (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r: FloatArray) -> FloatArray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, with w >= 0."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        v = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        v = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        v = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        v = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(v)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation R = Rz(yaw) Ry(pitch) Rx(roll), angles in radians."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(r: FloatArray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (radians) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def yaw_of_quat(q: FloatArray) -> float:
    """Heading (rotation about z) of a quaternion (x, y, z, w)."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def make_T(rotation: FloatArray, translation: FloatArray) -> FloatArray:
    """4x4 transform from a 3x3 rotation and a translation."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def invert_T(t: FloatArray) -> FloatArray:
    """Inverse of a rigid 4x4 transform."""
    inv = np.eye(4)
    inv[:3, :3] = t[:3, :3].T
    inv[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return inv


def transform_points(t: FloatArray, pts: FloatArray) -> FloatArray:
    """Apply a 4x4 transform to an (N, 3) array of points."""
    out: FloatArray = np.asarray(pts, dtype=float) @ t[:3, :3].T
    if out.ndim != 2:
        return out + t[:3, 3]
    for j in range(3):      # a column at a time: (N, 3) + (3,) broadcasts 3 values N times
        out[:, j] += t[j, 3]
    return out


def project(k: FloatArray, pts_cam: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Pinhole projection of optical-frame points; returns (N, 2) pixels and z (depth).

    The one projection of the toolkit (rectified cameras only: see the module's policy).
    Points at or behind the camera give inf or NaN pixels, without a warning.
    """
    pts_cam = np.asarray(pts_cam, dtype=float)
    z = pts_cam[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        u = k[0, 0] * pts_cam[:, 0] / z + k[0, 2]
        v = k[1, 1] * pts_cam[:, 1] / z + k[1, 2]
    return np.stack([u, v], axis=1), z


def se2(x: float, y: float, yaw: float) -> FloatArray:
    """3x3 homogeneous SE(2) matrix."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def _cos_sin(yaw: FloatArray) -> tuple[FloatArray | float, FloatArray | float]:
    """cos and sin of one heading (as Python floats) or of an array of them."""
    if yaw.ndim == 0:
        return math.cos(float(yaw)), math.sin(float(yaw))
    return np.cos(yaw), np.sin(yaw)


def world_to_vehicle(pose: FloatArray | tuple[float, float, float], pts_xy: FloatArray
                     ) -> FloatArray:
    """Express (N, 2) parent-frame points in the frame of a pose (x, y, yaw) — the inverse
    of :func:`se2_apply`. ``pose`` is one pose or (N, 3), one per point."""
    p = np.asarray(pose, dtype=float)
    c, s = _cos_sin(p[..., 2])
    d = np.asarray(pts_xy, dtype=float) - p[..., :2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def wrap_angle(a: FloatArray | float, half_turn: float = np.pi) -> FloatArray | float:
    """Wrap angles to [-pi, pi) (``half_turn=180`` for degrees, [-180, 180))."""
    wrapped: FloatArray = (np.asarray(a, dtype=float) + half_turn) % (2 * half_turn) - half_turn
    return wrapped


def se2_compose(a: FloatArray, b: FloatArray) -> FloatArray:
    """a ⊕ b for (..., 3) poses (x, y, yaw): b expressed in a's frame, returned in a's parent."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def se2_inverse(p: FloatArray) -> FloatArray:
    """⊖p for (..., 3) poses: se2_compose(p, se2_inverse(p)) is the identity."""
    p = np.asarray(p, dtype=float)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    x = -c * p[..., 0] - s * p[..., 1]
    y = s * p[..., 0] - c * p[..., 1]
    return np.stack([x, y, wrap_angle(-p[..., 2])], axis=-1)


def se2_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """⊖a ⊕ b: pose b expressed in the frame of pose a (the odometry increment from a to b).

    Computed as R(a)ᵀ (t_b − t_a) rather than through ``se2_inverse``: the same value without
    the cancellation of two large translations, so increments far from the origin stay exact.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])],
                    axis=-1)


def se2_apply(pose: FloatArray, pts_xy: FloatArray) -> FloatArray:
    """Map (N, 2) points from the frame of a pose (x, y, yaw) into its parent frame;
    ``pose`` is one pose or (N, 3), one per point (a rolling sweep's firing poses)."""
    q = np.asarray(pose, dtype=float)
    c, s = _cos_sin(q[..., 2])
    p = np.asarray(pts_xy, dtype=float)
    return np.stack([q[..., 0] + c * p[:, 0] - s * p[:, 1],
                     q[..., 1] + s * p[:, 0] + c * p[:, 1]], axis=1)


def interpolate_poses(t_query: FloatArray, t: FloatArray, x: FloatArray, y: FloatArray,
                      yaw: FloatArray, max_gap_ns: int = 200_000_000) -> FloatArray:
    """Linear pose interpolation (yaw unwrapped) at query times.

    Returns (N, 3) with NaN rows for queries outside the samples or across a gap
    longer than ``max_gap_ns``.
    """
    if len(t) == 0:
        return np.full((len(t_query), 3), np.nan)
    return interpolate_sorted_poses(t_query, *sorted_pose_samples(t, x, y, yaw), max_gap_ns)


def sorted_pose_samples(t: FloatArray, x: FloatArray, y: FloatArray, yaw: FloatArray
                        ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Pose samples in time order with the yaw unwrapped, for
    :func:`interpolate_sorted_poses` (prepared once for many queries)."""
    order = np.argsort(t, kind='stable')
    return (np.asarray(t)[order], np.asarray(x)[order], np.asarray(y)[order],
            np.unwrap(np.asarray(yaw)[order]))


def interpolate_sorted_poses(t_query: FloatArray, t: FloatArray, x: FloatArray, y: FloatArray,
                             yaw_u: FloatArray, max_gap_ns: int = 200_000_000) -> FloatArray:
    """:func:`interpolate_poses` on samples from :func:`sorted_pose_samples` (not empty)."""
    out = np.empty((len(t_query), 3))
    tq = np.asarray(t_query)
    idx = np.searchsorted(t, tq)            # 0 ... len(t)
    hi = np.minimum(idx, len(t) - 1)
    t_hi = t[hi]
    lo = np.where(t_hi == tq, hi, np.maximum(idx - 1, 0))
    t_lo = t[lo]
    gap = t_hi - t_lo
    valid = (tq >= t[0]) & (tq <= t[-1]) & (gap <= max_gap_ns)
    span = gap.astype(float)
    pos = span > 0
    w = np.where(pos, (tq - t_lo) / np.where(pos, span, 1.0), 0.0)
    x_lo, y_lo, yaw_lo = x[lo], y[lo], yaw_u[lo]
    out[:, 0] = x_lo + w * (x[hi] - x_lo)
    out[:, 1] = y_lo + w * (y[hi] - y_lo)
    out[:, 2] = wrap_angle(yaw_lo + w * (yaw_u[hi] - yaw_lo))
    out[~valid] = np.nan
    return out


def geodetic_to_enu(lat_deg: FloatArray, lon_deg: FloatArray, alt: FloatArray,
                    origin: tuple[float, float, float]) -> FloatArray:
    """WGS-84 latitude/longitude/altitude to local ENU metres about ``origin``."""

    def ecef(la: FloatArray, lo: FloatArray, h: FloatArray) -> FloatArray:
        la, lo = np.radians(la), np.radians(lo)
        n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(la) ** 2)
        return np.stack([(n + h) * np.cos(la) * np.cos(lo), (n + h) * np.cos(la) * np.sin(lo),
                         (n * (1 - WGS84_E2) + h) * np.sin(la)], axis=-1)

    lat0, lon0, h0 = origin
    d = ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt, float)) - ecef(
        np.array(lat0), np.array(lon0), np.array(h0))
    la, lo = math.radians(lat0), math.radians(lon0)
    r = np.array([[-math.sin(lo), math.cos(lo), 0.0],
                  [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
                  [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)]])
    enu: FloatArray = d @ r.T
    return enu


def ground_point_from_depth(k: FloatArray, t_base_cam: FloatArray, u: float, z: float
                            ) -> FloatArray:
    """base_link point on the ground (z = 0) whose image column is u and optical depth z.

    The optical point is (x, y, z) with x = (u - cx) z / fx and y chosen so that the
    point lies on the ground plane; returns (x, y) in base_link, NaN when impossible.
    """
    x_c = (u - k[0, 2]) * z / k[0, 0]
    r, t = t_base_cam[:3, :3], t_base_cam[:3, 3]
    # base z of (x_c, y_c, z) = r[2,0] x_c + r[2,1] y_c + r[2,2] z + t[2] = 0
    if abs(r[2, 1]) < 1e-9:
        return np.array([np.nan, np.nan])
    y_c = -(r[2, 0] * x_c + r[2, 2] * z + t[2]) / r[2, 1]
    p: FloatArray = r @ np.array([x_c, y_c, z]) + t
    return p[:2]


def camera_range(t_base_cam: FloatArray, xy: FloatArray) -> FloatArray:
    """Horizontal distance from the camera's optical centre, dropped to the ground, to points."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    dist: FloatArray = np.hypot(xy[:, 0] - t_base_cam[0, 3], xy[:, 1] - t_base_cam[1, 3])
    return dist


def optical_depth(t_base_cam: FloatArray, xyz: FloatArray) -> FloatArray:
    """Optical-axis depth (camera z) of base_link points (N, 3)."""
    depth: FloatArray = transform_points(invert_T(t_base_cam), xyz)[:, 2]
    return depth


def box_iou(a: FloatArray, b: FloatArray) -> FloatArray:
    """IoU matrix between (N, 4) and (M, 4) boxes x1 y1 x2 y2."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)
