"""The older cone-pair midpoints (the paper's baseline): each blue cone paired with the
nearest yellow cone within a distance threshold, the pair's midpoint a waypoint."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from fsai_tools.pipelines.planning.midpoints import Midpoints


def pair_midpoints(xy: np.ndarray, cls: np.ndarray, max_dist: float = 6.0) -> Midpoints:
    """One midpoint per blue cone whose nearest yellow cone is within max_dist metres."""
    cls = np.asarray(cls)
    blue, yellow = xy[cls == 'blue'], xy[cls == 'yellow']
    if len(blue) == 0 or len(yellow) == 0:
        return Midpoints(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    d, j = cKDTree(yellow).query(blue, distance_upper_bound=max_dist)
    ok = np.isfinite(d)
    left, right = blue[ok], yellow[j[ok]]
    return Midpoints((left + right) / 2, left, right)
