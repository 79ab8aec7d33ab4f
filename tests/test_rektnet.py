"""RekTNet: layout, soft-argmax, the per-sample loss, crops, MIT's CSV, weights, a short training
run that really learns, eval-keypoints and the learned pipeline in eval-depth."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.pipelines.keypoints.checkpoint import KeypointError, load_weights, save_weights
from fsai_tools.pipelines.keypoints.crops import crop_bounds, cut, jitter_bounds, to_crop, to_image
from fsai_tools.pipelines.keypoints.data import CropSet, crops_from_dataset, read_mit_csv
from fsai_tools.pipelines.keypoints.loss import geo_terms, rektnet_loss
from fsai_tools.pipelines.keypoints.rektnet import KPT_NAMES, RekTNet, soft_argmax
from fsai_tools.pipelines.keypoints.train import (KeypointTrainConfig, crop_errors,
                                                  mean_layout_error, train_rektnet)

MIT_KEYS = {'conv', 'bn', 'out'} | {f'res{i}' for i in range(1, 5)}
BLOCK_KEYS = {'conv1', 'bn1', 'conv2', 'bn2', 'shortcut_conv', 'shortcut_bn'}


def test_layout_matches_mit_names_and_shapes() -> None:
    m = RekTNet().eval()
    sd = m.state_dict()
    assert {k.split('.')[0] for k in sd} == MIT_KEYS
    assert {k.split('.')[1] for k in sd if k.startswith('res')} == BLOCK_KEYS
    assert sd['conv.weight'].shape == (16, 3, 7, 7) and sd['out.weight'].shape == (7, 128, 1, 1)
    assert [sd[f'res{i}.conv1.weight'].shape[0] for i in range(1, 5)] == [16, 32, 64, 128]
    assert m.res1.conv1.dilation == (2, 2) and m.res1.conv1.padding == (2, 2)
    hm, pts = m(torch.rand(2, 3, 80, 80))
    assert hm.shape == (2, 7, 80, 80) and pts.shape == (2, 7, 2)
    assert torch.allclose(hm.sum((2, 3)), torch.ones(2, 7), atol=1e-5)
    assert float(pts.min()) >= 0 and float(pts.max()) <= 79 / 80
    # the fused inference copy computes the same thing
    m.bn.running_mean.uniform_(-0.2, 0.2)
    x = torch.rand(3, 3, 80, 80)
    assert torch.allclose(m(x)[1], m.fused()(x.contiguous(memory_format=torch.channels_last))[1],
                          atol=1e-5)


def test_soft_argmax_of_a_peak_is_its_pixel() -> None:
    logits = torch.full((1, 2, 80, 80), -50.0)
    logits[0, 0, 10, 30] = 50.0
    logits[0, 1, 79, 0] = 50.0
    _, pts = soft_argmax(logits)
    assert torch.allclose(pts[0], torch.tensor([[30 / 80, 10 / 80], [0.0, 79 / 80]]), atol=1e-6)
    # a flat map has its expectation in the middle of linspace(0, 79/80)
    _, flat = soft_argmax(torch.zeros(1, 1, 80, 80))
    assert torch.allclose(flat, torch.full((1, 1, 2), 79 / 160), atol=1e-6)


def _layout() -> torch.Tensor:
    """An ideal cone layout: straight sides, level horizontals (x, y in crop units)."""
    top = (0.5, 0.1)
    side = lambda s, y: (0.5 + s * (y - 0.1) * 0.45, y)  # noqa: E731
    return torch.tensor([top, side(-1, 0.4), side(1, 0.4), side(-1, 0.65), side(1, 0.65),
                         side(-1, 0.9), side(1, 0.9)])


def test_geo_terms_are_per_sample() -> None:
    good = _layout()
    bad = good.clone()
    bad[3] += torch.tensor([0.2, -0.1])
    v, h = geo_terms(torch.stack([good, good]))
    assert float(v.abs().max()) < 1e-6 and float(h.abs().max()) < 1e-6
    v2, h2 = geo_terms(torch.stack([good, bad]))
    # the ideal sample keeps zero whatever shares its batch (the original mixes samples)
    assert float(v2[0]) < 1e-6 and float(h2[0]) < 1e-6
    assert float(v2[1]) > 0.01 and float(h2[1]) > 0.01
    loss, parts = rektnet_loss(torch.stack([good, bad]), torch.stack([good, good]), 1.0, 1.0)
    assert parts['location'] == pytest.approx(0.3 / 2, rel=1e-5)   # |0.2| + |0.1|, batch mean
    assert float(loss) == pytest.approx(parts['location'] + parts['geo'], rel=1e-5)


def test_crop_mapping_both_ways_and_pixel_convention() -> None:
    rng = np.random.default_rng(1)
    boxes = np.array([[100.3, 50.2, 120.8, 80.1], [5.0, 7.0, 25.0, 60.0]])
    b = crop_bounds(boxes)
    uv = rng.uniform(0, 100, (2, 7, 2))
    assert np.allclose(to_image(to_crop(uv, b), b), uv)
    # an 80 px crop of an 80 px region: pixel j is t = j / 80
    region = np.array([[10, 20, 90, 100]])
    img = np.zeros((200, 200, 3), np.uint8)
    img[20 + 33, 10 + 47] = 255
    crop = cut(img, region)[0]
    y, x = np.unravel_index(crop[..., 0].argmax(), crop.shape[:2])
    assert (x, y) == (47, 33)
    assert np.allclose(to_crop(np.array([[[57.0, 53.0]]]), region), [[[47 / 80, 33 / 80]]])
    jb = jitter_bounds(b, rng, 0.1)
    assert (jb[:, 2] > jb[:, 0]).all() and np.abs(jb - b).max() <= np.ceil(0.1 * 80)


def test_flip_swaps_left_and_right() -> None:
    img = np.zeros((60, 60, 3), np.uint8)
    kp = np.array([[30, 5], [24, 20], [36, 20], [20, 35], [40, 35], [14, 50], [46, 50]], float)
    for k, (u, v) in enumerate(kp):
        cv2.circle(img, (int(u), int(v)), 1, (0, 0, 40 + 30 * k), -1)
    cs = CropSet([img], np.array([[0, 0, 60, 60]]), kp[None], pd.DataFrame([{}]))
    from fsai_tools.pipelines.keypoints.data import FLIP_ORDER

    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(8):
        ims, t = cs.batch([0], rng, 0.0, augment=True)
        uv = np.clip(np.round(t[0] * 80).astype(int), 0, 79)
        red = ims[0, :, :, 2].astype(float)
        vals = np.array([red[y - 1:y + 2, x - 1:x + 2].max() for x, y in uv])
        # the target named mid_L_top must sit on the mark of the point that is now on the left
        flipped = uv[1, 0] < uv[2, 0] and vals[1] > vals[2]
        order = np.array(FLIP_ORDER) if flipped else np.arange(7)
        assert uv[1, 0] < uv[2, 0] and uv[5, 0] < uv[6, 0]       # L is left of R either way
        assert np.all(np.argsort(vals) == np.argsort(order)), (vals, flipped)
        seen.add(flipped)
    assert seen == {True, False}


def test_mit_csv_import(tmp_path: Path) -> None:
    img = np.full((40, 30, 3), 90, np.uint8)
    cv2.imwrite(str(tmp_path / 'a.jpg'), img)
    cv2.imwrite(str(tmp_path / 'tiny.jpg'), img[:8])
    head = ['', '', 'top', 'mid_R_top', 'mid_R_bot', 'bot_R', 'bot_L', 'mid_L_bot', 'mid_L_top']
    pts = {'top': [15, 2], 'mid_L_top': [11, 14], 'mid_R_top': [19, 14], 'mid_L_bot': [8, 24],
           'mid_R_bot': [22, 24], 'bot_L': [4, 37], 'bot_R': [26, 37]}
    row = lambda name, p: [name, ''] + [f'[{p[k][0]}, {p[k][1]}]' if k in p else ''  # noqa: E731
                                        for k in head[2:]]
    lines = [head, row('a.jpg', pts), row('tiny.jpg', pts),
             row('a.jpg', {k: v for k, v in pts.items() if k != 'bot_L'})]
    csv_path = tmp_path / 'rektnet_label.csv'
    import csv
    with csv_path.open('w', newline='') as fh:
        csv.writer(fh).writerows(lines)
    cs = read_mit_csv(csv_path)
    assert len(cs) == 1          # the tiny crop and the row without bot_L are skipped
    _, t = cs.batch([0])
    back = to_image(t, cs.bounds[:1])[0] - (cs.bounds[0, :2])
    assert np.allclose(back, [pts[k] for k in KPT_NAMES])
    bad = tmp_path / 'bad.csv'
    bad.write_text(',,top,left\n')
    with pytest.raises(KeypointError, match='bad.csv: header lacks keypoint columns'):
        read_mit_csv(bad)


def test_weights_round_trip_mit_layout_and_refusals(tmp_path: Path) -> None:
    m = RekTNet()
    save_weights(m, tmp_path / 'w.pt', margin=0.1)
    m2, meta = load_weights(tmp_path / 'w.pt')
    assert meta['margin'] == 0.1
    assert all(torch.equal(a, b) for a, b in zip(m.state_dict().values(), m2.state_dict().values()))
    torch.save({'epoch': 3, 'model': m.state_dict(), 'optimizer': {}}, tmp_path / 'mit.pt')
    assert load_weights(tmp_path / 'mit.pt')[1] == {'epoch': 3}
    from fsai_tools.pipelines.detection.checkpoint import save_weights as save_yolo
    from fsai_tools.pipelines.detection.yolo import YOLOv5
    save_yolo(YOLOv5(5, 'n'), tmp_path / 'yolo.pt')
    with pytest.raises(KeypointError, match='YOLOv5 weights'):
        load_weights(tmp_path / 'yolo.pt')
    torch.save(m, tmp_path / 'pickled_module.pt')      # a full pickle is never executed
    with pytest.raises(KeypointError, match='not a weights-only torch file'):
        load_weights(tmp_path / 'pickled_module.pt')


def test_onnx_export_matches_torch(tmp_path: Path) -> None:
    import onnxruntime as ort

    from fsai_tools.pipelines.keypoints.export import export_onnx

    m = RekTNet().eval()
    export_onnx(m, tmp_path / 'k.onnx', batch=2)
    x = torch.rand(5, 3, 80, 80)
    sess = ort.InferenceSession(str(tmp_path / 'k.onnx'), providers=['CPUExecutionProvider'])
    pts = sess.run(['points'], {'crops': x.numpy()})[0]
    assert np.allclose(pts, m(x)[1].detach().numpy(), atol=1e-5)


def test_inference_defaults_to_onnxruntime_with_torch_equal_and_selectable(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """KeypointModel's default backend is onnxruntime where it is installed; torch stays
    selectable and gives the same keypoints within BACKEND_TOLERANCE (the shipped weights)."""
    from fsai_tools.pipelines.keypoints.infer import BACKEND_TOLERANCE, KeypointModel
    from fsai_tools.weights import SHIPPED, WEIGHTS_DIR

    monkeypatch.setenv('FSAI_CACHE', str(tmp_path / 'cache'))
    weights = WEIGHTS_DIR / SHIPPED['rektnet-sim']
    auto, torch_ = KeypointModel(weights), KeypointModel(weights, 'torch')
    assert auto.backend == 'onnx' and auto._sess is not None and torch_._sess is None
    assert list((tmp_path / 'cache' / 'onnx').glob('rektnet-*.onnx'))   # exported once, cached
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 256, (6, 80, 80, 3), dtype=np.uint8)
    ims = noise
    a, b = auto.crops(ims), torch_.crops(ims)
    assert a.shape == b.shape == (len(ims), 7, 2)
    assert np.abs(a - b).max() < BACKEND_TOLERANCE
    boxes = np.array([[100.0, 80.0, 140.0, 140.0], [300.0, 90.0, 320.0, 120.0]])
    frame = rng.integers(0, 256, (240, 480, 3), dtype=np.uint8)
    assert np.abs(auto.predict(frame, boxes) - torch_.predict(frame, boxes)).max() < 0.01  # px
    with pytest.raises(KeypointError, match='choose auto, torch or onnx'):
        KeypointModel(weights, 'tensorrt')


@pytest.fixture(scope='module')
def trained(sim_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A short run on 4 fixed crops (2 cones, two jittered crops each): 40 steps of 4 crops,
    about 40 s in fp32 on 2 AVX2 cores (a RekTNet step costs about 0.25 s a crop there; the
    40-crop, 30-epoch run this was took 5 min)."""
    ds = Dataset(sim_dataset)
    crops = crops_from_dataset(ds, progress=False)
    idx = np.linspace(0, len(crops) - 1, 2).astype(int)
    fixed = crops.subset(np.repeat(idx, 2))
    fixed.bounds = jitter_bounds(fixed.bounds, np.random.default_rng(0), 0.15)
    out = tmp_path_factory.mktemp('rektnet') / 'run'
    cfg = KeypointTrainConfig(epochs=40, batch=4, lr=5e-3, jitter=0.0, augment=False,
                              precision='auto', val_max=0, seed=0)
    res = train_rektnet(fixed, fixed, out, cfg, progress=False)
    return {'crops': fixed, 'out': out, 'res': res}


