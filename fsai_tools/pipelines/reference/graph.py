"""The batch factor graph (GTSAM): a Pose2 per sweep, odometry between-factors, cone
sightings as robust bearing-range factors, optional GNSS position factors; solved with
Levenberg-Marquardt, marginal covariances from :class:`gtsam.Marginals`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from fsai_tools.geometry import FloatArray, IntArray, se2_apply, world_to_vehicle, wrap_angle
from fsai_tools.pipelines.slam.noise import NoiseModel, mrpt_odometry

HUBER_K = 1.345               # the robust kernel's threshold, in sigmas
PRIOR_SIGMA = (1e-4, 1e-4, 1e-5)   # m, m, rad: the first pose fixes the frame
GNSS_HEADING_SIGMA = 1e3      # rad: a position-only fix as a Pose2 prior


@dataclass(frozen=True)
class SightingNoise:
    """Sighting noise: range sigma (m) and bearing sigma (rad), the bearing at least
    ``position_m / range`` (an isotropic position error seen from the sensor)."""

    range_m: float
    bearing_rad: float
    position_m: float = 0.0

    def sigmas(self, rng: float) -> FloatArray:
        """(bearing, range) sigmas of a sighting at ``rng`` metres."""
        return np.array([max(self.bearing_rad, self.position_m / max(rng, 1.0)), self.range_m])


def odometry_sigmas(noise: NoiseModel, steps: FloatArray, hz: float) -> FloatArray:
    """(n, 3) sigmas (x, y, yaw) of odometry increments between sweeps at ``hz``.

    The noise model's terms at the sweep rate, bias magnitudes as white noise (the same
    conversion kf-slam gets, :func:`~fsai_tools.pipelines.slam.noise.mrpt_odometry`).
    """
    m = mrpt_odometry(noise.odometry, hz)
    d = np.hypot(steps[:, 0], steps[:, 1])
    th = np.abs(steps[:, 2])
    sxy = m.min_std_xy + m.a1 * d + m.a2 * th
    syaw = m.min_std_phi + m.a3 * d + m.a4 * th
    out: FloatArray = np.column_stack([sxy, sxy, syaw])
    return out


@dataclass
class Solution:
    """Solved poses and landmarks with their marginal covariances."""

    poses: FloatArray             # (n, 3)
    landmarks: FloatArray         # (m, 2)
    pose_cov: FloatArray          # (n, 3, 3)
    landmark_cov: FloatArray      # (m, 2, 2)
    error_before: float
    error_after: float
    iterations: int


@dataclass
class GraphInput:
    """Everything the graph is built from."""

    pose0: FloatArray             # (3,) prior of the first pose
    steps: FloatArray             # (n - 1, 3) odometry increments
    step_sigmas: FloatArray       # (n - 1, 3)
    sightings: list[FloatArray]   # per sweep (k, 2) in base_link
    gnss: dict[int, tuple[FloatArray, FloatArray]] | None = None   # sweep -> (xy, 2x2 cov)


def _pose(p: FloatArray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def build(inp: GraphInput, assign: list[IntArray], noise: SightingNoise
          ) -> gtsam.NonlinearFactorGraph:
    """The factor graph of one association."""
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose2(X(0), _pose(inp.pose0),
                                 gtsam.noiseModel.Diagonal.Sigmas(np.array(PRIOR_SIGMA))))
    for i, (st, sg) in enumerate(zip(inp.steps, inp.step_sigmas)):
        g.add(gtsam.BetweenFactorPose2(X(i), X(i + 1), _pose(st),
                                       gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sg, float))))
    huber = gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K)
    for i, (xy, a) in enumerate(zip(inp.sightings, assign)):
        for o in np.nonzero(a >= 0)[0]:
            r = math.hypot(xy[o, 0], xy[o, 1])
            b = math.atan2(xy[o, 1], xy[o, 0])
            base = gtsam.noiseModel.Diagonal.Sigmas(noise.sigmas(r))
            g.add(gtsam.BearingRangeFactor2D(X(i), L(int(a[o])), gtsam.Rot2(b), r,
                                             gtsam.noiseModel.Robust.Create(huber, base)))
    for i, (xy, cov) in (inp.gnss or {}).items():
        full = np.zeros((3, 3))
        full[:2, :2] = cov
        full[2, 2] = GNSS_HEADING_SIGMA ** 2
        g.add(gtsam.PriorFactorPose2(X(int(i)), gtsam.Pose2(float(xy[0]), float(xy[1]), 0.0),
                                     gtsam.noiseModel.Gaussian.Covariance(full)))
    return g


def solve(inp: GraphInput, assign: list[IntArray], poses0: FloatArray, landmarks0: FloatArray,
          noise: SightingNoise, marginals: bool = True) -> Solution:
    """Levenberg-Marquardt from the given initial values; marginals when asked."""
    g = build(inp, assign, noise)
    v = gtsam.Values()
    for i, p in enumerate(poses0):
        v.insert(X(i), _pose(p))
    for j, q in enumerate(landmarks0):
        v.insert(L(j), np.asarray(q, float))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    params.setRelativeErrorTol(1e-6)
    opt = gtsam.LevenbergMarquardtOptimizer(g, v, params)
    res = opt.optimize()
    poses = np.array([[res.atPose2(X(i)).x(), res.atPose2(X(i)).y(), res.atPose2(X(i)).theta()]
                      for i in range(len(poses0))])
    lms = np.array([res.atPoint2(L(j)) for j in range(len(landmarks0))], float).reshape(-1, 2)
    pc = np.full((len(poses), 3, 3), np.nan)
    lc = np.full((len(lms), 2, 2), np.nan)
    if marginals:
        m = gtsam.Marginals(g, res)
        for i in range(len(poses)):
            # GTSAM's Pose2 covariance is in the body frame: rotate x, y into the map frame
            c, s = math.cos(poses[i, 2]), math.sin(poses[i, 2])
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            pc[i] = rot @ m.marginalCovariance(X(i)) @ rot.T
        for j in range(len(lms)):
            lc[j] = m.marginalCovariance(L(j))
    return Solution(poses, lms, pc, lc, float(g.error(v)), float(g.error(res)),
                    int(opt.iterations()))


def residuals(poses: FloatArray, landmarks: FloatArray, sightings: list[FloatArray],
              assign: list[IntArray]) -> tuple[FloatArray, FloatArray]:
    """Per associated sighting, in sweep order: (range, tangential) residual in metres, and
    the map-frame distance to its landmark."""
    rt, dist = [], []
    for i, (xy, a) in enumerate(zip(sightings, assign)):
        ok = a >= 0
        if not ok.any():
            continue
        pred = world_to_vehicle(poses[i], landmarks[a[ok]])
        r_obs = np.hypot(xy[ok, 0], xy[ok, 1])
        r_pred = np.hypot(pred[:, 0], pred[:, 1])
        db = wrap_angle(np.arctan2(xy[ok, 1], xy[ok, 0]) - np.arctan2(pred[:, 1], pred[:, 0]))
        rt.append(np.column_stack([r_obs - r_pred, r_obs * np.asarray(db)]))
        dist.append(np.linalg.norm(se2_apply(poses[i], xy[ok]) - landmarks[a[ok]], axis=1))
    if not rt:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(rt), np.concatenate(dist)


def sighting_keys(assign: list[IntArray]) -> tuple[IntArray, IntArray]:
    """(sweep, landmark) of each associated sighting, in the order of :func:`residuals`."""
    sw = [np.full(int((a >= 0).sum()), i) for i, a in enumerate(assign)]
    lm = [a[a >= 0] for a in assign]
    if not sw:
        return np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(sw).astype(int), np.concatenate(lm).astype(int)
