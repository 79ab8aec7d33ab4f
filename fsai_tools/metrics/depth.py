"""Table 1 metrics: relative range error of each depth tier, by distance bin.

Relative error = |estimated range - true range| / true range, where range is the
horizontal distance from the left camera's optical centre to the cone's ground point.
An outlier is a cone over 20 % error. A missing estimate counts as a failure in the
``*_all`` shares.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fsai_tools.geometry import BoolArray, FloatArray

BINS = ((0.0, 5.0, '0-5'), (5.0, 10.0, '5-10'), (10.0, 15.0, '10-15'), (15.0, 20.0, '15-20'),
        (20.0, np.inf, '20+'))
OUTLIER = 0.20


def relative_errors(est_range: FloatArray, true_range: FloatArray) -> FloatArray:
    """|est - true| / true, NaN where there is no estimate."""
    est, true = np.asarray(est_range, float), np.asarray(true_range, float)
    rel: FloatArray = np.abs(est - true) / true
    return rel


def bootstrap_ci(values: FloatArray, n_boot: int = 1000, seed: int = 0,
                 stat: Callable[..., FloatArray] = np.mean) -> list[float]:
    """95 % percentile bootstrap interval of a statistic (NaN-free values)."""
    v = np.asarray(values, float)
    if len(v) < 2:
        return [float('nan'), float('nan')]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(v), (n_boot, len(v)))
    stats = stat(v[idx], axis=1)
    return [float(np.percentile(stats, 2.5)), float(np.percentile(stats, 97.5))]


def summarize(err: FloatArray, seed: int = 0) -> dict[str, float | int | list[float]]:
    """The Table 1 fields for one tier (err: relative errors, NaN = no estimate)."""
    err = np.asarray(err, float)
    n = len(err)
    est = err[np.isfinite(err)]
    m = len(est)

    def pct(x: FloatArray, thr: float, base: int) -> float:
        return float(100.0 * np.sum(x < thr) / base) if base else float('nan')

    inliers = est[est <= OUTLIER]
    return {
        'n': n, 'n_estimated': m, 'coverage': float(m / n) if n else float('nan'),
        'avg_error_pct': float(100 * est.mean()) if m else float('nan'),
        'avg_error_pct_excl_outliers': (float(100 * inliers.mean()) if len(inliers)
                                        else float('nan')),
        'median_error_pct': float(100 * np.median(est)) if m else float('nan'),
        'pct_lt5': pct(est, 0.05, m), 'pct_lt10': pct(est, 0.10, m), 'pct_lt20': pct(est, 0.20, m),
        'pct_lt5_all': pct(est, 0.05, n), 'pct_lt10_all': pct(est, 0.10, n),
        'pct_lt20_all': pct(est, 0.20, n),
        'avg_error_pct_ci95': [100 * x for x in bootstrap_ci(est, seed=seed)],
    }


def by_distance(err: FloatArray, true_range: FloatArray, seed: int = 0
                ) -> dict[str, dict[str, float | int | list[float]]]:
    """summarize() per distance bin of the true range."""
    out: dict[str, dict[str, float | int | list[float]]] = {}
    r = np.asarray(true_range, float)
    for lo, hi, name in BINS:
        sel = (r >= lo) & (r < hi)
        out[name] = summarize(np.asarray(err)[sel], seed)
    return out


def judgement_scores(pred_bad: BoolArray, true_bad: BoolArray) -> dict[str, float]:
    """Precision and recall of a good/bad-cone judgement (positive = bad)."""
    p, t = np.asarray(pred_bad, bool), np.asarray(true_bad, bool)
    tp, fp, fn = int(np.sum(p & t)), int(np.sum(p & ~t)), int(np.sum(~p & t))
    return {'precision': tp / (tp + fp) if tp + fp else float('nan'),
            'recall': tp / (tp + fn) if tp + fn else float('nan'),
            'tp': tp, 'fp': fp, 'fn': fn, 'tn': int(np.sum(~p & ~t))}
