"""The one interface of the depth tiers.

A tier gets a :class:`FrameInput` (images, cloud, rig, boxes of one frame) and returns,
per box, the cone's ground position in base_link or no estimate with the reason.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, NamedTuple, Protocol, cast

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd

from fsai_tools.geometry import FloatArray, ground_point_from_depth
from fsai_tools.pipelines.depth.errors import DepthError
from fsai_tools.rig import Camera, Lidar, Rig


class BoxRow(NamedTuple):
    """One box with the columns tiers read (NaN where the boxes lack one)."""

    box_id: Any           # a numpy integer
    cls: str
    x1: float
    y1: float
    x2: float
    y2: float
    kp0_u: float
    kp0_v: float
    kp1_u: float
    kp1_v: float
    kp2_u: float
    kp2_v: float
    kp3_u: float
    kp3_v: float
    kp4_u: float
    kp4_v: float
    kp5_u: float
    kp5_v: float
    kp6_u: float
    kp6_v: float
    pos_x: float
    pos_y: float
    score: float


class BoxCorners(NamedTuple):
    """The boxes' ids and corners as arrays, for tiers that read no other column."""

    box_id: npt.NDArray[Any]   # (N,) as in the boxes' box_id column
    xyxy: FloatArray           # (N, 4) x1 y1 x2 y2, NaN where unknown


ROW_COLUMNS = list(BoxRow._fields)
NUM_COLUMNS = ROW_COLUMNS[2:]                              # x1 ... score, all float
KP_COLS = [c for c in ROW_COLUMNS if c.startswith('kp')]   # kp0_u kp0_v ... kp6_v

#: An 8-bit image, BGR (h, w, 3) or grey (h, w), as the dataset decodes it.
Image = npt.NDArray[np.uint8]


@dataclass
class Estimate:
    """One box's result: (x, y) in base_link and the optical depth z, or a reason."""

    box_id: int
    x: float = float('nan')
    y: float = float('nan')
    z: float = float('nan')
    reason: str = ''
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether there is an estimate."""
        return not self.reason and np.isfinite(self.x) and np.isfinite(self.y)


@dataclass
class FrameInput:
    """Everything one frame offers the tiers; images and cloud are loaded on first use."""

    frame: int
    t_ns: int
    rig: Rig
    boxes: pd.DataFrame               # box_id, cls, x1 y1 x2 y2, optional kp columns
    loader: Any = None                # object with load_image(frame, side), load_cloud(frame)
    cloud_dt_ns: int | None = None    # cloud stamp minus left stamp
    odometry: Any = None              # callable t_ns -> (x, y, yaw) for deskewing
    cache: dict[Hashable, Any] = field(default_factory=dict)

    @cached_property
    def rows(self) -> list[BoxRow]:
        """The boxes as light row objects with the columns tiers read, built once."""
        b = self.boxes
        if not len(b):
            return []
        # the numeric columns in one block (a column at a time costs more than the tiers)
        nums = b.reindex(columns=NUM_COLUMNS).to_numpy(float, na_value=np.nan)
        ids = b['box_id'].to_numpy() if 'box_id' in b.columns else np.full(len(b), np.nan)
        cls = b['cls'].to_numpy() if 'cls' in b.columns else np.full(len(b), np.nan)
        return [BoxRow(i, c, *vals) for i, c, vals in zip(ids, cls, nums.tolist())]

    @cached_property
    def corners(self) -> BoxCorners:
        """The boxes' ids and corners, read once: five columns instead of the twenty-three
        of :attr:`rows` (pandas costs ~20 us a column)."""
        b = self.boxes
        n = len(b)
        ids = b['box_id'].to_numpy() if 'box_id' in b.columns else np.full(n, np.nan)
        xyxy = np.full((n, 4), np.nan)
        for j, c in enumerate(('x1', 'y1', 'x2', 'y2')):
            if c in b.columns:
                col = b[c]
                # na_value costs a NaN scan (~40 us); a numpy float column has NaN already
                plain = isinstance(col.dtype, np.dtype) and col.dtype.kind in 'fiub'
                xyxy[:, j] = col.to_numpy(float) if plain else col.to_numpy(float, na_value=np.nan)
        return BoxCorners(ids, xyxy)

    @cached_property
    def box_classes(self) -> npt.NDArray[Any]:
        """The boxes' class names (NaN where the boxes have none), as :attr:`rows` has them."""
        b = self.boxes
        return b['cls'].to_numpy() if 'cls' in b.columns else np.full(len(b), np.nan)

    @cached_property
    def left(self) -> Image | None:
        """Left image (BGR)."""
        if self.loader is None:
            return None
        img: Image = self.loader.load_image(self.frame, 'left')
        return img

    @cached_property
    def right(self) -> Image | None:
        """Right image (BGR) or None."""
        if self.loader is None or self.rig.right is None:
            return None
        img: Image = self.loader.load_image(self.frame, 'right')
        return img

    @cached_property
    def left_gray(self) -> Image | None:
        """Left image, grey."""
        return _gray(self.left)

    @cached_property
    def right_gray(self) -> Image | None:
        """Right image, grey."""
        return _gray(self.right)

    @cached_property
    def cloud(self) -> np.ndarray | None:
        """The frame's point cloud, or None."""
        if self.loader is None:
            return None
        cloud: np.ndarray | None = self.loader.load_cloud(self.frame)
        return cloud


