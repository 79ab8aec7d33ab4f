"""Keypoint training crops: from a dataset's labels (box and 7 projected keypoints) or from
MIT's label CSV; patches are cut once with room for the jitter, then re-cut every epoch."""

from __future__ import annotations

import ast
import csv
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd

from fsai_tools.datasets.dataset import KP_COLS
from fsai_tools.datasets.decode import ImageSizeError, decode_bounded
from fsai_tools.datasets.paths import contained
from fsai_tools.pipelines.keypoints.checkpoint import KeypointError
from fsai_tools.pipelines.keypoints.crops import MARGIN, crop_bounds, cut, region, to_crop
from fsai_tools.pipelines.keypoints.rektnet import INPUT_SIZE, KPT_NAMES

if TYPE_CHECKING:
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.datasets.dataset import Dataset
from fsai_tools.progress import progress_bar

MIN_HEIGHT_PX = 10      # MIT skips crops under 10 px high
MAX_OCCLUDED = 0.3
FLIP_ORDER = [0, 2, 1, 4, 3, 6, 5]   # left <-> right after a horizontal flip


def with_keypoints(labels: pd.DataFrame, min_height: float = MIN_HEIGHT_PX) -> pd.DataFrame:
    """Labels with a box at least min_height px high and all 7 keypoints (bad cones included)."""
    ok = labels[['x1', 'y1', 'x2', 'y2'] + KP_COLS].notna().all(axis=1)
    return labels[ok & ((labels['y2'] - labels['y1']) >= min_height)]


def keypoint_labels(labels: pd.DataFrame, min_height: float = MIN_HEIGHT_PX) -> pd.DataFrame:
    """Labels RekTNet can learn from: those of :func:`with_keypoints` that are upright, not cut
    by the image border and not more than 30 % hidden behind another cone."""
    lab = with_keypoints(labels, min_height)
    ok = ~lab['knocked_over'] & ~lab['truncated'] & (lab['occluded'].fillna(0.0) <= MAX_OCCLUDED)
    return lab[ok]


