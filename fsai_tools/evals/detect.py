"""``fsai eval-detect``: detection mAP on a dataset, overall, per class, by distance and for
good against bad cones, by COCO's and by YOLOv5's definition."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.cones import CLASSES
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.common import EvalError
from fsai_tools.metrics.depth import BINS
from fsai_tools.metrics.detection import coco_map, yolo_map
from fsai_tools.outputs import atomic_output


def read_yolo_predictions(pred_dir: Path, ds: Dataset, width: int | None = None,
                          height: int | None = None) -> pd.DataFrame:
    """``<frame>.txt`` files of ``class cx cy w h conf`` (normalized, fsai export yolo ids),
    scaled by width x height, or by each frame's own image size when not given."""
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise EvalError(f'{pred_dir}: no such prediction folder')
    frames = set(int(f) for f in ds.frames['frame'])
    rows = []
    files = sorted(pred_dir.glob('*.txt'))
    if not files:
        raise EvalError(f'{pred_dir}: no prediction files (<frame>.txt, YOLO format)')
    for txt in files:
        if not txt.stem.isdigit() or int(txt.stem) not in frames:
            raise EvalError(f'{txt}: the dataset has no frame {txt.stem!r} (files are named by '
                            'frame number, as fsai export yolo names the images)')
        try:
            text = txt.read_text()
        except UnicodeDecodeError:
            raise EvalError(f'{txt}: not a text file; prediction files are YOLO text '
                            '(class cx cy w h conf per line)') from None
        lines = [ln for ln in text.splitlines() if ln.split()]
        if not lines:
            continue
        if width is not None and height is not None:
            w, h = width, height
        else:
            img = ds.load_image(int(txt.stem))
            h, w = img.shape[:2]
        for n, line in enumerate(lines, 1):
            p = line.split()
            try:
                if len(p) != 6:
                    raise ValueError
                c, cx, cy, bw, bh, sc = int(p[0]), *map(float, p[1:])
            except ValueError:
                raise EvalError(f'{txt}:{n}: expected "class cx cy w h conf" (numbers), got '
                                f'{line[:80]!r}') from None
            if not np.isfinite([cx, cy, bw, bh, sc]).all() or bw < 0 or bh < 0:
                raise EvalError(f'{txt}:{n}: box or score not finite or negative in {line[:80]!r}')
            if not 0 <= c < len(CLASSES):
                raise EvalError(f'{txt}:{n}: class id {c} outside 0..{len(CLASSES) - 1}')
            rows.append({'frame': int(txt.stem), 'cls': CLASSES[c], 'score': sc,
                         'x1': (cx - bw / 2) * w, 'y1': (cy - bh / 2) * h,
                         'x2': (cx + bw / 2) * w, 'y2': (cy + bh / 2) * h})
    return pd.DataFrame(rows, columns=['frame', 'cls', 'score', 'x1', 'y1', 'x2', 'y2'])


def detections_of(ds: Dataset, detector, frames: list[int] | None = None,
                  progress: bool = False) -> pd.DataFrame:
    """A detector's detections on a dataset's frames (every frame by default), in memory:
    eval-detect --weights runs the network once and scores these in the same pass."""
    from fsai_tools.pipelines.detection.data import as_bgr

    frames = [int(f) for f in (ds.frames['frame'] if frames is None else frames)]
    return detector.frames(lambda f: as_bgr(ds.load_image(f, 'left')), frames, progress)


def summary_lines(res: dict[str, Any]) -> list[str]:
    """What eval-detect prints."""
    c, y = res['coco'], res['yolov5']
    out = [f'{res["n_labels"]} labels, {res["n_detections"]} detections'
           + (f' ({res["reference_boxes"]})' if res.get('reference_boxes') else ''),
           f'COCO:   mAP@0.5 {c["map50"]:.4f}  mAP@0.5:0.95 {c["map50_95"]:.4f}',
           f'YOLOv5: mAP@0.5 {y["map50"]:.4f}  mAP@0.5:0.95 {y["map50_95"]:.4f}']
    for k, v in c['per_class'].items():
        yv = y['per_class'].get(k, {})
        out.append(f'  {k:13s} AP@0.5 {v["ap50"]:.4f}  AP@0.5:0.95 {v["ap50_95"]:.4f}  '
                   f'P {yv.get("precision", float("nan")):.3f}  '
                   f'R {yv.get("recall", float("nan")):.3f} (at the best F1)')
    for k, v in res.get('subsets', {}).items():
        out.append(f'  subset {k:8s} {v["n_labels"]:6d} labels  mAP@0.5 {v["map50"]:.4f}')
    missing = res.get('subsets_missing', {})
    for why in dict.fromkeys(missing.values()):
        out.append(f'  no {" or ".join(k for k in missing if missing[k] == why)} breakdown: {why}')
    return out