def _gray(img: Image | None) -> Image | None:
    if img is None:
        return None
    if img.ndim == 2:
        return img
    # cv2's stubs type every result as MatLike; cvtColor keeps the input's uint8
    return cast(Image, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))


class Tier(Protocol):
    """What every depth tier implements."""

    name: str

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """One estimate (or reason) per row of frame.boxes."""


def cached_estimates(frame: FrameInput, tier: Tier) -> list[Estimate]:
    """The tier's estimates for the frame, computed once per frame (fusions share them)."""
    key = ('tier', tier.name)
    if key not in frame.cache:
        frame.cache[key] = tier.estimate(frame)
    estimates: list[Estimate] = frame.cache[key]
    return estimates


def left_camera(rig: Rig) -> Camera:
    """The rig's left camera, which every image tier needs (LiDAR-only datasets never
    reach them: their evaluation runs the LiDAR-only path)."""
    if rig.left is None:
        raise DepthError('the rig has no left camera: the image depth tiers need one')
    return rig.left


def right_camera(rig: Rig) -> Camera:
    """The rig's right camera (the stereo tiers check for it before asking)."""
    if rig.right is None:
        raise DepthError('the rig has no right camera: the stereo tiers need one')
    return rig.right


def rig_lidar(rig: Rig) -> Lidar:
    """The rig's LiDAR (the LiDAR tiers check for it before asking)."""
    if rig.lidar is None:
        raise DepthError('the rig has no LiDAR: the LiDAR depth tiers need one')
    return rig.lidar


def require_rectified(rig: Rig, source: str) -> None:
    """Refuse a camera with distortion (non-zero ``D``): the tiers, calib-check and the
    projection of :mod:`fsai_tools.geometry` assume rectified images (the policy there)."""
    for side, cam in (('left', rig.left), ('right', rig.right)):
        if cam is not None and np.any(np.asarray(cam.D, float) != 0):
            raise DepthError(f'{source}: the {side} camera has distortion D = '
                             f'{[round(float(v), 4) for v in cam.D]}; depth and calibration need '
                             'rectified images (ingest the image_rect topics, whose camera_info '
                             'has D all zero, or rectify the images first)')


def check_box(row: Any, width: int, height: int) -> tuple[FloatArray | None, str]:
    """The box clipped to the image, or None and why it is unusable (one row; a frame's
    boxes at once: :func:`check_boxes`, the same rules)."""
    box = np.array([row.x1, row.y1, row.x2, row.y2], float)
    if not np.isfinite(box).all():
        return None, 'no box'
    if box[3] - box[1] <= 0 or box[2] - box[0] <= 0:
        return None, 'zero-size box'
    clipped = np.array([max(box[0], 0), max(box[1], 0), min(box[2], width), min(box[3], height)])
    if clipped[2] - clipped[0] < 1 or clipped[3] - clipped[1] < 1:
        return None, 'box outside the image'
    return clipped, ''


def check_boxes(xyxy: FloatArray, width: int, height: int) -> tuple[FloatArray, list[str]]:
    """:func:`check_box` on (N, 4) boxes at once: the boxes clipped to the image, and per
    box '' or why it is unusable (its row then NaN)."""
    box = np.asarray(xyxy, float).reshape(-1, 4)
    clipped = np.empty_like(box)
    np.maximum(box[:, :2], 0.0, out=clipped[:, :2])
    np.minimum(box[:, 2], width, out=clipped[:, 2])
    np.minimum(box[:, 3], height, out=clipped[:, 3])
    with np.errstate(invalid='ignore'):     # inf - inf: 'no box' decides first
        size = box[:, 2:] - box[:, :2]
        code = np.where((clipped[:, 2:] - clipped[:, :2] < 1).any(axis=1), 3, 0)
    code[(size <= 0).any(axis=1)] = 2
    code[~np.isfinite(box).all(axis=1)] = 1
    clipped[code > 0] = np.nan
    return clipped, [_BOX_REASONS[k] for k in code.tolist()]


_BOX_REASONS = ('', 'no box', 'zero-size box', 'box outside the image')


def keypoints_of(row: Any) -> FloatArray | None:
    """(7, 2) keypoints of a box row, or None when any is unknown."""
    vals = [getattr(row, c, np.nan) for c in KP_COLS]
    kp = np.asarray(vals, float).reshape(7, 2)
    return kp if np.isfinite(kp).all() else None


def from_depth(rig: Rig, box_id: int, u: float, z: float, **extra: Any) -> Estimate:
    """An estimate from an image column and an optical depth, on the ground plane."""
    if not np.isfinite(z) or z <= 0:
        return Estimate(box_id, reason='no valid depth')
    cam = left_camera(rig)
    xy = ground_point_from_depth(cam.K, cam.T_base_cam, u, z)
    if not np.isfinite(xy).all():
        return Estimate(box_id, reason='depth does not meet the ground')
    return Estimate(box_id, float(xy[0]), float(xy[1]), float(z), extra=extra)
