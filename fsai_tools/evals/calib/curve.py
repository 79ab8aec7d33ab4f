"""calib-check's monocular curve check: a stored curve's error on this data against a
fresh fit on the same cones."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.calib.report import Check, Tolerances
from fsai_tools.evals.depth import curve_points, usable_labels
from fsai_tools.metrics.depth import relative_errors
from fsai_tools.pipelines.depth.curve import Curve, fit_curve, load_curve

MIN_CURVE_CONES = 20


def _avg_error_pct(curve: Curve, h: np.ndarray, cls: np.ndarray, true_z: np.ndarray) -> float:
    return float(np.nanmean(relative_errors([curve.depth(a, c) for a, c in zip(h, cls)],
                                            true_z)) * 100)


def curve_check(ds: Dataset, curve_path: Path, tol: Tolerances) -> Check:
    """Does the stored curve still fit this camera (within ``tol.curve_drift_pct`` points)?"""
    curve = load_curve(curve_path)
    pts = curve_points(usable_labels(ds))
    if len(pts) < MIN_CURVE_CONES:
        return Check('mono-curve', f'{len(pts)} cones',
                     f'>= {MIN_CURVE_CONES} upright, fully visible cones', 'cannot-tell')
    fresh, _ = fit_curve(pts['h'], pts['true_z'], pts['cls'], ds.rig.left)
    h, cls, z = pts['h'].to_numpy(), pts['cls'].to_numpy(), pts['true_z'].to_numpy()
    e_old, e_new = _avg_error_pct(curve, h, cls, z), _avg_error_pct(fresh, h, cls, z)
    drift = e_old - e_new
    return Check('mono-curve', f'stored {e_old:.2f} % vs fresh {e_new:.2f} % avg error; fresh z = '
                 f'{fresh.small.a:.4g} h^{fresh.small.b:.4g}', f'{tol.curve_drift_pct} points',
                 'pass' if drift <= tol.curve_drift_pct else 'fail',
                 {'stored_avg_error_pct': e_old, 'fresh_avg_error_pct': e_new,
                  'fresh_a': fresh.small.a, 'fresh_b': fresh.small.b})
