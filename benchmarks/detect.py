"""Detection speed on the CPU, each figure against a baseline measured in the same run:

- the whole detect pipeline (letterbox, network, NMS, boxes in image pixels) with the torch
  and the onnx backend against bare onnxruntime on the same exported model with the same pre-
  and post-processing written inline, on real 640x640 frames and on 1280x720 (HD720) frames;
- NMS of 20 000 candidates in one 1280x736 frame against the network's own forward time there,
  and its peak extra memory (measured in a child process);
- ``fsai eval-detect --weights`` over 300 real frames (../shared/data/real-cones), frames/s;
- RekTNet on 64 crops against onnxruntime; one training step in fp32 against bf16 autocast.

Writes reports/detect.{json,md}.

    .venv/bin/python benchmarks/detect.py [--quick] [--parts=pipelines,eval,nms,rektnet,training]
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import torch

from fsai_tools.pipelines.detection.yolo import YOLOv5

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / 'shared' / 'data' / 'real-cones'
QUICK = '--quick' in sys.argv


def timed(fn, n: int = 20) -> float:
    """Median seconds of n calls after 2 warm-up calls."""
    n = max(3, n // 4) if QUICK else n
    for _ in range(2):
        fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def real_frames(n: int) -> list[np.ndarray]:
    """n real frames (BGR, 640x640), spread over the set."""
    files = sorted((REAL / 'images').glob('*.jpg'))
    pick = [files[int(i)] for i in np.linspace(0, len(files) - 1, n)]
    return [cv2.imread(str(f)) for f in pick]


def weights() -> Path:
    from fsai_tools.weights import SHIPPED, WEIGHTS_DIR

    for name in ('yolov5n-fs', 'yolov5n-sim'):
        if name in SHIPPED and (WEIGHTS_DIR / SHIPPED[name]).is_file():
            return WEIGHTS_DIR / SHIPPED[name]
    raise SystemExit('no shipped YOLOv5 weights to benchmark')


def pipelines(images: list[np.ndarray], imgsz: int) -> dict:
    """One image at a time through detect's pipeline: torch, onnx, bare onnxruntime."""
    from fsai_tools.pipelines.detection.data import letterbox
    from fsai_tools.pipelines.detection.infer import Detector, InferConfig
    from fsai_tools.pipelines.detection.nms import postprocess

    cfg = InferConfig(imgsz=imgsz, conf=0.001, iou=0.6, max_det=300, batch=1)
    det_t = Detector(weights(), cfg, 'torch')
    det_o = Detector(weights(), cfg, 'onnx')
    opts = ort.SessionOptions()             # the same threads as the backend's session
    opts.intra_op_num_threads = torch.get_num_threads()
    sess = ort.InferenceSession(str(det_o.forward.path), opts, providers=['CPUExecutionProvider'])

    def bare(im: np.ndarray) -> np.ndarray:
        lb, r, (dx, dy) = letterbox(im, imgsz, rect=True)
        x = np.ascontiguousarray(lb[..., ::-1].transpose(2, 0, 1))[None].astype(np.float32) / 255
        d = postprocess(torch.from_numpy(sess.run(None, {'images': x})[0]), 0.001, 0.6, 300,
                        shape=x.shape[2:])[0].numpy()
        d[:, [0, 2]] = ((d[:, [0, 2]] - dx) / r).clip(0, im.shape[1])
        d[:, [1, 3]] = ((d[:, [1, 3]] - dy) / r).clip(0, im.shape[0])
        return d

    out = {'input': f'{images[0].shape[1]}x{images[0].shape[0]}', 'imgsz': imgsz,
           'weights': weights().name, 'frames': len(images)}
    runs = {'torch_ms': lambda im: det_t([im]), 'onnx_ms': lambda im: det_o([im]),
            'bare_onnxruntime_ms': bare}
    ts: dict[str, list[float]] = {k: [] for k in runs}
    n = 6 if QUICK else 24
    with torch.inference_mode():
        for i in range(n + 2):          # interleaved, so a busy moment hits all three alike
            for k, fn in runs.items():
                t0 = time.perf_counter()
                fn(images[i % len(images)])
                if i >= 2:
                    ts[k].append(time.perf_counter() - t0)
    for k, v in ts.items():
        out[k] = round(1000 * statistics.median(v), 1)
    out['onnx_ratio'] = round(out['onnx_ms'] / out['bare_onnxruntime_ms'], 3)
    out['torch_ratio'] = round(out['torch_ms'] / out['bare_onnxruntime_ms'], 3)
    same = [np.allclose(a, b, atol=0.05) for a, b in zip(det_o(images[:4]),
                                                          [bare(im) for im in images[:4]])]
    out['onnx_equals_bare'] = bool(all(same))
    return out


