"""``fsai eval-keypoints``: RekTNet's keypoint error on a dataset's labelled cones, per keypoint
(mean and std, in 80x80 input pixels as MIT reports it and in image pixels), by distance bin
and for good against bad cones, with a figure of crops and their predicted keypoints."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.cones import KEYPOINT_NAMES as KPT_NAMES
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.common import EvalError, write_atomic
from fsai_tools.metrics.depth import BINS
from fsai_tools.metrics.keypoints import layout_errors, summarize_errors
from fsai_tools.pipelines.keypoints.rektnet import INPUT_SIZE


def run_eval_keypoints(dataset: Path, weights: Path, min_height: float = 10.0,
                       progress: bool = True, backend: str = 'auto'
                       ) -> tuple[dict[str, Any], pd.DataFrame, Any]:
    """Errors of every evaluable label; returns (metrics, per-label rows, crops)."""
    from fsai_tools.evals.depth import true_bad
    from fsai_tools.geometry import camera_range
    from fsai_tools.pipelines.keypoints.data import crops_from_dataset, with_keypoints
    from fsai_tools.pipelines.keypoints.infer import KeypointModel, crop_predictions

    ds = Dataset(dataset)
    ds.require_camera('eval-keypoints')
    model = KeypointModel(weights, backend)
    lab = with_keypoints(ds.labels, min_height)
    if lab.empty:
        raise EvalError(f'{dataset}: no label has a box >= {min_height:g} px and all 7 keypoints '
                        '(kp0_u..kp6_v); keypoints come from the simulator or from --labels')
    crops = crops_from_dataset(ds, lab, progress=progress, margin=model.margin)
    p, t, err80, errpx = crop_predictions(model, crops)
    info = crops.info
    rows = info[['frame', 'label', 'cls', 'height']].copy()
    rows['bad'] = true_bad(info)
    rig = ds.rig
    if rig is not None and rig.left is not None and info['pos_x'].notna().all():
        rows['range'] = camera_range(rig.left.T_base_cam, info[['pos_x', 'pos_y']].to_numpy(float))
    else:
        rows['range'] = np.nan
    for k, name in enumerate(KPT_NAMES):
        rows[f'err80_{name}'] = err80[:, k]
        rows[f'errpx_{name}'] = errpx[:, k]
    # the reference RekTNet must beat: the mean layout of these very crops (an oracle)
    layout = layout_errors(t, t).mean() * INPUT_SIZE

    def both(sel: np.ndarray) -> dict[str, Any]:
        return {'80px': summarize_errors(err80[sel], KPT_NAMES),
                'image_px': summarize_errors(errpx[sel], KPT_NAMES)}

    every = np.ones(len(rows), bool)
    res: dict[str, Any] = {'dataset': str(dataset), 'weights': str(weights), 'n': len(rows),
                           'min_height_px': min_height, 'margin': model.margin,
                           'all': both(every), 'good_cones': both(~rows['bad'].to_numpy()),
                           'bad_cones': both(rows['bad'].to_numpy()),
                           'mean_layout_err_80px': float(layout), 'by_distance': {}}
    r = rows['range'].to_numpy(float)
    for lo, hi, name in BINS:
        sel = (r >= lo) & (r < hi)
        res['by_distance'][name] = both(sel)
    return res, rows, (crops, p, t)


def keypoints_markdown(res: dict[str, Any]) -> str:
    """The per-keypoint table and the breakdowns, as Markdown."""
    a, g = res['all'], res['good_cones']
    lines = [f'# Keypoint error: {res["dataset"]}', '',
             f'RekTNet `{res["weights"]}` on {res["n"]} labelled cones (box >= '
             f'{res["min_height_px"]:g} px). Mean layout of these crops: '
             f'{res["mean_layout_err_80px"]:.2f} px (80x80).', '',
             '| keypoint | mean (80x80 px) | std | mean (image px) | std | good cones mean (80x80) |',
             '|---|---|---|---|---|---|']
    for k in KPT_NAMES:
        p8, pi, pg = (a['80px']['per_keypoint'][k], a['image_px']['per_keypoint'][k],
                      g['80px']['per_keypoint'][k])
        lines.append(f'| {k} | {p8["mean"]:.2f} | {p8["std"]:.2f} | {pi["mean"]:.2f} | '
                     f'{pi["std"]:.2f} | {pg["mean"]:.2f} |')
    lines.append(f'| **all** | **{a["80px"]["mean"]:.2f}** | | **{a["image_px"]["mean"]:.2f}** | | '
                 f'**{g["80px"]["mean"]:.2f}** |')
    lines += ['', f'Total distance error (sum of the 7 means, MIT\'s figure): '
              f'{a["80px"]["total"]:.2f} px (80x80).', '',
              '| subset | n | mean (80x80 px) | mean (image px) |', '|---|---|---|---|']
    subsets = [('good cones', g), ('bad cones', res['bad_cones'])]
    subsets += [(f'{k} m', v) for k, v in res['by_distance'].items()]
    for name, v in subsets:
        lines.append(f'| {name} | {v["80px"]["n"]} | {v["80px"]["mean"]:.2f} | '
                     f'{v["image_px"]["mean"]:.2f} |')
    return '\n'.join(lines) + '\n'


def write_eval_keypoints(out: Path, force: bool, res: dict[str, Any], rows: pd.DataFrame,
                         extra, inputs: tuple[Path, ...] = ()) -> None:
    """metrics.json, keypoints.md, errors.parquet, crops.png and error_by_height.png."""
    crops, pred, true = extra

    def build(tmp: Path) -> None:
        (tmp / 'metrics.json').write_text(json.dumps(res, indent=2))
        (tmp / 'keypoints.md').write_text(keypoints_markdown(res))
        rows.to_parquet(tmp / 'errors.parquet', index=False)
        from fsai_tools.report import keypoint_crops_figure, keypoint_error_by_height_figure

        keypoint_crops_figure(tmp / 'crops.png', crops, pred, true, rows)
        keypoint_error_by_height_figure(tmp / 'error_by_height.png', rows)

    write_atomic(out, force, build, inputs)
