"""Reading box labels in YOLO, COCO and FSOCO/Supervisely layouts.

Every reader returns :class:`LabelledImage` records keyed by image stem, with boxes in
pixels (x1, y1, x2, y2) and the toolkit's class names; FSOCO's ``knocked_over`` and
``truncated`` tags become the label flags.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fsai_tools.cones import CLASSES, normalize_class
from fsai_tools.datasets.decode import ImageSizeError, file_image_size
from fsai_tools.datasets.paths import contained, walk_files
from fsai_tools.errors import FsaiError

IMAGE_SUFFIXES = ('.jpg', '.jpeg', '.png', '.bmp')


class LabelError(FsaiError):
    """A label file or folder is unusable."""


@dataclass
class LabelledImage:
    """One image and its boxes."""

    stem: str
    image: Path | None
    width: int
    height: int
    boxes: list[dict[str, Any]] = field(default_factory=list)


def detect_format(path: Path) -> str:
    """'coco', 'fsoco' or 'yolo' for a labels path."""
    if path.is_file() and path.suffix == '.json':
        return 'coco'
    if path.is_dir():
        if list(path.glob('*/ann/*.json')) or (path / 'ann').is_dir():
            return 'fsoco'
        if list(path.glob('*.json')) and not list(path.glob('*.txt')):
            jsons = list(path.glob('*.json'))
            if len(jsons) == 1:
                return 'coco'
        return 'yolo'
    msg = f'{path}: labels must be a YOLO or FSOCO folder or a COCO JSON file'
    raise LabelError(msg)


def _image_size(path: Path | None) -> tuple[int, int]:
    """Width and height from the file's header (nothing is decoded; the pixel limit is
    checked where the image is read)."""
    if path is None:
        return 0, 0
    try:
        return file_image_size(path, limit=False)
    except ImageSizeError as err:
        raise LabelError(str(err)) from None


def _yolo_names(root: Path) -> list[str]:
    for cand in (root / 'data.yaml', root.parent / 'data.yaml'):
        if cand.parent == root and cand.is_file():
            contained(root, cand.name, cand)
        if cand.is_file():
            data = yaml.safe_load(cand.read_text()) or {}
            names = data.get('names')
            if isinstance(names, dict):
                names = [names[k] for k in sorted(names)]
            if names:
                return [normalize_class(n) for n in names]
    for cand in (root / 'classes.txt', root.parent / 'classes.txt'):
        if cand.is_file():
            return [normalize_class(n) for n in cand.read_text().split() if n.strip()]
    return list(CLASSES)


def read_yolo(root: Path, size_hint: dict[str, tuple[int, int]] | None = None,
              follow_symlinks: bool = False) -> list[LabelledImage]:
    """A YOLO folder (``images/`` + ``labels/``, or labels only): normalized cx cy w h.

    Every file and symlink under the folder must stay inside it (see :mod:`paths`).
    """
    label_dir = root / 'labels' if (root / 'labels').is_dir() else root
    image_dir = root / 'images' if (root / 'images').is_dir() else root
    try:
        names = _yolo_names(root)
    except (ValueError, yaml.YAMLError) as err:
        msg = f'{root}: {err}'
        raise LabelError(msg) from None
    images = {p.stem: p for p in walk_files(image_dir, follow_symlinks, root)
              if p.suffix.lower() in IMAGE_SUFFIXES}
    out = []
    txts = [p for p in walk_files(label_dir, follow_symlinks, root) if p.suffix == '.txt']
    for txt in sorted(txts):
        if txt.name in ('classes.txt',):
            continue
        img = images.get(txt.stem)
        if size_hint and txt.stem in size_hint:
            w, h = size_hint[txt.stem]
        else:
            w, h = _image_size(img)
        if w == 0:
            msg = f'{txt}: no image named {txt.stem}.* beside it, so boxes cannot be scaled'
            raise LabelError(msg)
        rec = LabelledImage(txt.stem, img, w, h)
        try:
            text = txt.read_text()
        except UnicodeDecodeError:
            msg = f'{txt}: not a text file; YOLO labels are lines of "class cx cy w h"'
            raise LabelError(msg) from None
        for n, line in enumerate(text.splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            try:
                cid, cx, cy, bw, bh = int(parts[0]), *map(float, parts[1:5])
            except (ValueError, TypeError):
                msg = f'{txt}:{n}: expected "class cx cy w h", got {line!r}'
                raise LabelError(msg) from None
            if not 0 <= cid < len(names):
                msg = f'{txt}:{n}: class id {cid} outside the {len(names)} names of data.yaml'
                raise LabelError(msg)
            rec.boxes.append({'cls': names[cid], 'x1': (cx - bw / 2) * w, 'y1': (cy - bh / 2) * h,
                              'x2': (cx + bw / 2) * w, 'y2': (cy + bh / 2) * h,
                              **({'score': float(parts[5])} if len(parts) > 5 else {})})
        out.append(rec)
    for stem, img in images.items():
        if not any(r.stem == stem for r in out) and label_dir != image_dir:
            w, h = _image_size(img)
            out.append(LabelledImage(stem, img, w, h))
    return sorted(out, key=lambda r: r.stem)


def read_coco(path: Path, follow_symlinks: bool = False) -> list[LabelledImage]:
    """A COCO JSON (images, annotations with bbox x y w h, categories).

    Every ``file_name`` must name a file inside the JSON's folder (see :mod:`paths`).
    """
    try:
        data = json.loads(path.read_text())
        cats = {c['id']: normalize_class(c['name']) for c in data['categories']}
        images = {im['id']: im for im in data['images']}
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as err:
        msg = f'{path}: not a COCO detection file ({type(err).__name__}: {err})'
        raise LabelError(msg) from None
    base = path.parent
    recs: dict[int, LabelledImage] = {}
    for iid, im in images.items():
        name = im.get('file_name') if isinstance(im, dict) else None
        if not isinstance(name, str):
            msg = f'{path}: image {iid!r} has no file_name string'
            raise LabelError(msg)
        cand = [contained(base, name, path, follow_symlinks),
                contained(base, Path('images') / name, path, follow_symlinks)]
        img = next((c for c in cand if c.is_file()), None)
        try:
            w, h = int(im.get('width', 0)), int(im.get('height', 0))
        except (TypeError, ValueError):
            msg = f'{path}: image {name!r}: width and height must be integers'
            raise LabelError(msg) from None
        recs[iid] = LabelledImage(Path(name).stem, img, w, h)
    anns = data.get('annotations', [])
    if not isinstance(anns, list):
        msg = f'{path}: "annotations" must be a list'
        raise LabelError(msg)
    for ann in anns:
        if not isinstance(ann, dict) or ann.get('image_id') not in recs or \
                ann.get('category_id') not in cats:
            aid = ann.get('id') if isinstance(ann, dict) else ann
            msg = f'{path}: annotation {aid!r} names an unknown image or category'
            raise LabelError(msg)
        try:
            x, y, w, h = (float(v) for v in ann['bbox'])
        except (KeyError, TypeError, ValueError):
            msg = f'{path}: annotation {ann.get("id")!r}: bbox must be 4 numbers x y w h'
            raise LabelError(msg) from None
        attrs = ann.get('attributes', {}) or {}
        box = {'cls': cats[ann['category_id']], 'x1': x, 'y1': y, 'x2': x + w, 'y2': y + h,
               'knocked_over': bool(attrs.get('knocked_over', False)),
               'truncated': bool(attrs.get('truncated', False))}
        if 'score' in ann:
            box['score'] = float(ann['score'])
        kps = ann.get('keypoints')
        if kps and len(kps) == 21:
            for i in range(7):
                if kps[3 * i + 2] > 0:
                    box[f'kp{i}_u'], box[f'kp{i}_v'] = kps[3 * i], kps[3 * i + 1]
        recs[ann['image_id']].boxes.append(box)
    return sorted(recs.values(), key=lambda r: r.stem)


def read_fsoco(root: Path, follow_symlinks: bool = False) -> list[LabelledImage]:
    """An FSOCO/Supervisely folder: ``<ds>/ann/<image>.json`` beside ``<ds>/img/``.

    Annotation and image files (and symlinks to them) must stay inside the folder.
    """
    ann_dirs = [root / 'ann'] if (root / 'ann').is_dir() else sorted(root.glob('*/ann'))
    out = []
    for ann_dir in ann_dirs:
        contained(root, ann_dir.relative_to(root), ann_dir, follow_symlinks)
        for js in sorted(ann_dir.glob('*.json')):
            contained(root, js.relative_to(root), js, follow_symlinks)
            img_name = js.name[:-5]
            img = ann_dir.parent / 'img' / img_name
            if not img.is_file():
                cands = sorted((ann_dir.parent / 'img').glob(Path(img_name).stem + '.*'))
                img = cands[0] if cands else None
            if img is not None:
                contained(root, img.relative_to(root), js, follow_symlinks)
            try:
                data = json.loads(js.read_text())
                size = data['size']
                rec = LabelledImage(Path(img_name).stem, img, int(size['width']),
                                    int(size['height']))
                for obj in data.get('objects', []):
                    if obj.get('geometryType') != 'rectangle':
                        continue
                    (x1, y1), (x2, y2) = obj['points']['exterior']
                    tags = {t.get('name') for t in obj.get('tags', [])}
                    rec.boxes.append({'cls': normalize_class(obj['classTitle']),
                                      'x1': float(min(x1, x2)), 'y1': float(min(y1, y2)),
                                      'x2': float(max(x1, x2)), 'y2': float(max(y1, y2)),
                                      'knocked_over': 'knocked_over' in tags,
                                      'truncated': 'truncated' in tags})
            except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError,
                    ValueError) as err:
                msg = f'{js}: not a Supervisely annotation ({type(err).__name__}: {err})'
                raise LabelError(msg) from None
            out.append(rec)
    if not out:
        msg = f'{root}: no Supervisely annotations (expected <dataset>/ann/*.json)'
        raise LabelError(msg)
    return out


def read_labels(path: Path, size_hint: dict[str, tuple[int, int]] | None = None,
                follow_symlinks: bool = False) -> list[LabelledImage]:
    """Read labels of any supported format (paths inside them kept inside the set)."""
    path = Path(path)
    if not path.exists():
        msg = f'{path}: labels not found'
        raise LabelError(msg)
    fmt = detect_format(path)
    if fmt == 'coco':
        return read_coco(path if path.is_file() else next(path.glob('*.json')), follow_symlinks)
    if fmt == 'fsoco':
        return read_fsoco(path, follow_symlinks)
    return read_yolo(path, size_hint, follow_symlinks)