NMS_CHILD = r"""
import sys, time, json
import numpy as np, torch
torch.set_num_threads(1)
from fsai_tools.pipelines.detection.nms import postprocess
n_cand = int(sys.argv[1])
rng = np.random.default_rng(0)
n = 3 * (92 * 160 + 46 * 80 + 23 * 40)                 # anchors of a 1280x736 input
p = np.zeros((1, n, 10), np.float32)
centres = rng.uniform([0, 0], [1280, 736], (400, 2))
c = centres[rng.integers(400, size=n)] + rng.normal(0, 8, (n, 2))
p[0, :, :2] = c
p[0, :, 2:4] = rng.uniform(4, 90, (n, 2))
p[0, :, 4] = 0.0005
p[0, rng.choice(n, n_cand, replace=False), 4] = rng.uniform(0.01, 1, n_cand)
p[0, :, 5:] = rng.dirichlet(np.ones(5), n)
pred = torch.from_numpy(p)
del c, centres
def rss_kb(key):
    return int(next(l for l in open('/proc/self/status') if l.startswith(key)).split()[1])
open('/proc/self/clear_refs', 'w').write('5')     # resets the peak (VmHWM) to the current RSS
base = rss_kb('VmRSS')
ts = []
for _ in range(5):
    t0 = time.perf_counter()
    out = postprocess(pred, 0.001, 0.6, 300, shape=(736, 1280))[0]
    ts.append(time.perf_counter() - t0)
cand = int(((pred[0, :, 5:] * pred[0, :, 4:5]).max(1).values > 0.001).sum())
print(json.dumps({'candidates': cand, 'kept': len(out), 'nms_ms': 1000 * sorted(ts)[2],
                  'peak_extra_mb': (rss_kb('VmHWM') - base) / 1024}))
"""


def nms_vs_network() -> dict:
    """NMS of 20 000 candidates (a child process, one thread) against the network's forward."""
    env = {**os.environ, 'PYTHONPATH': str(ROOT), 'OMP_NUM_THREADS': '1'}
    r = subprocess.run([sys.executable, '-c', NMS_CHILD, '20000'], capture_output=True, text=True,
                       env=env, check=True)
    res = json.loads(r.stdout)
    from fsai_tools.pipelines.detection.checkpoint import load_weights

    model = load_weights(weights())[0].fused()
    x = torch.rand(1, 3, 736, 1280).contiguous(memory_format=torch.channels_last)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    with torch.inference_mode():
        res['forward_ms_1280x736'] = round(1000 * timed(lambda: model.predict(x), 6), 1)
    torch.set_num_threads(threads)
    res['nms_ms'] = round(res['nms_ms'], 1)
    res['peak_extra_mb'] = round(res['peak_extra_mb'], 1)
    res['nms_over_forward'] = round(res['nms_ms'] / res['forward_ms_1280x736'], 3)
    res['goal'] = 'NMS <= forward, < 500 MB extra'
    return res


def eval_detect_300() -> dict:
    """fsai eval-detect --weights on 300 real frames (ingested in a temporary folder)."""
    files = sorted((REAL / 'images').glob('*.jpg'))[:300]
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / 'set'
        (src / 'images').mkdir(parents=True)
        (src / 'labels').mkdir()
        (src / 'data.yaml').write_bytes((REAL / 'data.yaml').read_bytes())
        for f in files:
            (src / 'images' / f.name).symlink_to(f)
            (src / 'labels' / f'{f.stem}.txt').symlink_to(REAL / 'labels' / f'{f.stem}.txt')
        cmd = [sys.executable, '-m', 'fsai_tools.cli']
        env = {**os.environ, 'PYTHONPATH': str(ROOT)}
        subprocess.run(cmd + ['ingest', str(src), '--out', f'{tmp}/ds', '--quiet',
                              '--follow-symlinks'], check=True,
                       env=env, capture_output=True)
        t0 = time.perf_counter()
        r = subprocess.run(cmd + ['eval-detect', f'{tmp}/ds', '--weights', str(weights()),
                                  '--json', f'{tmp}/m.json', '--quiet'], check=True, env=env,
                           capture_output=True, text=True)
        wall = time.perf_counter() - t0
        m = json.loads(Path(f'{tmp}/m.json').read_text())
    return {'frames': len(files), 'wall_s': round(wall, 1), 'frames_per_s': round(len(files) / wall, 2),
            'coco_map50': round(m['coco']['map50'], 4), 'weights': weights().name,
            'threads': torch.get_num_threads(), 'goal': '< 300 s', 'stdout': r.stdout.splitlines()[:3]}


