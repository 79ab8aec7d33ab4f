"""Detection mAP by COCO's definition (as pycocotools) and by YOLOv5's (pure numpy).

Boxes are x1 y1 x2 y2 in pixels. ``gt`` and ``dt`` are lists of per-image dicts:
``{'boxes': (n, 4), 'cls': (n,), 'ignore': (n,) bool}`` for labels and
``{'boxes': (m, 4), 'cls': (m,), 'score': (m,), 'ignore_unmatched': (m,) bool}`` for
detections. ``ignore`` / ``ignore_unmatched`` implement subsets the way COCO treats area
ranges: labels outside the subset are ignored, detections matched to them are ignored,
unmatched detections outside it are ignored.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from fsai_tools.geometry import BoolArray, FloatArray, box_iou

IOU_THRS = np.linspace(0.5, 0.95, 10)
REC_THRS = np.linspace(0.0, 1.0, 101)
MAX_DETS = 100


def _coco_image(gt_b: FloatArray, gt_ig: BoolArray, dt_b: FloatArray, dt_s: FloatArray,
                dt_ig_un: BoolArray) -> tuple[FloatArray, BoolArray, BoolArray, int]:
    """pycocotools' evaluateImg for one image and category (no crowd)."""
    gorder = np.argsort(gt_ig, kind='stable')          # non-ignored labels first
    gt_b, gt_ig = gt_b[gorder], gt_ig[gorder]
    dorder = np.argsort(-dt_s, kind='stable')[:MAX_DETS]
    dt_b, dt_s, dt_ig_un = dt_b[dorder], dt_s[dorder], dt_ig_un[dorder]
    ious = box_iou(dt_b, gt_b)
    T, D, G = len(IOU_THRS), len(dt_b), len(gt_b)
    gtm = np.zeros((T, G), bool)
    dtm = np.zeros((T, D), bool)
    dt_ig = np.zeros((T, D), bool)
    for ti, t in enumerate(IOU_THRS):
        for di in range(D):
            best = min(t, 1 - 1e-10)
            m = -1
            for gi in range(G):
                if gtm[ti, gi]:
                    continue
                if m > -1 and not gt_ig[m] and gt_ig[gi]:
                    break
                if ious[di, gi] < best:
                    continue
                best = ious[di, gi]
                m = gi
            if m == -1:
                continue
            dt_ig[ti, di] = gt_ig[m]
            dtm[ti, di] = True
            gtm[ti, m] = True
    dt_ig = dt_ig | (~dtm & dt_ig_un[None, :])
    return dt_s, dtm, dt_ig, int((~gt_ig).sum())


def coco_map(gt: list[dict[str, Any]], dt: list[dict[str, Any]], classes: list[Any]
             ) -> dict[str, Any]:
    """COCO AP per class and mAP@0.5:0.95, mAP@0.5 (101 recall points, mean of samples)."""
    T, R = len(IOU_THRS), len(REC_THRS)
    precision = -np.ones((T, R, len(classes)))
    recall = -np.ones((T, len(classes)))
    for k, c in enumerate(classes):
        scores: list[FloatArray] = []
        dtms: list[BoolArray] = []
        dtigs: list[BoolArray] = []
        npig = 0
        for g, d in zip(gt, dt):
            gs, ds = g['cls'] == c, d['cls'] == c
            if not gs.any() and not ds.any():
                continue
            s_i, m_i, ig_i, n = _coco_image(g['boxes'][gs], g['ignore'][gs], d['boxes'][ds],
                                      d['score'][ds], d['ignore_unmatched'][ds])
            scores.append(s_i)
            dtms.append(m_i)
            dtigs.append(ig_i)
            npig += n
        if npig == 0:
            continue
        s = np.concatenate(scores) if scores else np.zeros(0)
        order = np.argsort(-s, kind='mergesort')
        m = np.concatenate(dtms, axis=1)[:, order] if dtms else np.zeros((T, 0), bool)
        ig = np.concatenate(dtigs, axis=1)[:, order] if dtigs else np.zeros((T, 0), bool)
        tps = np.cumsum(m & ~ig, axis=1, dtype=float)
        fps = np.cumsum(~m & ~ig, axis=1, dtype=float)
        for t in range(T):
            tp, fp = tps[t], fps[t]
            nd = len(tp)
            rc = tp / npig
            pr = tp / (fp + tp + np.spacing(1))
            recall[t, k] = rc[-1] if nd else 0.0
            pr = np.maximum.accumulate(pr[::-1])[::-1] if nd else pr
            q = np.zeros(R)
            idx = np.searchsorted(rc, REC_THRS, side='left')
            ok = idx < nd
            q[ok] = pr[idx[ok]]
            precision[t, :, k] = q
    def mean(x: FloatArray) -> float:
        v = x[x > -1]
        return float(v.mean()) if v.size else float('nan')
    per_class = {}
    for k, c in enumerate(classes):
        if precision[0, 0, k] > -1 or (precision[:, :, k] > -1).any():
            per_class[c] = {'ap50': mean(precision[0, :, k]), 'ap50_95': mean(precision[:, :, k]),
                            'recall50': float(recall[0, k])}
    return {'map50_95': mean(precision), 'map50': mean(precision[0]), 'per_class': per_class}


