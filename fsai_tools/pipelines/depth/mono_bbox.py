"""``mono-bbox``: optical depth from the box height, z = a * h^b; bearing from the box
centre column; the position where that ray meets the ground at depth z."""

from __future__ import annotations

from fsai_tools.pipelines.depth.base import (
    Estimate,
    FrameInput,
    check_box,
    from_depth,
    left_camera,
)
from fsai_tools.pipelines.depth.curve import Curve


class MonoBBoxTier:
    """Depth from the fitted curve."""

    name = 'mono-bbox'

    def __init__(self, curve: Curve) -> None:
        self.curve = curve

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Per box: z from its height."""
        cam = left_camera(frame.rig)
        out = []
        for row in frame.rows:
            box, why = check_box(row, cam.width, cam.height)
            if box is None:
                out.append(Estimate(row.box_id, reason=why))
                continue
            h = float(row.y2 - row.y1)
            z = self.curve.depth(h, row.cls)
            out.append(from_depth(frame.rig, row.box_id, (row.x1 + row.x2) / 2, z))
        return out
