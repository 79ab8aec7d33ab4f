"""YOLOv5 to ONNX (the decoded output, as the original's export gives it)."""

from __future__ import annotations

from pathlib import Path

import torch

from fsai_tools.pipelines.detection.yolo import YOLOv5


class _Decoded(torch.nn.Module):
    def __init__(self, model: YOLOv5) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model.predict(x)


def export_onnx(model: YOLOv5, path: Path, imgsz: int = 640, opset: int = 17,
                dynamic: bool = False) -> Path:
    """Write an ONNX file with input ``images`` (1, 3, imgsz, imgsz) and decoded ``output``;
    ``dynamic`` makes batch, height and width free (any multiple of 32)."""
    was_training = model.training
    wrapper = _Decoded(model).eval()     # a new module starts in training mode: BN would drift
    x = torch.zeros(1, 3, imgsz, imgsz)
    axes = {'images': {0: 'b', 2: 'h', 3: 'w'}, 'output': {0: 'b', 1: 'n'}} if dynamic else None
    torch.onnx.export(wrapper, (x,), str(path), input_names=['images'], output_names=['output'],
                      opset_version=opset, dynamo=False, dynamic_axes=axes)
    model.train(was_training)
    return Path(path)
