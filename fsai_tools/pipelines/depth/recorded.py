"""``recorded``: the cones the car's own stack published, matched to the boxes' cones."""

from __future__ import annotations

import numpy as np
import pandas as pd

from fsai_tools.pipelines.depth.base import Estimate, FrameInput

GATE_M = 1.5


class RecordedTier:
    """Scores the online stack's cone output like a tier."""

    name = 'recorded'

    def __init__(self, recorded: pd.DataFrame | None) -> None:
        self.by_frame = {} if recorded is None else {f: g for f, g in recorded.groupby('frame')}

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Per box: the nearest recorded cone of its class to the box's cone (needs truth)."""
        rec = self.by_frame.get(frame.frame)
        out = []
        for row in frame.rows:
            tx, ty = getattr(row, 'pos_x', np.nan), getattr(row, 'pos_y', np.nan)
            if rec is None or not len(rec):
                out.append(Estimate(row.box_id, reason='no recorded cones in this frame'))
                continue
            if not np.isfinite(tx):
                out.append(Estimate(row.box_id, reason='no true position to match against'))
                continue
            same = rec[rec['cls'] == row.cls]
            pool = same if len(same) else rec
            d = np.hypot(pool['x'].to_numpy() - tx, pool['y'].to_numpy() - ty)
            j = int(np.argmin(d))
            if d[j] > GATE_M:
                out.append(Estimate(row.box_id, reason='no recorded cone within 1.5 m'))
                continue
            out.append(Estimate(row.box_id, float(pool['x'].iloc[j]), float(pool['y'].iloc[j])))
        return out
