"""calib-check's stereo check, on the stereo tier's matching: vertical disparity of SIFT
matches on the cones (rectification) and stereo depth against the LiDAR's (baseline or
scale error).

Each cone the LiDAR-camera fit paired gives its depth from the LiDAR (deskewed to the image
time), so the expected disparity d0 is known: the right search window and the disparity gate
are set around it, and the row gate is opened (the rows are what is measured). Crops, SIFT
and the ratio test are the stereo tier's (:func:`pair_features`, :func:`gated_matches`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from fsai_tools.cones import model_for
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.calib.extrinsic import Batch, Cluster, Model
from fsai_tools.geometry import transform_points
from fsai_tools.pipelines.depth.stereo import (
    STEREO,
    StereoConfig,
    gated_matches,
    pair_features,
    search_window,
)

# calib-check's own matching gates, visibly: rows open, disparity within 15 % (+1 px) of the
# LiDAR's, a search window 8 rows taller each side
CALIB_STEREO = replace(STEREO, row_gate_px=8.0, min_disparity=(0.85, 1.0),
                       max_disparity=(1.15, 1.0), window_rows_px=8.0)
MIN_BOX_H = 20.0         # px: smaller boxes give too few features
MIN_DEPTH_M = 1.0
AXIS_HEIGHT_M = 0.15     # the LiDAR depth is taken at this height on the cone's axis


def _gray(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def stereo_check(ds: Dataset, model: Model, p: np.ndarray,
                 pairs: list[tuple[Cluster, np.ndarray, str]],
                 cfg: StereoConfig = CALIB_STEREO) -> dict[str, Any]:
    """Median |vertical disparity| of the matches and median stereo / LiDAR depth ratio."""
    rig = model.rig
    batch = Batch(model, pairs)
    batch.project(p)   # fills last_axes
    t_cb = model.t_cam_base(p)
    by_frame: dict[int, list[tuple[np.ndarray, float]]] = {}
    fb = rig.left.fx * rig.baseline
    for (c, b, cls), axis in zip(pairs, batch.last_axes):
        z_axis = float(transform_points(t_cb, np.array([[*axis, AXIS_HEIGHT_M]]))[0, 2])
        # matches lie on the body's front surface, about 0.6 radii before the axis
        z_l = z_axis - 0.6 * model_for(cls).body_base_radius
        if np.isfinite(z_l) and z_l > MIN_DEPTH_M and b[3] - b[1] >= MIN_BOX_H:
            by_frame.setdefault(c.frame, []).append((np.asarray(b[:4], float), z_l))
    dys: list[float] = []
    ratios: list[float] = []
    for f, items in by_frame.items():
        left, right = ds.load_image(f, 'left'), ds.load_image(f, 'right')
        if left is None or right is None:
            continue
        jobs = []
        for box, z_l in items:
            d0 = fb / z_l
            win = search_window(box - np.array([d0, 0, d0, 0]), d0, rig.right.width,
                                rig.right.height, cfg)
            if win is not None:
                jobs.append((box, win, d0, z_l))
        feats = pair_features(_gray(left), _gray(right), [(b, w) for b, w, _, _ in jobs])
        for (_, _, d0, z_l), ft in zip(jobs, feats):
            if isinstance(ft, str):
                continue
            disp, dy = gated_matches(*ft, d0, cfg)
            if len(disp) >= 2:
                dys += dy.tolist()
                ratios.append(fb / float(np.median(disp)) / z_l)
    return {'n_cones': len(ratios), 'n_matches': len(dys),
            'vertical_disparity_px': float(np.median(np.abs(dys))) if dys else float('nan'),
            'stereo_over_lidar_depth': float(np.median(ratios)) if ratios else float('nan')}
