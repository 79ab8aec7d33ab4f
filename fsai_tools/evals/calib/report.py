"""calib-check's typed report: tolerances, one :class:`Check` per line, the overall status."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from fsai_tools.rig import Rig, rig_to_dict

Status = Literal['pass', 'fail', 'cannot-tell']


@dataclass(frozen=True)
class Tolerances:
    """Defaults of calib-check's tolerances (each overridable on the command line)."""

    reprojection_px: float = 3.0
    rotation_deg: float = 0.5
    translation_cm: float = 2.0
    time_offset_ms: float = 10.0
    vertical_disparity_px: float = 0.7
    stereo_scale_pct: float = 2.0
    curve_drift_pct: float = 2.0
    min_cones: int = 30


@dataclass
class Check:
    """One line of the report."""

    name: str
    value: str
    tolerance: str
    status: Status
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass
class CalibReport:
    """Every check, the overall status and the corrected rig (None when not estimated)."""

    dataset: str
    checks: list[Check]
    tolerances: Tolerances
    corrected_rig: Rig | None = None

    @property
    def overall(self) -> Status:
        """fail if any check fails, else cannot-tell if any cannot tell, else pass."""
        statuses = {c.status for c in self.checks}
        return 'fail' if 'fail' in statuses else 'cannot-tell' if 'cannot-tell' in statuses \
            else 'pass'

    @property
    def exit_code(self) -> int:
        """0 pass, 1 fail, 3 cannot tell."""
        return {'pass': 0, 'fail': 1, 'cannot-tell': 3}[self.overall]

    def check(self, name: str) -> Check | None:
        """The check of that name, if it ran."""
        return next((c for c in self.checks if c.name == name), None)

    def lines(self) -> list[str]:
        """The printed table: a line per check (and why it cannot tell), then the overall."""
        width = max((len(c.name) for c in self.checks), default=10)
        out = []
        for c in self.checks:
            out.append(f'{c.status.upper():12s} {c.name:{width}s}  {c.value}  '
                       f'(tolerance {c.tolerance})')
            if c.detail.get('why'):
                out.append(f'{"":12s} {"":{width}s}  {c.detail["why"]}')
        out.append(f'overall: {self.overall}')
        return out

    def to_json(self) -> dict[str, Any]:
        """The JSON calib-check writes (``--json``)."""
        return {'dataset': self.dataset, 'overall': self.overall,
                'checks': [asdict(c) for c in self.checks],
                'tolerances': asdict(self.tolerances),
                'corrected_rig': rig_to_dict(self.corrected_rig) if self.corrected_rig else None}
