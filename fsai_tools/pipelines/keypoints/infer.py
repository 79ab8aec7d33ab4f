"""RekTNet inference: crops cut as in training, batched, on torch or onnxruntime."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from fsai_tools.metrics.keypoints import l2_errors
from fsai_tools.pipelines.keypoints.checkpoint import load_weights
from fsai_tools.pipelines.keypoints.crops import MARGIN, crop_bounds, cut, to_image
from fsai_tools.pipelines.keypoints.data import CropSet
from fsai_tools.pipelines.keypoints.rektnet import INPUT_SIZE, RekTNet


def to_tensor(ims: np.ndarray, channels_last: bool = False) -> torch.Tensor:
    """(b, h, w, 3) BGR uint8 -> (b, 3, h, w) float in [0, 1], BGR as MIT feeds it."""
    x = torch.from_numpy(ims).permute(0, 3, 1, 2).float().div_(255.0)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    return x.contiguous(memory_format=fmt)


@torch.no_grad()
def predict_crops(model: RekTNet | KeypointModel, ims: np.ndarray, batch: int = 128
                  ) -> np.ndarray:
    """(n, 7, 2) network coordinates for (n, 80, 80, 3) crops."""
    if isinstance(model, KeypointModel):
        return model.crops(ims, batch)
    model.eval()
    out = []
    for i in range(0, len(ims), batch):
        out.append(model(to_tensor(ims[i:i + batch], True))[1].numpy())
    return np.concatenate(out) if out else np.zeros((0, 7, 2))


def crop_predictions(model: RekTNet | KeypointModel, crops: CropSet,
                     idx: npt.ArrayLike | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Predicted and true points (network units) at the base (unjittered) crops, and the
    (n, 7) errors in 80x80 input pixels and in image pixels."""
    idx = np.arange(len(crops)) if idx is None else np.asarray(idx, int)
    ims, t = crops.batch(idx)
    p = predict_crops(model, ims)
    err80 = l2_errors(p, t) * INPUT_SIZE
    b = crops.bounds[idx]
    errpx = l2_errors(to_image(p, b), to_image(t, b))
    return p, t, err80, errpx


def crop_errors(model: RekTNet | KeypointModel, crops: CropSet,
                idx: npt.ArrayLike | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 7) errors in 80x80 input pixels and in image pixels, at the base (unjittered) crop."""
    return crop_predictions(model, crops, idx)[2:]


BACKENDS = ('auto', 'onnx', 'torch')

#: torch and onnxruntime agree on the keypoints within this (network units, 0..1 of the
#: 80x80 crop; 1e-4 is 0.008 input pixels), checked by tests/test_rektnet.py.
BACKEND_TOLERANCE = 1e-4


def resolve_backend(backend: str) -> str:
    """'auto': onnxruntime where it is installed (1.7x faster than torch, measured on a
    2-core AVX2 CPU), else torch; 'onnx' and 'torch' as they are."""
    if backend == 'auto':
        return 'onnx' if importlib.util.find_spec('onnxruntime') is not None else 'torch'
    return backend


class KeypointModel:
    """RekTNet weights ready for inference on boxes: Conv-BN folded, on torch or onnxruntime
    (the exported model cached in the user's cache folder, keyed by the weights' hash);
    ``backend`` 'auto' is onnxruntime where it is installed."""

    def __init__(self, weights: Path, backend: str = 'auto') -> None:
        model, meta = load_weights(weights)
        self.model = model.fused()
        self.meta = meta
        backend = resolve_backend(backend)
        self.backend = backend
        # MIT's crops are the detector's boxes as they are; the toolkit's add MARGIN
        self.margin = float(meta.get('margin', MARGIN if meta.get('arch') == 'rektnet' else 0.0))
        self._sess = None
        if backend == 'onnx':
            from fsai_tools.pipelines.detection.onnx import cached_onnx, session
            from fsai_tools.pipelines.keypoints.export import export_onnx

            self._sess = session(cached_onnx(Path(weights), 'rektnet',
                                             lambda p: export_onnx(self.model, p)))
        elif backend != 'torch':
            from fsai_tools.pipelines.keypoints.checkpoint import KeypointError
            raise KeypointError(f'backend {backend!r}: choose auto, torch or onnx')

    def crops(self, ims: np.ndarray, batch: int = 128) -> np.ndarray:
        """(n, 7, 2) network coordinates for (n, 80, 80, 3) BGR crops."""
        if self._sess is None:
            return predict_crops(self.model, ims, batch)
        out = [self._sess.run(['points'], {'crops': to_tensor(ims[i:i + batch]).numpy()})[0]
               for i in range(0, len(ims), batch)]
        return np.concatenate(out) if out else np.zeros((0, 7, 2))

    def predict(self, img: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """(n, 7, 2) keypoints in image pixels for (n, 4) x1, y1, x2, y2 boxes of one image."""
        if not len(boxes):
            return np.zeros((0, 7, 2))
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        b = crop_bounds(boxes, self.margin)
        return to_image(self.crops(cut(img, b)), b)
