"""Midpoints between the two sides of the track, and their order from the car's start.

Both midpoint methods (Delaunay and cone pairs) give a :class:`Midpoints`: each midpoint
with the blue (left) and yellow (right) cone of its edge. Ordering walks from the car:
the next midpoint is the cheapest one ahead within ``max_step`` metres and ``max_angle`` of
the current heading whose blue end lies left of its yellow end by at least ``min_width``
across the heading; that side check drops edges between different parts of the track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class Midpoints:
    """Midpoints (M, 2) with their edge's left (blue) and right (yellow) cone."""

    xy: np.ndarray
    left: np.ndarray
    right: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


@dataclass(frozen=True)
class OrderParams:
    """Gates of the ordering walk."""

    max_step: float = 8.0               # m to the next midpoint
    first_step: float = 12.0            # m from the start pose to the first midpoint
    max_angle: float = math.radians(65)  # off the current heading
    min_width: float = 1.5              # m, blue left of yellow across the heading
    merge: float = 0.25                 # m, nearer midpoints are taken as the same


def order_midpoints(mids: Midpoints, start: tuple[float, float, float],
                    params: OrderParams | None = None, max_points: int | None = None,
                    ) -> tuple[np.ndarray, bool]:
    """Indices of the midpoints in driving order from the start pose, and whether the walk
    came back to its first midpoint (a closed loop)."""
    prm = params or OrderParams()
    n = len(mids)
    if n == 0:
        return np.zeros(0, int), False
    tree = cKDTree(mids.xy)
    across = mids.left - mids.right
    visited = np.zeros(n, bool)
    px, py, yaw = start
    hx, hy = math.cos(yaw), math.sin(yaw)
    order: list[int] = []
    limit = max_points or n
    while len(order) < limit:
        best, best_cost = -1, math.inf
        for j in tree.query_ball_point((px, py), prm.max_step if order else prm.first_step):
            if visited[j]:
                continue
            dx, dy = mids.xy[j, 0] - px, mids.xy[j, 1] - py
            dist = math.hypot(dx, dy)
            if dist < prm.merge and order:
                visited[j] = True
                continue
            ang = abs(math.atan2(hx * dy - hy * dx, hx * dx + hy * dy))
            if ang > prm.max_angle:
                continue
            if across[j, 0] * -hy + across[j, 1] * hx < prm.min_width:
                continue
            cost = dist * (1.0 + 2.0 * ang)
            if cost < best_cost:
                best, best_cost = j, cost
        if best < 0:
            break
        visited[best] = True
        dx, dy = mids.xy[best, 0] - px, mids.xy[best, 1] - py
        d = math.hypot(dx, dy)
        if d > 1e-6:
            hx, hy = dx / d, dy / d
        px, py = mids.xy[best]
        order.append(best)
    idx = np.array(order, dtype=int)
    closed = len(idx) >= 8 and float(np.hypot(*(mids.xy[idx[0]] - mids.xy[idx[-1]]))) \
        <= prm.first_step
    return idx, closed


def infer_sides(xy: np.ndarray, cls: np.ndarray, start: tuple[float, float, float],
                step: float = 1.0, reach: float = 6.0) -> np.ndarray:
    """Colour-blind fallback: give each ``unknown`` cone the colour of its side (blue left,
    yellow right) by tracing the track from the start pose; known colours are kept. Cones
    up to ``reach`` m ahead and 0.5-4 m to the side are coloured; the trace steers to the
    middle of the farthest coloured cone on each side."""
    cls = np.asarray(cls, dtype=object).copy()
    if not (cls == 'unknown').any():
        return cls
    bound = np.isin(cls, ('blue', 'yellow', 'unknown'))
    tree = cKDTree(xy)
    px, py, yaw = start
    hx, hy = math.cos(yaw), math.sin(yaw)
    travelled, blind = 0.0, 0.0
    max_travel = 4.0 * float(np.ptp(xy, axis=0).sum()) + 50.0
    while travelled < max_travel and blind < 10.0:
        left, right = [], []
        for j in tree.query_ball_point((px, py), reach + 4.0):
            if not bound[j]:
                continue
            dx, dy = xy[j, 0] - px, xy[j, 1] - py
            fwd, lat = hx * dx + hy * dy, hx * dy - hy * dx
            if fwd < -1.0 or fwd > reach or abs(lat) > 4.0:
                continue
            if cls[j] == 'unknown' and abs(lat) > 0.5:
                cls[j] = 'blue' if lat > 0 else 'yellow'
            if cls[j] == 'blue':
                left.append((fwd, j))
            elif cls[j] == 'yellow':
                right.append((fwd, j))
        if left and right:
            tx, ty = (xy[max(left)[1]] + xy[max(right)[1]]) / 2
            dx, dy = tx - px, ty - py
            d = math.hypot(dx, dy)
            if d > 0.5:
                hx, hy = dx / d, dy / d
            blind = 0.0
        else:
            blind += step
        px, py = px + step * hx, py + step * hy
        travelled += step
        if travelled > 20.0 and math.hypot(px - start[0], py - start[1]) < step:
            break
    return cls
