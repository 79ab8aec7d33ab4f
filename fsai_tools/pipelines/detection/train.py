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
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import torch

from fsai_tools.cones import CLASSES
from fsai_tools.outputs import atomic_output
from fsai_tools.pipelines.detection.checkpoint import (
    CheckpointError,
    save_weights,
    transfer_weights,
)
from fsai_tools.pipelines.detection.data import Augment, Samples, make_batch
from fsai_tools.pipelines.detection.infer import predict_frames
from fsai_tools.pipelines.detection.loss import YoloLoss
from fsai_tools.pipelines.detection.yolo import YOLOv5
from fsai_tools.pipelines.precision import choose_precision
from fsai_tools.progress import progress_bar

if TYPE_CHECKING:
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.datasets.dataset import Dataset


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
    precision: str = 'auto'      # auto (bf16 where native, else fp32), fp32 or bf16 autocast
    balance: bool = False        # sample frames and crop centres by inverse class frequency
    keep_scale: bool = False     # frames smaller than imgsz keep their scale (never upscaled)
    val_parts: tuple[int, ...] = ()       # datasets (by position) only validated on, whole
    sample_weights: tuple[float, ...] = ()  # per training dataset; () draws frames uniformly
    epoch_frames: int = 0        # frames drawn per epoch (0: as many as there are to train on)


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
    det = model.head
    for conv, s in zip(det.m, det.stride.tolist()):
        assert isinstance(conv, torch.nn.Conv2d) and conv.bias is not None   # as Detect makes them
        b = conv.bias.view(det.na, -1).detach()
        b[:, 4] += math.log(8 / (imgsz / s) ** 2)
        b[:, 5:] += math.log(0.6 / (det.nc - 0.99))
        conv.bias = torch.nn.Parameter(b.view(-1))


def split_frames(ds: Dataset | DatasetSet, val_blocks: int, val_parts: tuple[int, ...] = ()
                 ) -> tuple[list[int], list[int]]:
    """Train and held-out frames: the last of ``val_blocks`` contiguous time blocks of each
    recording (``frames.part``, when several datasets are trained on together) is held out;
    with ``val_parts`` those datasets are the held-out frames, whole, and every other one is
    trained on whole (no recording is split)."""
    from fsai_tools.datasets.splits import time_blocks

    lab = ds.labels[ds.labels['x1'].notna()]
    f = ds.frames[ds.frames['frame'].isin(lab['frame'])].sort_values('t_ns')
    if val_parts:
        part = f['part'] if 'part' in f else pd.Series(0, index=f.index)
        held = part.isin(val_parts)
        return f['frame'][~held].astype(int).tolist(), f['frame'][held].astype(int).tolist()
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


def evaluate(model: YOLOv5, samples: Samples, frames: list[int], imgsz: int) -> dict[str, float]:
    """COCO mAP on frames (conf 0.001, IoU 0.6, 300 detections a frame, as COCO scoring)."""
    from fsai_tools.metrics.detection import coco_map

    det = predict_frames(model, samples.image, frames, imgsz, samples.keep_scale)
    by_f = {f: g for f, g in det.groupby('frame')}
    gt, dt = [], []
    empty = det.iloc[:0]
    for f in frames:
        b = samples.boxes[f]
        gt.append({'boxes': b[:, 1:], 'cls': np.array([CLASSES[int(c)] for c in b[:, 0]], object),
                   'ignore': np.zeros(len(b), bool)})
        d = by_f.get(f, empty)
        dt.append({'boxes': d[['x1', 'y1', 'x2', 'y2']].to_numpy(float), 'cls': d['cls'].to_numpy(),
                   'score': d['score'].to_numpy(float), 'ignore_unmatched': np.zeros(len(d), bool)})
    r = coco_map(gt, dt, list(CLASSES))
    return {'map50': r['map50'], 'map50_95': r['map50_95']}


def _spread(val_f: list[int], n: int, ds: Dataset | DatasetSet, per_part: bool) -> list[int]:
    """At most n validation frames, evenly spaced (n of each dataset with ``per_part``)."""
    def pick(fs: list[int]) -> list[int]:
        return fs if len(fs) <= n else [fs[int(i)] for i in np.linspace(0, len(fs) - 1, n)]

    if not per_part or 'part' not in ds.frames:
        return pick(val_f)
    part = dict(zip(ds.frames['frame'].astype(int), ds.frames['part'].astype(int)))
    groups: dict[int, list[int]] = {}
    for f in val_f:
        groups.setdefault(part[f], []).append(f)
    return [f for k in sorted(groups) for f in pick(groups[k])]


