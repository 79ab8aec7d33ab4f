"""``fsai train yolo`` and ``fsai detect``: YOLOv5 training and inference on a dataset.

The original's recipe: SGD (momentum 0.937, Nesterov), weight decay on weights only, warm-up
(bias lr from 0.1, momentum from 0.8), cosine schedule to lrf, an EMA of the weights used for
validation and saved; the loss of :mod:`loss`; augmentations of :mod:`data`. The held-out
split is by contiguous time blocks and recorded in ``split.json``.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from fsai_tools.cones import CLASSES
from fsai_tools.outputs import atomic_output
from fsai_tools.pipelines.detection.checkpoint import CheckpointError, load_weights, save_weights
from fsai_tools.pipelines.detection.data import Augment, Samples, letterbox, make_batch
from fsai_tools.pipelines.detection.loss import YoloLoss
from fsai_tools.pipelines.detection.yolo import YOLOv5, postprocess
from fsai_tools.progress import progress_bar


@dataclass
class TrainConfig:
    """Training settings (the original's defaults where they exist)."""

    size: str = 'n'
    epochs: int = 50
    imgsz: int = 640
    batch: int = 16
    lr0: float = 0.01
    lrf: float = 0.01
    momentum: float = 0.937
    weight_decay: float = 5e-4
    warmup_epochs: float = 3.0
    schedule: str = 'cosine'
    seed: int = 0
    device: str = 'cpu'
    val_blocks: int = 6          # one of this many contiguous time blocks is held out (0: none)
    augment: bool = True
    optimizer: str = 'sgd'       # sgd (the original's default) or adam
    crop: int = 0                # >0: train on crop x crop windows at inference scale imgsz
    val_max: int = 0             # >0: validate on at most this many held-out frames (evenly)
    precision: str = 'fp32'      # fp32, or bf16 autocast (channels-last; ~2x on AMX CPUs)
    balance: bool = False        # sample frames and crop centres by inverse class frequency


class ModelEMA:
    """Exponential moving average of the weights, ramped in as upstream does."""

    def __init__(self, model: YOLOv5, decay: float = 0.9999, tau: float = 2000) -> None:
        self.ema = copy.deepcopy(model).eval()
        self.updates, self.decay, self.tau = 0, decay, tau
        for p in self.ema.parameters():
            p.requires_grad_(False)

    def update(self, model: YOLOv5) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        with torch.no_grad():
            msd = model.state_dict()
            for k, v in self.ema.state_dict().items():
                if v.dtype.is_floating_point:
                    v.mul_(d).add_(msd[k].detach(), alpha=1 - d)


def init_biases(model: YOLOv5, imgsz: int = 640) -> None:
    """Objectness and class biases as upstream initialises them (8 objects per 640 image)."""
    det = model.model[-1]
    for conv, s in zip(det.m, det.stride.tolist()):
        b = conv.bias.view(det.na, -1).detach()
        b[:, 4] += math.log(8 / (imgsz / s) ** 2)
        b[:, 5:] += math.log(0.6 / (det.nc - 0.99))
        conv.bias = torch.nn.Parameter(b.view(-1))


def split_frames(ds, val_blocks: int) -> tuple[list[int], list[int]]:
    """Train and held-out frames: the last of ``val_blocks`` contiguous time blocks of each
    recording (``frames.part``, when several datasets are trained on together) is held out."""
    from fsai_tools.datasets.splits import time_blocks

    lab = ds.labels[ds.labels['x1'].notna()]
    f = ds.frames[ds.frames['frame'].isin(lab['frame'])].sort_values('t_ns')
    if val_blocks <= 1:
        every = f['frame'].astype(int).tolist()
        return every, every
    train, val = [], []
    parts = f.groupby('part') if 'part' in f else [(0, f)]
    for _, g in parts:
        blk = time_blocks(g['t_ns'].to_numpy(), val_blocks)
        val += g['frame'][blk == val_blocks - 1].astype(int).tolist()
        train += g['frame'][blk != val_blocks - 1].astype(int).tolist()
    return (train, val) if train and val else (f['frame'].astype(int).tolist(),) * 2


@torch.no_grad()
def predict_frames(model: YOLOv5, samples: Samples, frames: list[int], imgsz: int,
                   conf: float = 0.001, iou: float = 0.6, batch: int = 16) -> pd.DataFrame:
    """Detections in original image pixels for the given frames."""
    model.eval()
    rows = []
    for i in range(0, len(frames), batch):
        chunk = frames[i:i + batch]
        ims, meta = [], []
        for f in chunk:
            im, r, pad = letterbox(samples.image(f), imgsz, rect=True)
            ims.append(im[..., ::-1].transpose(2, 0, 1))
            meta.append((r, pad))
        x = torch.from_numpy(np.ascontiguousarray(np.stack(ims))).float() / 255.0
        x = x.contiguous(memory_format=torch.channels_last)
        for f, det, (r, (dx, dy)) in zip(chunk, postprocess(model.predict(x), conf, iou), meta):
            for x1, y1, x2, y2, s, c in det.tolist():
                rows.append({'frame': f, 'cls': CLASSES[int(c)], 'score': s,
                             'x1': (x1 - dx) / r, 'y1': (y1 - dy) / r,
                             'x2': (x2 - dx) / r, 'y2': (y2 - dy) / r})
    return pd.DataFrame(rows, columns=['frame', 'cls', 'score', 'x1', 'y1', 'x2', 'y2'])


def evaluate(model: YOLOv5, samples: Samples, frames: list[int], imgsz: int) -> dict[str, float]:
    """COCO mAP on frames."""
    from fsai_tools.metrics.detection import coco_map

    det = predict_frames(model, samples, frames, imgsz)
    gt, dt = [], []
    for f in frames:
        b = samples.boxes[f]
        gt.append({'boxes': b[:, 1:], 'cls': np.array([CLASSES[int(c)] for c in b[:, 0]], object),
                   'ignore': np.zeros(len(b), bool)})
        d = det[det['frame'] == f]
        dt.append({'boxes': d[['x1', 'y1', 'x2', 'y2']].to_numpy(float), 'cls': d['cls'].to_numpy(),
                   'score': d['score'].to_numpy(float), 'ignore_unmatched': np.zeros(len(d), bool)})
    r = coco_map(gt, dt, list(CLASSES))
    return {'map50': r['map50'], 'map50_95': r['map50_95']}


def train(ds, out: Path, cfg: TrainConfig, weights: Path | None = None, resume: bool = False,
          progress: bool = True, frames: list[int] | None = None, force: bool = False,
          inputs: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Train; writes last.pt, best.pt, results.csv, curves.png and split.json into out.

    The run folder is built beside ``out`` and renamed into place when training ends
    (:func:`fsai_tools.outputs.atomic_output`); ``resume`` continues a copy of it.
    ``frames`` restricts training to those frames (validated on themselves).
    """
    with atomic_output(out, force=force or resume, inputs=inputs, error=CheckpointError,
                       keep=resume) as tmp:
        return _train_in(ds, tmp, cfg, weights, resume, progress, frames)


def _train_in(ds, out: Path, cfg: TrainConfig, weights: Path | None, resume: bool,
              progress: bool, frames: list[int] | None) -> dict[str, Any]:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    train_f, val_f = (list(frames), list(frames)) if frames else split_frames(ds, cfg.val_blocks)
    if not train_f:
        raise CheckpointError(f'{ds.root}: no frame has labelled boxes to train on')
    (out / 'split.json').write_text(json.dumps({'train': train_f, 'val': val_f,
                                                'rule': f'last of {cfg.val_blocks} time blocks'}))
    if cfg.val_max and len(val_f) > cfg.val_max:
        val_f = [val_f[int(i)] for i in np.linspace(0, len(val_f) - 1, cfg.val_max)]
    train_size = cfg.crop or cfg.imgsz
    samples = Samples(ds, sorted(set(train_f) | set(val_f)))
    train_s = Samples(ds, train_f)
    train_s.balance = cfg.balance
    if weights is not None:
        model, _ = load_weights(weights)
        if model.nc != len(CLASSES):
            raise CheckpointError(f'{weights}: {model.nc} classes, the toolkit trains '
                                  f'{len(CLASSES)} ({", ".join(CLASSES)})')
    else:
        model = YOLOv5(len(CLASSES), cfg.size)
        init_biases(model, train_size)
    dev = torch.device(cfg.device)
    model.to(dev).train()
    if cfg.precision == 'bf16':
        model.to(memory_format=torch.channels_last)
    g_bn, g_w, g_b = [], [], []
    for mod in model.modules():
        if hasattr(mod, 'bias') and isinstance(mod.bias, torch.nn.Parameter):
            g_b.append(mod.bias)
        if isinstance(mod, torch.nn.BatchNorm2d):
            g_bn.append(mod.weight)
        elif hasattr(mod, 'weight') and isinstance(mod.weight, torch.nn.Parameter):
            g_w.append(mod.weight)
    if cfg.optimizer == 'adam':
        opt = torch.optim.Adam(g_bn, lr=cfg.lr0, betas=(cfg.momentum, 0.999))
    else:
        opt = torch.optim.SGD(g_bn, lr=cfg.lr0, momentum=cfg.momentum, nesterov=True)
    opt.add_param_group({'params': g_w, 'weight_decay': cfg.weight_decay})
    opt.add_param_group({'params': g_b})
    ema = ModelEMA(model)
    start_epoch, best = 0, -1.0
    if resume and (out / 'last.pt').is_file():
        ck = torch.load(out / 'last.pt', map_location='cpu', weights_only=True)
        model.load_state_dict(ck['state_dict'])
        ema.ema.load_state_dict(ck['ema'])
        opt.load_state_dict(ck['optimizer'])
        start_epoch, best = int(ck['epoch']) + 1, float(ck.get('best', -1))
    loss_fn = YoloLoss(model, train_size)
    nb = max(1, math.ceil(len(train_f) / cfg.batch))
    warm = max(round(cfg.warmup_epochs * nb), 1 if cfg.warmup_epochs == 0 else 20)
    aug = Augment() if cfg.augment else None
    log = []
    t0 = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        order = rng.permutation(train_f) if not cfg.balance else \
            rng.choice(train_f, len(train_f), p=train_s.frame_weights(train_f))
        bar = progress_bar(range(nb), desc=f'epoch {epoch + 1}/{cfg.epochs}', enabled=progress)
        tot, parts = 0.0, torch.zeros(3)
        for bi in bar:
            it = bi + nb * epoch
            frac = epoch / cfg.epochs if cfg.schedule == 'linear' else \
                (1 - math.cos(epoch * math.pi / cfg.epochs)) / 2
            lr_epoch = cfg.lr0 * (1 - frac * (1 - cfg.lrf))
            for j, g in enumerate(opt.param_groups):
                if it < warm:
                    g['lr'] = float(np.interp(it, [0, warm], [0.1 if j == 2 and cfg.optimizer == 'sgd'
                                                              else 0.0, lr_epoch]))
                    if 'momentum' in g:
                        g['momentum'] = float(np.interp(it, [0, warm], [0.8, cfg.momentum]))
                else:
                    g['lr'] = lr_epoch
            x, t = make_batch(train_s, [int(f) for f in order[bi * cfg.batch:(bi + 1) * cfg.batch]],
                              cfg.imgsz, aug, rng, cfg.crop)
            x = x.to(dev)
            if cfg.precision == 'bf16':
                x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cfg.precision == 'bf16'):
                preds = model(x)
            loss, items = loss_fn([p.float() for p in preds], t.to(dev))
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            tot += float(loss.detach()) / len(x)
            parts += items.cpu()
            bar.set_postfix(loss=f'{tot / (bi + 1):.3f}')
        every = max(1, cfg.epochs // 20)   # about 20 validations a run
        if epoch % every and epoch != cfg.epochs - 1:
            log.append({'epoch': epoch, 'loss': tot / nb, 'box': float(parts[0] / nb),
                        'obj': float(parts[1] / nb), 'cls': float(parts[2] / nb),
                        'map50': float('nan'), 'map50_95': float('nan'),
                        'lr': opt.param_groups[0]['lr'],
                        'wall_s': round(time.perf_counter() - t0, 1)})
            continue
        m = evaluate(ema.ema, samples, val_f, cfg.imgsz)
        row = {'epoch': epoch, 'loss': tot / nb, 'box': float(parts[0] / nb),
               'obj': float(parts[1] / nb), 'cls': float(parts[2] / nb), **m,
               'lr': opt.param_groups[0]['lr'], 'wall_s': round(time.perf_counter() - t0, 1)}
        log.append(row)
        fitness = 0.1 * m['map50'] + 0.9 * m['map50_95']
        ck = {'state_dict': ema.ema.state_dict(), 'ema': ema.ema.state_dict(),
              'optimizer': opt.state_dict(), 'epoch': epoch, 'best': max(best, fitness)}
        torch.save({**ck, 'state_dict': model.state_dict()}, out / 'last.pt')
        if fitness > best:
            best = fitness
            save_weights(ema.ema, out / 'best.pt', epoch=epoch, map50=m['map50'],
                         map50_95=m['map50_95'], imgsz=cfg.imgsz, config=asdict(cfg))
    _write_log(out, log)
    return {'epochs': cfg.epochs, 'log': log, 'best_fitness': best,
            'wall_s': round(time.perf_counter() - t0, 1)}


def _write_log(out: Path, log: list[dict]) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    if not log:
        return
    path = out / 'results.csv'
    new = not path.exists()
    with path.open('a', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=list(log[0]))
        if new:
            w.writeheader()
        w.writerows(log)
    df = pd.read_csv(path)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for k in ('loss', 'box', 'obj', 'cls'):
        a1.plot(df['epoch'], df[k], label=k)
    a1.set_xlabel('epoch')
    a1.set_yscale('log')
    a1.legend()
    a1.set_title('training loss')
    a2.plot(df['epoch'], df['map50'], label='mAP@0.5')
    a2.plot(df['epoch'], df['map50_95'], label='mAP@0.5:0.95')
    a2.set_xlabel('epoch')
    a2.legend()
    a2.set_title('held-out mAP (COCO)')
    fig.tight_layout()
    fig.savefig(out / 'curves.png', dpi=110)
    plt.close(fig)


def detect(ds, weights: Path, out: Path, imgsz: int | None = None, conf: float = 0.001,
           iou: float = 0.6, progress: bool = True, frames: list[int] | None = None) -> pd.DataFrame:
    """Detections of every frame (or of ``frames``): detections.parquet and YOLO prediction
    files in out/labels.

    ``imgsz`` defaults to the size the weights were trained for (640 for original weights).
    """
    if hasattr(ds, 'require_camera'):
        ds.require_camera('detect')
    model, meta = load_weights(weights)
    imgsz = int(imgsz or meta.get('imgsz') or 640)
    model = model.fused()
    if model.nc != len(CLASSES):
        raise CheckpointError(f'{weights}: {model.nc} classes, the toolkit\'s datasets have '
                              f'{len(CLASSES)} ({", ".join(CLASSES)})')
    frames = [int(f) for f in ds.frames['frame']] if frames is None else [int(f) for f in frames]
    samples = Samples(ds, frames)
    parts = []
    for i in progress_bar(range(0, len(frames), 64), desc='detect', enabled=progress):
        parts.append(predict_frames(model, samples, frames[i:i + 64], imgsz, conf, iou))
        samples._cache.clear()
    det = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    det.insert(1, 'det_id', np.arange(len(det)))
    (out / 'labels').mkdir(parents=True, exist_ok=True)
    h, w = ds.load_image(frames[0]).shape[:2]
    from fsai_tools.cones import CLASS_ID
    for f in frames:
        d = det[det['frame'] == f]
        lines = [f'{CLASS_ID[r.cls]} {(r.x1 + r.x2) / 2 / w:.6f} {(r.y1 + r.y2) / 2 / h:.6f} '
                 f'{(r.x2 - r.x1) / w:.6f} {(r.y2 - r.y1) / h:.6f} {r.score:.5f}' for r in d.itertuples()]
        (out / 'labels' / f'{f:06d}.txt').write_text(''.join(f'{ln}\n' for ln in lines))
    det.to_parquet(out / 'detections.parquet', index=False)
    (out / 'detect.json').write_text(json.dumps({'weights': str(weights), 'imgsz': imgsz,
                                                'conf': conf, 'iou': iou, **{k: v for k, v in meta.items()
                                                                             if isinstance(v, (int, float, str))}}))
    return det


def summary_lines(res: dict[str, Any], out: Path) -> list[str]:
    """The human summary train yolo prints."""
    last = next((r for r in reversed(res['log']) if math.isfinite(r['map50'])), {})
    return [f'trained {res["epochs"]} epochs in {res["wall_s"]} s; last held-out mAP@0.5 '
            f'{last.get("map50", float("nan")):.3f}; weights in {Path(out) / "best.pt"}']
