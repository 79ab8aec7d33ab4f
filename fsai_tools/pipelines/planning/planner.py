"""One entry point for every planning method: cones and the car's start pose in, a
:class:`Plan` out (the path with its profile, the midpoints and the triangulation)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fsai_tools.pipelines.planning import METHODS, PlanningError
from fsai_tools.pipelines.planning.boundaries import Boundaries
from fsai_tools.pipelines.planning.delaunay import delaunay_midpoints
from fsai_tools.pipelines.planning.midpoints import (
    Midpoints,
    OrderParams,
    infer_sides,
    order_midpoints,
)
from fsai_tools.pipelines.planning.min_curvature import MinCurvParams, min_curvature_alpha
from fsai_tools.pipelines.planning.pairs import pair_midpoints
from fsai_tools.pipelines.planning.path import PlannedPath, SpeedLimits, spline_path

BOUNDARY = ('blue', 'yellow', 'unknown')


@dataclass
class Plan:
    """A planned path and what it was built from."""

    method: str
    path: PlannedPath
    midpoints: Midpoints          # every candidate midpoint
    order: np.ndarray             # indices of the midpoints the path passes, in order
    edges: np.ndarray             # triangulation edges (indices into xy), empty for pairs
    xy: np.ndarray                # the boundary cones used
    cls: np.ndarray               # their colours (after the colour-blind fallback)
    notes: list[str] = field(default_factory=list)

    @property
    def n_midpoints(self) -> int:
        """Midpoints on the path before any smoothing or resampling."""
        return len(self.order)


@dataclass(frozen=True)
class PlanParams:
    """Everything a planning call can be told."""

    method: str = 'delaunay'
    step: float = 0.25            # m between path points
    smooth: float = 0.003         # spline smoothing, m^2 per midpoint
    limits: SpeedLimits = field(default_factory=SpeedLimits)
    order: OrderParams = field(default_factory=OrderParams)
    min_curv: MinCurvParams = field(default_factory=MinCurvParams)
    max_edge: float = 7.0         # m, longest blue-yellow edge kept
    min_edge: float = 2.0         # m, shortest


def boundary_cones(xy: np.ndarray, cls: np.ndarray, start: tuple[float, float, float],
                   notes: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The blue, yellow and unknown cones, unknown ones coloured by side (colour-blind)."""
    xy, cls = np.asarray(xy, dtype=float), np.asarray(cls, dtype=object)
    sel = np.isin(cls, BOUNDARY)
    xy, cls = xy[sel], cls[sel]
    n_unknown = int((cls == 'unknown').sum())
    if n_unknown:
        cls = infer_sides(xy, cls, start)
        still = int((cls == 'unknown').sum())
        if notes is not None:
            notes.append(f'colour-blind fallback: {n_unknown - still} of {n_unknown} cones '
                         f'without a colour given the colour of their side')
        xy, cls = xy[cls != 'unknown'], cls[cls != 'unknown']
    return xy, cls


def plan_path(xy: np.ndarray, cls: np.ndarray, start: tuple[float, float, float],
              params: PlanParams | None = None, closed: bool | None = None,
              v_start: float | None = None, v_end: float | None = None) -> Plan:
    """Plan on the cones from the start pose; closed=None decides by whether the ordered
    midpoints come back to the first one."""
    prm = params or PlanParams()
    if prm.method not in METHODS:
        msg = f'unknown planning method {prm.method!r}; choose from {", ".join(METHODS)}'
        raise PlanningError(msg)
    notes: list[str] = []
    xy, cls = boundary_cones(xy, cls, start, notes)
    n_b, n_y = int((cls == 'blue').sum()), int((cls == 'yellow').sum())
    need = 1 if closed is False else 2
    if n_b < need or n_y < need:
        msg = (f'{n_b} blue and {n_y} yellow cones: planning needs both sides of the track '
               f'(at least {need} cone(s) of each colour, blue on the left)')
        raise PlanningError(msg)
    edges = np.zeros((0, 2), int)
    if prm.method == 'pairs':
        mids = pair_midpoints(xy, cls)
    else:
        mids, edges = delaunay_midpoints(xy, cls, prm.min_edge, prm.max_edge)
    order, walk_closed = order_midpoints(mids, start, prm.order)
    if len(order) < (1 if closed is False else 3):
        msg = (f'only {len(order)} midpoints ahead of the start pose '
               f'({start[0]:.1f}, {start[1]:.1f}): are blue cones on the left?')
        raise PlanningError(msg)
    is_closed = walk_closed if closed is None else closed
    pts = mids.xy[order]
    if not is_closed:
        pts = np.vstack([np.asarray(start[:2], dtype=float), pts])
    pts = average_neighbours(pts, is_closed)
    path = spline_path(pts, is_closed, prm.step, prm.smooth, prm.limits, v_start=v_start,
                       v_end=v_end)
    if prm.method == 'min-curvature':
        if not is_closed:
            msg = 'min-curvature needs a closed track (the midpoints do not close a loop)'
            raise PlanningError(msg)
        path = _min_curvature(path, xy, cls, prm)
    return Plan(prm.method, path, mids, order, edges, xy, cls, notes)


def average_neighbours(pts: np.ndarray, closed: bool) -> np.ndarray:
    """1-2-1 average of each midpoint with its neighbours (cancels the zig-zag between
    the two sides' staggered cones); an open path keeps its end points."""
    if len(pts) < 3:
        return pts
    out: np.ndarray = (np.roll(pts, 1, axis=0) + 2 * pts + np.roll(pts, -1, axis=0)) / 4
    if not closed:
        out[0], out[-1] = pts[0], pts[-1]
    return out


def _min_curvature(centre: PlannedPath, xy: np.ndarray, cls: np.ndarray,
                   prm: PlanParams) -> PlannedPath:
    ref_path = spline_path(centre.xy, True, prm.min_curv.step, 0.0, prm.limits)
    ref = ref_path.xy
    normals = np.stack([np.sin(ref_path.heading), -np.cos(ref_path.heading)], axis=1)
    bnd = Boundaries(xy[cls == 'blue'], xy[cls == 'yellow'])
    w_left, w_right = bnd.distances(ref)
    alpha = min_curvature_alpha(ref, normals, w_left, w_right, prm.min_curv)
    return spline_path(ref + alpha[:, None] * normals, True, prm.step, 0.0, prm.limits)
