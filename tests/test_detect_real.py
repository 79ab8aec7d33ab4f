"""Detection on real frames (../shared/data/real-cones): eval-detect in one pass with its
thresholds, the reasons a rig-less image set has no breakdowns, per-source scale, whole-dataset
validation splits with sampling weights, and the onnx backend with its cache."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fsai_tools.cli import main
from fsai_tools.weights import SHIPPED, WEIGHTS_DIR

REAL = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'real-cones'
SIM_W = WEIGHTS_DIR / SHIPPED['yolov5n-sim']


def _image_set(d: Path, video: str, n: int | None = None, every: int = 1) -> Path:
    """Every ``every``-th frame of one real video, the first n of them, as a YOLO folder
    (links to the shared frames)."""
    (d / 'images').mkdir(parents=True)
    (d / 'labels').mkdir()
    (d / 'data.yaml').write_bytes((REAL / 'data.yaml').read_bytes())
    for img in sorted((REAL / 'images').glob(f'{video}_mp4-*.jpg'))[::every][:n]:
        (d / 'images' / img.name).symlink_to(img)
        (d / 'labels' / f'{img.stem}.txt').symlink_to(REAL / 'labels' / f'{img.stem}.txt')
    return d


@pytest.fixture(scope='module')
def real_sets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three small per-video datasets (accel, autox2, autox4) and one with a rig."""
    if not (REAL / 'images').is_dir():
        pytest.skip(f'{REAL} is absent (the shared data beside the repository)')
    from fsai_tools.rig import default_rig, save_rig

    d = tmp_path_factory.mktemp('realsets')
    out = {}
    for video, n in (('accel', 4), ('autox2', 3), ('autox4', 3)):
        src = _image_set(d / f'src-{video}', video, n)
        assert main(['ingest', str(src), '--out', str(d / video), '--quiet',
                     '--follow-symlinks']) == 0
        out[video] = d / video
    rig = default_rig()
    rig.left.width, rig.left.height = 640, 640
    rig.left.K = np.array([[400.0, 0, 320], [0, 400.0, 320], [0, 0, 1]])
    save_rig(rig, d / 'rig.yaml')
    assert main(['ingest', str(d / 'src-accel'), '--out', str(d / 'accel-rig'), '--quiet',
                 '--rig', str(d / 'rig.yaml'), '--follow-symlinks']) == 0
    out['accel-rig'] = d / 'accel-rig'
    return out


