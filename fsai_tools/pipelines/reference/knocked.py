"""Knocked-over cones from their LiDAR sightings: a standing cone's cluster reaches its tip
(small 0.325 m, large 0.505 m above the ground) once the beams pass over it, a lying
cone's only about its base's width (0.225 m for a small cone on its side, the simulator's
model), so a high percentile of the top heights of a cone's near sightings, seen over a
span of ranges, tells them apart. A lying cone's long axis is the mean of its clusters'
ground-plane principal axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsai_tools.geometry import FloatArray, IntArray

NEAR_M = 10.0            # sightings within this range (m) of base_link: beams reach the top
MIN_NEAR = 3             # fewer near sightings: not judged (taken as upright)
MIN_SPAN_M = 3.0         # near sightings over a narrower range span: not judged, since the
                         # beams may pass above and below a standing cone's tip at one range
TOP_PERCENTILE = 90.0    # of the near sightings' cluster tops
KNOCKED_TOP_M = 0.275    # between a lying small cone's top (0.225 m) and a standing one's (0.325)


@dataclass
class KnockedOver:
    """Per map cone: whether it lies, the top height judged, and its long axis (world, rad)."""

    knocked: FloatArray | IntArray      # (m,) bool
    top_m: FloatArray                   # (m,) the percentile of near tops (NaN: not judged)
    yaw: FloatArray                     # (m,) long axis in the map frame (mod pi)
    yaw_known: FloatArray | IntArray    # (m,) bool: some near cluster was elongated


def knocked_over(n_cones: int, assign: list[IntArray], range_m: list[FloatArray],
                 top_m: list[FloatArray], axis_world: list[FloatArray],
                 spread: list[FloatArray]) -> KnockedOver:
    """Judge each of ``n_cones`` map cones from the sweeps' sightings (per sweep: the map cone
    each sighting was associated with or -1, its range, cluster top, long axis in the map
    frame and elongation)."""
    lm = np.concatenate([a for a in assign] + [np.zeros(0, int)]).astype(int)
    rng = np.concatenate([r for r in range_m] + [np.zeros(0)])
    top = np.concatenate([t for t in top_m] + [np.zeros(0)])
    ax = np.concatenate([a for a in axis_world] + [np.zeros(0)])
    sp = np.concatenate([s for s in spread] + [np.zeros(0)])
    near = (lm >= 0) & (rng <= NEAR_M)
    lm, rng, top, ax, sp = lm[near], rng[near], top[near], ax[near], sp[near]
    p = np.full(n_cones, np.nan)
    yaw = np.zeros(n_cones)
    known = np.zeros(n_cones, bool)
    order = np.argsort(lm, kind='stable')
    lm, rng, top, ax, sp = lm[order], rng[order], top[order], ax[order], sp[order]
    cut = np.flatnonzero(np.diff(lm)) + 1
    for idx in np.split(np.arange(len(lm)), cut):
        if len(idx) < MIN_NEAR or np.ptp(rng[idx]) < MIN_SPAN_M:
            continue
        i = int(lm[idx[0]])
        p[i] = float(np.percentile(top[idx], TOP_PERCENTILE))
        c = float(np.sum(sp[idx] * np.cos(2 * ax[idx])))
        s = float(np.sum(sp[idx] * np.sin(2 * ax[idx])))
        if np.hypot(c, s) > 0:
            yaw[i] = 0.5 * float(np.arctan2(s, c))
            known[i] = True
    judged = np.isfinite(p)
    flag = judged & (np.where(judged, p, np.inf) < KNOCKED_TOP_M)
    return KnockedOver(flag, p, yaw, known)