def draw_probs(train_f: list[int], part_of: dict[int, int], cfg: TrainConfig,
               frame_p: np.ndarray | None) -> np.ndarray | None:
    """Probability of drawing each training frame: with ``sample_weights`` each training
    dataset gets its weight's share (frames within it uniform, or by ``frame_p``); else
    ``frame_p`` (None: uniform)."""
    if not cfg.sample_weights:
        return frame_p
    p = np.full(len(train_f), 1.0 / len(train_f)) if frame_p is None else frame_p
    parts = np.array([part_of[f] for f in train_f])
    w = np.zeros(len(train_f))
    for k, name in enumerate(sorted(set(parts.tolist()))):
        m = parts == name
        w[m] = cfg.sample_weights[k] * p[m] / p[m].sum()
    probs: np.ndarray = w / w.sum()
    return probs


def epoch_order(rng: np.random.Generator, train_f: list[int], n: int,
                probs: np.ndarray | None) -> np.ndarray:
    """The frames of one epoch: a permutation, or n draws by ``probs``."""
    if probs is not None or n != len(train_f):
        drawn: np.ndarray = rng.choice(train_f, n, p=probs,
                                       replace=n > len(train_f) or probs is not None)
        return drawn
    return rng.permutation(train_f)


def train(ds: Dataset | DatasetSet, out: Path, cfg: TrainConfig, weights: Path | None = None,
          resume: bool = False, progress: bool = True, frames: list[int] | None = None,
          force: bool = False, inputs: tuple[Path, ...] = (),
          say: Callable[[str], None] = lambda _m: None) -> dict[str, Any]:
    """Train; writes last.pt, best.pt, results.csv, curves.png and split.json into out.

    The run folder is built beside ``out`` and renamed into place when training ends
    (:func:`fsai_tools.outputs.atomic_output`); ``resume`` continues a copy of it.
    ``weights`` may have another class count (its Detect head is rebuilt; ``say`` gets one
    line on what was loaded). ``frames`` restricts training to those frames (validated on
    themselves).
    """
    with atomic_output(out, force=force or resume, inputs=inputs, error=CheckpointError,
                       keep=resume) as tmp:
        return _train_in(ds, tmp, cfg, weights, resume, progress, frames, say)


