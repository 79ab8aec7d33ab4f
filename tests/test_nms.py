"""NMS that scales: the blockwise greedy suppression keeps exactly what plain greedy NMS keeps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fsai_tools.pipelines.detection.nms import MAX_WH, batched_nms, box_iou, greedy_nms, postprocess


def plain_greedy(boxes: np.ndarray, scores: np.ndarray, iou: float) -> list[int]:
    """The textbook loop: visit by score, keep a box unless a kept one overlaps it > iou."""
    order = np.argsort(-scores, kind='stable')
    kept: list[int] = []
    for i in order:
        b = boxes[i]
        ok = True
        for k in kept:
            c = boxes[k]
            iw = max(0.0, min(b[2], c[2]) - max(b[0], c[0]))
            ih = max(0.0, min(b[3], c[3]) - max(b[1], c[1]))
            inter = iw * ih
            union = (b[2] - b[0]) * (b[3] - b[1]) + (c[2] - c[0]) * (c[3] - c[1]) - inter
            if inter / (union + 1e-9) > iou:
                ok = False
                break
        if ok:
            kept.append(int(i))
    return kept


def random_boxes(rng: np.random.Generator, n: int, clustered: bool) -> np.ndarray:
    """Boxes in a 1280x736 frame; clustered ones pile up around a few cones, as YOLO's do."""
    if clustered:
        centres = rng.uniform([0, 0], [1280, 736], (max(n // 40, 1), 2))
        c = centres[rng.integers(len(centres), size=n)] + rng.normal(0, 6, (n, 2))
    else:
        c = rng.uniform([0, 0], [1280, 736], (n, 2))
    wh = rng.uniform(4, 80, (n, 2))
    return np.column_stack([c - wh / 2, c + wh / 2]).astype(np.float32)


@pytest.mark.parametrize('seed,n,clustered,iou,block', [
    (0, 300, True, 0.45, 1024), (1, 1200, True, 0.6, 64), (2, 1500, False, 0.3, 100),
    (3, 700, True, 0.7, 7), (4, 5, False, 0.5, 2)])
def test_blockwise_nms_equals_plain_greedy(seed: int, n: int, clustered: bool, iou: float,
                                           block: int) -> None:
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, n, clustered)
    scores = rng.uniform(0, 1, n).astype(np.float32)
    scores[: n // 10] = scores[n // 10: 2 * (n // 10)]          # ties keep input order
    ref = plain_greedy(boxes, scores, iou)
    got = greedy_nms(torch.from_numpy(boxes), torch.from_numpy(scores), iou,
                     max_det=10 ** 6, block=block).tolist()
    assert got == ref
    # with a cap the first max_det of the same sequence
    capped = greedy_nms(torch.from_numpy(boxes), torch.from_numpy(scores), iou, max_det=17,
                        block=block).tolist()
    assert capped == ref[:17]


def test_class_offset_keeps_overlapping_boxes_of_other_classes() -> None:
    rng = np.random.default_rng(5)
    boxes = random_boxes(rng, 600, True)
    scores = rng.uniform(0, 1, 600).astype(np.float32)
    cls = rng.integers(0, 3, 600)
    got = set(batched_nms(torch.from_numpy(boxes), torch.from_numpy(scores),
                          torch.from_numpy(cls), 0.5, max_det=10 ** 6).tolist())
    ref = set()
    for c in range(3):
        idx = np.flatnonzero(cls == c)
        ref |= {int(idx[i]) for i in plain_greedy(boxes[idx], scores[idx], 0.5)}
    assert got == ref
    assert MAX_WH > 1280 * 4


def test_iou_matrix_against_hand_values() -> None:
    a = torch.tensor([[0, 0, 10, 10.0]])
    b = torch.tensor([[5, 0, 15, 10.0], [20, 20, 30, 30.0], [0, 0, 10, 10.0]])
    assert torch.allclose(box_iou(a, b), torch.tensor([[50 / 150, 0.0, 1.0]]), atol=1e-6)


def test_postprocess_prefilters_caps_clips_and_limits() -> None:
    rng = np.random.default_rng(6)
    n, nc = 5000, 5
    p = np.zeros((1, n, 5 + nc), np.float32)
    p[0, :, :2] = rng.uniform([-20, -20], [660, 380], (n, 2))      # some boxes off the image
    p[0, :, 2:4] = rng.uniform(4, 60, (n, 2))
    p[0, :, 4] = rng.uniform(0, 1, n)
    p[0, :, 5:] = rng.dirichlet(np.ones(nc), n)
    pred = torch.from_numpy(p)
    out = postprocess(pred, conf=0.05, iou=0.5, max_det=100, shape=(360, 640))[0]
    assert len(out) == 100
    assert float(out[:, [0, 2]].min()) >= 0 and float(out[:, [0, 2]].max()) <= 640
    assert float(out[:, [1, 3]].min()) >= 0 and float(out[:, [1, 3]].max()) <= 360
    assert (out[:, 4] > 0.05).all() and (out[:, 4][:-1] >= out[:, 4][1:]).all()
    # a candidate cap keeps the best by score: same result when the cap is above the count
    same = postprocess(pred, 0.05, 0.5, 100, max_nms=n, shape=(360, 640))[0]
    assert torch.equal(out, same)
    few = postprocess(pred, 0.05, 0.5, 100, max_nms=50, shape=(360, 640))[0]
    assert len(few) <= 50
    s = (pred[0, :, 5:] * pred[0, :, 4:5]).max(1).values
    assert float(few[:, 4].min()) >= float(torch.topk(s, 50).values.min()) - 1e-6
    assert len(postprocess(pred, conf=0.999)[0]) == 0
