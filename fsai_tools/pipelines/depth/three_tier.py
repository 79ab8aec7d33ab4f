"""``3-tier``: LiDAR where the box has cluster points, else as ``mono-stereo`` (mono-bbox
for good cones, stereo slender top 1 for bad ones it can place)."""

from __future__ import annotations

from fsai_tools.pipelines.depth.base import Estimate, FrameInput, Tier, cached_estimates
from fsai_tools.pipelines.depth.mono_stereo import pick_mono_or_stereo


class ThreeTier:
    """LiDAR, else mono for good cones, else stereo."""

    name = '3-tier'

    def __init__(self, lidar: Tier, mono: Tier, stereo: Tier) -> None:
        self.lidar, self.mono, self.stereo = lidar, mono, stereo

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Choose per box."""
        lid = cached_estimates(frame, self.lidar)
        mono = cached_estimates(frame, self.mono)
        stereo = cached_estimates(frame, self.stereo)
        out = []
        for i, row in enumerate(frame.rows):
            if lid[i].ok:
                pick, via = lid[i], 'lidar'
            else:
                pick, via, _ = pick_mono_or_stereo(row, frame, mono[i], stereo[i])
            out.append(Estimate(pick.box_id, pick.x, pick.y, pick.z, pick.reason,
                                {**pick.extra, 'via': via}))
        return out
