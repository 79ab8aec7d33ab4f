"""Delaunay midpoints (the paper's first-lap planner): triangulate every boundary cone,
keep the edges between a blue and a yellow cone of plausible track width, take their
midpoints. Same-colour edges and edges between different parts of the track (too long,
or failing the ordering's side check) are dropped."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay, QhullError

from fsai_tools.pipelines.planning import PlanningError
from fsai_tools.pipelines.planning.midpoints import Midpoints


def triangulation_edges(xy: np.ndarray) -> np.ndarray:
    """Unique edges (E, 2) of the Delaunay triangulation of the points."""
    if len(xy) < 3:
        return np.zeros((0, 2), int)
    try:
        tri = Delaunay(xy)
    except QhullError:
        msg = 'the cones are collinear or repeated: no triangulation'
        raise PlanningError(msg) from None
    s = tri.simplices
    e = np.vstack([s[:, [0, 1]], s[:, [1, 2]], s[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


def delaunay_midpoints(xy: np.ndarray, cls: np.ndarray, min_edge: float = 2.0,
                       max_edge: float = 7.0) -> tuple[Midpoints, np.ndarray]:
    """Midpoints of the blue-yellow Delaunay edges with length in [min_edge, max_edge];
    also returns every triangulation edge (for the figure)."""
    cls = np.asarray(cls)
    edges = triangulation_edges(xy)
    a, b = edges[:, 0], edges[:, 1]
    length = np.hypot(*(xy[a] - xy[b]).T)
    blue_a, blue_b = cls[a] == 'blue', cls[b] == 'blue'
    cross = (blue_a & (cls[b] == 'yellow')) | ((cls[a] == 'yellow') & blue_b)
    keep = cross & (length >= min_edge) & (length <= max_edge)
    a, b = a[keep], b[keep]
    blue_first = cls[a] == 'blue'
    left = np.where(blue_first[:, None], xy[a], xy[b])
    right = np.where(blue_first[:, None], xy[b], xy[a])
    return Midpoints((left + right) / 2, left, right), edges
