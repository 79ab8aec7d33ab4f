"""Several datasets seen as one for training (a test day's recordings, several simulated runs).

Frames get global ids ``part * STRIDE + frame``; ``frames`` gains a ``part`` column so splits
can hold out a time block of every recording rather than one recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import Dataset, DatasetError

STRIDE = 1_000_000


class DatasetSet:
    """The union of datasets' frames and labels, with images loaded from their own dataset."""

    def __init__(self, roots: list[Path | str]) -> None:
        if not roots:
            raise DatasetError('no dataset given')
        self.parts = [Dataset(r) for r in roots]
        for ds in self.parts:
            ds.require_camera('training on images')
        self.root = Path(roots[0]) if len(roots) == 1 else Path(', '.join(str(r) for r in roots))
        labs, frames = [], []
        for i, ds in enumerate(self.parts):
            lab = ds.labels.copy()
            lab['frame'] = lab['frame'] + i * STRIDE
            lab['label'] = lab['label'] + i * STRIDE
            labs.append(lab)
            fr = ds.frames.copy()
            fr['frame'] = fr['frame'] + i * STRIDE
            fr['part'] = i
            frames.append(fr)
        self.labels = pd.concat(labs, ignore_index=True)
        self.frames = pd.concat(frames, ignore_index=True)
        self.rig = self.parts[0].rig

    def part_of(self, frame: int) -> tuple[Dataset, int]:
        """The dataset holding a global frame id, and the frame's own id there."""
        return self.parts[int(frame) // STRIDE], int(frame) % STRIDE

    def load_image(self, frame: int, side: str = 'left') -> np.ndarray:
        ds, f = self.part_of(frame)
        return ds.load_image(f, side)
