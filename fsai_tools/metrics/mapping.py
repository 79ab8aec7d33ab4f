"""Cone-map metrics (pure numpy/scipy).

One-to-one assignment of estimated landmarks to true cones (Hungarian) within a gate;
map RMSE over assigned pairs; missed true cones; duplicates (unassigned landmarks lying
within the gate of a true cone); colour accuracy; association precision and recall when
true cone ids are known.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from fsai_tools.geometry import BoolArray, FloatArray, IntArray

GATE_M = 1.0


def assign(est: FloatArray, true: FloatArray, gate: float = GATE_M) -> dict[int, int]:
    """landmark index -> true cone index, one to one, pairs farther than the gate dropped."""
    if not len(est) or not len(true):
        return {}
    d = np.linalg.norm(est[:, None, :] - true[None, :, :], axis=2)
    cost = np.where(d <= gate, d, 1e6)
    r, c = linear_sum_assignment(cost)
    return {int(i): int(j) for i, j in zip(r, c) if d[i, j] <= gate}


def map_scores(est: FloatArray, est_cls: list[str], true: FloatArray, true_cls: list[str],
               gate: float = GATE_M) -> dict[str, float]:
    """RMSE, missed, duplicates and colour accuracy of an estimated map."""
    est = np.asarray(est, float).reshape(-1, 2)
    true = np.asarray(true, float).reshape(-1, 2)
    a = assign(est, true, gate)
    if a:
        d = np.array([np.linalg.norm(est[i] - true[j]) for i, j in a.items()])
        rmse = float(np.sqrt(np.mean(d ** 2)))
        colour = float(np.mean([est_cls[i] == true_cls[j] for i, j in a.items()]))
    else:
        rmse, colour = float('nan'), float('nan')
    unassigned = [i for i in range(len(est)) if i not in a]
    dup = 0
    if unassigned and len(true):
        d = np.linalg.norm(est[unassigned][:, None, :] - true[None, :, :], axis=2)
        dup = int((d.min(axis=1) <= gate).sum())
    return {'map_rmse_m': rmse, 'n_landmarks': int(len(est)), 'n_matched': len(a),
            'n_missed': int(len(true) - len(a)), 'n_duplicates': dup,
            'n_spurious': int(len(unassigned) - dup), 'colour_accuracy': colour}


def association_scores(landmark: IntArray, created: BoolArray, true_id: IntArray,
                       lm_to_true: dict[int, int], true_index: dict[int, int]
                       ) -> dict[str, float]:
    """Per-observation association precision and recall.

    An observation associated to an existing landmark is a true positive when that
    landmark is assigned to the observation's true cone; recall is over observations of
    true cones that the map holds (a landmark assigned to that cone existed to match).
    """
    landmark, created, true_id = np.asarray(landmark), np.asarray(created), np.asarray(true_id)
    assoc = (landmark >= 0) & ~created
    tp = fp = fn = 0
    for lm, is_assoc, tid in zip(landmark, assoc, true_id):
        truth = true_index.get(int(tid), -1) if tid >= 0 else -1
        mapped = lm_to_true.get(int(lm), -2) if lm >= 0 else -2
        if is_assoc:
            if truth >= 0 and mapped == truth:
                tp += 1
            else:
                fp += 1
        elif truth >= 0 and truth in lm_to_true.values() and not (lm >= 0 and mapped == truth):
            fn += 1
    return {'assoc_precision': tp / (tp + fp) if tp + fp else float('nan'),
            'assoc_recall': tp / (tp + fn) if tp + fn else float('nan'),
            'assoc_tp': tp, 'assoc_fp': fp, 'assoc_fn': fn}
