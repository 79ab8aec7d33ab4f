"""The path a controller follows: nearest point with a moving search window, signed
cross-track error (positive left of the path) and heading error."""

from __future__ import annotations

import math

import numpy as np

from fsai_tools.geometry import wrap_angle
from fsai_tools.pipelines.planning.path import PlannedPath


class Reference:
    """A planned path with a remembered position along it."""

    def __init__(self, path: PlannedPath, back: int = 8, ahead: int = 80) -> None:
        self.path = path
        self.xy = path.xy
        self.n = len(path.xy)
        self.closed = path.closed
        self.heading = path.heading
        self.speed = path.speed
        self.s = path.s
        self.step = float(path.length / max(self.n - (0 if path.closed else 1), 1))
        self.idx = 0
        self._offsets = np.arange(-back, ahead)

    def locate(self, x: float, y: float, search_all: bool = False) -> int:
        """Index of the nearest path point, searched near the last one (or everywhere)."""
        if search_all:
            idx = np.arange(self.n)
        elif self.closed:
            idx = (self.idx + self._offsets) % self.n
        else:
            idx = np.clip(self.idx + self._offsets, 0, self.n - 1)
        d = (self.xy[idx, 0] - x) ** 2 + (self.xy[idx, 1] - y) ** 2
        self.idx = int(idx[int(np.argmin(d))])
        return self.idx

    def errors(self, x: float, y: float, yaw: float, i: int) -> tuple[float, float]:
        """(signed cross-track error, heading error path - car) at point i."""
        h = float(self.heading[i])
        dx, dy = x - self.xy[i, 0], y - self.xy[i, 1]
        cte = math.cos(h) * dy - math.sin(h) * dx
        return cte, float(wrap_angle(h - yaw))

    def ahead(self, i: int, dist: float) -> int:
        """Index about dist metres further along the path."""
        k = int(round(dist / max(self.step, 1e-6)))
        return (i + k) % self.n if self.closed else min(i + k, self.n - 1)
