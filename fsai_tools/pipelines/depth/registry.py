"""The depth tiers, registered: one :class:`TierSpec` per tier, in Table 1's order.

Everything that lists tiers (``eval-depth``, ``eval-slam --cones``, ``demo``, ``compare``,
the reports) reads :data:`REGISTRY`. Adding a tier is one module in this package (a class
with ``name`` and ``estimate(frame) -> list[Estimate]``) and one entry here.

Factories import their module when called, so reading the registry (``fsai --help``)
costs no OpenCV or Open3D import.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fsai_tools.pipelines.depth.errors import DepthError

if TYPE_CHECKING:
    import pandas as pd

    from fsai_tools.pipelines.depth.base import Tier
    from fsai_tools.pipelines.depth.curve import Curve


@dataclass(frozen=True)
class TierInputs:
    """What a factory may need besides the parts of a fusion."""

    curve: Curve | None = None
    recorded: pd.DataFrame | None = None


Factory = Callable[[TierInputs, Sequence['Tier']], 'Tier']


@dataclass(frozen=True)
class TierSpec:
    """One depth tier: its name, its row in the paper's Table 1 and how to build it."""

    name: str
    pipeline: str                     # Table 1's three name columns
    method: str
    variant: str
    factory: Factory                  # (inputs, parts) -> tier; parts are ``combines`` built
    needs_curve: bool = False         # the monocular curve (fit-curve) is required
    combines: tuple[str, ...] = ()    # a fusion's parts, in the order the factory takes them
    uses_lidar: bool = False          # a LiDAR tier (the "LiDAR leads in range" check)
    sensors: tuple[str, ...] = ()     # what it reads itself beyond the left camera: right, lidar
    needs_recorded: bool = False      # reads the car's recorded cones
    default: bool = True              # in eval-depth's default set

    @property
    def paper_names(self) -> tuple[str, str, str]:
        """(pipeline, method, variant) as Table 1 writes them."""
        return self.pipeline, self.method, self.variant


def _lidar(mode: str) -> Factory:
    def make(inputs: TierInputs, parts: Sequence[Tier]) -> Tier:
        from fsai_tools.pipelines.depth.lidar import LidarTier
        return LidarTier(mode)
    return make


def _mono_bbox(inputs: TierInputs, parts: Sequence[Tier]) -> Tier:
    from fsai_tools.pipelines.depth.mono_bbox import MonoBBoxTier
    assert inputs.curve is not None
    return MonoBBoxTier(inputs.curve)


def _mono_pnp(inputs: TierInputs, parts: Sequence[Tier]) -> Tier:
    from fsai_tools.pipelines.depth.mono_pnp import PnPTier
    return PnPTier()


def _stereo(variant: str, top: int) -> Factory:
    def make(inputs: TierInputs, parts: Sequence[Tier]) -> Tier:
        from fsai_tools.pipelines.depth.stereo import StereoTier
        return StereoTier(variant, top)
    return make


def _mono_stereo(inputs: TierInputs, parts: Sequence[Tier]) -> Tier:
    from fsai_tools.pipelines.depth.mono_stereo import MonoStereoTier
    return MonoStereoTier(*parts)


def _three_tier(inputs: TierInputs, parts: Sequence[Tier]) -> Tier:
    from fsai_tools.pipelines.depth.three_tier import ThreeTier
    return ThreeTier(*parts)


def _recorded(inputs: TierInputs, parts: Sequence[Tier]) -> Tier:
    from fsai_tools.pipelines.depth.recorded import RecordedTier
    return RecordedTier(inputs.recorded)


_LIDAR_CAMERA = ('LiDAR - Camera Fusion', 'Using LiDAR depth and YOLOv5 class')
_FULL, _SLENDER = 'Full bounding box SIFT', 'Slender bounding box SIFT'

REGISTRY: dict[str, TierSpec] = {s.name: s for s in (
    TierSpec('lidar', *_LIDAR_CAMERA, 'Mean depth of points in box', _lidar('mean'),
             uses_lidar=True, sensors=('lidar',)),
    TierSpec('lidar-centroid', *_LIDAR_CAMERA, 'Cluster centre, radius-corrected',
             _lidar('centroid'), uses_lidar=True, sensors=('lidar',)),
    TierSpec('mono-bbox', 'Mono-vision', 'Depth using BB height', 'z = a*h^b', _mono_bbox,
             needs_curve=True),
    TierSpec('mono-pnp', 'Mono-vision', 'Perspective n Point', '7 keypoints', _mono_pnp),
    TierSpec('stereo-full-top1', 'Stereo-vision', _FULL, 'Top 1 keypoint', _stereo('full', 1),
             sensors=('right',)),
    TierSpec('stereo-full-top2', 'Stereo-vision', _FULL, 'Top 2 keypoints', _stereo('full', 2),
             sensors=('right',)),
    TierSpec('stereo-slender-top1', 'Stereo-vision', _SLENDER, 'Top 1 keypoint',
             _stereo('slender', 1), sensors=('right',)),
    TierSpec('stereo-slender-top2', 'Stereo-vision', _SLENDER, 'Top 2 keypoints',
             _stereo('slender', 2), sensors=('right',)),
    TierSpec('mono-stereo', 'Mono - Stereo Fusion',
             'Depth using BB height and Stereo pipeline for bad cones',
             'z = a*h^b + slender top 1', _mono_stereo, needs_curve=True,
             combines=('mono-bbox', 'stereo-slender-top1')),
    TierSpec('3-tier', '3-tier fusion', 'LiDAR, else BB height for good cones, else stereo',
             'LiDAR + mono + slender top 1', _three_tier, needs_curve=True,
             combines=('lidar', 'mono-bbox', 'stereo-slender-top1'), uses_lidar=True),
    TierSpec('recorded', 'Recorded', "The car's own published cones", 'as recorded', _recorded,
             needs_recorded=True, default=False),
)}

TIER_NAMES: tuple[str, ...] = tuple(REGISTRY)
DEFAULT_TIERS: tuple[str, ...] = tuple(n for n, s in REGISTRY.items() if s.default)
FUSIONS: dict[str, tuple[str, ...]] = {n: s.combines for n, s in REGISTRY.items() if s.combines}


def spec(name: str) -> TierSpec:
    """The registered tier of that name (DepthError naming the known ones otherwise)."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise DepthError(f'unknown tier {name!r}; tiers: {", ".join(TIER_NAMES)}') from None


def needs_curve(names: Iterable[str]) -> bool:
    """Whether any of the tiers needs the monocular curve."""
    return any(spec(n).needs_curve for n in names)


def build_tiers(names: Iterable[str], curve: Curve | None = None,
                recorded: pd.DataFrame | None = None) -> list[Tier]:
    """Tier objects for the names, in that order; a fusion shares its parts' objects."""
    names = list(names)
    for n in names:
        spec(n)
    inputs = TierInputs(curve, recorded)
    made: dict[str, Tier] = {}

    def build(name: str) -> Tier:
        if name not in made:
            s = spec(name)
            if s.needs_curve and curve is None:
                raise DepthError(f'tier {name} needs a depth curve (give --curve or let '
                                 'eval-depth fit one)')
            made[name] = s.factory(inputs, [build(p) for p in s.combines])
        return made[name]

    return [build(n) for n in names]

