"""Stereo SIFT tiers: ``stereo-{full,slender}-{top1,top2}``.

PnP on the left keypoints places the cone; its 3D extent projected into the right
camera places the right box (without keypoints, the box height gives the first guess).
SIFT runs on the full left box or a slender central strip and on the right box; matches
are gated by the epipolar row and the expected disparity; the best 1 or 2 matches give
the disparity d and depth = f * B / d.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from fsai_tools.cones import model_for
from fsai_tools.geometry import FloatArray, invert_T, project, transform_points
from fsai_tools.pipelines.depth.base import (
    BoxRow,
    Estimate,
    FrameInput,
    Image,
    check_box,
    from_depth,
    keypoints_of,
    left_camera,
    right_camera,
)
from fsai_tools.pipelines.depth.mono_pnp import solve_cone_pnp

SLENDER_WIDTH = 0.5      # share of the box width kept around the centre
TARGET_CROP_H = 40       # crops are scaled to about this height (small ones up, big down)
MAX_UPSCALE = 3.0


@dataclass(frozen=True)
class StereoConfig:
    """How left and right features are matched: the stereo tiers' defaults; calib-check
    passes its own gates (it measures the rows, and knows the disparity from the LiDAR)."""

    ratio: float = 0.8                          # Lowe's ratio test
    row_gate_px: float = 1.5                    # |v_left - v_right| allowed (rectified)
    min_disparity: tuple[float, float] = (0.3, 0.0)   # d > f * d0 - px
    max_disparity: tuple[float, float] = (2.5, 2.0)   # d < f * d0 + px
    window_rows_px: float = 3.0                 # right search window: rows added each side


STEREO = StereoConfig()

_SIFT: cv2.SIFT | None = None


def _sift() -> cv2.SIFT:
    global _SIFT
    if _SIFT is None:
        _SIFT = cv2.SIFT.create()       # the same factory as cv2.SIFT_create
    return _SIFT


def _cone_depth_guess(row: BoxRow, box: FloatArray, frame: FrameInput
                      ) -> tuple[float, tuple[FloatArray, FloatArray] | None]:
    """Optical depth of the cone and its PnP pose (rvec, tvec) when keypoints exist."""
    cam = left_camera(frame.rig)
    kp = keypoints_of(row)
    if kp is not None:
        sol = solve_cone_pnp(kp, row.cls, cam)
        if sol is not None:
            return float(sol[1][2, 0]), sol
    h = box[3] - box[1]
    return cam.fx * model_for(row.cls).height / max(h, 1.0), None


def right_box(row: BoxRow, box: FloatArray, frame: FrameInput
              ) -> tuple[FloatArray, float] | None:
    """The cone's box in the right image and the expected disparity."""
    rig = frame.rig
    right = right_camera(rig)
    z, pose = _cone_depth_guess(row, box, frame)
    d0 = left_camera(rig).fx * rig.baseline / max(z, 0.5)
    t_r_l = invert_T(rig.T_left_right)
    if pose is not None:
        m = model_for(row.cls)
        hw = m.base_width / 2
        # the cone's extent in its PnP frame (x right, y down, z toward the camera)
        pts = np.array([[x, -y, zz] for x in (-hw, hw) for y in (0.0, m.height)
                        for zz in (-hw, hw)])
        r, _ = cv2.Rodrigues(pose[0])
        in_left = pts @ r.T + pose[1].ravel()
        in_right = transform_points(t_r_l, in_left)
        uv, _ = project(right.K, in_right)
        rb = np.array([*uv.min(axis=0), *uv.max(axis=0)])
    else:
        rb = box - np.array([d0, 0, d0, 0])
    window = search_window(rb, d0, right.width, right.height, STEREO)
    return None if window is None else (window, d0)


def search_window(rb: FloatArray, d0: float, width: int, height: int, cfg: StereoConfig
                  ) -> FloatArray | None:
    """The right image's search box: the expected right box widened by the disparity's
    uncertainty and ``cfg.window_rows_px`` rows, clipped to the image (None when empty)."""
    margin = 0.35 * d0 + 4
    rows = cfg.window_rows_px
    rb = rb + np.array([-margin, -rows, margin, rows])
    rb = np.array([max(rb[0], 0), max(rb[1], 0), min(rb[2], width), min(rb[3], height)])
    if rb[2] - rb[0] < 2 or rb[3] - rb[1] < 2:
        return None
    return rb


#: SIFT descriptors, one float32 row of 128 per keypoint.
Descriptors = npt.NDArray[np.float32]

PAD = 8                  # reflected border around each crop in the mosaic

