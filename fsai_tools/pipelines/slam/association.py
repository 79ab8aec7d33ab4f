"""Data association for range-bearing landmark SLAM (pure numpy).

- ``nn``: Euclidean nearest neighbour in the map frame, no covariance (the paper's method),
  one-to-one, within a distance gate.
- ``nn-maha``: individual compatibility (Mahalanobis, chi-square gate), greedy best-first,
  one-to-one (MRPT's assocNN).
- ``jcbb``: Neira and Tardos's joint compatibility branch and bound, with the joint
  chi-square gate on every hypothesis (which MRPT's JCBB lacks); bounded in nodes, falling
  back to ``nn-maha`` when the bound is hit (the caller counts it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_triangular
from scipy.stats import chi2

IC_QUANTILE = 0.99
JOINT_QUANTILE = 0.99

#: Joint innovation covariance S_H of a hypothesis (list of (obs, landmark) pairs).
JointS = Callable[[list[tuple[int, int]]], np.ndarray]
#: H_a P H_b^T of two candidate landmarks a, b (2x2).
Block = Callable[[int, int], np.ndarray]
#: A hypothesis' Cholesky factor of S_H, its whitened innovation and joint d2 (None, None, 0
#: for the empty hypothesis).
CholState = tuple[np.ndarray | None, np.ndarray | None, float]


@lru_cache(maxsize=256)
def chi2_threshold(quantile: float, dof: int) -> float:
    """chi-square quantile (cached: association asks for the same ones every frame)."""
    return float(chi2.ppf(quantile, dof))


def gate_ic(d2: np.ndarray, quantile: float = IC_QUANTILE) -> np.ndarray:
    """Individually compatible pairs."""
    return d2 < chi2_threshold(quantile, 2)


def nn_euclidean(obs_xy: np.ndarray, lm_xy: np.ndarray, gate_m: float = 1.0) -> np.ndarray:
    """Greedy one-to-one nearest neighbour by map-frame distance; -1 = new."""
    k = len(obs_xy)
    out = np.full(k, -1)
    if k == 0 or len(lm_xy) == 0:
        return out
    d = np.linalg.norm(obs_xy[:, None, :] - lm_xy[None, :, :], axis=2)
    return _greedy(d, d <= gate_m)


def nn_mahalanobis(d2: np.ndarray, quantile: float = IC_QUANTILE) -> np.ndarray:
    """Greedy best-first one-to-one over individually compatible pairs; -1 = new."""
    k, n = d2.shape
    out = np.full(k, -1)
    if k == 0 or n == 0:
        return out
    return _greedy(d2, gate_ic(d2, quantile))


def _greedy(cost: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """One-to-one assignment taking the cheapest allowed pair first; -1 = unassigned."""
    out = np.full(cost.shape[0], -1)
    used_o: set[int] = set()
    used_l: set[int] = set()
    for _, i, j in sorted((cost[i, j], i, j) for i, j in zip(*np.nonzero(allowed))):
        if i in used_o or j in used_l:
            continue
        out[i] = j
        used_o.add(i)
        used_l.add(j)
    return out


def joint_d2(nu: np.ndarray, joint_S: JointS, hyp: list[tuple[int, int]]) -> float:
    """Joint Mahalanobis distance of a hypothesis (list of (obs, landmark))."""
    if not hyp:
        return 0.0
    v = np.concatenate([nu[i, j] for i, j in hyp])
    s = joint_S(hyp)
    try:
        c = np.linalg.cholesky(s)
    except np.linalg.LinAlgError:
        return float('inf')
    y = np.linalg.solve(c, v)
    return float(y @ y)


@dataclass
class JCBBResult:
    """JCBB's answer and whether it fell back."""

    assignment: np.ndarray
    joint_d2: float
    nodes: int
    fell_back: bool


@dataclass
class _Best:
    """JCBB's best hypothesis so far: its pairs, joint distance and size."""

    pairs: list[tuple[int, int]] = field(default_factory=list)
    d2: float = float('inf')
    count: int = 0


def visit_order(ok: np.ndarray) -> list[int]:
    """JCBB's observation order: fewest candidates first, so bounds tighten early."""
    return sorted(range(ok.shape[0]), key=lambda i: (int(ok[i].sum()), i))


def _chol2(c: np.ndarray) -> np.ndarray | None:
    """Cholesky factor of a 2x2 symmetric matrix, None when not positive definite."""
    a = c[0, 0]
    if a <= 0:
        return None
    l00 = np.sqrt(a)
    l10 = c[1, 0] / l00
    d = c[1, 1] - l10 * l10
    if d <= 0:
        return None
    return np.array([[l00, 0.0], [l10, np.sqrt(d)]])


def _lsolve2(lc: np.ndarray, x: np.ndarray) -> np.ndarray:
    w0 = x[0] / lc[0, 0]
    return np.array([w0, (x[1] - lc[1, 0] * w0) / lc[1, 1]])