def test_short_training_halves_the_mean_layout_error(trained: dict) -> None:
    crops, out = trained['crops'], trained['out']
    model, meta = load_weights(out / 'best.pt')
    err80, errpx = crop_errors(model, crops)
    layout = mean_layout_error(crops, crops)
    assert layout > 3.0                       # jittered crops: the layout alone is not enough
    assert err80.mean() <= 0.5 * layout, (err80.mean(), layout)
    assert trained['res']['log'][0]['val_err_80px'] > 2 * err80.mean()
    # 80x80 pixels and image pixels differ by the crop's scale
    h = (crops.bounds[:, 3] - crops.bounds[:, 1]).astype(float)
    w = (crops.bounds[:, 2] - crops.bounds[:, 0]).astype(float)
    assert np.all(errpx.mean(1) <= err80.mean(1) * np.maximum(h, w) / 80 * (1 + 1e-6))
    for name in ('best.pt', 'last.pt', 'results.csv', 'curves.png'):
        assert (out / name).is_file()


def test_eval_keypoints_cli(sim_dataset: Path, trained: dict, tmp_path: Path) -> None:
    w = str(trained['out'] / 'best.pt')
    assert main(['eval-keypoints', str(sim_dataset), '--weights', w, '--out',
                 str(tmp_path / 'kp'), '--quiet', '--json', str(tmp_path / 'kp.json')]) == 0
    res = json.loads((tmp_path / 'kp.json').read_text())
    assert set(res['all']['80px']['per_keypoint']) == set(KPT_NAMES)
    assert res['n'] == res['good_cones']['80px']['n'] + res['bad_cones']['80px']['n']
    assert sum(v['80px']['n'] for v in res['by_distance'].values()) == res['n']
    rows = pd.read_parquet(tmp_path / 'kp' / 'errors.parquet')
    assert len(rows) == res['n']
    assert np.isclose(rows['err80_top'].mean(), res['all']['80px']['per_keypoint']['top']['mean'])
    for f in ('metrics.json', 'keypoints.md', 'crops.png', 'error_by_height.png'):
        assert (tmp_path / 'kp' / f).is_file()
    # an existing folder is not replaced without --force (exit 1 as for every command's
    # existing output, refused before the evaluation runs); YOLO weights are refused clearly
    assert main(['eval-keypoints', str(sim_dataset), '--weights', w, '--out',
                 str(tmp_path / 'kp'), '--quiet']) == 1
    from fsai_tools.pipelines.detection.checkpoint import save_weights as save_yolo
    from fsai_tools.pipelines.detection.yolo import YOLOv5
    save_yolo(YOLOv5(5, 'n'), tmp_path / 'yolo.pt')
    assert main(['eval-keypoints', str(sim_dataset), '--weights', str(tmp_path / 'yolo.pt'),
                 '--quiet']) == 1


