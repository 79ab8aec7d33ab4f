"""Matching detections to labelled cones (pure)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from fsai_tools.geometry import FloatArray, IntArray, box_iou

MATCH_IOU = 0.5


def greedy_match(det_boxes: FloatArray, det_scores: FloatArray, gt_boxes: FloatArray,
                 iou_thr: float = MATCH_IOU) -> IntArray:
    """For each detection (highest score first) the best free label with IoU >= thr, or -1."""
    out: IntArray = np.full(len(det_boxes), -1)
    if not len(det_boxes) or not len(gt_boxes):
        return out
    iou = box_iou(det_boxes, gt_boxes)
    taken = np.zeros(len(gt_boxes), bool)
    for i in np.argsort(-np.asarray(det_scores), kind='stable'):
        cand = np.where(taken, -1.0, iou[i])
        j = int(np.argmax(cand))
        if cand[j] >= iou_thr:
            out[i] = j
            taken[j] = True
    return out


def match_detections(det: pd.DataFrame, lab: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, int]]:
    """Detections with ``label_match`` (label id or -1) and the counts of the matching."""
    parts = []
    for f, d in det.groupby('frame'):
        g = lab[lab['frame'] == f]
        m = greedy_match(d[['x1', 'y1', 'x2', 'y2']].to_numpy(float), d['score'].to_numpy(float),
                         g[['x1', 'y1', 'x2', 'y2']].to_numpy(float))
        d = d.copy()
        d['label_match'] = np.where(m >= 0, g['label'].to_numpy()[np.maximum(m, 0)], -1)
        parts.append(d)
    out = pd.concat(parts, ignore_index=True) if parts else det.assign(label_match=[])
    out['box_id'] = out['det_id'].astype(int)
    tp = int((out['label_match'] >= 0).sum())
    counts = {'detections': len(out), 'matched': tp, 'false_detections': len(out) - tp,
              'missed_cones': int(len(lab) - tp)}
    return out, counts
