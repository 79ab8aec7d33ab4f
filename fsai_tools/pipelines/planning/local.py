"""Online planning as on the car's first lap: the cones seen from the current pose
(within range and field of view, with a depth tier's range and bearing noise) are the
only map, and the path is planned from the car forward."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from fsai_tools.pipelines.planning import PlanningError
from fsai_tools.pipelines.planning.midpoints import OrderParams
from fsai_tools.pipelines.planning.path import PlannedPath, SpeedLimits, polyline_path
from fsai_tools.pipelines.planning.planner import PlanParams, plan_path

# Relative range sigma and bearing sigma (deg) per depth tier: the average errors without
# outliers of Table 1 on the demo's simulated run (reports/demo/depth/table1.md).
TIER_NOISE: dict[str, tuple[float, float]] = {
    'gt': (0.0, 0.0),
    'lidar': (0.0026, 0.2),
    'mono-bbox': (0.0726, 0.5),
    'stereo': (0.046, 0.5),
    '3-tier': (0.033, 0.5),
}


@dataclass(frozen=True)
class SensorModel:
    """What the car sees: range, field of view and noise of the cone observations."""

    max_range: float = 20.0          # m
    fov_deg: float = 120.0           # centred on the heading
    range_rel_sigma: float = TIER_NOISE['3-tier'][0]
    bearing_sigma_deg: float = TIER_NOISE['3-tier'][1]

    @classmethod
    def for_tier(cls, tier: str, **kw: float) -> SensorModel:
        """The sensor with a depth tier's noise."""
        if tier not in TIER_NOISE:
            msg = f'unknown depth tier {tier!r}; choose from {", ".join(TIER_NOISE)}'
            raise PlanningError(msg)
        rel, bear = TIER_NOISE[tier]
        return cls(range_rel_sigma=rel, bearing_sigma_deg=bear, **kw)


def local_plan_params(limits: SpeedLimits | None = None) -> PlanParams:
    """Delaunay with a longer first step (16 m: a stopped car may see its nearest cones
    missing) for online planning."""
    return PlanParams(method='delaunay', limits=limits or SpeedLimits(),
                      order=OrderParams(first_step=16.0))


@dataclass
class LocalPlanner:
    """Plans from the cones the car sees at each call; counts calls and failures."""

    xy: np.ndarray
    cls: np.ndarray
    sensor: SensorModel = field(default_factory=SensorModel)
    params: PlanParams = field(default_factory=local_plan_params)
    seed: int = 0
    max_curvature: float = 0.4       # rad/m; the ADS-DV turns at most tan(21 deg) / 1.53 = 0.25
    calls: int = 0
    failures: int = 0

    def __post_init__(self) -> None:
        self.xy = np.asarray(self.xy, dtype=float)
        self.cls = np.asarray(self.cls, dtype=object)
        self._tree = cKDTree(self.xy)
        self._rng = np.random.default_rng(self.seed)
        self._last: PlannedPath | None = None

    def observe(self, pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Cones seen from the pose, in the map frame, with range and bearing noise."""
        x, y, yaw = pose
        idx = np.array(self._tree.query_ball_point((x, y), self.sensor.max_range), dtype=int)
        if len(idx) == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=object)
        d = self.xy[idx] - (x, y)
        rng = np.hypot(d[:, 0], d[:, 1])
        bearing = np.arctan2(d[:, 1], d[:, 0]) - yaw
        bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
        keep = np.abs(bearing) <= math.radians(self.sensor.fov_deg) / 2
        idx, rng, bearing = idx[keep], rng[keep], bearing[keep]
        rng = rng * (1 + self.sensor.range_rel_sigma * self._rng.standard_normal(len(rng)))
        bearing = bearing + math.radians(self.sensor.bearing_sigma_deg) * \
            self._rng.standard_normal(len(bearing))
        pts = np.stack([x + rng * np.cos(yaw + bearing), y + rng * np.sin(yaw + bearing)], 1)
        return pts, self.cls[idx]

    def plan(self, pose: tuple[float, float, float]) -> PlannedPath:
        """An open path from the pose through the midpoints of the cones seen, ending at
        standstill (the car must be able to stop within what it sees). Cones whose colour
        contradicts their side of the previous path, then of a first path, are recoloured
        and the path is planned again; it is cut where it bends tighter than the car can."""
        self.calls += 1
        pts, cls = self.observe(pose)
        if self._last is not None:
            cls = recolour_by_side(pts, cls, self._last)
        try:
            path = plan_path(pts, cls, pose, self.params, closed=False, v_end=0.0).path
            fixed = recolour_by_side(pts, cls, path)
            if (fixed != cls).any():
                try:
                    path = plan_path(pts, fixed, pose, self.params, closed=False,
                                     v_end=0.0).path
                except PlanningError:
                    pass
        except PlanningError:
            self.failures += 1
            raise
        path = cut_at_curvature(path, self.max_curvature, self.params.limits)
        self._last = path
        return path


    def fallback(self, pose: tuple[float, float, float], v_cap: float = 2.0) -> PlannedPath:
        """Before any path could be planned: straight on for 10 m at most v_cap m/s."""
        s = np.arange(0.0, 10.0, 0.25)
        line = np.asarray(pose[:2]) + s[:, None] * [math.cos(pose[2]), math.sin(pose[2])]
        path = polyline_path(line, False, self.params.limits, v_end=0.0)
        path.speed[:] = np.minimum(path.speed, v_cap)
        return path


def cut_at_curvature(path: PlannedPath, max_curvature: float, limits: SpeedLimits,
                     keep: float = 3.0) -> PlannedPath:
    """The path up to its first point bending tighter than max_curvature (at least keep m),
    with its speed profile ending at standstill there."""
    bad = np.flatnonzero((np.abs(path.curvature) > max_curvature) & (path.s > keep))
    if not len(bad):
        return path
    n = int(bad[0])
    return polyline_path(path.xy[:n], False, limits, v_end=0.0) if n >= 3 else path


def recolour_by_side(xy: np.ndarray, cls: np.ndarray, path: PlannedPath,
                     min_lat: float = 0.8, max_lat: float = 3.0) -> np.ndarray:
    """Blue cones clearly right of the path become yellow and yellow cones clearly left of
    it blue (between min_lat and max_lat m off it, beside its interior points)."""
    out = np.asarray(cls, dtype=object).copy()
    bound = np.isin(out, ('blue', 'yellow'))
    if len(path.xy) < 3 or not bound.any():
        return out
    _, j = cKDTree(path.xy).query(xy)
    h = path.heading[j]
    d = xy - path.xy[j]
    lat = np.cos(h) * d[:, 1] - np.sin(h) * d[:, 0]
    beside = (j > 0) & (j < len(path.xy) - 1) & (np.abs(lat) >= min_lat) & \
        (np.abs(lat) <= max_lat) & bound
    out[beside & (lat > 0)] = 'blue'
    out[beside & (lat < 0)] = 'yellow'
    return out
