"""Training images for YOLOv5: letterboxed frames with the paper's augmentations.

Motion blur, exposure varied -25 % to +25 %, black opaque boxes over some cones (occlusion),
plus horizontal flips, HSV jitter and a 4-image mosaic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from fsai_tools.cones import CLASS_ID
from fsai_tools.pipelines.detection.checkpoint import CheckpointError

if TYPE_CHECKING:
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.datasets.dataset import Dataset


@dataclass
class Augment:
    """Probabilities and ranges (0 disables)."""

    flip: float = 0.5
    hsv: tuple[float, float, float] = (0.015, 0.5, 0.3)
    exposure: float = 0.25
    blur: float = 0.2
    occlude: float = 0.3
    mosaic: float = 0.5
    scale: float = 0.25        # image scale varied by up to this share (upstream: 0.5)


def letterbox(img: np.ndarray, size: int, rect: bool = False, upscale: bool = True
              ) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Resize the long side to size keeping the aspect ratio and pad (grey 114) to size x size,
    or with ``rect`` only up to the next multiple of 32 (YOLOv5's rectangular inference);
    without ``upscale`` a smaller image keeps its scale and is only padded."""
    h, w = img.shape[:2]
    r = size / max(h, w)
    if not upscale:
        r = min(r, 1.0)
    nw, nh = round(w * r), round(h * r)
    ow, oh = (-(-nw // 32) * 32, -(-nh // 32) * 32) if rect else (size, size)
    out = np.full((oh, ow, 3), 114, np.uint8)
    top, left = (oh - nh) // 2, (ow - nw) // 2
    small = img if (nw, nh) == (w, h) else cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
    out[top:top + nh, left:left + nw] = small
    return out, r, (left, top)


def as_bgr(img: np.ndarray) -> np.ndarray:
    """A 3-channel BGR image (grey images repeated)."""
    return img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


class Samples:
    """Frames and their boxes (class id, x1, y1, x2, y2 in image pixels).

    Decoded images are cached up to ``cache_mb`` (then decoded on demand). With ``keep_scale``
    an image smaller than the inference size keeps its own scale (never upscaled).
    """

    def __init__(self, ds: Dataset | DatasetSet, frames: list[int], cache_mb: float = 1024.0,
                 keep_scale: bool = False) -> None:
        self.ds = ds
        self.frames = list(frames)
        self.cache_bytes = int(cache_mb * 1e6)
        self.keep_scale = keep_scale
        lab = ds.labels[ds.labels[['x1', 'y1', 'x2', 'y2']].notna().all(axis=1)]
        by_frame = {f: g for f, g in lab.groupby('frame')}
        empty = np.zeros((0, 5))
        self.boxes = {}
        for f in self.frames:
            g = by_frame.get(f)
            self.boxes[f] = empty if g is None else np.column_stack(
                [[CLASS_ID[c] for c in g['cls']], g[['x1', 'y1', 'x2', 'y2']].to_numpy(float)])
        self._cache: dict[int, np.ndarray] = {}
        ids = np.concatenate([b[:, 0] for b in self.boxes.values()] or [np.zeros(0)]).astype(int)
        counts = np.bincount(ids, minlength=len(CLASS_ID)).astype(float)
        # inverse class frequency (YOLOv5's --image-weights idea): rare classes picked more
        self.class_weight = np.where(counts > 0, counts.sum() / np.maximum(counts, 1), 0.0)
        self.balance = False
        self.draw_p: np.ndarray | None = None    # how mosaic partners are drawn (None: uniform)

    def frame_weights(self, frames: list[int]) -> np.ndarray:
        """Sampling probabilities: 3/4 uniform, 1/4 by the rarest class in the frame."""
        w = np.array([self.class_weight[self.boxes[f][:, 0].astype(int)].max()
                      if len(self.boxes[f]) else 0.0 for f in frames])
        u = np.full(len(frames), 1.0 / len(frames))
        p: np.ndarray = 0.75 * u + 0.25 * (w / w.sum() if w.sum() > 0 else u)
        return p

    def image(self, f: int) -> np.ndarray:
        """The frame's left image, BGR."""
        img = self._cache.get(f)
        if img is None:
            raw = self.ds.load_image(f, 'left')
            if raw is None:
                raise CheckpointError(f'{self.ds.root}: frame {f} has no left image')
            img = as_bgr(raw)
            if sum(v.nbytes for v in self._cache.values()) + img.nbytes <= self.cache_bytes:
                self._cache[f] = img
        return img

    def scale(self, img: np.ndarray, imgsz: int) -> float:
        """The factor that brings an image to inference size imgsz (long side)."""
        long: int = max(img.shape[:2])
        return min(imgsz, long) / long if self.keep_scale else imgsz / long

    def letterboxed(self, f: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        img, r, (dx, dy) = letterbox(self.image(f), size, upscale=not self.keep_scale)
        b = self.boxes[f].copy()
        b[:, 1:] = b[:, 1:] * r + [dx, dy, dx, dy]
        return img, b

    def crop(self, f: int, imgsz: int, size: int, rng: np.random.Generator, jitter: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray]:
        """A size x size window of the frame scaled to inference size imgsz (long side; the
        scale varied by up to ``jitter``), placed around a random labelled cone; boxes clipped
        to it, those mostly outside dropped."""
        img = self.image(f)
        h, w = img.shape[:2]
        r = self.scale(img, imgsz)
        if jitter:
            r *= float(rng.uniform(1 - jitter, 1 + jitter))
        if r != 1:
            img = cv2.resize(img, (round(w * r), round(h * r)), interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
        b = self.boxes[f].copy()
        b[:, 1:] *= r
        if len(b):
            if self.balance:
                cw = self.class_weight[b[:, 0].astype(int)]
                k = b[rng.choice(len(b), p=cw / cw.sum())]
            else:
                k = b[rng.integers(len(b))]
            cx = (k[1] + k[3]) / 2 + rng.uniform(-0.45, 0.45) * size
            cy = (k[2] + k[4]) / 2 + rng.uniform(-0.45, 0.45) * size
        else:
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        x0 = int(np.clip(cx - size / 2, 0, max(w - size, 0)))
        y0 = int(np.clip(cy - size / 2, 0, max(h - size, 0)))
        out = np.full((size, size, 3), 114, np.uint8)
        win = img[y0:y0 + size, x0:x0 + size]
        out[:win.shape[0], :win.shape[1]] = win
        area = (b[:, 3] - b[:, 1]) * (b[:, 4] - b[:, 2])
        b[:, [1, 3]] = np.clip(b[:, [1, 3]] - x0, 0, win.shape[1])
        b[:, [2, 4]] = np.clip(b[:, [2, 4]] - y0, 0, win.shape[0])
        kept = (b[:, 3] - b[:, 1]) * (b[:, 4] - b[:, 2])
        return out, b[kept >= 0.5 * np.maximum(area, 1e-9)]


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
               rng: np.random.Generator, crop: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(b, 3, s, s) RGB in [0, 1] and targets (n, 6): image, class, cx, cy, w, h.

    Whole letterboxed frames (s = size), or with ``crop`` windows of crop x crop pixels cut at
    inference scale (long side = size), so small cones keep the size they have at inference
    (the mosaic then joins four crop/2 windows at that scale, not four shrunk frames).
    """
    imgs, targets = [], []
    s_out = crop or size
    jit = aug.scale if aug is not None else 0.0
    for i, f in enumerate(frames):
        if aug is not None and aug.mosaic and rng.random() < aug.mosaic and len(samples.frames) >= 4:
            picks = [f] + list(rng.choice(samples.frames, 3, p=samples.draw_p))
            img = np.full((s_out, s_out, 3), 114, np.uint8)
            parts = []
            half = s_out // 2
            for q, g in enumerate(picks):
                im, b = (samples.crop(int(g), size, half, rng, jit) if crop
                         else samples.letterboxed(int(g), half))
                ox, oy = (q % 2) * half, (q // 2) * half
                img[oy:oy + half, ox:ox + half] = im
                b = b.copy()
                b[:, 1:] += [ox, oy, ox, oy]
                parts.append(b)
            boxes = np.vstack(parts)
        elif crop:
            img, boxes = samples.crop(f, size, crop, rng, jit)
        else:
            img, boxes = samples.letterboxed(f, size)
        if aug is not None:
            img, boxes = _augment(img, boxes, aug, rng)
        keep = ((boxes[:, 3] - boxes[:, 1]) > 2) & ((boxes[:, 4] - boxes[:, 2]) > 2)
        boxes = boxes[keep]
        cxcywh = np.column_stack([(boxes[:, 1] + boxes[:, 3]) / 2, (boxes[:, 2] + boxes[:, 4]) / 2,
                                  boxes[:, 3] - boxes[:, 1], boxes[:, 4] - boxes[:, 2]]) / s_out
        targets.append(np.column_stack([np.full(len(boxes), i), boxes[:, 0], cxcywh]))
        imgs.append(img[..., ::-1].transpose(2, 0, 1))
    x = torch.from_numpy(np.ascontiguousarray(np.stack(imgs))).float() / 255.0
    t = torch.from_numpy(np.vstack(targets)).float() if targets else torch.zeros((0, 6))
    return x, t