def _extend(state: CholState, new: tuple[int, int], nu: np.ndarray, block: Block, R: np.ndarray,
            pairs: list[tuple[int, int]]) -> CholState | None:
    """Grow the Cholesky factor of S_H by one pairing; (L, v, d2) or None if not positive."""
    L, v, d2_h = state
    i, j = new
    c = block(j, j) + R
    if L is None:
        lc = _chol2(c)
        if lc is None:
            return None
        w = _lsolve2(lc, nu[i, j])
        return lc, w, float(w @ w)
    b = np.concatenate([block(jt, j) for _, jt in pairs])          # (2m, 2)
    y = solve_triangular(L, b, lower=True, check_finite=False)
    lc = _chol2(c - y.T @ y)
    if lc is None:
        return None
    w = _lsolve2(lc, nu[i, j] - y.T @ v)
    m2 = L.shape[0]
    Ln = np.zeros((m2 + 2, m2 + 2))
    Ln[:m2, :m2] = L
    Ln[m2:, :m2] = y.T
    Ln[m2:, m2:] = lc
    return Ln, np.concatenate([v, w]), d2_h + float(w @ w)


def jcbb(nu: np.ndarray, d2: np.ndarray, joint_S: JointS, max_nodes: int = 20000,
         ic_quantile: float = IC_QUANTILE, joint_quantile: float = JOINT_QUANTILE,
         block: Block | None = None, R: np.ndarray | None = None) -> JCBBResult:
    """Joint compatibility branch and bound: most pairings, ties by smallest joint distance.

    With ``block(a, b)`` (H_a P H_b^T of two candidate landmarks) and ``R``, the joint
    distance of each hypothesis is grown from its parent's Cholesky factor in O(m^2);
    otherwise it is recomputed from ``joint_S`` (the reference path the tests compare).
    """
    k, n = d2.shape
    if k == 0 or n == 0:
        return JCBBResult(np.full(k, -1), 0.0, 0, False)
    if block is not None and R is None:
        raise TypeError('jcbb: block given without R')
    ok = gate_ic(d2, ic_quantile)
    order = visit_order(ok)
    cands = {i: sorted((int(j) for j in np.nonzero(ok[i])[0]), key=lambda j: d2[i, j])
             for i in order}
    thresholds = {m: chi2_threshold(joint_quantile, 2 * m) for m in range(1, k + 1)}
    best = _Best()
    nodes = 0
    exhausted = False

    def recurse(pos: int, hyp: list[tuple[int, int]], used: set[int], hyp_d2: float,
                state: CholState = (None, None, 0.0)) -> None:
        nonlocal nodes, exhausted
        if exhausted:
            return
        nodes += 1
        if nodes > max_nodes:
            exhausted = True
            return
        if pos == len(order):
            if len(hyp) > best.count or (len(hyp) == best.count and hyp_d2 < best.d2):
                best.pairs, best.d2, best.count = list(hyp), hyp_d2, len(hyp)
            return
        remaining = len(order) - pos
        if len(hyp) + remaining < best.count:
            return
        if len(hyp) + remaining == best.count and hyp_d2 >= best.d2:
            return
        i = order[pos]
        for j in cands[i]:
            if j in used:
                continue
            trial = hyp + [(i, j)]
            if block is not None and R is not None:
                grown = _extend(state, (i, j), nu, block, R, hyp)
                if grown is None:
                    continue
                jd = grown[2]
            else:
                grown, jd = state, joint_d2(nu, joint_S, trial)
            if jd < thresholds[len(trial)]:
                used.add(j)
                recurse(pos + 1, trial, used, jd, grown)
                used.discard(j)
        # the observation as new (or spurious)
        recurse(pos + 1, hyp, used, hyp_d2, state)

    recurse(0, [], set(), 0.0)
    if exhausted:
        return JCBBResult(nn_mahalanobis(d2, ic_quantile), float('nan'), nodes, True)
    out = np.full(k, -1)
    for i, j in best.pairs:
        out[i] = j
    return JCBBResult(out, best.d2 if best.pairs else 0.0, nodes, False)


def brute_force(nu: np.ndarray, d2: np.ndarray, joint_S: JointS, ic_quantile: float = IC_QUANTILE,
                joint_quantile: float = JOINT_QUANTILE) -> tuple[np.ndarray, float]:
    """Every injective hypothesis of IC pairs checked (small cases only, for tests)."""
    import itertools

    k, n = d2.shape
    ok = gate_ic(d2, ic_quantile)
    best, best_d2 = np.full(k, -1), 0.0
    best_count = 0
    for choice in itertools.product(*[[-1, *np.nonzero(ok[i])[0]] for i in range(k)]):
        js = [j for j in choice if j >= 0]
        if len(js) != len(set(js)):
            continue
        rank = {i: r for r, i in enumerate(visit_order(ok))}
        hyp = sorted(((i, j) for i, j in enumerate(choice) if j >= 0), key=lambda p: rank[p[0]])
        jd = joint_d2(nu, joint_S, hyp)
        if hyp and jd >= chi2.ppf(joint_quantile, 2 * len(hyp)):
            continue
        # every prefix must pass too: JCBB builds hypotheses one pairing at a time, in its order
        if any(joint_d2(nu, joint_S, hyp[:m]) >= chi2.ppf(joint_quantile, 2 * m)
               for m in range(1, len(hyp))):
            continue
        if len(hyp) > best_count or (len(hyp) == best_count and jd < best_d2):
            best, best_d2, best_count = np.array(choice), jd, len(hyp)
    return best, best_d2
