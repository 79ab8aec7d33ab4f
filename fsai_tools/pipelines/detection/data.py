"""Training images for YOLOv5: letterboxed frames with the paper's augmentations.

Motion blur, exposure varied -25 % to +25 %, black opaque boxes over some cones (occlusion),
plus horizontal flips, HSV jitter and a 4-image mosaic.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from fsai_tools.cones import CLASS_ID


@dataclass
class Augment:
    """Probabilities and ranges (0 disables)."""

    flip: float = 0.5
    hsv: tuple[float, float, float] = (0.015, 0.5, 0.3)
    exposure: float = 0.25
    blur: float = 0.2
    occlude: float = 0.3
    mosaic: float = 0.5


def letterbox(img: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Resize keeping the aspect ratio and pad to size x size (grey 114)."""
    h, w = img.shape[:2]
    r = size / max(h, w)
    nw, nh = round(w * r), round(h * r)
    out = np.full((size, size, 3), 114, np.uint8)
    top, left = (size - nh) // 2, (size - nw) // 2
    out[top:top + nh, left:left + nw] = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
    return out, r, (left, top)


class Samples:
    """Frames and their boxes (class id, x1, y1, x2, y2 in image pixels)."""

    def __init__(self, ds, frames: list[int]) -> None:
        self.ds = ds
        self.frames = list(frames)
        lab = ds.labels[ds.labels[['x1', 'y1', 'x2', 'y2']].notna().all(axis=1)]
        by_frame = {f: g for f, g in lab.groupby('frame')}
        empty = np.zeros((0, 5))
        self.boxes = {}
        for f in self.frames:
            g = by_frame.get(f)
            self.boxes[f] = empty if g is None else np.column_stack(
                [[CLASS_ID[c] for c in g['cls']], g[['x1', 'y1', 'x2', 'y2']].to_numpy(float)])
        self._cache: dict[int, np.ndarray] = {}

    def image(self, f: int) -> np.ndarray:
        if f not in self._cache:
            img = self.ds.load_image(f, 'left')
            self._cache[f] = img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        return self._cache[f]

    def letterboxed(self, f: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        img, r, (dx, dy) = letterbox(self.image(f), size)
        b = self.boxes[f].copy()
        b[:, 1:] = b[:, 1:] * r + [dx, dy, dx, dy]
        return img, b


def _augment(img: np.ndarray, boxes: np.ndarray, aug: Augment, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray]:
    img = img.copy()
    if aug.occlude and len(boxes) and rng.random() < aug.occlude:
        b = boxes[rng.integers(len(boxes))]
        w, h = b[3] - b[1], b[4] - b[2]
        cw, ch = w * rng.uniform(0.2, 0.5), h * rng.uniform(0.2, 0.5)
        x0, y0 = b[1] + rng.uniform(0, w - cw), b[2] + rng.uniform(0, h - ch)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + cw), int(y0 + ch)), (0, 0, 0), -1)
    if aug.hsv != (0, 0, 0):
        gains = rng.uniform(-1, 1, 3) * aug.hsv + 1
        hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
        x = np.arange(256, dtype=np.float32)
        lut_h = ((x * gains[0]) % 180).astype(np.uint8)
        lut_s = np.clip(x * gains[1], 0, 255).astype(np.uint8)
        lut_v = np.clip(x * gains[2], 0, 255).astype(np.uint8)
        img = cv2.cvtColor(cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s),
                                      cv2.LUT(val, lut_v))), cv2.COLOR_HSV2BGR)
    if aug.exposure:
        img = cv2.convertScaleAbs(img, alpha=float(rng.uniform(1 - aug.exposure, 1 + aug.exposure)))
    if aug.blur and rng.random() < aug.blur:
        n = int(rng.choice([3, 5, 7]))
        k = np.zeros((n, n), np.float32)
        k[n // 2, :] = 1.0 / n
        img = cv2.filter2D(img, -1, k)
    if aug.flip and rng.random() < aug.flip:
        img = np.ascontiguousarray(img[:, ::-1])
        w = img.shape[1]
        boxes = boxes.copy()
        boxes[:, [1, 3]] = w - boxes[:, [3, 1]]
    return img, boxes


def make_batch(samples: Samples, frames: list[int], size: int, aug: Augment | None,
               rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(b, 3, size, size) RGB in [0, 1] and targets (n, 6): image, class, cx, cy, w, h."""
    imgs, targets = [], []
    for i, f in enumerate(frames):
        if aug is not None and aug.mosaic and rng.random() < aug.mosaic and len(samples.frames) >= 4:
            picks = [f] + list(rng.choice(samples.frames, 3))
            img = np.full((size, size, 3), 114, np.uint8)
            parts = []
            half = size // 2
            for q, g in enumerate(picks):
                im, b = samples.letterboxed(int(g), half)
                ox, oy = (q % 2) * half, (q // 2) * half
                img[oy:oy + half, ox:ox + half] = im
                b = b.copy()
                b[:, 1:] += [ox, oy, ox, oy]
                parts.append(b)
            boxes = np.vstack(parts)
        else:
            img, boxes = samples.letterboxed(f, size)
        if aug is not None:
            img, boxes = _augment(img, boxes, aug, rng)
        keep = ((boxes[:, 3] - boxes[:, 1]) > 2) & ((boxes[:, 4] - boxes[:, 2]) > 2)
        boxes = boxes[keep]
        cxcywh = np.column_stack([(boxes[:, 1] + boxes[:, 3]) / 2, (boxes[:, 2] + boxes[:, 4]) / 2,
                                  boxes[:, 3] - boxes[:, 1], boxes[:, 4] - boxes[:, 2]]) / size
        targets.append(np.column_stack([np.full(len(boxes), i), boxes[:, 0], cxcywh]))
        imgs.append(img[..., ::-1].transpose(2, 0, 1))
    x = torch.from_numpy(np.ascontiguousarray(np.stack(imgs))).float() / 255.0
    t = torch.from_numpy(np.vstack(targets)).float() if targets else torch.zeros((0, 6))
    return x, t
