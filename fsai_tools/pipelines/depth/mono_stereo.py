"""``mono-stereo``: mono-bbox for good cones, stereo slender top 1 for bad ones.

Good or bad is judged at run time (:mod:`judge`). Where stereo finds no match for a bad
cone, the curve's estimate is kept: the fusion never loses a cone one of its parts can place.
"""

from __future__ import annotations

from fsai_tools.pipelines.depth.base import (
    Estimate,
    FrameInput,
    Tier,
    cached_estimates,
    left_camera,
)
from fsai_tools.pipelines.depth.judge import box_corners, judge_bad


def pick_mono_or_stereo(row: object, frame: FrameInput, mono: Estimate, stereo: Estimate
                        ) -> tuple[Estimate, str, bool]:
    """(estimate, which part, judged bad): stereo for a bad cone it can place, else mono."""
    cam = left_camera(frame.rig)
    if 'box_corners' not in frame.cache:    # once a frame, not once a box
        frame.cache['box_corners'] = box_corners(frame.boxes)
    bad, _ = judge_bad(row, cam.width, cam.height, frame.cache['box_corners'])
    if bad and stereo.ok:
        return stereo, 'stereo', bad
    return mono, 'mono', bad


class MonoStereoTier:
    """Good cones by the curve, bad cones by stereo."""

    name = 'mono-stereo'

    def __init__(self, mono: Tier, stereo: Tier) -> None:
        self.mono, self.stereo = mono, stereo

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Choose per box by the run-time judgement."""
        mono = cached_estimates(frame, self.mono)
        stereo = cached_estimates(frame, self.stereo)
        out = []
        for i, row in enumerate(frame.rows):
            pick, via, bad = pick_mono_or_stereo(row, frame, mono[i], stereo[i])
            out.append(Estimate(pick.box_id, pick.x, pick.y, pick.z, pick.reason,
                                {**pick.extra, 'judged_bad': bad, 'via': via}))
        return out
