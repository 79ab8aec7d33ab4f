"""``fsai compare RUN_A RUN_B``: what got better or worse, and whether it is outside the noise.

For eval-depth runs, per tier: the average relative error and the share of all cones under
10 % error, the change B - A with a bootstrap 95 % interval (paired over the cones both runs
evaluated when they share cones, else independent). A change whose interval excludes zero is
flagged. eval-slam runs are compared on slam.json's fields.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import DatasetError, read_json, read_table
from fsai_tools.evals.common import EvalError
from fsai_tools.pipelines.depth.registry import TIER_NAMES

N_BOOT = 2000


def _boot_diff(a: np.ndarray, b: np.ndarray, paired: bool, stat, seed: int = 0) -> list[float]:
    rng = np.random.default_rng(seed)
    if paired:
        idx = rng.integers(0, len(a), (N_BOOT, len(a)))
        d = stat(b[idx], axis=1) - stat(a[idx], axis=1)
    else:
        ia = rng.integers(0, len(a), (N_BOOT, len(a)))
        ib = rng.integers(0, len(b), (N_BOOT, len(b)))
        d = stat(b[ib], axis=1) - stat(a[ia], axis=1)
    return [float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))]


def _nanmean(x: np.ndarray, axis: int) -> np.ndarray:
    return np.nanmean(x, axis=axis)


def _share_lt10(x: np.ndarray, axis: int) -> np.ndarray:
    return 100.0 * np.mean(np.where(np.isfinite(x), x < 0.10, False), axis=axis)


_RERUN = 'run that evaluation again'
EST_KINDS = {'tier': 'O', 'frame': 'i', 'label': 'i', 'rel_error': 'f'}


def _rows(path: Path, keys: tuple[str, ...]) -> list[dict]:
    """A run's JSON table: a list of objects with these keys, or a one-line error."""
    try:
        rows = read_json(path, _RERUN)
    except DatasetError as err:
        raise EvalError(str(err)) from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) and all(k in r for k in keys)
                                             for r in rows):
        raise EvalError(f'{path}: not a list of rows with {", ".join(keys)}; {_RERUN}')
    return rows


def _load_depth(run: Path) -> tuple[list[dict], pd.DataFrame]:
    rows = _rows(run / 'table1.json', ('tier', 'avg_error_pct'))
    try:
        est = read_table(run / 'estimates.parquet', EST_KINDS, _RERUN)
    except DatasetError as err:
        raise EvalError(str(err)) from None
    return rows, est


def _registry_order(tier: str) -> int:
    """Table 1's order (the registry's); tiers it does not know come last."""
    return TIER_NAMES.index(tier) if tier in TIER_NAMES else len(TIER_NAMES)