def _per_image(lab: pd.DataFrame, det: pd.DataFrame, frames: list[int], gt_in, dt_in
               ) -> tuple[list[dict], list[dict]]:
    gt, dt = [], []
    by_l = {f: g for f, g in lab.groupby('frame')}
    by_d = {f: g for f, g in det.groupby('frame')}
    empty = np.zeros((0, 4))
    for f in frames:
        g, d = by_l.get(f), by_d.get(f)
        gt.append({'boxes': g[['x1', 'y1', 'x2', 'y2']].to_numpy(float) if g is not None else empty,
                   'cls': g['cls'].to_numpy() if g is not None else np.zeros(0, object),
                   'ignore': ~gt_in(g) if g is not None else np.zeros(0, bool)})
        dt.append({'boxes': d[['x1', 'y1', 'x2', 'y2']].to_numpy(float) if d is not None else empty,
                   'cls': d['cls'].to_numpy() if d is not None else np.zeros(0, object),
                   'score': d['score'].to_numpy(float) if d is not None else np.zeros(0),
                   'ignore_unmatched': ~dt_in(d) if d is not None else np.zeros(0, bool)})
    return gt, dt


def run_eval_detect(dataset: Path, det: pd.DataFrame, frames: list[int] | None = None
                    ) -> dict[str, Any]:
    """mAP overall, per class, per distance bin and for good/bad cones (on ``frames``, default
    every frame of the dataset)."""
    from fsai_tools.evals.depth import true_bad, usable_labels
    from fsai_tools.geometry import camera_range
    from fsai_tools.pipelines.depth.curve import fit_curve
    from fsai_tools.pipelines.depth.judge import judge_all

    ds = Dataset(dataset)
    ds.require_camera('eval-detect')
    lab = ds.labels[ds.labels[['x1', 'y1', 'x2', 'y2']].notna().all(axis=1)].copy()
    frames = sorted(int(f) for f in (ds.frames['frame'] if frames is None else frames))
    reference_note = None
    if 'box_source' in lab:
        # a derived dataset (fsai reference): frames whose boxes the detector drew are not
        # scored, only those whose every box is the projected cone model
        drawn = set(lab.loc[lab['box_source'] == 'detector', 'frame'])
        frames = [f for f in frames if f not in drawn]
        reference_note = (f'scored only the {len(frames)} frames whose boxes are the projected '
                          'cone model (fsai reference); frames with detector boxes are left out')
    lab = lab[lab['frame'].isin(frames)]
    det = det[det['frame'].isin(frames)]
    if lab.empty:
        raise EvalError(f'{dataset}: no labelled boxes to evaluate against')
    classes = [c for c in CLASSES if c in set(lab['cls']) | set(det['cls'])]
    def everything(x: pd.DataFrame) -> np.ndarray:
        return np.ones(len(x), bool)

    gt, dt = _per_image(lab, det, frames, everything, everything)
    out: dict[str, Any] = {'dataset': str(dataset), 'n_labels': len(lab),
                           'n_detections': len(det), 'coco': coco_map(gt, dt, classes),
                           'yolov5': yolo_map(gt, dt, classes)}
    if reference_note:
        out['reference_boxes'] = reference_note
    rig = ds.rig
    # subsets, COCO-style: labels outside ignored, unmatched detections judged on their own
    lab['bad'] = true_bad(lab)
    det = det.copy()
    if rig is not None and rig.left is not None:
        w, h = rig.left.width, rig.left.height
        bad_d = np.zeros(len(det), bool)
        for f, g in det.groupby('frame'):
            bad_d[det.index.get_indexer(g.index)] = judge_all(g, w, h)
        det['bad'] = bad_d
        subsets = {'good': (lambda g: ~g['bad'].to_numpy(), lambda d: ~d['bad'].to_numpy()),
                   'bad': (lambda g: g['bad'].to_numpy(), lambda d: d['bad'].to_numpy())}
        usable = usable_labels(ds) if lab['pos_x'].notna().any() else pd.DataFrame()
        if len(usable) >= 10:
            lab['range'] = camera_range(rig.left.T_base_cam, lab[['pos_x', 'pos_y']].to_numpy(float))
            pts = usable[~usable['knocked_over'] & ~usable['truncated']]
            curve, _ = fit_curve(pts['y2'] - pts['y1'], pts['true_z'], pts['cls'], rig.left)
            det['range'] = [curve.depth(hh, c) for hh, c in zip(det['y2'] - det['y1'], det['cls'])]
        else:       # no cone positions (an image set): the pinhole range of the box height
            fy = float(rig.left.K[1, 1])
            lab['range'] = pinhole_range(lab, fy)
            det['range'] = pinhole_range(det, fy)
            out['notes'] = [f'no cone positions in {dataset}: distance bins use the range '
                            f'fy * cone height / box height (fy {fy:g} px from the rig), '
                            'not a measured range']
        for lo, hi, name in BINS:
            subsets[f'{name} m'] = (
                lambda g, lo=lo, hi=hi: (g['range'] >= lo).to_numpy() & (g['range'] < hi).to_numpy(),
                lambda d, lo=lo, hi=hi: (d['range'] >= lo).to_numpy() & (d['range'] < hi).to_numpy())
        out['subsets'] = {}
        for name, (gi, di) in subsets.items():
            g2, d2 = _per_image(lab, det, frames, gi, di)
            r = coco_map(g2, d2, classes)
            out['subsets'][name] = {'map50': r['map50'], 'map50_95': r['map50_95'],
                                    'n_labels': int(sum((~x['ignore']).sum() for x in g2))}
    else:
        why = (f'{dataset} has no rig (an image set ingested without --rig): ingest it again '
               'with --rig RIG.yaml, the camera\'s intrinsics and image size, to add it')
        out['subsets_missing'] = {'good/bad': why, 'distance-bin': why}
    out['pr_curve'] = _pr(lab, det, frames)
    return out


