"""The shipped weights load weights-only, are small, their card holds the held-out results, and
they still work on a simulated run they were not trained on (the test fixture: small_track,
seed 0)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.weights import SHIPPED, WEIGHTS_DIR, resolve, shipped

pytestmark = pytest.mark.skipif(not all((WEIGHTS_DIR / f).is_file() for f in SHIPPED.values()),
                                reason='no shipped weights in this checkout')


def test_card_and_sizes() -> None:
    card = json.loads((WEIGHTS_DIR / 'card.json').read_text())
    for name, file in SHIPPED.items():
        assert shipped(name).stat().st_size < 5e6
        entry = card[file] if file in card else card['candidates'][name]
        assert entry['bytes'] == shipped(name).stat().st_size
        assert resolve(name) == shipped(name)
    assert card['yolov5n-sim.pt']['heldout_map50'] >= 0.8
    # yolov5n-fs, trained on real frames: its held-out results, and shipped only by the rule
    fs = card['candidates']['yolov5n-fs']
    assert set(fs['autox3']['per_class']) >= {'blue', 'yellow'}
    assert fs['autox3']['map50'] > 10 * fs['baseline_sim_on_autox3']['map50']
    gate = fs['autox3']['map50'] >= 0.6 and fs['sim_heldout']['map50'] >= 0.8
    beats = fs['sim_heldout']['map50'] > fs['sim_baseline_map50']
    assert fs['shipped'] == (gate or beats) == ('yolov5n-fs' in SHIPPED)
    assert card['rektnet-sim.pt']['heldout_err_80px_good'] <= 3.0
    assert (WEIGHTS_DIR / 'README.md').is_file()


def test_shipped_detector_and_keypoints_on_an_unseen_run(sim_dataset: Path, tmp_path: Path) -> None:
    ds = Dataset(sim_dataset)
    frames = sorted(ds.labels['frame'].unique())[::8]
    from fsai_tools.evals.detect import run_eval_detect
    from fsai_tools.pipelines.detection.infer import detect

    for name in ('yolov5n-sim', 'yolov5n-fs'):     # the default one was trained on real frames too
        det = detect(ds, shipped(name), tmp_path / name, frames=frames, progress=False)
        res = run_eval_detect(sim_dataset, det.drop(columns=['det_id']), frames=frames)
        assert res['coco']['map50'] >= 0.6, (name, res['coco'])
    assert main(['eval-keypoints', str(sim_dataset), '--weights', 'rektnet-sim', '--quiet',
                 '--json', str(tmp_path / 'kp.json')]) == 0
    kp = json.loads((tmp_path / 'kp.json').read_text())
    assert kp['good_cones']['80px']['mean'] <= 3.0
    assert kp['good_cones']['80px']['mean'] < kp['mean_layout_err_80px']
    assert np.isfinite(kp['all']['image_px']['mean'])
