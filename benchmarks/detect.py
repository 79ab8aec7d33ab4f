"""YOLOv5n CPU inference at 640: the toolkit's torch model against onnxruntime running the
exported model, same input, same run. Writes reports/detect.{json,md}.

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
           'threads': torch.get_num_threads(), 'goal': 'torch <= 1.2x onnxruntime'}
    print(json.dumps(res, indent=2))
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'detect.json').write_text(json.dumps(res, indent=2))
    (ROOT / 'reports' / 'detect.md').write_text(
        '# YOLOv5n inference (CPU, 640x640, batch 1)\n\n| runtime | median latency (ms) |\n|---|---|\n'
        f'| toolkit (torch, Conv-BN as trained) | {res["torch_unfused_ms"]} |\n'
        f'| toolkit (torch, Conv-BN fused, channels-last, inference mode) | {res["torch_ms"]} |\n'
        f'| onnxruntime (exported model) | {res["onnxruntime_ms"]} |\n\n'
        f'Ratio {res["ratio"]} (goal ≤ 1.2); outputs equal: {res["outputs_equal"]}.\n')


if __name__ == '__main__':
    main()
