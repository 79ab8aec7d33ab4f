"""Trajectory metrics with evo's definitions (SE(2): x, y, yaw; pure numpy).

- Time association as evo's ``matching_time_indices``: for each pose of the shorter
  trajectory the nearest stamp of the other, kept within ``max_diff`` seconds.
- APE translation part: ||t_est - t_ref|| per associated pose, unaligned (both in the map
  frame) or after Umeyama alignment (rotation and translation, no scale).
- RPE translation part over ``delta`` metres of travel: pairs (i, j) from the reference
  path (evo's ``--delta 1 --delta_unit m --pairs_from_reference``), error
  ||trans((Q_i^-1 Q_j)^-1 (P_i^-1 P_j))||.
"""

from __future__ import annotations

import numpy as np

from fsai_tools.geometry import FloatArray, IntArray, se2


def associate(t_ref: FloatArray, t_est: FloatArray, max_diff: float = 0.01
              ) -> tuple[IntArray, IntArray]:
    """Indices (ref, est) of matched stamps, in seconds, as evo associates them."""
    t_ref, t_est = np.asarray(t_ref, float), np.asarray(t_est, float)
    est_shorter = len(t_est) <= len(t_ref)
    short, long_ = (t_est, t_ref) if est_shorter else (t_ref, t_est)
    if len(long_) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    idx = np.searchsorted(long_, short, side='right')
    idx = np.clip(idx, 0, len(long_) - 1)
    ub = long_[idx] - short
    lb = np.where(idx > 0, short - long_[np.maximum(idx - 1, 0)], np.inf)
    pick = np.where((ub <= max_diff) & (ub < lb), idx, np.where(lb <= max_diff, idx - 1, -1))
    inside = (short >= long_[0] - max_diff) & (short <= long_[-1] + max_diff)
    ok = (pick >= 0) & inside
    i_short, i_long = np.nonzero(ok)[0], pick[ok]
    return (i_long, i_short) if est_shorter else (i_short, i_long)


def umeyama_2d(src: FloatArray, dst: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotation (2, 2) and translation (2,) minimising ||dst - (R src + t)||^2."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    u, _, vt = np.linalg.svd(cov)
    s = np.eye(2)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[1, 1] = -1
    r = u @ s @ vt
    return r, mu_d - r @ mu_s


def stats(err: FloatArray) -> dict[str, float]:
    """evo's statistics of an error array."""
    e = np.asarray(err, float)
    if not len(e):
        return {k: float('nan') for k in ('rmse', 'mean', 'median', 'std', 'min', 'max', 'sse')}
    return {'rmse': float(np.sqrt(np.mean(e ** 2))), 'mean': float(e.mean()),
            'median': float(np.median(e)), 'std': float(e.std()), 'min': float(e.min()),
            'max': float(e.max()), 'sse': float(np.sum(e ** 2))}


def ape(ref_xy: FloatArray, est_xy: FloatArray, align: bool = False) -> FloatArray:
    """Translation APE per associated pose (arrays already associated)."""
    est = np.asarray(est_xy, float)
    ref = np.asarray(ref_xy, float)
    if align and len(est) >= 2:
        r, t = umeyama_2d(est, ref)
        est = est @ r.T + t
    dist: FloatArray = np.linalg.norm(est - ref, axis=1)
    return dist


def path_pairs(xy: FloatArray, delta: float) -> list[tuple[int, int]]:
    """evo's filter_pairs_by_path (consecutive pairs, every delta metres of travel)."""
    ids = [0]
    path = 0.0
    for i in range(1, len(xy)):
        path += float(np.linalg.norm(xy[i] - xy[i - 1]))
        if path >= delta:
            ids.append(i)
            path = 0.0
    return list(zip(ids, ids[1:]))


def rpe(ref: FloatArray, est: FloatArray, delta: float = 1.0) -> FloatArray:
    """Translation RPE over ``delta`` metres of the reference path (associated (N, 3) poses)."""
    out = []
    for i, j in path_pairs(ref[:, :2], delta):
        q = np.linalg.inv(se2(*ref[i])) @ se2(*ref[j])
        p = np.linalg.inv(se2(*est[i])) @ se2(*est[j])
        e = np.linalg.inv(q) @ p          # as evo: homogeneous matrices, not the SE(2) shortcut
        out.append(np.hypot(e[0, 2], e[1, 2]))
    return np.array(out)


def nees(err: FloatArray, cov: FloatArray) -> FloatArray:
    """Normalized estimation error squared per step (err (N, d), cov (N, d, d))."""
    out: FloatArray = np.einsum('ni,nij,nj->n', err, np.linalg.inv(cov), err)
    return out


def nees_in_bounds_share(err: FloatArray, cov: FloatArray, p: float = 0.95) -> float:
    """Share of steps whose NEES lies inside the two-sided ``p`` chi-square bounds (dof = d)."""
    from scipy.stats import chi2

    e = np.asarray(err, float)
    if not len(e):
        return float('nan')
    n = nees(e, np.asarray(cov, float))
    dof = e.shape[1]
    lo, hi = chi2.ppf((1 - p) / 2, dof), chi2.ppf((1 + p) / 2, dof)
    return float(np.mean((n >= lo) & (n <= hi)))
