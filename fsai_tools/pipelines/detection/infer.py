"""YOLOv5 inference: letterbox, the network (torch or onnxruntime), NMS, boxes in image pixels.

The inference size is the long side the image is letterboxed to (a rectangle padded to a
multiple of 32, YOLOv5's rectangular inference: HD720 at 1280 gives 1280x736). With
``keep_scale`` (stored with weights trained that way) an image smaller than the size keeps its
own scale (a 640x640 frame stays 640x640), so each source is seen at the scale it was trained at.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import torch

from fsai_tools.cones import CLASSES
from fsai_tools.pipelines.detection.checkpoint import CheckpointError, load_weights
from fsai_tools.pipelines.detection.data import letterbox
from fsai_tools.pipelines.detection.nms import MAX_DET, postprocess
from fsai_tools.pipelines.detection.yolo import YOLOv5

if TYPE_CHECKING:
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.datasets.dataset import Dataset

DET_COLUMNS = ['frame', 'cls', 'score', 'x1', 'y1', 'x2', 'y2']


@dataclass
class InferConfig:
    """Thresholds and size of inference (COCO scoring wants conf 0.001; use wants 0.25)."""

    imgsz: int | None = None     # long side; None: what the weights were trained at, else 640
    conf: float = 0.001
    iou: float = 0.6
    max_det: int = MAX_DET
    batch: int = 16


def input_side(h: int, w: int, imgsz: int, keep_scale: bool) -> int:
    """The long side an h x w image is letterboxed to."""
    return min(imgsz, max(h, w)) if keep_scale else imgsz


def to_tensor(ims: Sequence[np.ndarray], channels_last: bool = True) -> torch.Tensor:
    """Letterboxed BGR uint8 images to a (b, 3, h, w) RGB float tensor in [0, 1] (channels-last
    memory for torch's convolutions, or contiguous)."""
    if channels_last:       # (b, h, w, 3) memory seen as (b, 3, h, w): no transposing copy
        t = torch.from_numpy(np.ascontiguousarray(np.stack(ims)[..., ::-1])).permute(0, 3, 1, 2)
        return t.float().div_(255.0).contiguous(memory_format=torch.channels_last)
    x = np.ascontiguousarray(np.stack([im[..., ::-1].transpose(2, 0, 1) for im in ims]))
    return torch.from_numpy(x).float().div_(255.0)


def detect_images(forward: Callable[[torch.Tensor], torch.Tensor], images: Sequence[np.ndarray],
                  imgsz: int, keep_scale: bool = False, conf: float = 0.001, iou: float = 0.6,
                  max_det: int = MAX_DET, batch: int = 16, channels_last: bool = True
                  ) -> list[np.ndarray]:
    """Per image (n, 6): x1 y1 x2 y2 score class in the image's own pixels, clipped to it.

    ``forward`` maps an input batch to decoded predictions (b, n, 5 + nc); images of the same
    letterboxed shape are batched together, in chunks of ``batch``.
    """
    out: list[np.ndarray] = [np.zeros((0, 6))] * len(images)
    boxed = []
    for im in images:
        h, w = im.shape[:2]
        boxed.append((letterbox(im, input_side(h, w, imgsz, keep_scale), rect=True), (h, w)))
    by_shape: dict[tuple[int, ...], list[int]] = {}
    for i, ((lb, _, _), _) in enumerate(boxed):
        by_shape.setdefault(lb.shape, []).append(i)
    for idx in by_shape.values():
        for s in range(0, len(idx), batch):
            chunk = idx[s:s + batch]
            x = to_tensor([boxed[i][0][0] for i in chunk], channels_last)
            dets = postprocess(forward(x), conf, iou, max_det,
                               shape=(int(x.shape[2]), int(x.shape[3])))
            for i, dt in zip(chunk, dets):
                (_, r, (dx, dy)), (h, w) = boxed[i]
                d = dt.numpy().astype(float)
                d[:, [0, 2]] = ((d[:, [0, 2]] - dx) / r).clip(0, w)
                d[:, [1, 3]] = ((d[:, [1, 3]] - dy) / r).clip(0, h)
                out[i] = d
    return out


def model_forward(model: YOLOv5) -> Callable[[torch.Tensor], torch.Tensor]:
    """The decoded forward pass of a torch model, in inference mode."""
    model.eval()

    def run(x: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return model.predict(x)

    return run


def to_frame(frames: Sequence[int], dets: Sequence[np.ndarray]) -> pd.DataFrame:
    """Detections as rows of frame, cls, score, x1, y1, x2, y2."""
    parts = [pd.DataFrame({'frame': int(f), 'cls': [CLASSES[int(c)] for c in d[:, 5]],
                           'score': d[:, 4], 'x1': d[:, 0], 'y1': d[:, 1], 'x2': d[:, 2],
                           'y2': d[:, 3]}) for f, d in zip(frames, dets) if len(d)]
    if not parts:
        return pd.DataFrame(columns=DET_COLUMNS)
    return pd.concat(parts, ignore_index=True)[DET_COLUMNS]


def predict_frames(model: YOLOv5, load: Callable[[int], np.ndarray], frames: Sequence[int],
                   imgsz: int, keep_scale: bool = False, conf: float = 0.001, iou: float = 0.6,
                   max_det: int = MAX_DET, batch: int = 16) -> pd.DataFrame:
    """Detections in image pixels for frames (``load`` gives a frame's BGR image)."""
    frames = list(frames)
    dets: list[np.ndarray] = []
    fwd = model_forward(model)
    for s in range(0, len(frames), batch):
        ims = [load(int(f)) for f in frames[s:s + batch]]
        dets += detect_images(fwd, ims, imgsz, keep_scale, conf, iou, max_det, batch)
    return to_frame(frames, dets)


class Detector:
    """Weights ready for inference: Conv-BN folded, channels-last, on torch or onnxruntime."""

    def __init__(self, weights: Path, cfg: InferConfig | None = None, backend: str = 'torch'
                 ) -> None:
        self.weights = Path(weights)
        self.cfg = cfg or InferConfig()
        model, self.meta = load_weights(self.weights)
        if model.nc != len(CLASSES):
            raise CheckpointError(f'{self.weights}: {model.nc} classes, the toolkit\'s datasets '
                                  f'have {len(CLASSES)} ({", ".join(CLASSES)}); fine-tune it '
                                  'first: fsai train yolo DATA --weights FILE')
        self.imgsz = int(self.cfg.imgsz or self.meta.get('imgsz') or 640)
        self.keep_scale = bool(self.meta.get('keep_scale', False))
        self.backend = backend
        self.model = model.fused()
        if backend == 'onnx':
            from fsai_tools.pipelines.detection.onnx import OnnxForward
            self.forward: Callable[[torch.Tensor], torch.Tensor] = OnnxForward(self.weights,
                                                                               self.model)
        elif backend == 'torch':
            self.forward = model_forward(self.model)
        else:
            raise CheckpointError(f'backend {backend!r}: choose torch or onnx')

    def __call__(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Per image (n, 6): x1 y1 x2 y2 score class in image pixels."""
        c = self.cfg
        return detect_images(self.forward, images, self.imgsz, self.keep_scale, c.conf, c.iou,
                             c.max_det, c.batch, channels_last=self.backend == 'torch')

    def frames(self, load: Callable[[int], np.ndarray], frames: Sequence[int],
               progress: bool = False) -> pd.DataFrame:
        """Detections of frames as a table (``load`` gives a frame's BGR image)."""
        from fsai_tools.progress import progress_bar

        frames = [int(f) for f in frames]
        dets: list[np.ndarray] = []
        step = self.cfg.batch
        for s in progress_bar(range(0, len(frames), step), desc='detect', enabled=progress,
                              unit='batch'):
            dets += self([load(f) for f in frames[s:s + step]])
        return to_frame(frames, dets)

    def info(self) -> dict[str, Any]:
        """What the run used, for detect.json."""
        c = self.cfg
        return {'weights': str(self.weights), 'imgsz': self.imgsz, 'keep_scale': self.keep_scale,
                'conf': c.conf, 'iou': c.iou, 'max_det': c.max_det, 'backend': self.backend,
                **{k: v for k, v in self.meta.items() if isinstance(v, (int, float, str))}}


def detect_dataset(ds: Dataset | DatasetSet, detector: Detector, out: Path,
                   frames: Sequence[int] | None = None, progress: bool = True) -> pd.DataFrame:
    """Detections of every frame (or of ``frames``) of a dataset: ``detections.parquet``,
    YOLO prediction files in ``out/labels`` and ``detect.json`` (what the run used, and the
    dataset it ran on)."""
    import json

    from fsai_tools.datasets.export import write_yolo_labels
    from fsai_tools.pipelines.detection.data import as_bgr

    if hasattr(ds, 'require_camera'):
        ds.require_camera('detect')
    frames = [int(f) for f in (ds.frames['frame'] if frames is None else frames)]
    sizes: dict[int, tuple[int, int]] = {}

    def load(f: int) -> np.ndarray:
        raw = ds.load_image(f, 'left')
        if raw is None:
            raise CheckpointError(f'{ds.root}: frame {f} has no left image')
        img = as_bgr(raw)
        sizes[f] = (img.shape[1], img.shape[0])
        return img

    det = detector.frames(load, frames, progress)
    det.insert(1, 'det_id', np.arange(len(det)))
    write_yolo_labels(out / 'labels', det, frames, sizes)
    det.to_parquet(out / 'detections.parquet', index=False)
    (out / 'detect.json').write_text(json.dumps({'dataset': str(ds.root), **detector.info()}))
    return det


def detect(ds: Dataset | DatasetSet, weights: Path, out: Path, imgsz: int | None = None,
           conf: float = 0.001, iou: float = 0.6, progress: bool = True,
           frames: Sequence[int] | None = None, max_det: int = MAX_DET,
           backend: str = 'torch') -> pd.DataFrame:
    """:func:`detect_dataset` with a :class:`Detector` made from weights and thresholds."""
    return detect_dataset(ds, Detector(weights, InferConfig(imgsz, conf, iou, max_det), backend),
                          out, frames, progress)