def _yolo_tp(gt_b: FloatArray, gt_c: npt.NDArray[Any], dt_b: FloatArray,
             dt_c: npt.NDArray[Any]) -> BoolArray:
    """YOLOv5's process_batch: greedy by IoU (not score), same class, per threshold."""
    tp = np.zeros((len(dt_b), len(IOU_THRS)), bool)
    if not len(gt_b) or not len(dt_b):
        return tp
    iou = box_iou(gt_b, dt_b)
    same = gt_c[:, None] == dt_c[None, :]
    for ti, t in enumerate(IOU_THRS):
        li, di = np.nonzero((iou >= t) & same)
        if not len(li):
            continue
        m = np.stack([li, di, iou[li, di]], axis=1)
        m = m[np.argsort(-m[:, 2], kind='stable')]
        m = m[np.unique(m[:, 1], return_index=True)[1]]
        m = m[np.unique(m[:, 0], return_index=True)[1]]
        tp[m[:, 1].astype(int), ti] = True
    return tp


def compute_ap_yolo(recall: FloatArray, precision: FloatArray) -> float:
    """YOLOv5's compute_ap: precision envelope, 101-point interpolation, trapezoid rule."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    x = np.linspace(0, 1, 101)
    return float(np.trapezoid(np.interp(x, mrec, mpre), x))


def yolo_map(gt: list[dict[str, Any]], dt: list[dict[str, Any]], classes: list[Any]
             ) -> dict[str, Any]:
    """YOLOv5's mAP@0.5 and mAP@0.5:0.95 (classes present in the labels)."""
    tps: list[BoolArray] = []
    conf: list[FloatArray] = []
    pcls: list[npt.NDArray[Any]] = []
    tcls: list[npt.NDArray[Any]] = []
    for g, d in zip(gt, dt):
        keep = ~g['ignore']
        tps.append(_yolo_tp(g['boxes'][keep], g['cls'][keep], d['boxes'], d['cls']))
        conf.append(d['score'])
        pcls.append(d['cls'])
        tcls.append(g['cls'][keep])
    tp = np.concatenate(tps) if tps else np.zeros((0, 10), bool)
    conf_a, pcls_a, tcls_a = (np.concatenate(x) if x else np.zeros(0) for x in (conf, pcls, tcls))
    order = np.argsort(-conf_a, kind='stable')
    tp, pcls_a = tp[order], pcls_a[order]
    per: dict[Any, dict[str, float]] = {}
    aps: list[FloatArray] = []
    for c in classes:
        n_l = int((tcls_a == c).sum())
        if n_l == 0:
            continue
        sel = pcls_a == c
        ap = np.zeros(len(IOU_THRS))
        p_best = r_best = 0.0
        if sel.any():
            tpc = np.cumsum(tp[sel], axis=0)
            fpc = np.cumsum(~tp[sel], axis=0)
            rec = tpc / (n_l + 1e-16)
            pre = tpc / (tpc + fpc)
            ap = np.array([compute_ap_yolo(rec[:, j], pre[:, j]) for j in range(len(IOU_THRS))])
            # precision and recall at the score with the best F1 (IoU 0.5), as YOLOv5 reports
            f1 = 2 * pre[:, 0] * rec[:, 0] / (pre[:, 0] + rec[:, 0] + 1e-16)
            k = int(np.argmax(f1))
            p_best, r_best = float(pre[k, 0]), float(rec[k, 0])
        aps.append(ap)
        per[c] = {'ap50': float(ap[0]), 'ap50_95': float(ap.mean()), 'precision': p_best,
                  'recall': r_best}
    ap_all = np.array(aps)
    return {'map50': float(ap_all[:, 0].mean()) if len(ap_all) else float('nan'),
            'map50_95': float(ap_all.mean()) if len(ap_all) else float('nan'), 'per_class': per}