def compare_depth(run_a: Path, run_b: Path) -> dict[str, Any]:
    """Tier by tier changes between two eval-depth runs."""
    rows_a, est_a = _load_depth(run_a)
    rows_b, est_b = _load_depth(run_b)
    ta, tb = {r['tier']: r for r in rows_a}, {r['tier']: r for r in rows_b}
    out = []
    lines = [f'A = {run_a}', f'B = {run_b}', '',
             f'{"tier":22s} {"avg err A":>9s} {"avg err B":>9s} {"change":>8s} {"95 % interval":>18s}'
             f' {"<10% all A":>10s} {"B":>6s} {"change":>7s}  verdict']
    for tier in sorted((t for t in ta if t in tb), key=_registry_order):
        ea = est_a[(est_a['tier'] == tier) & (est_a['label'] >= 0)].groupby(
            ['frame', 'label'])['rel_error'].first()
        eb = est_b[(est_b['tier'] == tier) & (est_b['label'] >= 0)].groupby(
            ['frame', 'label'])['rel_error'].first()
        common = ea.index.intersection(eb.index)
        paired = len(common) >= 0.9 * max(len(ea), len(eb)) and len(common) > 1
        d_err = tb[tier]['avg_error_pct'] - ta[tier]['avg_error_pct']
        if paired:
            a, b = ea.loc[common].to_numpy(float), eb.loc[common].to_numpy(float)
            both = np.isfinite(a) & np.isfinite(b)
            ci_err = _boot_diff(a[both], b[both], True, np.mean) if both.sum() > 1 else [np.nan] * 2
            ci_cov = _boot_diff(a, b, True, _share_lt10)
            if both.sum():  # the change on the cones both runs estimated, as the interval is
                d_err = 100 * float(b[both].mean() - a[both].mean())
        else:
            a, b = ea.to_numpy(float), eb.to_numpy(float)
            fa, fb = a[np.isfinite(a)], b[np.isfinite(b)]
            ci_err = _boot_diff(fa, fb, False, np.mean) if len(fa) > 1 and len(fb) > 1 else [np.nan] * 2
            ci_cov = _boot_diff(a, b, False, _share_lt10) if len(a) > 1 and len(b) > 1 else [np.nan] * 2
        ci_err = [100 * v for v in ci_err]
        d_cov = tb[tier]['pct_lt10_all'] - ta[tier]['pct_lt10_all']
        sig_err = bool(np.isfinite(ci_err).all() and (ci_err[0] > 0 or ci_err[1] < 0))
        sig_cov = bool(np.isfinite(ci_cov).all() and (ci_cov[0] > 0 or ci_cov[1] < 0))
        if sig_err and d_err < 0 or sig_cov and d_cov > 0 and not (sig_err and d_err > 0):
            verdict = 'better'
        elif sig_err and d_err > 0 or sig_cov and d_cov < 0:
            verdict = 'worse'
        else:
            verdict = 'within noise'
        rec = {'tier': tier, 'paired': paired, 'avg_error_pct_a': ta[tier]['avg_error_pct'],
               'avg_error_pct_b': tb[tier]['avg_error_pct'], 'avg_error_pct_change': d_err,
               'avg_error_pct_change_ci95': ci_err, 'avg_error_significant': sig_err,
               'pct_lt10_all_a': ta[tier]['pct_lt10_all'], 'pct_lt10_all_b': tb[tier]['pct_lt10_all'],
               'pct_lt10_all_change': d_cov, 'pct_lt10_all_change_ci95': ci_cov,
               'pct_lt10_all_significant': sig_cov, 'verdict': verdict}
        out.append(rec)
        lines.append(f'{tier:22s} {ta[tier]["avg_error_pct"]:9.2f} {tb[tier]["avg_error_pct"]:9.2f} '
                     f'{d_err:+8.2f} [{ci_err[0]:+7.2f}, {ci_err[1]:+7.2f}] '
                     f'{ta[tier]["pct_lt10_all"]:10.1f} {tb[tier]["pct_lt10_all"]:6.1f} '
                     f'{d_cov:+7.1f}  {verdict}')
    only = sorted(set(ta) ^ set(tb))
    if only:
        lines.append(f'in one run only: {", ".join(only)}')
    return {'kind': 'depth', 'a': str(run_a), 'b': str(run_b), 'rows': out, 'lines': lines}


def compare_slam(run_a: Path, run_b: Path) -> dict[str, Any]:
    """Variant by variant changes between two eval-slam runs (no per-step bootstrap)."""
    fields = ('ate_rmse_m', 'rpe_rmse_m', 'map_rmse_m', 'assoc_precision', 'assoc_recall')
    ra = {r['variant']: r for r in _rows(run_a / 'slam.json', ('variant', *fields))}
    rb = {r['variant']: r for r in _rows(run_b / 'slam.json', ('variant', *fields))}
    lines = [f'A = {run_a}', f'B = {run_b}', '']
    rows = []
    for v in [v for v in ra if v in rb]:
        rec = {'variant': v}
        parts = []
        for f in fields:
            a, b = ra[v].get(f), rb[v].get(f)
            if a is None or b is None:
                continue
            rec[f'{f}_a'], rec[f'{f}_b'], rec[f'{f}_change'] = a, b, b - a
            parts.append(f'{f} {a:.3f} -> {b:.3f}')
        rows.append(rec)
        lines.append(f'{v:12s} ' + ', '.join(parts))
    return {'kind': 'slam', 'a': str(run_a), 'b': str(run_b), 'rows': rows, 'lines': lines}


def compare_runs(run_a: Path, run_b: Path) -> dict[str, Any]:
    """Compare two runs of the same kind."""
    run_a, run_b = Path(run_a), Path(run_b)
    for r in (run_a, run_b):
        if not r.is_dir():
            raise EvalError(f'{r}: no such run folder')
    kinds = []
    for r in (run_a, run_b):
        kinds.append('depth' if (r / 'table1.json').is_file() else
                     'slam' if (r / 'slam.json').is_file() else None)
    if None in kinds:
        bad = (run_a, run_b)[kinds.index(None)]
        raise EvalError(f'{bad}: neither table1.json (eval-depth) nor slam.json (eval-slam)')
    if kinds[0] != kinds[1]:
        raise EvalError(f'{run_a} is an eval-{kinds[0]} run and {run_b} an eval-{kinds[1]} run')
    return compare_depth(run_a, run_b) if kinds[0] == 'depth' else compare_slam(run_a, run_b)