def test_eval_depth_with_learned_keypoints(sim_dataset: Path, trained: dict, tmp_path: Path) -> None:
    w = str(trained['out'] / 'best.pt')
    assert main(['eval-depth', str(sim_dataset), '--out', str(tmp_path / 'd'), '--quiet',
                 '--tiers', 'mono-pnp', '--keypoints', w, '--max-frames', '6']) == 0
    rows = json.loads((tmp_path / 'd' / 'table1.json').read_text())
    assert json.loads((tmp_path / 'd' / 'summary.json').read_text())['keypoints'] == w
    row = rows[0]
    assert row['tier'] == 'mono-pnp' and row['n_estimated'] > 0
    est = pd.read_parquet(tmp_path / 'd' / 'estimates.parquet')
    assert np.isfinite(est['x']).any()


def test_learned_pipeline_counts_false_detections_and_misses(sim_dataset: Path, trained: dict,
                                                             tmp_path: Path) -> None:
    """Boxes from a detections file with keypoints from RekTNet: a box over empty sky is a false
    detection, a dropped label a miss, a low score is filtered."""
    ds = Dataset(sim_dataset)
    lab = ds.labels[ds.labels['x1'].notna()]
    from fsai_tools.evals.common import time_blocks

    t = ds.frames.set_index('frame')['t_ns']
    lab_t = t.reindex(lab['frame']).to_numpy()
    odd = lab['frame'][time_blocks(lab_t) % 2 == 1]       # the blocks eval-depth evaluates
    frames = sorted(odd.unique())[:3]
    sel = lab[lab['frame'].isin(frames)]
    det = sel[['frame', 'cls', 'x1', 'y1', 'x2', 'y2']].copy().iloc[1:]     # one label missed
    det['score'] = 0.9
    extra = pd.DataFrame([{'frame': frames[0], 'cls': 'blue', 'x1': 600, 'y1': 20, 'x2': 612,
                           'y2': 35, 'score': 0.8},
                          {'frame': frames[0], 'cls': 'blue', 'x1': 100, 'y1': 20, 'x2': 112,
                           'y2': 35, 'score': 0.1}])
    det = pd.concat([det, extra], ignore_index=True)
    det.to_parquet(tmp_path / 'detections.parquet')
    assert main(['eval-depth', str(sim_dataset), '--out', str(tmp_path / 'd'), '--quiet',
                 '--tiers', 'mono-bbox,mono-pnp', '--boxes', str(tmp_path / 'detections.parquet'),
                 '--keypoints', str(trained['out'] / 'best.pt')]) == 0
    meta = json.loads((tmp_path / 'd' / 'summary.json').read_text())
    d = meta['detections']
    assert d['false_detections'] == 1 and d['detections'] == len(det) - 1
    assert d['matched'] == len(sel) - 1
    assert d['missed_cones'] == meta['n_cones'] - d['matched']   # frames without boxes too
    rows = {r['tier']: r for r in json.loads((tmp_path / 'd' / 'table1.json').read_text())}
    assert rows['mono-bbox']['false_detections_estimated'] == 1


