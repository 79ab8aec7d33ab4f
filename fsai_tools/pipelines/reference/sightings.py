"""Cone sightings of one LiDAR sweep: the LiDAR tier's own segmentation, then each
cluster's axis fitted with the cone model (the ``lidar-centroid`` tier's fit).

The segmentation is :func:`fsai_tools.pipelines.depth.lidar.segment` with the same
:class:`~fsai_tools.pipelines.depth.lidar.LidarConfig` (defaults) that ``eval-depth``'s
LiDAR tiers use, deskewed with odometry to the frame's (left image's) time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fsai_tools.geometry import FloatArray, IntArray, transform_points
from fsai_tools.pipelines.depth.lidar import LidarConfig, deskew, fit_axis, segment

LARGE_CONE_HEIGHT = 0.42     # m: a cluster taller than this is fitted as a large orange cone


@dataclass
class Sightings:
    """The cone candidates of one sweep in base_link at the frame time."""

    xy: FloatArray        # (k, 2) cone axis on the ground
    height: FloatArray    # (k,) cluster top above the ground
    points: IntArray      # (k,) cluster points
    axis: FloatArray | None = None     # (k,) ground-plane long axis of the cluster (rad, mod pi)
    spread: FloatArray | None = None   # (k,) its elongation, (l1 - l2) / (l1 + l2), 0 round

    @property
    def range_bearing(self) -> FloatArray:
        """(k, 2) range (m) and bearing (rad) from base_link's origin."""
        out: FloatArray = np.column_stack([np.hypot(self.xy[:, 0], self.xy[:, 1]),
                                           np.arctan2(self.xy[:, 1], self.xy[:, 0])])
        return out


def empty_sightings() -> Sightings:
    """A sweep with no cone."""
    return Sightings(np.zeros((0, 2)), np.zeros(0), np.zeros(0, int), np.zeros(0), np.zeros(0))


def sweep_sightings(cloud: np.ndarray, t_base_lidar: FloatArray, sweep_ns: int, frame_ns: int,
                    pose_at: Callable[[FloatArray], FloatArray] | None,
                    cfg: LidarConfig | None = None) -> Sightings:
    """Cone candidates of a sweep (structured array x, y, z, time, ...) at ``frame_ns``.

    ``pose_at(t_ns)`` gives odometry poses for deskewing (None: no deskew). A cluster's
    position is its axis fitted with the cone model's radius (large orange when taller
    than :data:`LARGE_CONE_HEIGHT`), from the sensor's position.
    """
    cfg = cfg or LidarConfig()
    if len(cloud) == 0:
        return empty_sightings()
    raw = transform_points(t_base_lidar,
                           np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1).astype(float))

    def motion(idx: IntArray) -> FloatArray:
        return deskew(cloud[idx], t_base_lidar, sweep_ns, frame_ns, pose_at, base=raw[idx])

    seg = segment(raw, cfg, motion if cfg.deskew and pose_at is not None else None)
    if not len(seg.labels) or seg.ground is None:
        return empty_sightings()
    normal, offset = seg.ground
    height = seg.points @ normal + offset
    sensor = t_base_lidar[:2, 3]
    xy, top, npts, axis, spread = [], [], [], [], []
    for lab in np.unique(seg.labels):
        sel = seg.labels == lab
        pts = np.column_stack([seg.points[sel, :2], height[sel]])
        h = float(pts[:, 2].max())
        cls = 'large_orange' if h > LARGE_CONE_HEIGHT else 'blue'
        xy.append(fit_axis(pts, cls, sensor))
        top.append(h)
        npts.append(int(sel.sum()))
        a, e = ground_axis(pts[:, :2])
        axis.append(a)
        spread.append(e)
    return Sightings(np.array(xy, float).reshape(-1, 2), np.array(top, float),
                     np.array(npts, int), np.array(axis, float), np.array(spread, float))


def ground_axis(xy: FloatArray) -> tuple[float, float]:
    """A cluster's principal axis on the ground (rad, mod pi) and its elongation
    (l1 - l2) / (l1 + l2) of the 2x2 point covariance's eigenvalues (0: round or too few)."""
    if len(xy) < 3:
        return 0.0, 0.0
    c = np.cov(xy.T)
    d = c[0, 0] - c[1, 1]
    tr = c[0, 0] + c[1, 1]
    if tr <= 0:
        return 0.0, 0.0
    return 0.5 * float(np.arctan2(2 * c[0, 1], d)), float(np.hypot(d, 2 * c[0, 1]) / tr)
