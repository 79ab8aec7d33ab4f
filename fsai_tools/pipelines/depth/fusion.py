"""The fusions: ``mono-stereo`` (mono-bbox for good cones, stereo for bad) and ``3-tier``
(LiDAR where the box has points, else mono-bbox for good cones, else stereo).

Where stereo finds no match for a bad cone, the curve's estimate is kept: a fusion never
loses a cone that one of its parts can place."""

from __future__ import annotations

from fsai_tools.pipelines.depth.base import Estimate, FrameInput
from fsai_tools.pipelines.depth.judge import judge_bad


class MonoStereoTier:
    """Good cones by the curve, bad cones by stereo."""

    name = 'mono-stereo'

    def __init__(self, mono, stereo) -> None:
        self.mono, self.stereo = mono, stereo

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Choose per box by the run-time judgement."""
        cam = frame.rig.left
        mono = _cached(frame, self.mono)
        stereo = _cached(frame, self.stereo)
        out = []
        for i, row in enumerate(frame.rows):
            bad, _ = judge_bad(row, cam.width, cam.height, frame.boxes)
            # a bad cone that stereo cannot place still gets the curve's estimate
            pick, via = ((stereo[i], 'stereo') if bad and stereo[i].ok else (mono[i], 'mono'))
            out.append(Estimate(pick.box_id, pick.x, pick.y, pick.z, pick.reason,
                                {**pick.extra, 'judged_bad': bad, 'via': via}))
        return out


class ThreeTier:
    """LiDAR, else mono for good cones, else stereo."""

    name = '3-tier'

    def __init__(self, lidar, mono, stereo) -> None:
        self.lidar, self.mono, self.stereo = lidar, mono, stereo

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Choose per box."""
        cam = frame.rig.left
        lid = _cached(frame, self.lidar)
        mono = _cached(frame, self.mono)
        stereo = _cached(frame, self.stereo)
        out = []
        for i, row in enumerate(frame.rows):
            if lid[i].ok:
                pick, via = lid[i], 'lidar'
            else:
                bad, _ = judge_bad(row, cam.width, cam.height, frame.boxes)
                pick, via = ((stereo[i], 'stereo') if bad and stereo[i].ok else (mono[i], 'mono'))
            out.append(Estimate(pick.box_id, pick.x, pick.y, pick.z, pick.reason,
                                {**pick.extra, 'via': via}))
        return out


def _cached(frame: FrameInput, tier) -> list[Estimate]:
    key = ('tier', tier.name)
    if key not in frame.cache:
        frame.cache[key] = tier.estimate(frame)
    return frame.cache[key]
