"""eval-depth's result row per tier: what ``table1.json`` holds, typed."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class DepthRow(Mapping[str, Any]):
    """One tier's Table 1 row. ``to_json()`` gives table1.json's object with its fields in
    their order; the row also reads as that (read-only) mapping, for the reports."""

    tier: str
    pipeline: str                    # the paper's three name columns
    method: str
    variant: str
    summary: dict[str, Any]          # metrics.depth.summarize over every evaluated cone
    by_distance: dict[str, dict[str, Any]]
    good_cones: dict[str, Any]
    bad_cones: dict[str, Any]
    missing_reasons: dict[str, int]
    bearing_error_deg_mean_abs: float
    z_error_m_mean: float
    z_error_m_std: float
    ms_per_frame: float
    false_detections_estimated: int | None = None    # with detections: false boxes placed
    bad_cone_judgement: dict[str, Any] | None = None  # a fusion's run-time good/bad judgement
    range_origin: str = 'left camera'    # where ranges are measured from ('lidar': LiDAR-only)
    _json: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        js: dict[str, Any] = {'tier': self.tier, 'pipeline': self.pipeline,
                              'method': self.method, 'variant': self.variant, **self.summary,
                              'by_distance': self.by_distance, 'good_cones': self.good_cones,
                              'bad_cones': self.bad_cones,
                              'missing_reasons': self.missing_reasons,
                              'bearing_error_deg_mean_abs': self.bearing_error_deg_mean_abs,
                              'z_error_m_mean': self.z_error_m_mean,
                              'z_error_m_std': self.z_error_m_std,
                              'ms_per_frame': self.ms_per_frame,
                              'range_origin': self.range_origin}
        if self.false_detections_estimated is not None:
            js['false_detections_estimated'] = self.false_detections_estimated
        if self.bad_cone_judgement is not None:
            js['bad_cone_judgement'] = self.bad_cone_judgement
        object.__setattr__(self, '_json', js)

    def to_json(self) -> dict[str, Any]:
        """table1.json's object for this tier."""
        return dict(self._json)

    def __getitem__(self, key: str) -> Any:
        return self._json[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._json)

    def __len__(self) -> int:
        return len(self._json)
