"""onnxruntime as an inference backend: the exported model cached in the user's cache folder.

The ONNX file is written once per weights file, keyed by the SHA-256 of its bytes (and the
export's version), under ``$FSAI_CACHE``, else ``$XDG_CACHE_HOME/fsai-tools``, else
``~/.cache/fsai-tools`` (never inside the installed package), and written to a temporary name
then renamed so that two runs at once never read half a file.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from fsai_tools.pipelines.detection.checkpoint import CheckpointError

if TYPE_CHECKING:
    from onnxruntime import InferenceSession

    from fsai_tools.pipelines.detection.yolo import YOLOv5

EXPORT_VERSION = 1


def cache_dir() -> Path:
    """The user's cache folder for exported models."""
    if os.environ.get('FSAI_CACHE'):
        return Path(os.environ['FSAI_CACHE'])
    base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(base) / 'fsai-tools'


def weights_hash(path: Path) -> str:
    """SHA-256 of a file's bytes (hex, first 16 characters)."""
    h = hashlib.sha256()
    with Path(path).open('rb') as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b''):
            h.update(chunk)
    return h.hexdigest()[:16]


def cached_onnx(weights: Path, kind: str, export: Callable[[Path], object]) -> Path:
    """The cached ONNX file of weights (``export(path)`` writes it the first time)."""
    folder = cache_dir() / 'onnx'
    path = folder / f'{kind}-{weights_hash(weights)}-v{EXPORT_VERSION}.onnx'
    if path.is_file():
        return path
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f'.{path.name}.{os.getpid()}.tmp'
        export(tmp)
        tmp.replace(path)
    except OSError as err:
        raise CheckpointError(f'{folder}: cannot write the exported model ({err.strerror}); '
                              'set FSAI_CACHE to a writable folder') from None
    return path


def session(path: Path) -> InferenceSession:
    """An onnxruntime CPU session (with the threads torch uses)."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise CheckpointError('--backend onnx needs onnxruntime: pip install '
                              '"fsai-tools[onnx]" (or onnxruntime)') from None
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = torch.get_num_threads()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), opts, providers=['CPUExecutionProvider'])


class OnnxForward:
    """YOLOv5's decoded forward pass on onnxruntime (dynamic batch and size)."""

    def __init__(self, weights: Path, model: YOLOv5) -> None:
        from fsai_tools.pipelines.detection.export import export_onnx

        self.path = cached_onnx(weights, f'yolov5{model.size}',
                                lambda p: export_onnx(model, p, 640, dynamic=True))
        self.sess = session(self.path)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = self.sess.run(None, {'images': np.ascontiguousarray(x.numpy())})[0]
        return torch.from_numpy(out)
