"""CPU inference against onnxruntime running the exported model, same input, same run:
YOLOv5n at 640 (batch 1) and RekTNet on a batch of 64 cone crops (80x80).
Writes reports/detect.{json,md}.

    .venv/bin/python benchmarks/detect.py
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from fsai_tools.pipelines.detection.export import export_onnx
from fsai_tools.pipelines.detection.yolo import YOLOv5

ROOT = Path(__file__).resolve().parents[1]


def timed(fn, n: int = 20) -> float:
    for _ in range(3):
        fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    torch.manual_seed(0)
    model = YOLOv5(5, 'n').eval()
    x = torch.rand(1, 3, 640, 640)
    with tempfile.TemporaryDirectory() as tmp:
        export_onnx(model, Path(tmp) / 'm.onnx', 640)
        sess = ort.InferenceSession(str(Path(tmp) / 'm.onnx'), providers=['CPUExecutionProvider'])
        xn = x.numpy()
        fused = model.fused()
        with torch.inference_mode():
            t_plain = timed(lambda: model.predict(x))
            xc = x.contiguous(memory_format=torch.channels_last)
            t_torch = timed(lambda: fused.predict(xc))
        t_ort = timed(lambda: sess.run(None, {'images': xn}))
        same = np.allclose(sess.run(None, {'images': xn})[0], fused.predict(x).detach().numpy(),
                           atol=1e-3)
    res = {'torch_unfused_ms': round(1000 * t_plain, 1), 'torch_ms': round(1000 * t_torch, 1), 'onnxruntime_ms': round(1000 * t_ort, 1),
           'ratio': round(t_torch / t_ort, 3), 'outputs_equal': bool(same),
           'threads': torch.get_num_threads(), 'goal': 'torch <= 1.2x onnxruntime',
           'rektnet': rektnet(), 'training_step': training_steps()}
    print(json.dumps(res, indent=2))
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'detect.json').write_text(json.dumps(res, indent=2))
    (ROOT / 'reports' / 'detect.md').write_text(
        '# YOLOv5n inference (CPU, 640x640, batch 1)\n\n| runtime | median latency (ms) |\n|---|---|\n'
        f'| toolkit (torch, Conv-BN as trained) | {res["torch_unfused_ms"]} |\n'
        f'| toolkit (torch, Conv-BN fused, channels-last, inference mode) | {res["torch_ms"]} |\n'
        f'| onnxruntime (exported model) | {res["onnxruntime_ms"]} |\n\n'
        f'Ratio {res["ratio"]} (goal ≤ 1.2); outputs equal: {res["outputs_equal"]}.\n\n'
        + rektnet_md(res['rektnet']) + '\n' + training_md(res['training_step']))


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