# A crop placed in the mosaic: canvas x, y, the padded crop, its image origin, its scale.
Tile = tuple[int, int, Image, tuple[int, int], float]
# A box's matching input: left box, expected disparity, left points and descriptors,
# right points and descriptors.
BoxFeatures = tuple[FloatArray, float, FloatArray, Descriptors, FloatArray, Descriptors]


class _Mosaic:
    """Crops packed into one image so SIFT's fixed cost is paid once per frame and side."""

    def __init__(self) -> None:
        self.crops: list[tuple[Image, tuple[int, int], float]] = []
        self.tiles: list[Tile] = []

    def add(self, gray: Image, box: FloatArray, scale: float) -> int | None:
        x1, y1 = int(np.floor(box[0])), int(np.floor(box[1]))
        x2, y2 = int(np.ceil(box[2])), int(np.ceil(box[3]))
        crop = gray[y1:y2, x1:x2]
        if crop.size == 0:
            return None
        if scale != 1.0:
            # cv2's stubs type results as MatLike; resize and copyMakeBorder keep uint8
            crop = cast(Image, cv2.resize(crop, None, fx=scale, fy=scale,
                                          interpolation=cv2.INTER_LINEAR))
        tile = cast(Image, cv2.copyMakeBorder(crop, PAD, PAD, PAD, PAD, cv2.BORDER_REFLECT_101))
        self.crops.append((tile, (x1, y1), scale))
        return len(self.crops) - 1

    def _pack(self) -> None:
        """Shelf packing, tallest first, into a roughly square canvas."""
        area = sum(t.shape[0] * t.shape[1] for t, _, _ in self.crops)
        width = max(int(1.15 * np.sqrt(area)), max(t.shape[1] for t, _, _ in self.crops))
        order = sorted(range(len(self.crops)), key=lambda i: -self.crops[i][0].shape[0])
        placed: dict[int, Tile] = {}
        x = y = row_h = 0
        for i in order:
            tile, origin, scale = self.crops[i]
            h, w = tile.shape
            if x + w > width and x > 0:
                x, y, row_h = 0, y + row_h, 0
            placed[i] = (x, y, tile, origin, scale)
            x += w
            row_h = max(row_h, h)
        self.tiles = [placed[i] for i in range(len(self.crops))]

    def features(self) -> list[tuple[FloatArray, Descriptors | None]]:
        """Per crop: keypoint positions in image pixels and their descriptors."""
        if not self.crops:
            return []
        self._pack()
        width = max(max(t[0] + t[2].shape[1] for t in self.tiles), 1)
        height = max(t[1] + t[2].shape[0] for t in self.tiles)
        canvas = np.zeros((height, width), np.uint8)
        for x, y, tile, _, _ in self.tiles:
            canvas[y:y + tile.shape[0], x:x + tile.shape[1]] = tile
        kps, desc = _sift().detectAndCompute(canvas, None)
        pts = np.array([k.pt for k in kps]) if kps else np.zeros((0, 2))
        out = []
        for x, y, tile, (ox, oy), scale in self.tiles:
            h, w = tile.shape
            inner = ((pts[:, 0] >= x + PAD) & (pts[:, 0] < x + w - PAD) & (pts[:, 1] >= y + PAD)
                     & (pts[:, 1] < y + h - PAD))
            p = (pts[inner] - [x + PAD, y + PAD]) / scale + [ox, oy]
            out.append((p, desc[inner] if desc is not None and inner.any() else None))
        return out


def crop_scale(box: FloatArray) -> float:
    """The scale a box's crop is given before SIFT (to about TARGET_CROP_H px high)."""
    return float(np.clip(TARGET_CROP_H / max(box[3] - box[1], 1), 0.5, MAX_UPSCALE))


def pair_features(left_gray: Image, right_gray: Image,
                  pairs: list[tuple[FloatArray, FloatArray]]
                  ) -> list[tuple[FloatArray, Descriptors, FloatArray, Descriptors] | str]:
    """SIFT on each (left box, right search box) pair, in one mosaic per side: per pair
    (left points, left descriptors, right points, right descriptors) or why there are none."""
    left, right = _Mosaic(), _Mosaic()
    slots: list[tuple[int, int] | None] = []
    for box, rbox in pairs:
        scale = crop_scale(box)
        li, ri = left.add(left_gray, box, scale), right.add(right_gray, rbox, scale)
        slots.append(None if li is None or ri is None else (li, ri))
    fl, fr = left.features(), right.features()
    out: list[tuple[FloatArray, Descriptors, FloatArray, Descriptors] | str] = []
    for slot in slots:
        if slot is None:
            out.append('empty crop')
            continue
        (pl, dl), (pr, dr) = fl[slot[0]], fr[slot[1]]
        if dl is None or dr is None or len(pl) == 0 or len(pr) < 2:
            out.append('no SIFT features')
        else:
            out.append((pl, dl, pr, dr))
    return out


