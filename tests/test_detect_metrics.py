"""Detection mAP against pycocotools' COCOeval on crafted cases, and eval-detect --pred."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from fsai_tools.cli import main
from fsai_tools.metrics.detection import coco_map, yolo_map

CLS = ['blue', 'yellow', 'orange']


def _case(rng: np.random.Generator, n_img: int):
    gt, dt = [], []
    for i in range(n_img):
        n = int(rng.integers(0, 6)) if i % 5 else 0          # some images without labels
        xy = rng.uniform(0, 500, (n, 2))
        wh = rng.uniform(10, 80, (n, 2))
        boxes = np.hstack([xy, xy + wh])
        cls = rng.choice(CLS, n)
        db, dc, ds = [], [], []
        for b, c in zip(boxes, cls):
            r = rng.random()
            if r < 0.15:
                continue                                       # a miss
            jit = rng.normal(0, 4 if r < 0.8 else 12, 4)       # good or poor localisation
            cc = c if rng.random() > 0.1 else rng.choice(CLS)  # class confusion
            nb = b + jit
            nb[2:] = np.maximum(nb[2:], nb[:2] + 2)            # keep boxes valid (x2 > x1)
            db.append(nb)
            dc.append(cc)
            ds.append(rng.uniform(0.3, 1.0))
            if rng.random() < 0.2:                             # a duplicate
                db.append(b + rng.normal(0, 3, 4))
                dc.append(cc)
                ds.append(rng.uniform(0.1, 0.6))
        for _ in range(int(rng.poisson(0.7))) if i % 7 else []:  # false positives
            p = rng.uniform(0, 500, 2)
            db.append(np.r_[p, p + rng.uniform(10, 60, 2)])
            dc.append(rng.choice(CLS))
            ds.append(rng.uniform(0.0, 0.7))
        if i % 6 == 3:
            db, dc, ds = [], [], []                            # an image without predictions
        gt.append({'boxes': boxes.reshape(-1, 4), 'cls': np.array(cls, object),
                   'ignore': np.zeros(n, bool)})
        dt.append({'boxes': np.array(db, float).reshape(-1, 4), 'cls': np.array(dc, object),
                   'score': np.array(ds, float), 'ignore_unmatched': np.zeros(len(db), bool)})
    return gt, dt


def _pycocotools(gt, dt) -> tuple[float, float]:
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images, anns, res = [], [], []
    for i, (g, d) in enumerate(zip(gt, dt)):
        images.append({'id': i, 'width': 600, 'height': 600})
        for b, c in zip(g['boxes'], g['cls']):
            w, h = b[2] - b[0], b[3] - b[1]
            anns.append({'id': len(anns) + 1, 'image_id': i, 'category_id': CLS.index(c) + 1,
                         'bbox': [float(b[0]), float(b[1]), float(w), float(h)],
                         'area': float(w * h), 'iscrowd': 0})
        for b, c, s in zip(d['boxes'], d['cls'], d['score']):
            res.append({'image_id': i, 'category_id': CLS.index(c) + 1, 'score': float(s),
                        'bbox': [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]})
    coco = COCO()
    coco.dataset = {'images': images, 'annotations': anns,
                    'categories': [{'id': k + 1, 'name': c} for k, c in enumerate(CLS)]}
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
        ev = COCOeval(coco, coco.loadRes(res), 'bbox')
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return float(ev.stats[0]), float(ev.stats[1])


@pytest.mark.parametrize('seed', range(6))
def test_coco_map_equals_pycocotools(seed: int) -> None:
    gt, dt = _case(np.random.default_rng(seed), 30)
    ours = coco_map(gt, dt, CLS)
    ref = _pycocotools(gt, dt)
    assert ours['map50_95'] == pytest.approx(ref[0], abs=1e-4)
    assert ours['map50'] == pytest.approx(ref[1], abs=1e-4)


def test_yolov5_definition_on_a_perfect_and_an_empty_case() -> None:
    gt, _ = _case(np.random.default_rng(1), 10)
    perfect = [{'boxes': g['boxes'], 'cls': g['cls'], 'score': np.ones(len(g['cls'])),
                'ignore_unmatched': np.zeros(len(g['cls']), bool)} for g in gt]
    y = yolo_map(gt, perfect, CLS)
    # YOLOv5's trapezoid over the 101-point envelope gives a perfect detector 0.995
    assert y['map50'] == pytest.approx(0.995, abs=1e-9)
    assert coco_map(gt, perfect, CLS)['map50'] == pytest.approx(1.0)
    none = [{'boxes': np.zeros((0, 4)), 'cls': np.zeros(0, object), 'score': np.zeros(0),
             'ignore_unmatched': np.zeros(0, bool)} for _ in gt]
    assert yolo_map(gt, none, CLS)['map50'] == 0.0
    assert coco_map(gt, none, CLS)['map50'] == 0.0


def test_eval_detect_on_yolo_prediction_files(sim_dataset: Path, tmp_path: Path) -> None:
    from fsai_tools.cones import CLASS_ID
    from fsai_tools.datasets.dataset import Dataset

    ds = Dataset(sim_dataset)
    lab = ds.labels[ds.labels['x1'].notna()]
    rng = np.random.default_rng(0)
    pred = tmp_path / 'pred'
    pred.mkdir()
    for f, g in lab.groupby('frame'):
        lines = []
        for r in g.itertuples():
            if rng.random() < 0.1:
                continue
            x1, y1, x2, y2 = np.array([r.x1, r.y1, r.x2, r.y2]) + rng.normal(0, 0.7, 4)
            lines.append(f'{CLASS_ID[r.cls]} {(x1 + x2) / 2560} {(y1 + y2) / 1440} '
                         f'{(x2 - x1) / 1280} {(y2 - y1) / 720} {rng.uniform(0.5, 1):.3f}')
        (pred / f'{f:06d}.txt').write_text('\n'.join(lines))
    assert main(['eval-detect', str(sim_dataset), '--pred', str(pred), '--out',
                 str(tmp_path / 'run')]) == 0
    res = json.loads((tmp_path / 'run' / 'metrics.json').read_text())
    assert 0.7 < res['coco']['map50'] <= 0.95 and res['coco']['map50_95'] < res['coco']['map50']
    assert {'good', 'bad', '0-5 m', '20+ m'} <= set(res['subsets'])
    assert (tmp_path / 'run' / 'pr_curve.png').is_file()
    (pred / '999999.txt').write_text('0 0.5 0.5 0.1 0.1 0.9\n')
    assert main(['eval-detect', str(sim_dataset), '--pred', str(pred)]) == 1
    assert main(['eval-detect', str(sim_dataset), '--pred', str(pred), '--weights', 'x']) == 2
