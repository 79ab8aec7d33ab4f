"""Keypoint error (pure): per-keypoint L2 distance, as MIT reports it, in the network's 80x80
input pixels and in image pixels."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fsai_tools.geometry import FloatArray


def l2_errors(pred: FloatArray, true: FloatArray) -> FloatArray:
    """(n, k, 2) predicted and true points -> (n, k) Euclidean distances."""
    dist: FloatArray = np.linalg.norm(np.asarray(pred, float) - np.asarray(true, float), axis=-1)
    return dist


def layout_errors(reference: FloatArray, true: FloatArray) -> FloatArray:
    """(n, k) errors of always predicting the mean layout of the reference points."""
    true = np.asarray(true, float)
    return l2_errors(np.broadcast_to(np.asarray(reference, float).mean(0), true.shape), true)


def summarize_errors(err: FloatArray, names: Sequence[str]) -> dict[str, Any]:
    """Per-keypoint mean and std (keyed by ``names``, one per column), the mean over all
    points and MIT's total (sum of the means)."""
    err = np.asarray(err, float).reshape(-1, len(names))
    if not len(err):
        nan = float('nan')
        return {'n': 0, 'mean': nan, 'total': nan,
                'per_keypoint': {k: {'mean': nan, 'std': nan} for k in names}}
    means = err.mean(0)
    return {'n': int(len(err)), 'mean': float(err.mean()), 'total': float(means.sum()),
            'per_keypoint': {k: {'mean': float(m), 'std': float(s)}
                             for k, m, s in zip(names, means, err.std(0))}}
