"""YOLOv5 training images at inference scale (crops), rectangular letterbox, several datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fsai_tools.datasets.concat import STRIDE, DatasetSet
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.pipelines.detection.data import Augment, Samples, letterbox, make_batch
from fsai_tools.pipelines.detection.train import split_frames


def test_rect_letterbox_pads_to_a_multiple_of_32() -> None:
    img = np.zeros((720, 1280, 3), np.uint8)
    out, r, (dx, dy) = letterbox(img, 1280, rect=True)
    assert out.shape == (736, 1280, 3) and r == 1.0 and (dx, dy) == (0, 8)
    out, r, _ = letterbox(img, 640)
    assert out.shape == (640, 640, 3) and r == 0.5


def test_crops_keep_the_inference_scale(sim_dataset: Path) -> None:
    ds = Dataset(sim_dataset)
    frames = sorted(ds.labels['frame'].unique())[:6]
    s = Samples(ds, [int(f) for f in frames])
    rng = np.random.default_rng(0)
    x, t = make_batch(s, [int(f) for f in frames], 1280, None, rng, crop=320)
    assert x.shape == (6, 3, 320, 320)
    assert len(t) and (t[:, 2:4] >= 0).all() and (t[:, 2:4] <= 1).all()
    # every box in a crop is a labelled box at full resolution, shifted (not scaled)
    heights = {round(h, 3) for f in frames for h in (s.boxes[int(f)][:, 4] - s.boxes[int(f)][:, 2])}
    kept = t[:, 5].numpy() * 320
    unclipped = kept[(t[:, 3] - t[:, 5] / 2 > 0.01) & (t[:, 3] + t[:, 5] / 2 < 0.99)]
    assert len(unclipped) and all(any(abs(h - g) < 1e-3 for g in heights) for h in unclipped)
    x2, t2 = make_batch(s, [int(f) for f in frames], 1280, Augment(), rng, crop=320)
    assert x2.shape == (6, 3, 320, 320)


def test_several_datasets_hold_out_a_block_of_each(sim_dataset: Path) -> None:
    both = DatasetSet([sim_dataset, sim_dataset])
    assert len(both.frames) == 2 * len(Dataset(sim_dataset).frames)
    train, val = split_frames(both, 6)
    assert {f // STRIDE for f in val} == {0, 1} and not set(train) & set(val)
    f = val[-1]
    assert np.array_equal(both.load_image(f), Dataset(sim_dataset).load_image(f % STRIDE))
