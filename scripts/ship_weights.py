"""Evaluate trained weights on the held-out run and ship them (fp16) with their card.

    .venv/bin/python scripts/ship_weights.py work/train
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
DEST = ROOT / 'fsai_tools' / 'data' / 'weights'
REPORTS = ROOT / 'reports' / 'weights'
FSAI = str(ROOT / '.venv' / 'bin' / 'fsai')


def half(src: Path, dst: Path) -> int:
    """Copy a toolkit checkpoint with its floating tensors in fp16; returns the size in bytes."""
    ck = torch.load(src, map_location='cpu', weights_only=True)
    ck['state_dict'] = {k: v.half() if v.is_floating_point() else v
                        for k, v in ck['state_dict'].items()}
    ck.pop('optimizer', None)
    ck.pop('ema', None)
    torch.save(ck, dst)
    return dst.stat().st_size


def run(*args: str) -> None:
    print('$ fsai', ' '.join(args), flush=True)
    subprocess.run([FSAI, *args], check=True)


def last_row(path: Path) -> dict:
    with path.open() as fh:
        return list(csv.DictReader(fh))[-1]


def main(work: Path) -> None:
    DEST.mkdir(parents=True, exist_ok=True)
    sizes = {'yolov5n-sim.pt': half(work / 'yolo' / 'best.pt', DEST / 'yolov5n-sim.pt'),
             'rektnet-sim.pt': half(work / 'rektnet' / 'best.pt', DEST / 'rektnet-sim.pt')}
    held = work / 'data' / 'heldout'
    shutil.rmtree(REPORTS, ignore_errors=True)
    REPORTS.mkdir(parents=True)
    run('eval-detect', str(held), '--weights', 'yolov5n-sim', '--out', str(REPORTS / 'detect'))
    run('eval-keypoints', str(held), '--weights', 'rektnet-sim', '--out',
        str(REPORTS / 'keypoints'), '--quiet')
    run('detect', str(held), '--weights', 'yolov5n-sim', '--out', str(work / 'heldout-det'),
        '--force')
    run('eval-depth', str(held), '--out', str(REPORTS / 'depth-gt'), '--quiet', '--force')
    run('eval-depth', str(held), '--out', str(REPORTS / 'depth-learned'), '--quiet', '--force',
        '--boxes', str(work / 'heldout-det'), '--keypoints', 'rektnet-sim')
    for name in ('curves.png', 'results.csv'):
        shutil.copy(work / 'yolo' / name, REPORTS / f'yolo_{name}')
        shutil.copy(work / 'rektnet' / name, REPORTS / f'rektnet_{name}')
    det = json.loads((REPORTS / 'detect' / 'metrics.json').read_text())
    kp = json.loads((REPORTS / 'keypoints' / 'metrics.json').read_text())
    ylast, klast = last_row(work / 'yolo' / 'results.csv'), last_row(work / 'rektnet' / 'results.csv')
    card = {'yolov5n-sim.pt': {'bytes': sizes['yolov5n-sim.pt'], 'epochs': int(ylast['epoch']) + 1,
                               'train_wall_s': float(ylast['wall_s']),
                               'heldout_map50': det['coco']['map50'],
                               'heldout_map50_95': det['coco']['map50_95'],
                               'heldout_yolov5_map50': det['yolov5']['map50']},
            'rektnet-sim.pt': {'bytes': sizes['rektnet-sim.pt'], 'epochs': int(klast['epoch']) + 1,
                               'train_wall_s': float(klast['wall_s']),
                               'heldout_err_80px_all': kp['all']['80px']['mean'],
                               'heldout_err_80px_good': kp['good_cones']['80px']['mean'],
                               'heldout_err_image_px_good': kp['good_cones']['image_px']['mean'],
                               'heldout_mean_layout_80px': kp['mean_layout_err_80px']}}
    (DEST / 'card.json').write_text(json.dumps(card, indent=2))
    from fsai_tools.report import side_by_side_markdown
    gt = json.loads((REPORTS / 'depth-gt' / 'summary.json').read_text())
    gt['rows'] = json.loads((REPORTS / 'depth-gt' / 'table1.json').read_text())
    le = json.loads((REPORTS / 'depth-learned' / 'summary.json').read_text())
    le['rows'] = json.loads((REPORTS / 'depth-learned' / 'table1.json').read_text())
    (REPORTS / 'table1_gt_vs_learned.md').write_text(side_by_side_markdown(gt, le))
    print(json.dumps(card, indent=2))


if __name__ == '__main__':
    main(Path(sys.argv[1] if len(sys.argv) > 1 else 'work/train'))
