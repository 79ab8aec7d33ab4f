"""Skidpad geometry from its cones: the two circles' centres and radius, the crossing,
and the event's segments (entry, right circle, left circle, exit)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fsai_tools.pipelines.planning import PlanningError


@dataclass
class SkidpadLayout:
    """Circle centres, the centre-line radius, the crossing and the entry direction."""

    centre_right: np.ndarray
    centre_left: np.ndarray
    radius: float
    crossing: np.ndarray
    start: tuple[float, float, float]
    r_inner: float = 7.625        # m, the rings the cones stand on
    r_outer: float = 10.625

    @property
    def forward(self) -> np.ndarray:
        """Unit vector of the entry direction."""
        return np.array([math.cos(self.start[2]), math.sin(self.start[2])])

    def circle(self, side: str, step: float = 0.25) -> np.ndarray:
        """One loop of a circle's centre line from the crossing (right: clockwise)."""
        centre, sign = ((self.centre_right, -1.0) if side == 'right'
                        else (self.centre_left, 1.0))
        a0 = math.atan2(*(self.crossing - centre)[::-1])
        n = max(int(2 * math.pi * self.radius / step), 16)
        ang = a0 + sign * np.linspace(0, 2 * math.pi, n, endpoint=False)
        loop: np.ndarray = centre + self.radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        return loop

    def entry(self, step: float = 0.25) -> np.ndarray:
        """Straight from the start to the crossing."""
        s0 = np.asarray(self.start[:2])
        s = np.arange(0.0, float((self.crossing - s0) @ self.forward), step)
        line: np.ndarray = s0 + s[:, None] * self.forward
        return line

    def exit(self, length: float = 20.0, step: float = 0.25) -> np.ndarray:
        """Straight on from the crossing to the stop zone."""
        s = np.arange(0.0, length, step)
        line: np.ndarray = self.crossing + s[:, None] * self.forward
        return line

    def on_track(self, pts: np.ndarray, lane: float = 1.5) -> np.ndarray:
        """Whether points lie between a circle's inner and outer ring or on the entry/exit
        lane (lane m either side of the entry line)."""
        return _on_skidpad(self, pts, lane)

    def event_path(self, laps: int = 2, step: float = 0.25) -> np.ndarray:
        """The whole event: entry, laps right, laps left, exit."""
        parts = [self.entry(step)]
        parts += [self.circle('right', step)] * laps + [self.circle('left', step)] * laps
        parts.append(self.exit(step=step))
        return np.vstack(parts)


def skidpad_layout(xy: np.ndarray, cls: np.ndarray,
                   start: tuple[float, float, float]) -> SkidpadLayout:
    """Fit the layout: blue/yellow cones right and left of the entry line make the two
    circles (each fitted as concentric inner and outer rings)."""
    x0, y0, yaw = start
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([fwd[1], -fwd[0]])
    pts = xy[np.isin(cls, ('blue', 'yellow', 'unknown'))]
    side = (pts - [x0, y0]) @ right
    if (side > 1).sum() < 6 or (side < -1).sum() < 6:
        msg = 'a skidpad needs cones of both circles on either side of the entry line'
        raise PlanningError(msg)
    fits = [_two_ring_fit(pts[sel]) for sel in (side > 1, side < -1)]
    centres = [f[0] for f in fits]
    cross = (centres[0] + centres[1]) / 2
    # the two centre lines touch at the crossing: radius half the centres' distance
    radius = float(np.hypot(*(centres[0] - centres[1]))) / 2
    return SkidpadLayout(centres[0], centres[1], radius, cross,
                         (float(x0), float(y0), float(yaw)),
                         float(np.mean([f[1] for f in fits])),
                         float(np.mean([f[2] for f in fits])))


def _two_ring_fit(pts: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Concentric inner and outer rings by linear least squares (x^2 + y^2 = 2 cx x +
    2 cy y + c_ring); returns the centre and the two radii."""
    c = pts.mean(axis=0)
    for _ in range(3):
        d = np.hypot(*(pts - c).T)
        inner = d < (d.min() + d.max()) / 2
        if inner.sum() < 3 or (~inner).sum() < 3:
            msg = 'skidpad circles need an inner and an outer ring of at least 3 cones'
            raise PlanningError(msg)
        a = np.column_stack([2 * pts, inner, ~inner]).astype(float)
        sol = np.linalg.lstsq(a, (pts ** 2).sum(axis=1), rcond=None)[0]
        c = sol[:2]
    r_in = math.sqrt(max(sol[2] + c @ c, 0.0))
    r_out = math.sqrt(max(sol[3] + c @ c, 0.0))
    return c, r_in, r_out


def _on_skidpad(lay: SkidpadLayout, pts: np.ndarray, lane: float) -> np.ndarray:
    pts = np.asarray(pts, dtype=float)
    ok = np.zeros(len(pts), bool)
    for c in (lay.centre_right, lay.centre_left):
        r = np.hypot(*(pts - c).T)
        ok |= (r >= lay.r_inner) & (r <= lay.r_outer)
    rel = pts - np.asarray(lay.start[:2])
    fwd = rel @ lay.forward
    lat = rel @ np.array([-lay.forward[1], lay.forward[0]])
    ok |= (np.abs(lat) <= lane) & (fwd >= -5.0)
    return ok
