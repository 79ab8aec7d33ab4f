"""YOLOv5's training loss: CIoU box loss, objectness with IoU targets and per-level balance,
class BCE; targets assigned to anchors with ratio < anchor_t and to neighbouring cells."""

from __future__ import annotations

import math

import torch
from torch import nn

from fsai_tools.pipelines.detection.yolo import YOLOv5

#: Targets' image, anchor, grid row and grid column indices at one level.
_Index = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


def bbox_ciou(b1: torch.Tensor, b2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU of (n, 4) boxes in cx, cy, w, h."""
    b1x1, b1x2 = b1[:, 0] - b1[:, 2] / 2, b1[:, 0] + b1[:, 2] / 2
    b1y1, b1y2 = b1[:, 1] - b1[:, 3] / 2, b1[:, 1] + b1[:, 3] / 2
    b2x1, b2x2 = b2[:, 0] - b2[:, 2] / 2, b2[:, 0] + b2[:, 2] / 2
    b2y1, b2y2 = b2[:, 1] - b2[:, 3] / 2, b2[:, 1] + b2[:, 3] / 2
    inter = ((torch.min(b1x2, b2x2) - torch.max(b1x1, b2x1)).clamp(0)
             * (torch.min(b1y2, b2y2) - torch.max(b1y1, b2y1)).clamp(0))
    w1, h1, w2, h2 = b1[:, 2], b1[:, 3] + eps, b2[:, 2], b2[:, 3] + eps
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    cw = torch.max(b1x2, b2x2) - torch.min(b1x1, b2x1)
    ch = torch.max(b1y2, b2y2) - torch.min(b1y1, b2y1)
    c2 = cw ** 2 + ch ** 2 + eps
    rho2 = ((b2[:, 0] - b1[:, 0]) ** 2 + (b2[:, 1] - b1[:, 1]) ** 2)
    v = (4 / math.pi ** 2) * (torch.atan(w2 / h2) - torch.atan(w1 / h1)) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


class YoloLoss:
    """Loss of a batch: targets (n, 6) = image index, class, cx, cy, w, h (normalized)."""

    def __init__(self, model: YOLOv5, imgsz: int, box: float = 0.05, obj: float = 1.0,
                 cls: float = 0.5, anchor_t: float = 4.0) -> None:
        det = model.head
        self.na, self.nc, self.nl = det.na, det.nc, det.nl
        self.anchors = det.anchors        # (nl, na, 2) in grid units
        self.balance = [4.0, 1.0, 0.4]
        self.box = box * 3 / self.nl
        self.obj = obj * (imgsz / 640) ** 2 * 3 / self.nl
        self.cls = cls * self.nc / 80 * 3 / self.nl
        self.anchor_t = anchor_t
        self.bce = nn.BCEWithLogitsLoss()

    def __call__(self, preds: list[torch.Tensor], targets: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        dev = targets.device
        lcls, lbox, lobj = (torch.zeros(1, device=dev) for _ in range(3))
        tcls, tbox, indices, anch = self._build(preds, targets)
        for i, pi in enumerate(preds):
            b, a, gj, gi = indices[i]
            tobj = torch.zeros(pi.shape[:4], dtype=pi.dtype, device=dev)
            if b.shape[0]:
                ps = pi[b, a, gj, gi]
                pxy = ps[:, :2].sigmoid() * 2 - 0.5
                pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * anch[i]
                iou = bbox_ciou(torch.cat((pxy, pwh), 1), tbox[i])
                lbox += (1.0 - iou).mean()
                tobj[b, a, gj, gi] = iou.detach().clamp(0).to(tobj.dtype)
                if self.nc > 1:
                    t = torch.zeros_like(ps[:, 5:])
                    t[range(b.shape[0]), tcls[i]] = 1.0
                    lcls += self.bce(ps[:, 5:], t)
            lobj += self.bce(pi[..., 4], tobj) * self.balance[i]
        bs = preds[0].shape[0]
        loss = lbox * self.box + lobj * self.obj + lcls * self.cls
        return loss * bs, torch.cat((lbox, lobj, lcls)).detach()

    def _build(self, preds: list[torch.Tensor], targets: torch.Tensor
               ) -> tuple[list[torch.Tensor], list[torch.Tensor], list[_Index], list[torch.Tensor]]:
        """Per level: target classes, boxes, (image, anchor, gj, gi) indices and anchors."""
        na, nt = self.na, targets.shape[0]
        tcls: list[torch.Tensor] = []
        tbox: list[torch.Tensor] = []
        indices: list[_Index] = []
        anch: list[torch.Tensor] = []
        gain = torch.ones(7, device=targets.device)
        ai = torch.arange(na, device=targets.device).float().view(na, 1).repeat(1, nt)
        t_all = torch.cat((targets.repeat(na, 1, 1), ai[..., None]), 2)   # (na, nt, 7)
        g = 0.5
        off = torch.tensor([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]],
                           device=targets.device).float() * g
        offsets: torch.Tensor | float
        for i in range(self.nl):
            anchors, shape = self.anchors[i], preds[i].shape
            gain[2:6] = torch.tensor(shape)[[3, 2, 3, 2]]
            t = t_all * gain
            if nt:
                r = t[..., 4:6] / anchors[:, None]
                j = torch.max(r, 1 / r).max(2)[0] < self.anchor_t
                t = t[j]
                gxy = t[:, 2:4]
                gxi = gain[[2, 3]] - gxy
                j, k = ((gxy % 1 < g) & (gxy > 1)).T       # left, top neighbour cells
                lft, m = ((gxi % 1 < g) & (gxi > 1)).T      # right, bottom neighbour cells
                j = torch.stack((torch.ones_like(j), j, k, lft, m))
                t = t.repeat((5, 1, 1))[j]
                offsets = (torch.zeros_like(gxy)[None] + off[:, None])[j]
            else:
                t = t_all[0]
                offsets = 0
            bc, gxy, gwh, a = t[:, :2], t[:, 2:4], t[:, 4:6], t[:, 6:7]
            a, (b, c) = a.long().view(-1), bc.long().T
            gij = (gxy - offsets).long()
            gi = gij[:, 0].clamp_(0, shape[3] - 1)
            gj = gij[:, 1].clamp_(0, shape[2] - 1)
            indices.append((b, a, gj, gi))
            tbox.append(torch.cat((gxy - torch.stack((gi, gj), 1), gwh), 1))
            anch.append(anchors[a])
            tcls.append(c)
        return tcls, tbox, indices, anch
