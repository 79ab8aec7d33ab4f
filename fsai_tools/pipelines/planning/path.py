"""A planned path: arc-length resampling, heading, curvature, speed profile and lap time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import splev, splprep

from fsai_tools.pipelines.planning import PlanningError


@dataclass(frozen=True)
class SpeedLimits:
    """Limits of the speed profile (the issue's documented defaults)."""

    a_lat: float = 6.0      # m/s^2, lateral acceleration
    a_acc: float = 3.0      # m/s^2, accelerating
    a_brake: float = 5.0    # m/s^2, braking
    v_max: float = 12.0     # m/s, top speed


@dataclass
class PlannedPath:
    """Points about ``step`` apart along a path; closed loops do not repeat the first point."""

    xy: np.ndarray           # (N, 2)
    s: np.ndarray            # (N,) arc length from the first point
    heading: np.ndarray      # (N,) rad
    curvature: np.ndarray    # (N,) rad/m, positive turning left
    speed: np.ndarray        # (N,) m/s
    closed: bool

    @property
    def length(self) -> float:
        """Length (m): one loop for a closed path, first to last point otherwise."""
        if self.closed and len(self.xy) > 1:
            return float(self.s[-1] + np.hypot(*(self.xy[0] - self.xy[-1])))
        return float(self.s[-1])

    def lap_time(self) -> float:
        """Time to drive the path on its speed profile (s), sum of 2 ds / (v_i + v_i+1)."""
        return lap_time(self.xy, self.speed, self.closed)


def lap_time(xy: np.ndarray, v: np.ndarray, closed: bool) -> float:
    """Time along points at speeds v (TUMFTM's calc_t_profile)."""
    if closed:
        xy, v = np.vstack([xy, xy[:1]]), np.append(v, v[0])
    ds = np.hypot(*np.diff(xy, axis=0).T)
    vm = np.maximum(v[:-1] + v[1:], 1e-3)
    return float(np.sum(2 * ds / vm))


def _dedupe(pts: np.ndarray, closed: bool) -> np.ndarray:
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-3])
    kept: np.ndarray = pts[keep]
    if closed and len(kept) > 2 and np.hypot(*(kept[0] - kept[-1])) < 1e-3:
        kept = kept[:-1]
    return kept


def spline_path(points: np.ndarray, closed: bool, step: float = 0.25,
                smooth: float = 0.0, limits: SpeedLimits | None = None,
                v_start: float | None = None, v_end: float | None = 0.0) -> PlannedPath:
    """Fit a cubic spline through points (smoothing ``smooth`` m^2 per point), resample it
    every ``step`` m of arc length, and give heading, curvature and the speed profile."""
    pts = _dedupe(np.asarray(points, dtype=float), closed)
    if len(pts) < (3 if closed else 2):
        msg = f'a path needs at least {3 if closed else 2} distinct points, got {len(pts)}'
        raise PlanningError(msg)
    if not closed and len(pts) < 5:
        cum = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        t = np.linspace(0, cum[-1], 5)
        pts = np.stack([np.interp(t, cum, pts[:, 0]), np.interp(t, cum, pts[:, 1])], axis=1)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    k = 3
    tck, _ = splprep([pts[:, 0], pts[:, 1]], s=smooth * len(pts), per=closed, k=k)
    u = np.linspace(0, 1, max(2000, 20 * len(pts)))
    dense = np.array(splev(u, tck)).T
    cum = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    total = cum[-1]
    n = max(int(round(total / step)), 4)
    s_new = np.linspace(0, total, n, endpoint=not closed)
    u_new = np.interp(s_new, cum, u)
    x, y = splev(u_new, tck)
    dx, dy = splev(u_new, tck, der=1)
    ddx, ddy = splev(u_new, tck, der=2)
    xy = np.stack([x, y], axis=1)
    heading = np.arctan2(dy, dx)
    curv = (dx * ddy - dy * ddx) / np.maximum(np.hypot(dx, dy) ** 3, 1e-12)
    speed = speed_profile(s_new, curv, closed, limits or SpeedLimits(), v_start, v_end,
                          total if closed else None)
    return PlannedPath(xy, s_new, heading, curv, speed, closed)


def speed_profile(s: np.ndarray, curvature: np.ndarray, closed: bool, limits: SpeedLimits,
                  v_start: float | None = None, v_end: float | None = 0.0,
                  loop_length: float | None = None) -> np.ndarray:
    """Speed at each point: v <= sqrt(a_lat / |k|) and v_max, then forward (a_acc) and
    backward (a_brake) passes; a closed loop wraps around, an open path starts at v_start
    (None: free) and ends at v_end (None: free)."""
    v = np.minimum(limits.v_max, np.sqrt(limits.a_lat / np.maximum(np.abs(curvature), 1e-9)))
    ds = np.diff(s)
    if closed:
        ds = np.append(ds, (loop_length or s[-1]) - s[-1])
    n = len(v)
    if not closed:
        if v_start is not None:
            v[0] = min(v[0], v_start)
        if v_end is not None:
            v[-1] = min(v[-1], v_end)
    passes = 2 if closed else 1
    acc2, brk2 = 2 * limits.a_acc, 2 * limits.a_brake
    vl = v.tolist()
    dsl = ds.tolist()
    for _ in range(passes):
        for i in range(1, n + (1 if closed else 0)):
            j, p = i % n, i - 1
            vl[j] = min(vl[j], math.sqrt(vl[p] ** 2 + acc2 * dsl[p]))
    for _ in range(passes):
        for i in range(n - 2 + (1 if closed else 0), -1, -1):
            j = (i + 1) % n
            vl[i] = min(vl[i], math.sqrt(vl[j] ** 2 + brk2 * dsl[i]))
    return np.array(vl)


def polyline_path(points: np.ndarray, closed: bool, limits: SpeedLimits | None = None,
                  v_start: float | None = None, v_end: float | None = 0.0) -> PlannedPath:
    """A path through already dense points (no spline): heading and curvature by finite
    differences, for paths made of exact arcs and lines such as the skidpad's."""
    xy = _dedupe(np.asarray(points, dtype=float), closed)
    ext = np.vstack([xy[-1:], xy, xy[:1]]) if closed else xy
    d1 = np.gradient(ext, axis=0)
    d2 = np.gradient(d1, axis=0)
    if closed:
        d1, d2 = d1[1:-1], d2[1:-1]
    heading = np.arctan2(d1[:, 1], d1[:, 0])
    curv = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(
        np.hypot(d1[:, 0], d1[:, 1]) ** 3, 1e-12)
    s = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    loop = float(s[-1] + np.hypot(*(xy[0] - xy[-1]))) if closed else None
    speed = speed_profile(s, curv, closed, limits or SpeedLimits(), v_start, v_end, loop)
    return PlannedPath(xy, s, heading, curv, speed, closed)