def main() -> None:
    """Every part, or those named by ``--parts a,b`` (merged into the existing report)."""
    parts = next((a.split('=', 1)[1] for a in sys.argv if a.startswith('--parts=')),
                 'pipelines,eval,nms,rektnet,training').split(',')
    path = ROOT / 'reports' / 'detect.json'
    known = ('pipeline_640', 'pipeline_1280x736', 'eval_detect_300', 'nms', 'rektnet',
             'training_step')
    old = json.loads(path.read_text()) if '--parts=' in ' '.join(sys.argv) and path.is_file() \
        else {}
    res = {k: v for k, v in old.items() if k in known}
    res.update({'threads': torch.get_num_threads(), 'quick': QUICK})
    real_ok = (REAL / 'images').is_dir()
    if 'pipelines' in parts and real_ok:
        real = real_frames(24)
        res['pipeline_640'] = pipelines(real, 640)
        hd = [cv2.resize(im, (1280, 720), interpolation=cv2.INTER_LINEAR) for im in real]
        res['pipeline_1280x736'] = pipelines(hd, 1280)
    if 'eval' in parts and real_ok:
        res['eval_detect_300'] = eval_detect_300()
    if 'nms' in parts:
        res['nms'] = nms_vs_network()
    if 'rektnet' in parts:
        res['rektnet'] = rektnet()
    if 'training' in parts:
        res['training_step'] = training_steps()
    print(json.dumps(res, indent=2))
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'detect.json').write_text(json.dumps(res, indent=2))
    (ROOT / 'reports' / 'detect.md').write_text(report_md(res))


def report_md(res: dict) -> str:
    lines = ['# YOLOv5n detect pipeline (CPU, one frame at a time, pre- and post-processing '
             'included)', '', '| input | torch backend (ms) | onnx backend (ms) | bare '
             'onnxruntime (ms) | onnx / bare | torch / bare |', '|---|---|---|---|---|---|']
    for k in ('pipeline_640', 'pipeline_1280x736'):
        if k in res:
            r = res[k]
            lines.append(f'| {r["input"]} at {r["imgsz"]} | {r["torch_ms"]} | {r["onnx_ms"]} | '
                         f'{r["bare_onnxruntime_ms"]} | {r["onnx_ratio"]} | {r["torch_ratio"]} |')
    if 'pipeline_640' in res:
        lines += ['', f'Weights {res["pipeline_640"]["weights"]}; goal onnx / bare ≤ 1.1. Bare '
                  'onnxruntime: the same letterbox, normalisation and NMS written inline around '
                  '`InferenceSession.run` on the same cached model; the onnx backend\'s '
                  f'detections equal it: {res["pipeline_640"]["onnx_equals_bare"]}.']
    n = res['nms']
    lines += ['', '# NMS', '', f'{n["candidates"]} candidates above 0.001 in one 1280x736 frame '
              f'(kept {n["kept"]}): NMS {n["nms_ms"]} ms against the network\'s forward pass '
              f'{n["forward_ms_1280x736"]} ms (one thread each; ratio {n["nms_over_forward"]}, '
              f'goal ≤ 1), peak extra memory {n["peak_extra_mb"]} MB (goal < 500).']
    if 'eval_detect_300' in res:
        e = res['eval_detect_300']
        lines += ['', '# eval-detect --weights on real frames', '',
                  f'{e["frames"]} real 640x640 frames: {e["wall_s"]} s wall ({e["frames_per_s"]} '
                  f'frames/s, {e["threads"]} threads; goal < 300 s), COCO mAP@0.5 '
                  f'{e["coco_map50"]} ({e["weights"]}).']
    out = '\n'.join(lines) + '\n\n' + rektnet_md(res['rektnet'])
    if 'training_step' in res:
        out += '\n' + training_md(res['training_step'])
    return out


def training_steps() -> dict:
    """One optimizer step, fp32 against bfloat16 autocast with channels-last (the training
    loops' --precision): YOLOv5n on 8 images of 640, RekTNet on 32 crops."""
    from fsai_tools.pipelines.keypoints.loss import rektnet_loss
    from fsai_tools.pipelines.keypoints.rektnet import RekTNet, soft_argmax

    out = {}
    for name, make, x, loss in (
            ('yolov5n_8x640', lambda: YOLOv5(5, 'n'), torch.rand(8, 3, 640, 640),
             lambda y: sum(o.float().mean() for o in y)),
            ('rektnet_32x80', RekTNet, torch.rand(32, 3, 80, 80),
             lambda y: rektnet_loss(soft_argmax(y.float())[1], torch.rand(32, 7, 2))[0])):
        for prec in ('fp32', 'bf16'):
            torch.manual_seed(0)
            m = make()
            xi = x
            if prec == 'bf16':
                m = m.to(memory_format=torch.channels_last)
                xi = x.contiguous(memory_format=torch.channels_last)
            opt = torch.optim.Adam(m.parameters(), 1e-3)
            fwd = m.logits if isinstance(m, RekTNet) else m

            def step() -> None:
                with torch.autocast('cpu', dtype=torch.bfloat16, enabled=prec == 'bf16'):
                    y = fwd(xi)
                opt.zero_grad()
                loss(y).backward()
                opt.step()
            out[f'{name}_{prec}_ms'] = round(1000 * timed(step, 4), 1)
        out[f'{name}_speedup'] = round(out[f'{name}_fp32_ms'] / out[f'{name}_bf16_ms'], 2)
    return out