@pytest.mark.skipif(not SIM_W.is_file(), reason='no shipped yolov5n-sim')
def test_eval_detect_runs_once_with_thresholds_and_says_why_breakdowns_are_missing(
        real_sets: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ds = real_sets['accel']
    assert main(['eval-detect', str(ds), '--weights', 'yolov5n-sim', '--imgsz', '640',
                 '--conf', '0.01', '--max-det', '5', '--json', str(tmp_path / 'm.json'),
                 '--quiet']) == 0
    m = json.loads((tmp_path / 'm.json').read_text())
    assert 0 < m['n_detections'] <= 5 * 4 and 'subsets' not in m
    assert set(m['subsets_missing']) == {'good/bad', 'distance-bin'}
    assert '--rig' in m['subsets_missing']['good/bad']
    assert 'no good/bad or distance-bin breakdown' in capsys.readouterr().out
    # the same detections as detect writes (one network pass either way)
    assert main(['detect', str(ds), '--weights', 'yolov5n-sim', '--imgsz', '640', '--conf',
                 '0.01', '--max-det', '5', '--out', str(tmp_path / 'det'), '--quiet']) == 0
    assert main(['eval-detect', str(ds), '--pred', str(tmp_path / 'det' / 'labels'), '--json',
                 str(tmp_path / 'p.json')]) == 0
    p = json.loads((tmp_path / 'p.json').read_text())
    assert p['n_detections'] == m['n_detections']
    assert abs(p['coco']['map50'] - m['coco']['map50']) < 1e-3
    # with a rig: good/bad and distance bins (box-height ranges, said so)
    assert main(['eval-detect', str(real_sets['accel-rig']), '--weights', 'yolov5n-sim',
                 '--imgsz', '640', '--json', str(tmp_path / 'r.json'), '--quiet']) == 0
    r = json.loads((tmp_path / 'r.json').read_text())
    assert {'good', 'bad', '0-5 m', '20+ m'} <= set(r['subsets'])
    assert 'box height' in r['notes'][0] and 'subsets_missing' not in r


def test_whole_datasets_validate_and_weights_share_the_draws(real_sets: dict[str, Path]) -> None:
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.pipelines.detection.train import (
        TrainConfig,
        draw_probs,
        epoch_order,
        split_frames,
    )

    ds = DatasetSet([real_sets['accel'], real_sets['autox2'], real_sets['autox4']])
    train_f, val_f = split_frames(ds, 6, val_parts=(2,))
    part = dict(zip(ds.frames['frame'], ds.frames['part']))
    assert {part[f] for f in train_f} == {0, 1} and {part[f] for f in val_f} == {2}
    assert len(train_f) == 7 and len(val_f) == 3          # no video split
    cfg = TrainConfig(sample_weights=(1.0, 3.0))
    p = draw_probs(train_f, part, cfg, None)
    share = sum(pi for f, pi in zip(train_f, p) if part[f] == 1)
    assert share == pytest.approx(0.75)
    draws = epoch_order(np.random.default_rng(0), train_f, 4000, p)
    assert np.mean([part[int(f)] == 1 for f in draws]) == pytest.approx(0.75, abs=0.03)


def test_frames_keep_their_scale(real_sets: dict[str, Path]) -> None:
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.pipelines.detection.data import Samples, letterbox
    from fsai_tools.pipelines.detection.infer import input_side

    assert input_side(640, 640, 1280, True) == 640 and input_side(720, 1280, 1280, True) == 1280
    assert input_side(640, 640, 1280, False) == 1280
    hd, _, _ = letterbox(np.zeros((720, 1280, 3), np.uint8), 1280, rect=True)
    assert hd.shape[:2] == (736, 1280)
    ds = Dataset(real_sets['accel'])
    f = int(ds.frames['frame'].iloc[0])
    s = Samples(ds, [f], keep_scale=True)
    img, boxes = s.crop(f, 1280, 640, np.random.default_rng(0))
    assert np.array_equal(img, s.image(f))               # the whole frame, unscaled
    assert np.allclose(boxes, s.boxes[f])
    up = Samples(ds, [f], keep_scale=False)
    assert up.scale(up.image(f), 1280) == 2.0 and s.scale(s.image(f), 1280) == 1.0


@pytest.mark.skipif(not SIM_W.is_file(), reason='no shipped yolov5n-sim')
def test_onnx_backend_equals_torch_and_caches_outside_the_package(
        real_sets: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.pipelines.detection.infer import Detector, InferConfig
    from fsai_tools.pipelines.detection.onnx import weights_hash

    monkeypatch.setenv('FSAI_CACHE', str(tmp_path / 'cache'))
    ds = Dataset(real_sets['autox2'])
    ims = [ds.load_image(int(f)) for f in ds.frames['frame']]
    cfg = InferConfig(imgsz=640, conf=0.01)
    a = Detector(SIM_W, cfg)(ims)
    onnx = Detector(SIM_W, cfg, 'onnx')
    b = onnx(ims)
    cached = onnx.forward.path
    assert cached.parent == tmp_path / 'cache' / 'onnx' and weights_hash(SIM_W) in cached.name
    assert not any(WEIGHTS_DIR.glob('*.onnx'))
    for x, y in zip(a, b):
        assert len(x) == len(y) and np.allclose(x, y, atol=0.05)
    mtime = cached.stat().st_mtime_ns
    assert Detector(SIM_W, cfg, 'onnx').forward.path.stat().st_mtime_ns == mtime



@pytest.mark.skipif(not (WEIGHTS_DIR / SHIPPED['yolov5n-fs']).is_file(),
                    reason='no shipped yolov5n-fs')
def test_default_detector_finds_real_cones_on_the_held_out_video(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """yolov5n-fs never saw the autox3 video: on every 8th of its frames it scores as its card
    says (COCO mAP@0.5 0.654 on all 261), and it is what eval-detect runs without --weights."""
    if not (REAL / 'images').is_dir():
        pytest.skip(f'{REAL} is absent (the shared data beside the repository)')
    src = _image_set(tmp_path / 'src', 'autox3', every=8)
    assert main(['ingest', str(src), '--out', str(tmp_path / 'ds'), '--quiet',
                 '--follow-symlinks']) == 0
    assert main(['eval-detect', str(tmp_path / 'ds'), '--json', str(tmp_path / 'fs.json'),
                 '--quiet']) == 0
    assert main(['eval-detect', str(tmp_path / 'ds'), '--weights', 'yolov5n-sim', '--json',
                 str(tmp_path / 'sim.json'), '--quiet']) == 0
    fs = json.loads((tmp_path / 'fs.json').read_text())['coco']
    sim = json.loads((tmp_path / 'sim.json').read_text())['coco']
    assert fs['map50'] >= 0.5, fs
    assert fs['per_class']['blue']['ap50'] >= 0.4 and fs['per_class']['yellow']['ap50'] >= 0.4
    assert fs['map50'] > 10 * sim['map50']
    assert 'weights: yolov5n-fs' in capsys.readouterr().out
    assert json.loads((tmp_path / 'fs.json').read_text())['weights'].endswith('yolov5n-fs.pt')
