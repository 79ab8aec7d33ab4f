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
MAX_LAG = 30                  # sweeps: the longest lag of the correlation time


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


def autocorrelation(res: FloatArray, sweep: IntArray, landmark: IntArray, lag: int
                    ) -> FloatArray:
    """Per residual component, the correlation of a landmark's residuals ``lag`` sweeps
    apart (nan with fewer than 20 such pairs)."""
    key = landmark.astype(np.int64) * (int(sweep.max(initial=0)) + lag + 1) + sweep
    order = np.argsort(key)
    k = key[order]
    pos = np.searchsorted(k, k + lag)
    hit = pos < len(k)
    hit[hit] = k[pos[hit]] == k[hit] + lag
    out = np.full(res.shape[1], np.nan)
    if hit.sum() < 20:
        return out
    a, b = res[order][hit], res[order][pos[hit]]
    den = np.sqrt(np.sum(a * a, axis=0) * np.sum(b * b, axis=0))
    ok = den > 0
    out[ok] = np.sum(a * b, axis=0)[ok] / den[ok]
    return out


def correlation_time(res: FloatArray, sweep: IntArray, landmark: IntArray,
                     max_lag: int = MAX_LAG) -> FloatArray:
    """Per residual component, the integrated autocorrelation time
    tau = 1 + 2 sum_k rho_k of a landmark's residuals over consecutive sweeps, summed
    while rho_k stays positive (the initial positive sequence), at most ``max_lag`` lags.

    ``tau`` sightings count as one independent one: the variance of a mean of n correlated
    sightings is tau / n times a sighting's."""
    tau = np.ones(res.shape[1])
    live = np.ones(res.shape[1], bool)
    for lag in range(1, max_lag + 1):
        rho = autocorrelation(res, sweep, landmark, lag)
        live &= np.isfinite(rho) & (rho > 0)
        if not live.any():
            break
        tau[live] += 2 * rho[live]
    return tau


def fit_sighting_noise(res_rt: FloatArray, sweep: IntArray | None = None,
                       landmark: IntArray | None = None) -> SightingNoise:
    """Range and tangential sigmas of the residuals: robust (MAD about zero), inflated for
    the correlation of a cone's sightings from sweep to sweep.

    The graph takes sightings as independent; a cone seen from nearly the same place errs
    nearly the same way for many sweeps (on the simulator's recordings the correlation is
    still 0.1 five sweeps apart), so its sightings carry less information than their count.
    Each sigma is scaled by sqrt(tau), tau the residuals' integrated autocorrelation time
    (:func:`correlation_time`, at most :data:`MAX_INFLATION` on the sigma): the sightings of
    a cone then weigh what n / tau independent ones would. Fitted without any truth: only
    the solve's own residuals.
    """
    if len(res_rt) < 20:
        return SightingNoise(START_SIGHTING_M, 0.0, START_SIGHTING_M)
    sr = max(MAD * float(np.median(np.abs(res_rt[:, 0]))), SIGHTING_FLOOR_M)
    st = max(MAD * float(np.median(np.abs(res_rt[:, 1]))), SIGHTING_FLOOR_M)
    if sweep is not None and landmark is not None and len(sweep):
        inf = np.minimum(np.sqrt(correlation_time(res_rt, sweep, landmark)), MAX_INFLATION)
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

