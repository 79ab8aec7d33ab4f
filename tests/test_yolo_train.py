"""A short YOLOv5 training run really learns; detect writes what eval-depth and eval-detect read."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.pipelines.detection.data import Samples
from fsai_tools.pipelines.detection.train import TrainConfig, evaluate, train
from fsai_tools.pipelines.detection.yolo import YOLOv5


@pytest.fixture(scope='module')
def small_images(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated run seen by a 640x360 camera (fx 530): small images, cones of useful size."""
    from fsai_tools.datasets.ingest import IngestOptions, ingest
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate
    from fsai_tools.rig import Camera, default_rig

    rig = default_rig()
    k = np.array([[530.0, 0, 320], [0, 530, 180], [0, 0, 1]])
    rig.left = Camera(640, 360, k, np.zeros(5), 'plumb_bob', rig.left.T_base_cam, rig.left.frame_id)
    rig.right = Camera(640, 360, k.copy(), np.zeros(5), 'plumb_bob', rig.right.T_base_cam,
                       rig.right.frame_id)
    d = tmp_path_factory.mktemp('yolo')
    simulate(SimOptions(track='small_track', out=d / 'bag', seed=0, duration=4.0, rig=rig,
                        progress=False))
    ingest([d / 'bag'], IngestOptions(out=d / 'dataset', progress=False))
    return d / 'dataset'


def test_short_training_halves_the_loss_and_lifts_map(small_images: Path, tmp_path: Path) -> None:
    ds = Dataset(small_images)
    frames = sorted(ds.labels[ds.labels['x1'].notna()]['frame'].unique())[10:18]
    before = evaluate(YOLOv5(5, 'n'), Samples(ds, frames), frames, 320)
    cfg = TrainConfig(size='n', epochs=160, imgsz=320, batch=8, lr0=5e-3, optimizer='adam',
                      warmup_epochs=0, augment=False)
    res = train(ds, tmp_path / 'run', cfg, progress=False, frames=[int(f) for f in frames])
    log = res['log']
    assert log[-1]['loss'] <= 0.5 * log[0]['loss']
    assert before['map50'] < 0.05 and np.nanmax([r['map50'] for r in log]) >= 0.25
    for name in ('best.pt', 'last.pt', 'results.csv', 'curves.png', 'split.json'):
        assert (tmp_path / 'run' / name).is_file(), name
    # detect writes detections.parquet and YOLO files that eval-detect and eval-depth read
    assert main(['detect', str(small_images), '--weights', str(tmp_path / 'run' / 'best.pt'),
                 '--out', str(tmp_path / 'det'), '--imgsz', '320']) == 0
    det = pd.read_parquet(tmp_path / 'det' / 'detections.parquet')
    assert {'frame', 'det_id', 'cls', 'score', 'x1', 'y1', 'x2', 'y2'} <= set(det.columns)
    assert main(['eval-detect', str(small_images), '--pred', str(tmp_path / 'det' / 'labels'),
                 '--json', str(tmp_path / 'm.json')]) == 0
    assert json.loads((tmp_path / 'm.json').read_text())['coco']['map50'] > 0.05
    assert main(['eval-depth', str(small_images), '--out', str(tmp_path / 'depth'), '--quiet',
                 '--tiers', 'lidar', '--boxes', str(tmp_path / 'det' / 'detections.parquet'),
                 '--min-score', '0.01']) == 0