@dataclass
class CropSet:
    """Patches around cones, the base crop bounds and keypoints (image px) in patch coordinates."""

    patches: list[np.ndarray]
    bounds: np.ndarray        # (n, 4) crop bounds relative to each patch
    kpts: np.ndarray          # (n, 7, 2) keypoints in patch pixels
    info: pd.DataFrame        # frame, label, cls, height, range... per crop

    def __len__(self) -> int:
        return len(self.patches)

    def subset(self, idx: npt.ArrayLike) -> CropSet:
        idx = np.asarray(idx, int)
        return CropSet([self.patches[i] for i in idx], self.bounds[idx], self.kpts[idx],
                       self.info.iloc[idx].reset_index(drop=True))

    def targets(self, idx: npt.ArrayLike | None = None) -> np.ndarray:
        """(n, 7, 2) keypoints in network units at the base (unjittered) crops."""
        idx = np.arange(len(self)) if idx is None else np.asarray(idx, int)
        return to_crop(self.kpts[idx], self.bounds[idx])

    def batch(self, idx: npt.ArrayLike, rng: np.random.Generator | None = None, jitter: float = 0.0,
              augment: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(b, 80, 80, 3) BGR crops and (b, 7, 2) targets in network units."""
        from fsai_tools.pipelines.keypoints.crops import jitter_bounds

        idx = np.asarray(idx, int)
        b = self.bounds[idx]
        if rng is not None and jitter:
            b = jitter_bounds(b, rng, jitter)
        ims = np.empty((len(idx), INPUT_SIZE, INPUT_SIZE, 3), np.uint8)
        for j, i in enumerate(idx):
            ims[j] = cut(self.patches[i], b[j:j + 1])[0]
        t = to_crop(self.kpts[idx], b)
        if augment and rng is not None:
            flip = rng.random(len(idx)) < 0.5
            ims[flip] = ims[flip, :, ::-1]
            t[flip] = t[flip][:, FLIP_ORDER]
            t[flip, :, 0] = (INPUT_SIZE - 1) / INPUT_SIZE - t[flip, :, 0]
            gain = rng.uniform(0.75, 1.25, (len(idx), 1, 1, 1))
            shift = rng.uniform(-12, 12, (len(idx), 1, 1, 3))
            ims = np.clip(ims * gain + shift, 0, 255).astype(np.uint8)
        return ims, t


def _patch(img: np.ndarray, bounds: np.ndarray, room: float) -> tuple[np.ndarray, np.ndarray]:
    """The image region around bounds widened by ``room`` of its size (grey outside)."""
    x0, y0, x1, y1 = bounds
    px, py = int(np.ceil(room * (x1 - x0))) + 1, int(np.ceil(room * (y1 - y0))) + 1
    reg = np.array([x0 - px, y0 - py, x1 + px, y1 + py])
    return region(img, *(int(v) for v in reg)), reg[:2]


def crops_from_dataset(ds: Dataset | DatasetSet, labels: pd.DataFrame | None = None,
                       room: float = 0.1, progress: bool = True, margin: float = MARGIN
                       ) -> CropSet:
    """Crops of the given labels (default: every learnable one) of a dataset or DatasetSet."""
    lab = keypoint_labels(ds.labels) if labels is None else labels
    if lab.empty:
        raise KeypointError(f'{ds.root}: no label has a box >= {MIN_HEIGHT_PX} px and all 7 '
                            'keypoints (kp0_u..kp6_v) to train or evaluate RekTNet on')
    patches, bounds, kpts, rows = [], [], [], []
    for f, g in progress_bar(lab.groupby('frame'), desc='crops', enabled=progress):
        img = ds.load_image(int(f), 'left')
        if img is None:
            raise KeypointError(f'{ds.root}: frame {int(f)} is labelled but has no left image')
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        cb = crop_bounds(g[['x1', 'y1', 'x2', 'y2']].to_numpy(float), margin)
        uv = g[KP_COLS].to_numpy(float).reshape(-1, 7, 2)
        for b, p in zip(cb, uv):
            patch, org = _patch(img, b, room)
            patches.append(patch)
            bounds.append(b - np.r_[org, org])
            kpts.append(p - org)
        rows.append(g)
    info = pd.concat(rows, ignore_index=True)
    info['height'] = info['y2'] - info['y1']
    return CropSet(patches, np.array(bounds, int), np.array(kpts, float), info)


def _point(cell: str, where: str) -> tuple[float, float] | None:
    """An MIT "[x, y]" cell as two finite numbers; None for an empty cell (a missing point)."""
    if not cell.strip():
        return None
    try:
        val = ast.literal_eval(cell.strip()) if len(cell) < 200 else None
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        val = None
    if not (isinstance(val, (list, tuple)) and len(val) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in val)):
        raise KeypointError(f'{where}: expected "[x, y]" with two numbers, got {cell[:40]!r}')
    if not all(np.isfinite(val)):
        return None
    return float(val[0]), float(val[1])


def read_mit_csv(csv_path: Path, image_dir: Path | None = None) -> CropSet:
    """MIT's ``rektnet_label.csv``: image name, an unused column, then "[x, y]" columns found by
    name (top, mid_L_top, ...), in pixels of the crop image. Rows with a missing point or a
    crop under 10 px high are skipped, as MIT's loader does."""
    csv_path = Path(csv_path)
    image_dir = Path(image_dir) if image_dir else csv_path.parent
    if not csv_path.is_file():
        raise KeypointError(f'{csv_path}: no such label CSV')
    try:
        with csv_path.open(newline='') as fh:
            rows = list(csv.reader(fh))
    except (UnicodeDecodeError, csv.Error) as err:
        raise KeypointError(f'{csv_path}: not a text CSV ({type(err).__name__}); give MIT\'s '
                            'rektnet_label.csv') from None
    if not rows:
        raise KeypointError(f'{csv_path}: empty')
    head = [h.strip() for h in rows[0]]
    missing = [k for k in KPT_NAMES if k not in head]
    if missing:
        raise KeypointError(f'{csv_path}: header lacks keypoint columns {", ".join(missing)} '
                            f'(found {", ".join(h for h in head if h) or "none"})')
    cols = [head.index(k) for k in KPT_NAMES]
    patches, bounds, kpts, info = [], [], [], []
    for n, row in enumerate(rows[1:], 2):
        if not row or not row[0].strip():
            continue
        if len(row) <= max(cols):
            raise KeypointError(f'{csv_path}:{n}: {len(row)} columns, the header has '
                                f'{len(head)}')
        pts = [_point(row[c], f'{csv_path}:{n}: column {head[c]}') for c in cols]
        if any(p is None for p in pts):
            continue
        path = contained(image_dir, row[0].strip(), f'{csv_path}:{n}')
        try:
            img = decode_bounded(path.read_bytes(), str(path), flags=cv2.IMREAD_COLOR)
        except (OSError, ImageSizeError) as err:
            why = err.strerror if isinstance(err, OSError) else str(err)
            raise KeypointError(f'{csv_path}:{n}: cannot read image {path} ({why})') from None
        if img.shape[0] < MIN_HEIGHT_PX:
            continue
        patch, org = _patch(img, np.array([0, 0, img.shape[1], img.shape[0]]), 0.1)
        patches.append(patch)
        bounds.append(np.array([0, 0, img.shape[1], img.shape[0]]) - np.r_[org, org])
        kpts.append(np.array(pts, float) - org)
        info.append({'image': row[0].strip(), 'height': float(img.shape[0])})
    if not patches:
        raise KeypointError(f'{csv_path}: no usable row (all 7 points, crop >= 10 px high)')
    return CropSet(patches, np.array(bounds, int), np.array(kpts, float), pd.DataFrame(info))


def concat_crops(parts: list[CropSet]) -> CropSet:
    """One crop set of several."""
    if len(parts) == 1:
        return parts[0]
    return CropSet([q for p in parts for q in p.patches], np.vstack([p.bounds for p in parts]),
                   np.vstack([p.kpts for p in parts]),
                   pd.concat([p.info for p in parts], ignore_index=True))


def training_crops(datasets: list[Path], mit_csv: Path | None = None,
                   mit_images: Path | None = None
                   ) -> tuple[CropSet, CropSet, dict[str, str | list[str]]]:
    """Training and held-out crops: the last of 6 time blocks of each dataset, the first 15 %
    of an MIT CSV's rows (as MIT's loader holds out)."""
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.pipelines.detection.train import split_frames

    parts_tr: list[CropSet] = []
    parts_va: list[CropSet] = []
    source: dict[str, str | list[str]] = {}
    if datasets:
        ds = DatasetSet(list(datasets))
        crops = crops_from_dataset(ds)
        _, val_f = split_frames(ds, 6)
        held = crops.info['frame'].isin(set(val_f)).to_numpy()
        parts_tr.append(crops.subset(np.nonzero(~held)[0]))
        parts_va.append(crops.subset(np.nonzero(held)[0]))
        source['datasets'] = [str(d) for d in datasets]
    if mit_csv is not None:
        crops = read_mit_csv(mit_csv, mit_images)
        n_val = max(1, int(0.15 * len(crops)))
        parts_va.append(crops.subset(np.arange(n_val)))
        parts_tr.append(crops.subset(np.arange(n_val, len(crops))))
        source['mit_csv'] = str(mit_csv)
    if not parts_tr:
        raise KeypointError('no training data: give datasets or an MIT label CSV')
    return concat_crops(parts_tr), concat_crops(parts_va), source


MIT_HEADER = ['', '', 'top', 'mid_R_top', 'mid_R_bot', 'bot_R', 'bot_L', 'mid_L_bot', 'mid_L_top']


def write_mit_csv(ds: Dataset | DatasetSet, out: Path, progress: bool = False) -> int:
    """Crops (the label box, as MIT's crops are the detector's) as PNGs in out/images and
    out/rektnet_label.csv in MIT's column order, keypoints in crop pixels; returns the count."""
    crops = crops_from_dataset(ds, room=0.0, progress=progress, margin=0.0)
    (out / 'images').mkdir(parents=True, exist_ok=True)
    rows = [MIT_HEADER]
    for i in range(len(crops)):
        x0, y0, x1, y1 = crops.bounds[i]
        im = crops.patches[i][max(y0, 0):y1, max(x0, 0):x1]
        name = f'{int(crops.info["frame"].iloc[i]):06d}_{int(crops.info["label"].iloc[i])}.png'
        cv2.imwrite(str(out / 'images' / name), im)
        kp = crops.kpts[i] - [max(x0, 0), max(y0, 0)]
        by = dict(zip(KPT_NAMES, kp))
        rows.append([f'images/{name}', ''] + [f'[{by[k][0]:.2f}, {by[k][1]:.2f}]'
                                             for k in MIT_HEADER[2:]])
    with (out / 'rektnet_label.csv').open('w', newline='') as fh:
        csv.writer(fh).writerows(rows)
    return len(crops)
