"""The labelled cones an evaluation can score: a box, a true position, and what follows
from them (true range and optical depth from the left camera, good or bad)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import Dataset, DatasetError
from fsai_tools.geometry import camera_range, optical_depth

BAD_OCCLUSION = 0.1


def true_bad(lab: pd.DataFrame) -> np.ndarray:
    """Bad cones by the truth: knocked over, truncated or occluded by 10 % or more."""
    occ = lab['occluded'].fillna(0.0).to_numpy()
    return (lab['knocked_over'].to_numpy() | lab['truncated'].to_numpy() | (occ >= BAD_OCCLUSION))


def usable_labels(ds: Dataset) -> pd.DataFrame:
    """Labels with a box and a true position, with ``true_range``, ``true_z`` (optical
    depth), ``bad`` and the frame's ``t_ns`` added."""
    rig = ds.rig
    if ds.lidar_only:
        ds.require_camera('fit-curve (and every camera tier)')
    if rig is None or rig.left is None:
        msg = f'{ds.root}: the dataset has no left camera calibration (rig.yaml)'
        raise DatasetError(msg)
    lab = ds.labels
    lab = lab[lab[['x1', 'y1', 'x2', 'y2', 'pos_x', 'pos_y']].notna().all(axis=1)].copy()
    xy = lab[['pos_x', 'pos_y']].to_numpy(float)
    lab['true_range'] = camera_range(rig.left.T_base_cam, xy)
    lab['true_z'] = optical_depth(rig.left.T_base_cam, np.column_stack([xy, np.zeros(len(xy))]))
    lab['bad'] = true_bad(lab)
    t = ds.frames.set_index('frame')['t_ns']
    lab['t_ns'] = t.reindex(lab['frame']).to_numpy()
    return lab
