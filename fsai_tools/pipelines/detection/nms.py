"""Non-maximum suppression that scales to tens of thousands of candidates.

YOLOv5's recipe (``utils/general.py::non_max_suppression``): drop candidates under the score
threshold, keep at most ``max_nms`` (30 000) by score, run class-aware NMS by offsetting each
class's boxes by ``class * max_wh`` so boxes of different classes never overlap, and keep at most
``max_det`` (300) detections. Here the greedy suppression is exact (the same boxes as plain greedy
NMS over the score order) but never builds the n x n IoU matrix: candidates are visited in blocks
of ``block`` in score order; each block is first tested against the boxes kept so far (a
kept x block IoU matrix, at most ``max_det`` x ``block``), then the survivors of the block are
resolved greedily, one kept box at a time. Every loop iteration keeps a box, so the loop runs at
most ``max_det`` times whatever the candidate count, and the work stops once ``max_det`` boxes are
kept.
"""

from __future__ import annotations

import torch

MAX_WH = 7680.0      # class offset (upstream's max_wh): larger than any image side
MAX_NMS = 30_000     # candidates kept by score before NMS (upstream's max_nms)
MAX_DET = 300        # detections kept after NMS (upstream val.py's max_det)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU matrix (len(a), len(b)) of x1 y1 x2 y2 boxes."""
    area_a = (a[:, 2] - a[:, 0]).clamp(min=0) * (a[:, 3] - a[:, 1]).clamp(min=0)
    area_b = (b[:, 2] - b[:, 0]).clamp(min=0) * (b[:, 3] - b[:, 1]).clamp(min=0)
    lt = torch.max(a[:, None, :2], b[None, :, :2])
    rb = torch.min(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(2)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)


def greedy_nms(boxes: torch.Tensor, scores: torch.Tensor, iou: float,
               max_det: int = MAX_DET, block: int = 1024) -> torch.Tensor:
    """Indices kept by greedy NMS (a box is dropped when its IoU with a better kept box exceeds
    ``iou``), best first, at most ``max_det``; ties in score keep their input order."""
    n = len(boxes)
    if n == 0 or max_det <= 0:
        return torch.zeros(0, dtype=torch.long)
    order = torch.sort(scores, descending=True, stable=True).indices
    b = boxes[order].float()
    kept: list[int] = []
    kept_boxes = b[:0]
    for start in range(0, n, block):
        blk = b[start:start + block]
        alive = torch.ones(len(blk), dtype=torch.bool)
        if len(kept_boxes):
            alive &= ~(box_iou(kept_boxes, blk) > iou).any(0)
        new: list[int] = []
        while len(kept) + len(new) < max_det and bool(alive.any()):
            j = int(torch.argmax(alive.to(torch.uint8)))      # first alive box: the best left
            new.append(j)
            alive &= box_iou(blk[j:j + 1], blk)[0] <= iou
            alive[j] = False
        if new:
            idx = torch.tensor(new, dtype=torch.long)
            kept += (idx + start).tolist()
            kept_boxes = torch.cat((kept_boxes, blk[idx]))
        if len(kept) >= max_det:
            break
    return order[torch.tensor(kept, dtype=torch.long)]


def batched_nms(boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, iou: float,
                max_det: int = MAX_DET, block: int = 1024) -> torch.Tensor:
    """Class-aware greedy NMS: boxes of different classes never suppress each other."""
    offset = classes.to(boxes.dtype)[:, None] * MAX_WH
    return greedy_nms(boxes + offset, scores, iou, max_det, block)


def postprocess(pred: torch.Tensor, conf: float = 0.25, iou: float = 0.45,
                max_det: int = MAX_DET, max_nms: int = MAX_NMS,
                shape: tuple[int, int] | None = None) -> list[torch.Tensor]:
    """Per image (n, 6): x1 y1 x2 y2 score class after the score pre-filter, the ``max_nms``
    cap, clipping to ``shape`` (h, w; default none) and class-aware NMS, at most ``max_det``.

    ``pred`` is the decoded output (b, n, 5 + nc): cx cy w h, objectness, class probabilities;
    score = objectness x class probability, the best class per box (YOLOv5's single-label mode).
    """
    out = []
    for p in pred:
        p = p[p[:, 4] > conf].float()
        if not len(p):
            out.append(torch.zeros((0, 6)))
            continue
        s, c = (p[:, 5:] * p[:, 4:5]).max(1)
        keep = s > conf
        p, s, c = p[keep], s[keep], c[keep]
        if len(s) > max_nms:
            top = torch.topk(s, max_nms, sorted=False).indices
            p, s, c = p[top], s[top], c[top]
        b = torch.cat((p[:, :2] - p[:, 2:4] / 2, p[:, :2] + p[:, 2:4] / 2), 1)
        if shape is not None:
            b[:, [0, 2]] = b[:, [0, 2]].clamp(0, shape[1])
            b[:, [1, 3]] = b[:, [1, 3]].clamp(0, shape[0])
        k = batched_nms(b, s, c, iou, max_det)
        out.append(torch.cat((b[k], s[k, None], c[k, None].float()), 1))
    return out
