"""Helpers shared by the evaluation runners."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from fsai_tools.datasets.splits import time_blocks  # noqa: F401 - where it used to live
from fsai_tools.errors import FsaiError
from fsai_tools.geometry import interpolate_sorted_poses, sorted_pose_samples
from fsai_tools.outputs import check_output
from fsai_tools.outputs import write_atomic as _write_atomic


class EvalError(FsaiError):
    """An evaluation cannot run on this dataset."""


def odometry_interpolator(odometry: pd.DataFrame, source: str = 'odom') -> Callable | None:
    """pose_at(t_ns array) -> (N, 3) from the dataset's odometry rows of one source."""
    sel = odometry[odometry['source'] == source] if len(odometry) else odometry
    if not len(sel):
        return None
    sel = sel.sort_values('t_ns')
    samples = sorted_pose_samples(*(sel[c].to_numpy() for c in ('t_ns', 'x', 'y', 'yaw')))

    def pose_at(tq: np.ndarray) -> np.ndarray:
        return interpolate_sorted_poses(np.asarray(tq, dtype=np.int64), *samples)

    return pose_at


def write_atomic(out: Path, force: bool, build: Callable[[Path], None],
                 inputs: Iterable[Path | str | None] = ()) -> Path:
    """A run folder written atomically (see :func:`fsai_tools.outputs.atomic_output`)."""
    return _write_atomic(out, force, build, EvalError, inputs)


def check_run_folder(out: Path, force: bool, inputs: Iterable[Path | str | None] = ()) -> None:
    """Refuse a run folder before the work (exists without force, overlaps an input)."""
    check_output(out, force, inputs, 'dir', EvalError)
