"""Transfer from a YOLOv5 checkpoint of another class count (an original 80-class .pt), and
the refusals that name the file; on a few real frames of ../shared/data/real-cones."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from fsai_tools.cli import main
from fsai_tools.cones import CLASSES
from fsai_tools.pipelines.detection import yolo
from fsai_tools.pipelines.detection.checkpoint import (
    CheckpointError,
    load_weights,
    transfer_weights,
)

sys.path.insert(0, str(Path(__file__).parent))
from test_yolo import _original_layout

REAL = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'real-cones'


def _original_80(path: Path) -> dict[str, torch.Tensor]:
    """An 80-class YOLOv5n saved the way upstream's train.py saves (pickled fp16 modules under
    model and ema, as strip_optimizer leaves them); returns its fp16-rounded state_dict."""
    torch.manual_seed(7)
    m = yolo.YOLOv5(80, 'n')
    for mod in m.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.2, 0.2)
            mod.running_var.uniform_(0.5, 1.5)
    mods = _original_layout(m)
    try:
        torch.save({'epoch': -1, 'best_fitness': None, 'model': m.half(), 'ema': None,
                    'updates': None, 'optimizer': None, 'opt': {'imgsz': 640}, 'git': None,
                    'date': '2024-01-01'}, path)
    finally:
        for k in mods:
            sys.modules.pop(k, None)
    return {k: v.float() if v.is_floating_point() else v for k, v in m.state_dict().items()}


def test_transfer_loads_backbone_and_neck_and_rebuilds_the_head(tmp_path: Path) -> None:
    ref = _original_80(tmp_path / 'yolov5n.pt')
    model, meta, msg = transfer_weights(tmp_path / 'yolov5n.pt', len(CLASSES))
    sd = model.state_dict()
    assert meta['nc'] == 80 and model.nc == len(CLASSES)
    assert sd['model.24.m.0.weight'].shape[0] == 3 * (len(CLASSES) + 5)
    same = [k for k in sd if not k.startswith('model.24.m.')]
    assert all(torch.equal(sd[k], ref[k]) for k in same)
    assert f'loaded {len(same)} of {len(sd)} tensors' in msg and 'model.24.m.0' in msg
    # detect refuses the 80-class checkpoint, naming the file and its class count
    with pytest.raises(CheckpointError, match=r'yolov5n\.pt: 80 classes'):
        from fsai_tools.pipelines.detection.infer import Detector
        Detector(tmp_path / 'yolov5n.pt')


def test_unknown_module_refusal_names_the_file(tmp_path: Path) -> None:
    import pickle

    class Evil:
        def __reduce__(self):
            return (print, ('this would run',))

    (tmp_path / 'evil.pt').write_bytes(pickle.dumps({'model': Evil()}))
    with pytest.raises(CheckpointError, match=r'evil\.pt: .*builtins\.print.*refused'):
        load_weights(tmp_path / 'evil.pt')


@pytest.fixture(scope='module')
def real_few(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four frames of the real set's accel video, ingested as a YOLO folder."""
    if not (REAL / 'images').is_dir():
        pytest.skip(f'{REAL} is absent (the shared data beside the repository)')
    d = tmp_path_factory.mktemp('real')
    (d / 'set' / 'images').mkdir(parents=True)
    (d / 'set' / 'labels').mkdir()
    (d / 'set' / 'data.yaml').write_bytes((REAL / 'data.yaml').read_bytes())
    for img in sorted((REAL / 'images').glob('accel_mp4-*.jpg'))[:4]:
        (d / 'set' / 'images' / img.name).symlink_to(img)
        lab = REAL / 'labels' / f'{img.stem}.txt'
        (d / 'set' / 'labels' / lab.name).symlink_to(lab)
    assert main(['ingest', str(d / 'set'), '--out', str(d / 'ds'), '--quiet',
                 '--follow-symlinks']) == 0
    return d / 'ds'


def test_train_from_an_80_class_original_checkpoint(real_few: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    ref = _original_80(tmp_path / 'yolov5n.pt')
    # lr 0: the run must leave every transferred weight as it came
    assert main(['train', 'yolo', str(real_few), '--out', str(tmp_path / 'run'), '--epochs', '1',
                 '--batch', '2', '--imgsz', '320', '--optimizer', 'adam', '--lr0', '0',
                 '--no-augment', '--weights', str(tmp_path / 'yolov5n.pt')]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert 'YOLOv5n with 80 classes; loaded' in line and 'Detect head rebuilt for 5' in line
    back, meta = load_weights(tmp_path / 'run' / 'best.pt')
    assert back.nc == len(CLASSES) == meta['nc']
    sd = back.state_dict()
    for k in ('model.0.conv.weight', 'model.4.m.1.cv2.conv.weight', 'model.9.cv2.bn.weight',
              'model.23.cv3.conv.weight'):
        assert torch.allclose(sd[k], ref[k], atol=1e-6), k
    assert sd['model.24.m.2.weight'].shape == (3 * (len(CLASSES) + 5), 256, 1, 1)
    # detect refuses the original 80-class file in one line naming it
    assert main(['detect', str(real_few), '--weights', str(tmp_path / 'yolov5n.pt'),
                 '--out', str(tmp_path / 'det')]) == 1
    err = capsys.readouterr().err
    assert f'{tmp_path / "yolov5n.pt"}: 80 classes' in err and len(err.splitlines()) == 1
