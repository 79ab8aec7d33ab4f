"""``fsai export``: a dataset in the formats other tools read (YOLO, COCO, FSOCO, TUM, MIT's
RekTNet crops with their label CSV, and the KITTI 3D-object layout of :mod:`.kitti`)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import yaml

from fsai_tools.cones import CLASS_ID, CLASSES, FSOCO_NAMES, KEYPOINT_NAMES
from fsai_tools.datasets.dataset import Dataset, DatasetError, read_image
from fsai_tools.errors import FsaiError
from fsai_tools.outputs import check_output, write_atomic

FORMATS = ('yolo', 'coco', 'fsoco', 'tum', 'rektnet', 'kitti')
NO_CAMERA_NEEDED = ('tum', 'kitti')     # formats a LiDAR-only dataset can be written in


class ExportError(FsaiError):
    """The export cannot be written."""


def _boxed(labels: pd.DataFrame) -> pd.DataFrame:
    ok = labels[['x1', 'y1', 'x2', 'y2']].notna().all(axis=1)
    return labels[ok & (labels['x2'] > labels['x1']) & (labels['y2'] > labels['y1'])]


def _image_file(ds: Dataset, frame: int, dest_dir: Path) -> tuple[str, int, int]:
    """Copy (or encode, for raw frames) a left image; returns file name and size."""
    row = ds.frames.loc[ds.frames['frame'] == frame].iloc[0]
    src = ds.file(row['left'])
    img = read_image(src, row['left_encoding'], ds.expected_size('left'))  # bounded decode
    if src.suffix in ('.jpg', '.png'):
        name = f'{frame:06d}{src.suffix}'
        img = read_image(src, row['left_encoding'])
        shutil.copyfile(src, dest_dir / name)
    else:
        name = f'{frame:06d}.png'
        cv2.imwrite(str(dest_dir / name), img)
    return name, int(img.shape[1]), int(img.shape[0])


def yolo_text(boxes: pd.DataFrame, w: int, h: int) -> str:
    """YOLO lines ``class cx cy w h`` (normalized; ``conf`` appended where boxes have a score
    column, the prediction format) for boxes (cls, x1, y1, x2, y2 in pixels of a w x h image);
    boxes are clipped to the image and empty ones skipped."""
    lines = []
    scores = boxes['score'].to_numpy(float) if 'score' in boxes else None
    for i, r in enumerate(boxes.itertuples()):
        x1, y1, x2, y2 = np.clip([r.x1, r.y1, r.x2, r.y2], 0, [w, h, w, h])
        if x2 <= x1 or y2 <= y1:
            continue
        ln = (f'{CLASS_ID[r.cls]} {(x1 + x2) / 2 / w:.6f} {(y1 + y2) / 2 / h:.6f} '
              f'{(x2 - x1) / w:.6f} {(y2 - y1) / h:.6f}')
        lines.append(ln if scores is None else f'{ln} {scores[i]:.5f}')
    return ''.join(f'{ln}\n' for ln in lines)


def write_yolo_labels(folder: Path, boxes: pd.DataFrame, frames: list[int],
                      size: dict[int, tuple[int, int]] | tuple[int, int]) -> None:
    """``<frame>.txt`` (6-digit frame number) in folder for every frame, from boxes with a
    frame column; ``size`` is (w, h) of every image, or per frame."""
    folder.mkdir(parents=True, exist_ok=True)
    by_f = {f: g for f, g in boxes.groupby('frame')}
    empty = boxes.iloc[:0]
    for f in frames:
        w, h = size[f] if isinstance(size, dict) else size
        (folder / f'{int(f):06d}.txt').write_text(yolo_text(by_f.get(f, empty), w, h))


def export_yolo(ds: Dataset, out: Path) -> None:
    """ultralytics layout: images/, labels/ (one txt per image stem), data.yaml."""
    (out / 'images').mkdir()
    (out / 'labels').mkdir()
    labels = _boxed(ds.labels)
    for frame in ds.frames['frame']:
        name, w, h = _image_file(ds, int(frame), out / 'images')
        lab = labels[labels['frame'] == frame][['cls', 'x1', 'y1', 'x2', 'y2']]
        (out / 'labels' / f'{Path(name).stem}.txt').write_text(yolo_text(lab, w, h))
    data = {'path': '.', 'train': 'images', 'val': 'images', 'nc': len(CLASSES),
            'names': {i: n for i, n in enumerate(CLASSES)}}
    (out / 'data.yaml').write_text(yaml.safe_dump(data, sort_keys=False))


def coco_dict(ds: Dataset, image_dir: Path | None) -> dict:
    """COCO detection JSON of a dataset (category ids 1..5 in toolkit class order)."""
    labels = _boxed(ds.labels)
    images, anns = [], []
    for frame in ds.frames['frame']:
        frame = int(frame)
        if image_dir is not None:
            name, w, h = _image_file(ds, frame, image_dir)
            name = f'images/{name}'
        else:
            img = ds.load_image(frame)
            name, w, h = f'{frame:06d}', img.shape[1], img.shape[0]
        images.append({'id': frame, 'file_name': name, 'width': w, 'height': h})
        for r in labels[labels['frame'] == frame].itertuples():
            bw, bh = r.x2 - r.x1, r.y2 - r.y1
            ann = {'id': len(anns) + 1, 'image_id': frame, 'category_id': CLASS_ID[r.cls] + 1,
                   'bbox': [round(float(v), 3) for v in (r.x1, r.y1, bw, bh)],
                   'area': round(float(bw * bh), 3), 'iscrowd': 0,
                   'attributes': {'knocked_over': bool(r.knocked_over),
                                  'truncated': bool(r.truncated), 'occluded': float(r.occluded),
                                  'cone_id': int(r.cone_id)}}
            kp = [getattr(r, f'kp{i}_{a}') for i in range(7) for a in ('u', 'v')]
            if np.all(np.isfinite(kp)):
                ann['keypoints'] = [v for i in range(7) for v in (round(kp[2 * i], 2),
                                                                  round(kp[2 * i + 1], 2), 2)]
                ann['num_keypoints'] = 7
            anns.append(ann)
    cats = [{'id': i + 1, 'name': n, 'supercategory': 'cone', 'keypoints': list(KEYPOINT_NAMES)}
            for i, n in enumerate(CLASSES)]
    return {'info': {'description': f'fsai export of {ds.root.name}'}, 'images': images,
            'annotations': anns, 'categories': cats}


def export_coco(ds: Dataset, out: Path) -> None:
    """One annotations.json beside images/."""
    (out / 'images').mkdir()
    (out / 'annotations.json').write_text(json.dumps(coco_dict(ds, out / 'images')))


def export_fsoco(ds: Dataset, out: Path) -> None:
    """Supervisely: meta.json and <dataset>/img, <dataset>/ann/<image>.json."""
    name = ds.root.name
    (out / name / 'img').mkdir(parents=True)
    (out / name / 'ann').mkdir()
    labels = _boxed(ds.labels)
    for frame in ds.frames['frame']:
        img_name, w, h = _image_file(ds, int(frame), out / name / 'img')
        objs = []
        for r in labels[labels['frame'] == frame].itertuples():
            tags = [{'name': t, 'value': None} for t, on in (('knocked_over', r.knocked_over),
                                                            ('truncated', r.truncated)) if on]
            objs.append({'classTitle': FSOCO_NAMES[r.cls], 'geometryType': 'rectangle',
                         'tags': tags, 'description': '',
                         'points': {'exterior': [[round(r.x1), round(r.y1)],
                                                 [round(r.x2), round(r.y2)]], 'interior': []}})
        ann = {'description': '', 'tags': [], 'size': {'height': h, 'width': w}, 'objects': objs}
        (out / name / 'ann' / f'{img_name}.json').write_text(json.dumps(ann))
    meta = {'classes': [{'title': FSOCO_NAMES[c], 'shape': 'rectangle'} for c in CLASSES],
            'tags': [{'name': t, 'value_type': 'none'} for t in ('knocked_over', 'truncated')]}
    (out / 'meta.json').write_text(json.dumps(meta, indent=1))


def tum_lines(t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray,
              q: np.ndarray) -> list[str]:
    """TUM trajectory lines: 'timestamp tx ty tz qx qy qz qw'."""
    return [f'{t / 1e9:.9f} {a:.6f} {b:.6f} {c:.6f} {q_[0]:.9f} {q_[1]:.9f} {q_[2]:.9f} {q_[3]:.9f}'
            for t, a, b, c, q_ in zip(t_ns, x, y, z, q)]


def export_tum(ds: Dataset, out: Path) -> None:
    """odometry.tum, truth.tum and recorded.tum (those the dataset has)."""
    odo = ds.odometry
    written = 0
    for src, name in (('odom', 'odometry'), ('truth', 'truth'), ('recorded', 'recorded')):
        sel = odo[odo['source'] == src].sort_values('t_ns') if len(odo) else odo
        if not len(sel):
            continue
        yaw = sel['yaw'].to_numpy(float)
        q = sel[['qx', 'qy', 'qz', 'qw']].to_numpy(float, copy=True)
        bad = ~np.isfinite(q).all(axis=1)
        q[bad] = np.stack([np.zeros(bad.sum()), np.zeros(bad.sum()), np.sin(yaw[bad] / 2),
                           np.cos(yaw[bad] / 2)], axis=1)
        z = sel['z'].fillna(0.0).to_numpy(float)
        lines = tum_lines(sel['t_ns'].to_numpy(), sel['x'].to_numpy(float),
                          sel['y'].to_numpy(float), z, q)
        (out / f'{name}.tum').write_text('\n'.join(lines) + '\n')
        written += 1
    if not written:
        msg = f'{ds.root}: no odometry or true poses to export as TUM'
        raise ExportError(msg)


def export(fmt: str, dataset: Path, out: Path, force: bool = False,
           writers: dict[str, Callable[[Dataset, Path], object]] | None = None) -> Path:
    """Export a dataset; written to a temporary folder, then renamed.

    ``writers`` gives the writers of formats that a higher layer makes (``rektnet``: the
    keypoint pipeline cuts the crops), so that this layer imports no pipeline.
    """
    if fmt not in FORMATS:
        msg = f'unknown export format {fmt!r}; choose one of {", ".join(FORMATS)}'
        raise ExportError(msg)
    check_output(Path(out), force, [dataset], 'dir', ExportError)
    ds = Dataset(dataset)
    if fmt not in NO_CAMERA_NEEDED:
        ds.require_camera(f'export {fmt}')
    if fmt != 'tum' and not len(ds.frames):
        raise DatasetError(f'{dataset}: no frames to export')
    from fsai_tools.datasets.kitti import export_kitti

    own = {'yolo': export_yolo, 'coco': export_coco, 'fsoco': export_fsoco, 'tum': export_tum,
           'kitti': export_kitti}
    fn = (writers or {}).get(fmt) or own.get(fmt)
    if fn is None:
        raise ExportError(f'export {fmt}: its writer lives in a pipeline; call it through '
                          'fsai export (or pass writers=)')
    return write_atomic(Path(out), force, lambda tmp: fn(ds, tmp), ExportError, [dataset])