def test_train_rektnet_cli_on_a_dataset_and_an_mit_csv(sim_dataset: Path, tmp_path: Path) -> None:
    img = np.full((40, 30, 3), 90, np.uint8)
    cv2.rectangle(img, (8, 6), (22, 36), (0, 200, 255), -1)
    import csv
    head = ['', '', 'top', 'mid_R_top', 'mid_R_bot', 'bot_R', 'bot_L', 'mid_L_bot', 'mid_L_top']
    rows = [head]
    for i in range(8):
        cv2.imwrite(str(tmp_path / f'{i}.png'), img)
        rows.append([f'{i}.png', ''] + ['[15, 6]', '[19, 14]', '[21, 26]', '[22, 36]', '[8, 36]',
                                        '[9, 26]', '[11, 14]'])
    with (tmp_path / 'labels.csv').open('w', newline='') as fh:
        csv.writer(fh).writerows(rows)
    out = tmp_path / 'run'
    args = ['train', 'rektnet', str(sim_dataset), '--mit-csv', str(tmp_path / 'labels.csv'),
            '--out', str(out), '--epochs', '1', '--crops-per-epoch', '16', '--batch', '8']
    assert main(args) == 0
    _, meta = load_weights(out / 'best.pt')
    assert meta['source']['mit_csv'].endswith('labels.csv') and meta['source']['datasets']
    # what --precision auto chose, and why, is recorded with the weights
    assert meta['precision']['requested'] == 'auto' and meta['precision']['reason']
    assert meta['precision']['chosen'] == ('bf16' if meta['precision']['native_bf16'] else 'fp32')
    assert main(args) == 1                       # the run folder exists: --force needed
    assert main(['train', 'rektnet', '--out', str(tmp_path / 'none')]) == 2


def test_export_rektnet_reads_back_through_the_mit_importer(sim_dataset: Path, tmp_path: Path) -> None:
    from fsai_tools.datasets.dataset import KP_COLS

    assert main(['export', 'rektnet', str(sim_dataset), '--out', str(tmp_path / 'mit')]) == 0
    back = read_mit_csv(tmp_path / 'mit' / 'rektnet_label.csv')
    ref = crops_from_dataset(Dataset(sim_dataset), progress=False)
    assert len(back) == len(ref)
    # every keypoint, relative to the crop's corner (the box floored), to the CSV's 0.01 px
    _, t = back.batch(np.arange(len(back)))
    uv_back = to_image(t, back.bounds) - back.bounds[:, None, :2]
    corner = np.floor(ref.info[['x1', 'y1']].to_numpy(float))[:, None, :]
    uv_ref = ref.info[KP_COLS].to_numpy(float).reshape(-1, 7, 2) - corner
    assert np.allclose(uv_back, uv_ref, atol=0.006)
