"""The ``recorded`` variant: what the car's own stack published, scored like the others."""

from __future__ import annotations

from dataclasses import dataclass

from fsai_tools.pipelines.slam.base import SlamInputs, SlamResult
from fsai_tools.pipelines.slam.errors import VariantUnavailable


@dataclass(frozen=True)
class RecordedVariant:
    """Replays the recorded output; nothing is estimated, so no runtime or association."""

    name: str = 'recorded'
    description: str = "the car's own SLAM output recorded in the bag (pose and saved map)"

    def run(self, inputs: SlamInputs) -> SlamResult:
        """The recorded trajectory and map, already in the map frame."""
        rec = inputs.recorded
        if rec is None or not len(rec.t_ns):
            raise VariantUnavailable("the dataset has no recorded pose of the car's own stack")
        return SlamResult(rec.t_ns, rec.poses, rec.map_xy.reshape(-1, 2), list(rec.map_cls), [],
                          float('nan'))
