"""Good or bad cone, judged from the image at run time (no ground truth).

Bad = knocked over, truncated or occluded. Signs: a box at the image edge, a box whose
height-to-width ratio is far from an upright cone's, a box partly covered by a nearer
cone's box, or keypoints out of their layout (top above the middle pair above the bottom
pair, left points left of right points, widths tapering).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.cones import model_for
from fsai_tools.geometry import BoolArray, FloatArray
from fsai_tools.pipelines.depth.base import keypoints_of

EDGE_PX = 2.0
# an upright cone's box is as wide as its plate seen at a random yaw (1.27 x the plate
# width on average), so h/w is about height / (1.27 plate); knocked-over cones are wider
PLATE_VIEW = 1.27
ASPECT_RANGE = (0.70, 1.38)
MIN_ASPECT_H = 0.0       # below this height pixel noise hides the shape
OVERLAP = 0.1            # share of a box covered by a box whose bottom is lower (nearer)


def box_corners(boxes: pd.DataFrame) -> FloatArray:
    """(n, 4) x1 y1 x2 y2 of a frame's boxes, for :func:`judge_bad`'s overlap test."""
    return boxes[['x1', 'y1', 'x2', 'y2']].to_numpy(float)


def judge_bad(row: Any, width: int, height: int,
              boxes: pd.DataFrame | FloatArray | None = None) -> tuple[bool, str]:
    """(is_bad, why) for one box row (a :class:`BoxRow` or a row of ``itertuples()`` with
    x1 y1 x2 y2, cls and the keypoint columns); ``boxes`` (the frame's boxes, or their
    :func:`box_corners` taken once for all its rows) finds overlaps."""
    x1, y1, x2, y2 = row.x1, row.y1, row.x2, row.y2
    if x1 <= EDGE_PX or y1 <= EDGE_PX or x2 >= width - EDGE_PX or y2 >= height - EDGE_PX:
        return True, 'at the image edge'
    m = model_for(row.cls)
    expect = m.height / (PLATE_VIEW * m.base_width)
    ratio = (y2 - y1) / max(x2 - x1, 1e-6)
    if y2 - y1 >= MIN_ASPECT_H and not ASPECT_RANGE[0] <= ratio / expect <= ASPECT_RANGE[1]:
        return True, f'aspect ratio {ratio:.2f} (upright about {expect:.2f})'
    if boxes is not None and len(boxes) > 1:
        b = box_corners(boxes) if isinstance(boxes, pd.DataFrame) else boxes
        nearer = b[:, 3] > y2 + 1.0
        if nearer.any():
            ix = np.clip(np.minimum(b[nearer, 2], x2) - np.maximum(b[nearer, 0], x1), 0, None)
            iy = np.clip(np.minimum(b[nearer, 3], y2) - np.maximum(b[nearer, 1], y1), 0, None)
            ioa = (ix * iy).max() / max((x2 - x1) * (y2 - y1), 1e-6)
            if ioa > OVERLAP:
                return True, f'{ioa:.0%} covered by a nearer box'
    kp = keypoints_of(row)
    if kp is not None:
        v = kp[:, 1]
        if not (v[0] < min(v[1], v[2]) and max(v[1], v[2]) < min(v[3], v[4])
                and max(v[3], v[4]) < min(v[5], v[6]) + 1.0):
            return True, 'keypoints out of order vertically'
        if not (kp[1, 0] < kp[2, 0] and kp[3, 0] < kp[4, 0] and kp[5, 0] < kp[6, 0]):
            return True, 'keypoints out of order horizontally'
        w_bot, w_mid = kp[6, 0] - kp[5, 0], kp[4, 0] - kp[3, 0]
        if not w_bot > w_mid > 0:
            return True, 'keypoint widths not tapering'
    return False, ''


def judge_all(boxes: pd.DataFrame, width: int, height: int) -> BoolArray:
    """Bad flags for every row."""
    corners = box_corners(boxes)
    return np.array([judge_bad(r, width, height, corners)[0] for r in boxes.itertuples()], bool)
