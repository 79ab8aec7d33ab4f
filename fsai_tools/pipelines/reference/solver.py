"""The whole recording at once: track, solve, associate again until the association
stops changing, drop landmarks seen fewer than ``min_sightings`` times, solve with marginals.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fsai_tools.geometry import FloatArray, IntArray
from fsai_tools.pipelines.reference.association import (
    Association,
    changed,
    reassociate,
    renumber,
    track,
)
from fsai_tools.pipelines.reference.graph import (
    GraphInput,
    SightingNoise,
    Solution,
    odometry_sigmas,
    residuals,
    sighting_keys,
    solve,
)
from fsai_tools.pipelines.slam.noise import NoiseModel

MAD = 1.4826
SIGHTING_FLOOR_M = 0.01       # the least sighting sigma the auto fit gives
START_SIGHTING_M = 0.05       # the auto fit's first guess
MAX_INFLATION = 5.0           # the most the sweep-to-sweep correlation scales a sigma


@dataclass
class ReferenceConfig:
    """Options of the solve."""

    min_sightings: int = 3
    max_rounds: int = 8
    noise: NoiseModel = field(default_factory=NoiseModel)
    sighting_noise: SightingNoise | None = None   # None: fitted on the residuals (auto)


@dataclass
class ReferenceResult:
    """The solved reference and how it was reached."""

    solution: Solution
    assoc: Association
    sighting_noise: SightingNoise
    changes: list[int]                 # sightings re-associated per round
    converged: bool
    dropped_landmarks: int             # seen fewer than min_sightings times
    residual_rt: FloatArray            # (k, 2) range / tangential residuals (m)
    residual_xy: FloatArray            # (k,) map-frame distance sighting - landmark
    seconds: dict[str, float]          # association, solve, marginals


def lag1_correlation(res: FloatArray, sweep: IntArray, landmark: IntArray) -> FloatArray:
    """Per residual component, the correlation of a landmark's residuals in consecutive
    sweeps (a cone seen from nearly the same place errs nearly the same way), >= 0."""
    order = np.lexsort((sweep, landmark))
    r, s, lm = res[order], sweep[order], landmark[order]
    pair = (lm[1:] == lm[:-1]) & (s[1:] - s[:-1] == 1)
    out = np.zeros(res.shape[1])
    if pair.sum() < 20:
        return out
    for k in range(res.shape[1]):
        a, b = r[:-1, k][pair], r[1:, k][pair]
        den = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        out[k] = max(float(np.sum(a * b)) / den, 0.0) if den > 0 else 0.0
    return out


def fit_sighting_noise(res_rt: FloatArray, sweep: IntArray | None = None,
                       landmark: IntArray | None = None) -> SightingNoise:
    """Range and tangential sigmas of the residuals: robust (MAD about zero), inflated for
    the correlation of consecutive sightings of a cone.

    The graph takes sightings as independent; errors correlated from sweep to sweep (rho at
    lag 1) carry less information. With an AR(1) model the variance of a mean grows by
    (1 + rho) / (1 - rho), so each sigma is scaled by its square root (at most
    :data:`MAX_INFLATION`). Fitted without any truth: only the solve's own residuals.
    """
    if len(res_rt) < 20:
        return SightingNoise(START_SIGHTING_M, 0.0, START_SIGHTING_M)
    sr = max(MAD * float(np.median(np.abs(res_rt[:, 0]))), SIGHTING_FLOOR_M)
    st = max(MAD * float(np.median(np.abs(res_rt[:, 1]))), SIGHTING_FLOOR_M)
    if sweep is not None and landmark is not None:
        rho = np.minimum(lag1_correlation(res_rt, sweep, landmark), 0.99)
        inf = np.minimum(np.sqrt((1 + rho) / (1 - rho)), MAX_INFLATION)
        sr, st = sr * float(inf[0]), st * float(inf[1])
    return SightingNoise(sr, 0.0, st)


def solve_reference(pose0: FloatArray, steps: FloatArray, hz: float,
                    sightings: list[FloatArray], cfg: ReferenceConfig,
                    gnss: dict[int, tuple[FloatArray, FloatArray]] | None = None,
                    log: Callable[[str], None] | None = None) -> ReferenceResult:
    """The reference trajectory and map of one recording (see the module docstring)."""
    secs = {'association': 0.0, 'solve': 0.0, 'marginals': 0.0}
    t0 = time.perf_counter()
    poses, assoc = track(pose0, steps, sightings)
    assoc = renumber(assoc)
    secs['association'] += time.perf_counter() - t0
    inp = GraphInput(np.asarray(pose0, float), steps, odometry_sigmas(cfg.noise, steps, hz),
                     sightings, gnss)
    noise = cfg.sighting_noise or SightingNoise(START_SIGHTING_M, 0.0, START_SIGHTING_M)
    changes: list[int] = []
    converged = False
    for rnd in range(cfg.max_rounds):
        t0 = time.perf_counter()
        sol = solve(inp, assoc.assign, poses, assoc.landmarks, noise, marginals=False)
        secs['solve'] += time.perf_counter() - t0
        if cfg.sighting_noise is None and rnd == 0:
            rt, _ = residuals(sol.poses, sol.landmarks, sightings, assoc.assign)
            noise = fit_sighting_noise(rt, *sighting_keys(assoc.assign))
        t0 = time.perf_counter()
        new = reassociate(sol.poses, sightings, sol.landmarks)
        secs['association'] += time.perf_counter() - t0
        changes.append(changed(new, assoc))
        if log:
            log(f'round {rnd + 1}: {len(assoc.landmarks)} landmarks, {changes[-1]} sightings '
                're-associated')
        poses, assoc = sol.poses, new
        if changes[-1] == 0:
            converged = True
            break
    keep = assoc.counts() >= cfg.min_sightings
    dropped = int((~keep).sum())
    assoc = renumber(assoc, keep)
    t0 = time.perf_counter()
    final = solve(inp, assoc.assign, poses, assoc.landmarks, noise, marginals=True)
    secs['marginals'] += time.perf_counter() - t0
    rt, dist = residuals(final.poses, final.landmarks, sightings, assoc.assign)
    return ReferenceResult(final, Association(assoc.assign, final.landmarks), noise, changes,
                           converged, dropped, rt, dist,
                           {k: round(v, 3) for k, v in secs.items()})


def loop_closures(assign: list[IntArray], t_s: FloatArray, gap_s: float = 10.0) -> int:
    """Landmarks seen again after at least ``gap_s`` unseen (a loop closed on them)."""
    seen: dict[int, list[float]] = {}
    for a, t in zip(assign, t_s):
        for j in a[a >= 0]:
            seen.setdefault(int(j), []).append(float(t))
    return sum(1 for ts in seen.values() if len(ts) > 1 and float(np.max(np.diff(ts))) >= gap_s)


def sigma_of(cov: FloatArray) -> FloatArray:
    """Position sigma sqrt(trace of the x-y block / 2) of (n, >=2, >=2) covariances."""
    out: FloatArray = np.sqrt(np.maximum((cov[:, 0, 0] + cov[:, 1, 1]) / 2, 0.0))
    return out

