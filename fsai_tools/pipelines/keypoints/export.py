"""RekTNet to ONNX: input ``crops`` (b, 3, 80, 80), outputs ``heatmaps`` and ``points``."""

from __future__ import annotations

from pathlib import Path

import torch

from fsai_tools.pipelines.keypoints.rektnet import INPUT_SIZE, RekTNet


def export_onnx(model: RekTNet, path: Path, batch: int = 64, opset: int = 17) -> Path:
    """Write an ONNX file with a dynamic batch axis."""
    was_training = model.training
    model.eval()
    x = torch.zeros(batch, 3, INPUT_SIZE, INPUT_SIZE)
    torch.onnx.export(model, (x,), str(path), input_names=['crops'],
                      output_names=['heatmaps', 'points'], opset_version=opset, dynamo=False,
                      dynamic_axes={'crops': {0: 'b'}, 'heatmaps': {0: 'b'}, 'points': {0: 'b'}})
    model.train(was_training)
    return Path(path)