def pinhole_range(boxes: pd.DataFrame, fy: float) -> np.ndarray:
    """Range (m) of upright cones from their box height: fy * cone height / box height."""
    from fsai_tools.cones import model_for

    h = (boxes['y2'] - boxes['y1']).to_numpy(float)
    tall = np.array([model_for(c).height for c in boxes['cls']], float)
    return fy * tall / np.maximum(h, 1.0)


def _pr(lab: pd.DataFrame, det: pd.DataFrame, frames: list[int]) -> dict[str, list]:
    """Precision and recall along the score at IoU 0.5, per class (YOLOv5's matching)."""
    from fsai_tools.metrics.detection import _yolo_tp

    res = {}
    for c in sorted(set(lab['cls'])):
        tp, sc = [], []
        n_l = int((lab['cls'] == c).sum())
        for f in frames:
            g = lab[(lab['frame'] == f) & (lab['cls'] == c)]
            d = det[(det['frame'] == f) & (det['cls'] == c)]
            if not len(d):
                continue
            t = _yolo_tp(g[['x1', 'y1', 'x2', 'y2']].to_numpy(float), g['cls'].to_numpy(),
                         d[['x1', 'y1', 'x2', 'y2']].to_numpy(float), d['cls'].to_numpy())[:, 0]
            tp.append(t)
            sc.append(d['score'].to_numpy())
        if not tp:
            continue
        tp = np.concatenate(tp)[np.argsort(-np.concatenate(sc), kind='stable')]
        ctp = np.cumsum(tp)
        res[c] = {'recall': (ctp / max(n_l, 1)).tolist(),
                  'precision': (ctp / np.arange(1, len(tp) + 1)).tolist()}
    return res


def write_report(out: Path, res: dict[str, Any], force: bool = False,
                 inputs: tuple[Path | str | None, ...] = ()) -> None:
    """metrics.json and pr_curve.png in the folder ``out`` (written atomically)."""
    with atomic_output(out, force=force, inputs=inputs, error=EvalError) as tmp:
        _write_report(tmp, res)


def _write_report(out: Path, res: dict[str, Any]) -> None:
    from fsai_tools.report import pr_figure

    (out / 'metrics.json').write_text(json.dumps({k: v for k, v in res.items() if k != 'pr_curve'},
                                                 indent=2, default=float))
    pr_figure(out / 'pr_curve.png', res['pr_curve'],
              f'PR at IoU 0.5 (COCO mAP@0.5 {res["coco"]["map50"]:.3f})')
