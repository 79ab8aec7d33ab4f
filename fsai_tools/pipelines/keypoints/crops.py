"""Cone crops for RekTNet: a box widened by a margin, cut at integer pixel bounds and resized
(without letterboxing, as the original) to 80x80, and the mapping of keypoints both ways.

Crop pixel j of W covers source pixels x0 + j*cw/W .. x0 + (j+1)*cw/W (pixel centres at integer
coordinates), and the network's coordinate t in [0, (W-1)/W] names crop pixel t*W, so
u = x0 - 0.5 + (t*W + 0.5) * cw / W.
"""

from __future__ import annotations

import cv2
import numpy as np

from fsai_tools.pipelines.keypoints.rektnet import INPUT_SIZE

MARGIN = 0.1          # of the box's width and height, on every side
MIN_MARGIN_PX = 2


def crop_bounds(boxes: np.ndarray, margin: float = MARGIN) -> np.ndarray:
    """(n, 4) x1, y1, x2, y2 boxes -> (n, 4) integer crop bounds x0, y0, x1, y1 (x1, y1
    exclusive)."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    floor = MIN_MARGIN_PX if margin > 0 else 0
    mx = np.maximum(margin * w, floor)
    my = np.maximum(margin * h, floor)
    x0, y0 = np.floor(b[:, 0] - mx), np.floor(b[:, 1] - my)
    x1 = np.maximum(np.ceil(b[:, 2] + mx), x0 + 2)
    y1 = np.maximum(np.ceil(b[:, 3] + my), y0 + 2)
    return np.column_stack([x0, y0, x1, y1]).astype(int)


def jitter_bounds(bounds: np.ndarray, rng: np.random.Generator, amount: float = 0.08) -> np.ndarray:
    """Training jitter: each edge moved by up to ``amount`` of the crop's size (stays >= 2 px)."""
    b = bounds.astype(float).copy()
    size = np.column_stack([b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]] * 2)
    b += np.round(rng.uniform(-amount, amount, b.shape) * size)
    b[:, 2] = np.maximum(b[:, 2], b[:, 0] + 2)
    b[:, 3] = np.maximum(b[:, 3], b[:, 1] + 2)
    return b.astype(int)


def region(img: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """The image pixels [y0, y1) x [x0, x1) as a new array; parts outside the image are grey."""
    h, w = img.shape[:2]
    patch = np.full((y1 - y0, x1 - x0, 3), 114, np.uint8)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        patch[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = img[sy0:sy1, sx0:sx1]
    return patch


def cut(img: np.ndarray, bounds: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """(n, size, size, 3) uint8 crops; parts outside the image are grey (114)."""
    out = np.empty((len(bounds), size, size, 3), np.uint8)
    for i, (x0, y0, x1, y1) in enumerate(np.asarray(bounds, int)):
        patch = region(img, x0, y0, x1, y1)
        interp = cv2.INTER_AREA if (x1 - x0) > size else cv2.INTER_LINEAR
        out[i] = cv2.resize(patch, (size, size), interpolation=interp)
    return out


def to_crop(uv: np.ndarray, bounds: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """(n, k, 2) image pixels -> network coordinates t in crop units."""
    b = np.asarray(bounds, float)[:, None, :]
    cw = (b[..., 2:4] - b[..., 0:2])
    t: np.ndarray = ((uv - b[..., 0:2] + 0.5) * size / cw - 0.5) / size
    return t


def to_image(t: np.ndarray, bounds: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """(n, k, 2) network coordinates -> image pixels."""
    b = np.asarray(bounds, float)[:, None, :]
    cw = (b[..., 2:4] - b[..., 0:2])
    uv: np.ndarray = b[..., 0:2] - 0.5 + (np.asarray(t) * size + 0.5) * cw / size
    return uv
