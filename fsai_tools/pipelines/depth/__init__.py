"""Depth tiers: each returns, per box, the cone's ground position in base_link."""

from __future__ import annotations

TIERS = ('lidar', 'lidar-centroid', 'mono-bbox', 'mono-pnp', 'stereo-full-top1',
         'stereo-full-top2', 'stereo-slender-top1', 'stereo-slender-top2', 'mono-stereo', '3-tier',
         'recorded')

# Table 1 wording per tier: (pipeline, method, variant)
PAPER_NAMES = {
    'lidar': ('LiDAR - Camera Fusion', 'Using LiDAR depth and YOLOv5 class', 'Mean depth of points in box'),
    'lidar-centroid': ('LiDAR - Camera Fusion', 'Using LiDAR depth and YOLOv5 class', 'Cluster centre, radius-corrected'),
    'mono-bbox': ('Mono-vision', 'Depth using BB height', 'z = a*h^b'),
    'mono-pnp': ('Mono-vision', 'Perspective n Point', '7 keypoints'),
    'stereo-full-top1': ('Stereo-vision', 'Full bounding box SIFT', 'Top 1 keypoint'),
    'stereo-full-top2': ('Stereo-vision', 'Full bounding box SIFT', 'Top 2 keypoints'),
    'stereo-slender-top1': ('Stereo-vision', 'Slender bounding box SIFT', 'Top 1 keypoint'),
    'stereo-slender-top2': ('Stereo-vision', 'Slender bounding box SIFT', 'Top 2 keypoints'),
    'mono-stereo': ('Mono - Stereo Fusion', 'Depth using BB height and Stereo pipeline for bad cones', 'z = a*h^b + slender top 1'),
    '3-tier': ('3-tier fusion', 'LiDAR, else BB height for good cones, else stereo', 'LiDAR + mono + slender top 1'),
    'recorded': ('Recorded', "The car's own published cones", 'as recorded'),
}


def build_tiers(names, curve=None, recorded=None) -> list:
    """Tier objects for the names; mono tiers need a curve."""
    from fsai_tools.pipelines.depth.base import DepthError
    from fsai_tools.pipelines.depth.fusion import MonoStereoTier, ThreeTier
    from fsai_tools.pipelines.depth.lidar import LidarTier
    from fsai_tools.pipelines.depth.mono_bbox import MonoBBoxTier
    from fsai_tools.pipelines.depth.pnp import PnPTier
    from fsai_tools.pipelines.depth.recorded import RecordedTier
    from fsai_tools.pipelines.depth.stereo import StereoTier

    unknown = [n for n in names if n not in TIERS]
    if unknown:
        raise DepthError(f'unknown tier {unknown[0]!r}; tiers: {", ".join(TIERS)}')
    lidar = LidarTier('mean')
    mono = MonoBBoxTier(curve) if curve is not None else None
    slender1 = StereoTier('slender', 1)
    made = {'lidar': lidar, 'lidar-centroid': LidarTier('centroid'), 'mono-pnp': PnPTier(),
            'stereo-full-top1': StereoTier('full', 1), 'stereo-full-top2': StereoTier('full', 2),
            'stereo-slender-top1': slender1, 'stereo-slender-top2': StereoTier('slender', 2),
            'recorded': RecordedTier(recorded)}
    if mono is not None:
        made.update({'mono-bbox': mono, 'mono-stereo': MonoStereoTier(mono, slender1),
                     '3-tier': ThreeTier(lidar, mono, slender1)})
    out = []
    for n in names:
        if n not in made:
            raise DepthError(f'tier {n} needs a depth curve (give --curve or let eval-depth fit one)')
        out.append(made[n])
    return out
