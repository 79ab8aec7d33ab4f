"""Track boundaries from the cones alone: ordered blue and yellow polylines, the centre
line's deviation measure, track widths and the inside-the-track test.

Independent of every planner: the centre is the set of points equidistant from the blue
and the yellow boundary, and a point's deviation from it is |d_blue - d_yellow| / 2 (exact
where the boundaries are locally parallel).
"""

from __future__ import annotations

from typing import Literal, overload

import numpy as np
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree

from fsai_tools.pipelines.planning import PlanningError


def order_boundary(xy: np.ndarray, max_gap: float = 12.0) -> tuple[np.ndarray, bool]:
    """Order one side's cones into a polyline: a nearest-neighbour walk, leftovers inserted
    where they lengthen the line least; closed when its two ends are within max_gap."""
    xy = np.asarray(xy, dtype=float)
    n = len(xy)
    if n < 2:
        return xy.copy(), False
    tree = cKDTree(xy)
    order = [0]
    used = np.zeros(n, bool)
    used[0] = True
    for _ in range(2):                      # walk both ways from cone 0
        cur = order[-1]
        while True:
            k = min(n, 8)
            d, j = tree.query(xy[cur], k=k)
            d, j = np.atleast_1d(d), np.atleast_1d(j)
            cand = [(dd, jj) for dd, jj in zip(d, j) if not used[jj] and dd <= max_gap]
            if not cand:
                break
            cur = int(cand[0][1])
            used[cur] = True
            order.append(cur)
        order.reverse()
    line = xy[order]
    for i in np.flatnonzero(~used):
        seg_a, seg_b = line[:-1], line[1:]
        cost = (np.hypot(*(xy[i] - seg_a).T) + np.hypot(*(xy[i] - seg_b).T)
                - np.hypot(*(seg_b - seg_a).T))
        k = int(np.argmin(cost)) if len(cost) else 0
        line = np.insert(line, k + 1, xy[i], axis=0)
    closed = n > 3 and float(np.hypot(*(line[0] - line[-1]))) <= max_gap
    return line, closed


@overload
def segment_distance(pts: np.ndarray, line: np.ndarray, closed: bool,
                     with_ends: Literal[False] = False) -> np.ndarray: ...


@overload
def segment_distance(pts: np.ndarray, line: np.ndarray, closed: bool,
                     with_ends: Literal[True]) -> tuple[np.ndarray, np.ndarray]: ...


def segment_distance(pts: np.ndarray, line: np.ndarray, closed: bool,
                     with_ends: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Distance of each point (M, 2) to the polyline (K, 2); with_ends also says whether
    the nearest point is one of an open line's two ends."""
    pts = np.asarray(pts, dtype=float)
    a = line if closed else line[:-1]
    b = np.roll(line, -1, axis=0) if closed else line[1:]
    ab = b - a
    len2 = np.maximum((ab ** 2).sum(axis=1), 1e-12)
    out = np.full(len(pts), np.inf)
    end = np.zeros(len(pts), bool)
    for lo in range(0, len(pts), 2048):
        p = pts[lo:lo + 2048, None, :]
        t = np.clip(((p - a) * ab).sum(axis=2) / len2, 0, 1)
        d = np.hypot(*(p - (a + t[..., None] * ab)).transpose(2, 0, 1))
        k = d.argmin(axis=1)
        out[lo:lo + 2048] = d[np.arange(len(k)), k]
        tk = t[np.arange(len(k)), k]
        end[lo:lo + 2048] = ((k == 0) & (tk <= 0)) | ((k == len(a) - 1) & (tk >= 1))
    return (out, end) if with_ends else out


class Boundaries:
    """The blue (left) and yellow (right) boundary polylines of a track."""

    def __init__(self, blue: np.ndarray, yellow: np.ndarray) -> None:
        if len(blue) < 3 or len(yellow) < 3:
            msg = (f'track boundaries need at least 3 blue and 3 yellow cones '
                   f'(got {len(blue)} blue, {len(yellow)} yellow)')
            raise PlanningError(msg)
        self.blue, self.blue_closed = order_boundary(blue)
        self.yellow, self.yellow_closed = order_boundary(yellow)
        self.closed = self.blue_closed and self.yellow_closed

    def distances(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance of each point to the blue and to the yellow boundary."""
        return (segment_distance(pts, self.blue, self.blue_closed),
                segment_distance(pts, self.yellow, self.yellow_closed))

    def centre_deviation(self, pts: np.ndarray) -> np.ndarray:
        """|d_blue - d_yellow| / 2: each point's distance from the equidistant centre line."""
        db, dy = self.distances(pts)
        dev: np.ndarray = np.abs(db - dy) / 2
        return dev

    def inside(self, pts: np.ndarray) -> np.ndarray:
        """Whether each point lies on the track: between the two closed boundaries, or, for
        an open track, with d_blue + d_yellow no more than the local width plus 0.2 m (points
        beyond both lines' ends, before the first cones or after the last, count as on it)."""
        pts = np.asarray(pts, dtype=float)
        if self.closed:
            in_b: np.ndarray = MplPath(self.blue).contains_points(pts)
            in_y: np.ndarray = MplPath(self.yellow).contains_points(pts)
            between: np.ndarray = in_b != in_y
            return between
        db, end_b = segment_distance(pts, self.blue, self.blue_closed, with_ends=True)
        dy, end_y = segment_distance(pts, self.yellow, self.yellow_closed, with_ends=True)
        on: np.ndarray = (db + dy <= _open_width(self, pts)) | (end_b & end_y)
        return on


def _open_width(bnd: Boundaries, pts: np.ndarray) -> np.ndarray:
    """Local track width near each point for an open track (nearest blue to yellow line)."""
    tree = cKDTree(bnd.blue)
    _, j = tree.query(pts)
    width: np.ndarray = segment_distance(bnd.blue[j], bnd.yellow, bnd.yellow_closed) + 0.2
    return width