def gated_matches(pl: FloatArray, dl: Descriptors, pr: FloatArray, dr: Descriptors, d0: float,
                  cfg: StereoConfig = STEREO) -> tuple[FloatArray, FloatArray]:
    """Ratio-tested matches inside the row and disparity gates, best descriptor first:
    (disparities, left minus right rows)."""
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dl, dr, k=2)
    (f_lo, px_lo), (f_hi, px_hi) = cfg.min_disparity, cfg.max_disparity
    good = []
    for p in pairs:
        if len(p) < 2 or p[0].distance > cfg.ratio * p[1].distance:
            continue
        a, b = pl[p[0].queryIdx], pr[p[0].trainIdx]
        d = a[0] - b[0]
        dy = a[1] - b[1]
        if abs(dy) <= cfg.row_gate_px and f_lo * d0 - px_lo < d < f_hi * d0 + px_hi:
            good.append((p[0].distance, d, dy))
    good.sort()
    return np.array([g[1] for g in good]), np.array([g[2] for g in good])


def _frame_features(frame: FrameInput) -> dict[int, BoxFeatures | str]:
    """SIFT on every box's full left crop and right search crop, in two mosaics (cached)."""
    key = 'stereo_features'
    if key in frame.cache:
        cached: dict[int, BoxFeatures | str] = frame.cache[key]
        return cached
    rig = frame.rig
    result: dict[int, BoxFeatures | str] = {}
    left_gray, right_gray = frame.left_gray, frame.right_gray
    if rig.right is None or right_gray is None or left_gray is None:
        why = ('rig has no right camera' if rig.right is None
               else 'frame has no right image' if right_gray is None else 'frame has no left image')
        result = {int(r.box_id): why for r in frame.rows}
        frame.cache[key] = result
        return result
    left = left_camera(rig)
    pending: dict[int, tuple[FloatArray, FloatArray, float]] = {}
    for row in frame.rows:
        box, why = check_box(row, left.width, left.height)
        rb = right_box(row, box, frame) if box is not None else None
        if box is None:
            result[int(row.box_id)] = why
            continue
        if rb is None:
            result[int(row.box_id)] = 'right box outside the right image'
            continue
        pending[int(row.box_id)] = (box, *rb)
    feats = pair_features(left_gray, right_gray,
                          [(box, rbox) for box, rbox, _ in pending.values()])
    for (box_id, (box, _, d0)), f in zip(pending.items(), feats):
        result[box_id] = f if isinstance(f, str) else (box, d0, *f)
    frame.cache[key] = result
    return result


def disparities(frame: FrameInput, row: BoxRow, variant: str) -> tuple[FloatArray, str]:
    """Gated match disparities of one box, best first (cached per frame), or a reason.

    ``slender`` keeps the left features inside a central strip of the box (SIFT is run
    on the whole box so that descriptors near the strip's edges are not cut).
    """
    key = ('stereo', int(row.box_id), variant)
    if key in frame.cache:
        cached: tuple[FloatArray, str] = frame.cache[key]
        return cached
    feats = _frame_features(frame).get(int(row.box_id), 'box not seen')
    if isinstance(feats, str):
        result: tuple[FloatArray, str] = (np.zeros(0), feats)
    else:
        box, d0, pl, dl, pr, dr = feats
        if variant == 'slender':
            cx = (box[0] + box[2]) / 2
            half = max((box[2] - box[0]) * SLENDER_WIDTH, 6.0) / 2
            sel = np.abs(pl[:, 0] - cx) <= half
            pl, dl = pl[sel], dl[sel]
        if len(pl) == 0:
            result = (np.zeros(0), 'no SIFT features in the slender strip')
        else:
            d, _ = gated_matches(pl, dl, pr, dr, d0)
            result = ((d, '') if len(d)
                      else (np.zeros(0), 'no SIFT match passed the epipolar gate'))
    frame.cache[key] = result
    return result


class StereoTier:
    """One of the four stereo variants."""

    def __init__(self, variant: str = 'slender', top: int = 1) -> None:
        self.variant = variant
        self.top = top
        self.name = f'stereo-{variant}-top{top}'

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Per box: depth from the best matches' disparity."""
        rig = frame.rig
        out = []
        for row in frame.rows:
            d, why = disparities(frame, row, self.variant)
            if why:
                out.append(Estimate(row.box_id, reason=why))
                continue
            disp = float(np.mean(d[:self.top]))
            z_feat = left_camera(rig).fx * rig.baseline / disp
            # matches lie on the cone's front surface; its axis is about a radius behind
            z = z_feat + 0.6 * model_for(row.cls).body_base_radius
            out.append(from_depth(rig, row.box_id, (row.x1 + row.x2) / 2, z,
                                  disparity=disp, matches=int(len(d))))
        return out
