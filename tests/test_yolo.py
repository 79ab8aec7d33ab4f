"""YOLOv5: the architecture, checkpoints (ours and the original's pickled layout), NMS, ONNX."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from fsai_tools.pipelines.detection import yolo
from fsai_tools.pipelines.detection.checkpoint import (CheckpointError, load_weights,
                                                       save_weights)
from fsai_tools.pipelines.detection.nms import greedy_nms


def test_parameter_counts_match_the_original() -> None:
    # YOLOv5's own summaries: yolov5n 1,872,157 and yolov5s 7,235,389 parameters (80 classes)
    assert sum(p.numel() for p in yolo.YOLOv5(80, 'n').parameters()) == 1872157
    assert sum(p.numel() for p in yolo.YOLOv5(80, 's').parameters()) == 7235389
    sd = yolo.YOLOv5(5, 's').state_dict()
    assert sd['model.0.conv.weight'].shape == (32, 3, 6, 6)
    assert sd['model.24.m.0.weight'].shape == (30, 128, 1, 1)
    assert torch.allclose(sd['model.24.anchors'][0, 0], torch.tensor([10 / 8, 13 / 8]))
    assert 'model.2.m.0.cv1.conv.weight' in sd and 'model.9.cv2.bn.running_var' in sd


def test_state_dict_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    m = yolo.YOLOv5(5, 'n').eval()
    save_weights(m, tmp_path / 'w.pt', epochs=1)
    back, meta = load_weights(tmp_path / 'w.pt')
    x = torch.rand(1, 3, 128, 160)
    assert meta['nc'] == 5 and meta['size'] == 'n'
    assert torch.equal(m.predict(x), back.predict(x))


def _original_layout(model: yolo.YOLOv5) -> types.ModuleType:
    """Re-class the modules under the original YOLOv5 names, as a real .pt pickles them."""
    mods = {'models': types.ModuleType('models'), 'models.yolo': types.ModuleType('models.yolo'),
            'models.common': types.ModuleType('models.common')}
    names = {yolo.Conv: ('models.common', 'Conv'), yolo.C3: ('models.common', 'C3'),
             yolo.Bottleneck: ('models.common', 'Bottleneck'), yolo.SPPF: ('models.common', 'SPPF'),
             yolo.Concat: ('models.common', 'Concat'), yolo.Detect: ('models.yolo', 'Detect'),
             yolo.YOLOv5: ('models.yolo', 'DetectionModel')}
    fakes = {}
    for cls, (mod, name) in names.items():
        fake = type(name, (cls,), {'__module__': mod})
        setattr(mods[mod], name, fake)
        fakes[cls] = fake
    for m in model.modules():
        if type(m) in fakes:
            m.__class__ = fakes[type(m)]
    sys.modules.update(mods)
    return mods


def test_original_checkpoint_loads_through_the_restricted_path(tmp_path: Path) -> None:
    torch.manual_seed(1)
    ref = yolo.YOLOv5(5, 's').eval()
    for p in ref.parameters():
        p.data = p.data.half().float()          # what survives an fp16 checkpoint
    for b in ref.buffers():
        if b.is_floating_point():
            b.data = b.data.half().float()
    orig = yolo.YOLOv5(5, 's')
    orig.load_state_dict(ref.state_dict())
    mods = _original_layout(orig)
    try:
        torch.save({'epoch': -1, 'best_fitness': None, 'model': orig.half(), 'ema': None,
                    'updates': None, 'optimizer': None, 'opt': {}, 'git': None, 'date': 'x'},
                   tmp_path / 'yolov5s.pt')
    finally:
        for k in mods:
            sys.modules.pop(k, None)
    model, meta = load_weights(tmp_path / 'yolov5s.pt')
    assert meta['source'] == 'original YOLOv5 checkpoint' and meta['nc'] == 5
    x = torch.rand(1, 3, 160, 192)
    assert torch.equal(model.predict(x), ref.predict(x))


def test_a_pickle_naming_anything_else_is_refused(tmp_path: Path) -> None:
    import pickle

    class Evil:
        def __reduce__(self):
            return (print, ('this would run',))

    (tmp_path / 'evil.pt').write_bytes(pickle.dumps({'model': Evil()}))
    with pytest.raises(CheckpointError, match='refused'):
        load_weights(tmp_path / 'evil.pt')
    torch.save({'state_dict': {'foo': torch.zeros(3)}}, tmp_path / 'other.pt')
    with pytest.raises(CheckpointError, match='not a YOLOv5'):
        load_weights(tmp_path / 'other.pt')


def test_nms_keeps_the_best_of_overlapping_boxes() -> None:
    b = torch.tensor([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], dtype=torch.float32)
    s = torch.tensor([0.6, 0.9, 0.5])
    assert greedy_nms(b, s, 0.5).tolist() == [1, 2]      # NMS moved to its own module


def test_onnx_export_matches_torch(tmp_path: Path) -> None:
    import onnxruntime as ort

    from fsai_tools.pipelines.detection.export import export_onnx

    torch.manual_seed(2)
    m = yolo.YOLOv5(5, 'n').eval()
    export_onnx(m, tmp_path / 'm.onnx', 160)
    x = torch.rand(1, 3, 160, 160)
    sess = ort.InferenceSession(str(tmp_path / 'm.onnx'), providers=['CPUExecutionProvider'])
    out = sess.run(None, {'images': x.numpy()})[0]
    assert np.allclose(out, m.predict(x).detach().numpy(), atol=1e-4)


def test_fused_inference_model_gives_the_same_predictions() -> None:
    torch.manual_seed(3)
    m = yolo.YOLOv5(5, 'n').eval()
    for mod in m.modules():                      # non-trivial batch-norm statistics
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.1, 0.1)
            mod.running_var.uniform_(0.5, 1.5)
    x = torch.rand(1, 3, 128, 128)
    with torch.no_grad():
        assert torch.allclose(m.fused().predict(x), m.predict(x), atol=1e-4)


def test_weights_of_another_class_count_are_refused(sim_dataset: Path, tmp_path: Path) -> None:
    from fsai_tools.cli import main

    save_weights(yolo.YOLOv5(80, 'n'), tmp_path / 'coco80.pt')
    assert main(['detect', str(sim_dataset), '--weights', str(tmp_path / 'coco80.pt'), '--out',
                 str(tmp_path / 'det')]) == 1
    assert not (tmp_path / 'det').exists()
    assert main(['detect', str(sim_dataset), '--weights', str(tmp_path / 'missing.pt'), '--out',
                 str(tmp_path / 'det')]) == 1