def _train_in(ds: Dataset | DatasetSet, out: Path, cfg: TrainConfig, weights: Path | None,
              resume: bool, progress: bool, frames: list[int] | None,
              say: Callable[[str], None]) -> dict[str, Any]:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    train_f, val_f = (list(frames), list(frames)) if frames else \
        split_frames(ds, cfg.val_blocks, cfg.val_parts)
    if not train_f:
        raise CheckpointError(f'{ds.root}: no frame has labelled boxes to train on')
    if not val_f:
        raise CheckpointError(f'{ds.root}: the validation datasets have no labelled boxes')
    rule = (f'validation datasets {list(cfg.val_parts)} whole, the others trained on whole'
            if cfg.val_parts else f'last of {cfg.val_blocks} time blocks')
    (out / 'split.json').write_text(json.dumps({'train': train_f, 'val': val_f, 'rule': rule}))
    if cfg.val_max:
        val_f = _spread(val_f, cfg.val_max, ds, bool(cfg.val_parts))
    train_size = cfg.crop or cfg.imgsz
    samples = Samples(ds, val_f, cache_mb=256, keep_scale=cfg.keep_scale)
    train_s = Samples(ds, train_f, keep_scale=cfg.keep_scale)
    train_s.balance = cfg.balance
    part_of = dict(zip(ds.frames['frame'].astype(int), ds.frames['part'].astype(int))) \
        if 'part' in ds.frames else {f: 0 for f in train_f}
    n_train_parts = len({part_of[f] for f in train_f})
    if cfg.sample_weights and len(cfg.sample_weights) != n_train_parts:
        raise CheckpointError(f'{len(cfg.sample_weights)} sample weights for {n_train_parts} '
                              'training datasets: give one weight per training dataset')
    probs = draw_probs(train_f, part_of, cfg,
                       train_s.frame_weights(train_f) if cfg.balance else None)
    train_s.draw_p = probs      # mosaic partners are drawn the same way
    if weights is not None:
        model, meta, msg = transfer_weights(weights, len(CLASSES))
        if meta['nc'] != len(CLASSES):
            init_biases(model, train_size)      # the rebuilt head starts as upstream's
        say(msg)
    else:
        model = YOLOv5(len(CLASSES), cfg.size)
        init_biases(model, train_size)
    dev = torch.device(cfg.device)
    prec = choose_precision(cfg.precision, dev.type)
    say(f'precision {prec.chosen} ({cfg.precision}: {prec.reason})')
    if (warn := prec.warning()) is not None:
        say(warn)
    bf16 = prec.bf16
    model.to(dev).train()
    if bf16:
        # torch's overloads of Module.to omit its documented memory_format keyword
        model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    g_bn, g_w, g_b = [], [], []
    for mod in model.modules():
        if hasattr(mod, 'bias') and isinstance(mod.bias, torch.nn.Parameter):
            g_b.append(mod.bias)
        if isinstance(mod, torch.nn.BatchNorm2d):
            g_bn.append(mod.weight)
        elif hasattr(mod, 'weight') and isinstance(mod.weight, torch.nn.Parameter):
            g_w.append(mod.weight)
    opt: torch.optim.Optimizer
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
    nb = max(1, math.ceil((cfg.epoch_frames or len(train_f)) / cfg.batch))
    warm = max(round(cfg.warmup_epochs * nb), 1 if cfg.warmup_epochs == 0 else 20)
    aug = Augment() if cfg.augment else None
    log: list[dict[str, Any]] = []
    pending: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        order = epoch_order(rng, train_f, cfg.epoch_frames or len(train_f), probs)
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
            if bf16:
                x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=bf16):
                preds = model(x)
            loss, items = loss_fn([p.float() for p in preds], t.to(dev))
            opt.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]  # torch leaves it unannotated
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            tot += float(loss.detach()) / len(x)
            parts += items.cpu()
            bar.set_postfix(loss=f'{tot / (bi + 1):.3f}')
        every = max(1, cfg.epochs // 20)   # about 20 validations a run
        if epoch % every and epoch != cfg.epochs - 1:
            pending.append({'epoch': epoch, 'loss': tot / nb, 'box': float(parts[0] / nb),
                        'obj': float(parts[1] / nb), 'cls': float(parts[2] / nb),
                        'map50': float('nan'), 'map50_95': float('nan'),
                        'lr': opt.param_groups[0]['lr'],
                        'wall_s': round(time.perf_counter() - t0, 1)})
            continue
        m = evaluate(ema.ema, samples, val_f, cfg.imgsz)
        row = {'epoch': epoch, 'loss': tot / nb, 'box': float(parts[0] / nb),
               'obj': float(parts[1] / nb), 'cls': float(parts[2] / nb), **m,
               'lr': opt.param_groups[0]['lr'], 'wall_s': round(time.perf_counter() - t0, 1)}
        pending.append(row)
        _write_log(out, pending)        # results.csv and curves.png as the run goes
        log += pending
        pending = []
        fitness = 0.1 * m['map50'] + 0.9 * m['map50_95']
        ck = {'state_dict': ema.ema.state_dict(), 'ema': ema.ema.state_dict(),
              'optimizer': opt.state_dict(), 'epoch': epoch, 'best': max(best, fitness)}
        torch.save({**ck, 'state_dict': model.state_dict()}, out / 'last.pt')
        if fitness > best:
            best = fitness
            save_weights(ema.ema, out / 'best.pt', epoch=epoch, map50=m['map50'],
                         map50_95=m['map50_95'], imgsz=cfg.imgsz, keep_scale=cfg.keep_scale,
                         config=asdict(cfg), precision=prec.as_dict())
    _write_log(out, pending)
    log += pending
    return {'epochs': cfg.epochs, 'log': log, 'best_fitness': best,
            'wall_s': round(time.perf_counter() - t0, 1), 'precision': prec.as_dict()}


def _write_log(out: Path, log: list[dict[str, Any]]) -> None:
    """Append rows to results.csv and redraw curves.png."""
    if not log:
        return
    path = out / 'results.csv'
    new = not path.exists()
    with path.open('a', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=list(log[0]))
        if new:
            w.writeheader()
        w.writerows(log)
    from fsai_tools.report import yolo_training_figure

    yolo_training_figure(pd.read_csv(path), out / 'curves.png')


def summary_lines(res: dict[str, Any], out: Path) -> list[str]:
    """The human summary train yolo prints."""
    last: dict[str, Any] = next((r for r in reversed(res['log'])
                                 if math.isfinite(r['map50'])), {})
    return [f'trained {res["epochs"]} epochs in {res["wall_s"]} s; last held-out mAP@0.5 '
            f'{last.get("map50", float("nan")):.3f}; weights in {Path(out) / "best.pt"}']
