"""``fsai train rektnet``: RekTNet on cone crops (inference is in :mod:`infer`).

Adam with a cosine schedule (MIT's lr 0.1 with ExponentialLR does not train this network
reliably; 1e-3 does), crop jitter, flips (left and right keypoints swapped) and exposure
changes; the held-out crops are the last of 6 time blocks of every recording.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from fsai_tools.metrics.keypoints import layout_errors
from fsai_tools.outputs import atomic_output
from fsai_tools.pipelines.keypoints.checkpoint import KeypointError, load_weights, save_weights
from fsai_tools.pipelines.keypoints.crops import MARGIN
from fsai_tools.pipelines.keypoints.data import CropSet
from fsai_tools.pipelines.keypoints.infer import crop_errors, to_tensor
from fsai_tools.pipelines.keypoints.loss import rektnet_loss
from fsai_tools.pipelines.keypoints.rektnet import INPUT_SIZE, RekTNet, soft_argmax
from fsai_tools.pipelines.precision import choose_precision
from fsai_tools.progress import progress_bar


@dataclass
class KeypointTrainConfig:
    """Training settings."""

    epochs: int = 10
    batch: int = 32
    lr: float = 1e-3
    lrf: float = 0.02
    crops_per_epoch: int = 0       # >0: a fresh random draw of this many crops each epoch
    jitter: float = 0.08
    augment: bool = True
    gamma_vert: float = 0.0
    gamma_horz: float = 0.0
    precision: str = 'auto'        # auto (bf16 where native, else fp32), fp32 or bf16 autocast
    val_max: int = 600
    seed: int = 0


def mean_layout_error(train: CropSet, val: CropSet) -> float:
    """The error (80x80 px) of always predicting the training crops' mean keypoint layout."""
    return float(layout_errors(train.targets(), val.targets()).mean() * INPUT_SIZE)


def train_rektnet(train: CropSet, val: CropSet, out: Path, cfg: KeypointTrainConfig,
                  weights: Path | None = None, progress: bool = True,
                  source: dict[str, Any] | None = None, force: bool = False,
                  inputs: tuple[Path, ...] = (),
                  say: Callable[[str], None] = lambda _m: None) -> dict[str, Any]:
    """Train; writes best.pt, last.pt, results.csv and curves.png into out.

    ``cfg.precision`` is resolved by :func:`~fsai_tools.pipelines.precision.choose_precision`;
    ``say`` gets one line on what was chosen and why (and a warning for an emulated bf16).

    The run folder is built beside ``out`` and renamed into place when training ends
    (:func:`fsai_tools.outputs.atomic_output`).
    """
    with atomic_output(out, force=force, inputs=inputs, error=KeypointError) as tmp:
        return _train_in(train, val, tmp, cfg, weights, progress, source, say)


def _train_in(train: CropSet, val: CropSet, out: Path, cfg: KeypointTrainConfig,
              weights: Path | None, progress: bool, source: dict[str, Any] | None,
              say: Callable[[str], None]) -> dict[str, Any]:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = load_weights(weights)[0] if weights is not None else RekTNet()
    prec = choose_precision(cfg.precision)
    say(f'precision {prec.chosen} ({cfg.precision}: {prec.reason})')
    if (warn := prec.warning()) is not None:
        say(warn)
    bf16 = prec.bf16
    if bf16:
        # torch's overloads of Module.to omit its documented memory_format keyword
        model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    vidx = np.arange(len(val))
    if cfg.val_max and len(val) > cfg.val_max:
        vidx = np.linspace(0, len(val) - 1, cfg.val_max).astype(int)
    base = mean_layout_error(train, val.subset(vidx))
    per_epoch = cfg.crops_per_epoch or len(train)
    nb = max(1, per_epoch // cfg.batch)
    log, best = [], math.inf
    t0 = time.perf_counter()
    for epoch in range(cfg.epochs):
        model.train()
        order = rng.permutation(len(train)) if per_epoch >= len(train) else \
            rng.choice(len(train), per_epoch, replace=False)
        tot = 0.0
        bar = progress_bar(range(nb), desc=f'epoch {epoch + 1}/{cfg.epochs}', enabled=progress)
        for bi in bar:
            it = epoch * nb + bi
            lr = cfg.lr * (cfg.lrf + (1 - cfg.lrf) * (1 + math.cos(math.pi * it / (cfg.epochs * nb))) / 2)
            for g in opt.param_groups:
                g['lr'] = lr
            sel = order[bi * cfg.batch:(bi + 1) * cfg.batch]
            if not len(sel):
                continue
            ims, t = train.batch(sel, rng, cfg.jitter, cfg.augment)
            x = to_tensor(ims, bf16)
            with torch.autocast('cpu', dtype=torch.bfloat16, enabled=bf16):
                logits = model.logits(x)
            _, pts = soft_argmax(logits.float())
            loss, _ = rektnet_loss(pts, torch.from_numpy(t).float(), cfg.gamma_vert, cfg.gamma_horz)
            opt.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]  # torch leaves it unannotated
            opt.step()
            tot += float(loss.detach())
            bar.set_postfix(loss=f'{tot / (bi + 1):.4f}')
        err80, errpx = crop_errors(model, val, vidx)
        row = {'epoch': epoch, 'loss': tot / nb, 'val_err_80px': float(err80.mean()),
               'val_err_px': float(errpx.mean()), 'mean_layout_err_80px': base, 'lr': lr,
               'wall_s': round(time.perf_counter() - t0, 1)}
        log.append(row)
        meta = {'epoch': epoch, 'val_err_80px': row['val_err_80px'], 'margin': MARGIN,
                'input_size': INPUT_SIZE, 'config': asdict(cfg), 'source': source or {},
                'precision': prec.as_dict()}
        save_weights(model, out / 'last.pt', **meta)
        if row['val_err_80px'] < best:
            best = row['val_err_80px']
            save_weights(model, out / 'best.pt', **meta)
    _write_log(out, log)
    return {'log': log, 'best_val_err_80px': best, 'mean_layout_err_80px': base,
            'wall_s': round(time.perf_counter() - t0, 1), 'precision': prec.as_dict()}


def _write_log(out: Path, log: list[dict[str, Any]]) -> None:
    with (out / 'results.csv').open('w', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=list(log[0]))
        w.writeheader()
        w.writerows(log)
    from fsai_tools.report import rektnet_training_figure

    rektnet_training_figure(pd.DataFrame(log), out / 'curves.png')
    (out / 'summary.json').write_text(json.dumps(log[-1], indent=2))


def summary_lines(res: dict[str, Any], out: Path, epochs: int) -> list[str]:
    """The human summary train rektnet prints."""
    return [f'trained {epochs} epochs in {res["wall_s"]} s; held-out error '
            f'{res["best_val_err_80px"]:.2f} px (80x80) against '
            f'{res["mean_layout_err_80px"]:.2f} for the mean layout; weights in '
            f'{Path(out) / "best.pt"}']