def training_md(r: dict) -> str:
    return ('# Training step (CPU): fp32 against bfloat16 autocast + channels-last\n\n'
            '| network, batch | fp32 (ms) | bf16 (ms) | speed-up |\n|---|---|---|---|\n'
            f'| YOLOv5n, 8 x 640x640 | {r["yolov5n_8x640_fp32_ms"]} | {r["yolov5n_8x640_bf16_ms"]} | '
            f'{r["yolov5n_8x640_speedup"]}x |\n'
            f'| RekTNet, 32 x 80x80 | {r["rektnet_32x80_fp32_ms"]} | {r["rektnet_32x80_bf16_ms"]} | '
            f'{r["rektnet_32x80_speedup"]}x |\n')


def rektnet(batch: int = 64) -> dict:
    """RekTNet on a batch of crops: torch (as trained, fused) and onnxruntime, crops/s."""
    from fsai_tools.pipelines.keypoints.export import export_onnx as export_kp
    from fsai_tools.pipelines.keypoints.rektnet import RekTNet

    torch.manual_seed(0)
    model = RekTNet().eval()
    for mod in model.modules():       # non-trivial batch-norm statistics, as after training
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.1, 0.1)
            mod.running_var.uniform_(0.5, 1.5)
    x = torch.rand(batch, 3, 80, 80)
    with tempfile.TemporaryDirectory() as tmp:
        export_kp(model, Path(tmp) / 'k.onnx', batch)
        sess = ort.InferenceSession(str(Path(tmp) / 'k.onnx'), providers=['CPUExecutionProvider'])
        xn = x.numpy()
        fused = model.fused()
        xc = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            t_plain = timed(lambda: model(x), 8)
            t_fused = timed(lambda: fused(xc), 8)
            with torch.autocast('cpu', dtype=torch.bfloat16):
                t_bf16 = timed(lambda: fused(xc), 8)
                p16 = fused(xc)[1].float().numpy()
            p32 = fused(xc)[1].numpy()
        t_ort = timed(lambda: sess.run(['points'], {'crops': xn}), 8)
        po = sess.run(['points'], {'crops': xn})[0]
    return {'batch': batch, 'torch_unfused_ms': round(1000 * t_plain, 1),
            'torch_ms': round(1000 * t_fused, 1), 'onnxruntime_ms': round(1000 * t_ort, 1),
            'torch_bf16_ms': round(1000 * t_bf16, 1),
            'crops_per_s': round(batch / t_fused), 'onnxruntime_crops_per_s': round(batch / t_ort),
            'bf16_crops_per_s': round(batch / t_bf16), 'ratio': round(t_fused / t_ort, 3),
            'outputs_equal': bool(np.allclose(po, p32, atol=1e-4)),
            'bf16_max_diff_80px': round(float(np.abs(p16 - p32).max() * 80), 3),
            'goal': 'torch <= 1.2x onnxruntime'}


def rektnet_md(r: dict) -> str:
    return (f'# RekTNet inference (CPU, batch of {r["batch"]} crops of 80x80)\n\n'
            '| runtime | median latency (ms) | crops/s |\n|---|---|---|\n'
            f'| toolkit (torch, as trained) | {r["torch_unfused_ms"]} | {round(r["batch"] * 1000 / r["torch_unfused_ms"])} |\n'
            f'| toolkit (torch, BN fused, channels-last) | {r["torch_ms"]} | {r["crops_per_s"]} |\n'
            f'| onnxruntime (exported model) | {r["onnxruntime_ms"]} | {r["onnxruntime_crops_per_s"]} |\n'
            f'| toolkit, bfloat16 autocast (not the default) | {r["torch_bf16_ms"]} | {r["bf16_crops_per_s"]} |\n\n'
            f'Ratio {r["ratio"]} (goal ≤ 1.2); outputs equal: {r["outputs_equal"]}; bfloat16 moves '
            f'points by up to {r["bf16_max_diff_80px"]} px (80x80).\n')


if __name__ == '__main__':
    main()
