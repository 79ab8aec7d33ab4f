"""Cone classes and the one FS cone geometry model.

The model (used by the simulator, PnP, the LiDAR tier and the keypoints): a square
base plate (228 x 228 mm, 29 mm thick) under a truncated conical body whose radius is
78.5 mm at the plate and about 15 mm at 307 mm, closed by a small cap to the full
height of 325 mm. Its silhouette passes close to the measured keypoint model used by
FS teams (reference/perception.md section 4). The large orange cone is the same
shape scaled to 285 x 285 x 505 mm. Coordinates: cone frame with origin on the
ground under the body axis, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CLASSES: tuple[str, ...] = ('blue', 'yellow', 'orange', 'large_orange', 'unknown')
CLASS_ID = {name: i for i, name in enumerate(CLASSES)}

FSOCO_NAMES = {'blue': 'blue_cone', 'yellow': 'yellow_cone', 'orange': 'orange_cone',
               'large_orange': 'large_orange_cone', 'unknown': 'unknown_cone'}
EUFS_ARRAYS = {'blue': 'blue_cones', 'yellow': 'yellow_cones', 'orange': 'orange_cones',
               'large_orange': 'big_orange_cones', 'unknown': 'unknown_color_cones'}
EUFS_TAGS = {'blue': 'blue', 'yellow': 'yellow', 'orange': 'orange',
             'large_orange': 'big_orange', 'unknown': 'unknown'}
FSDS_IDS = {'blue': 0, 'yellow': 1, 'large_orange': 2, 'orange': 3, 'unknown': 4}

_ALIASES = {
    **{v: k for k, v in FSOCO_NAMES.items()},
    **{v: k for k, v in EUFS_TAGS.items()},
    **{v: k for k, v in EUFS_ARRAYS.items()},
    'big_orange_cone': 'large_orange', 'orange_big': 'large_orange', 'orange_small': 'orange',
    'unknown_color': 'unknown', 'seg_blue_cone': 'blue', 'seg_yellow_cone': 'yellow',
    'seg_orange_cone': 'orange', 'seg_large_orange_cone': 'large_orange',
    'seg_unknown_cone': 'unknown', 'large_orange': 'large_orange', 'other': 'unknown',
}

KEYPOINT_NAMES: tuple[str, ...] = ('top', 'mid_L_top', 'mid_R_top', 'mid_L_bot', 'mid_R_bot',
                                   'bot_L', 'bot_R')

SMALL_SIZE = (0.228, 0.325)   # base plate width, total height (m)
LARGE_SIZE = (0.285, 0.505)
PLATE_THICKNESS = 0.029
BODY_BASE_RADIUS = 0.0785
BODY_TOP_Z = 0.307
BODY_TOP_RADIUS = 0.015
STRIPE_LOW_Z = 0.13           # white/black band between these heights (small cone)
STRIPE_HIGH_Z = 0.215


def normalize_class(name: str) -> str:
    """Map a class name from FSOCO, EUFS, FSDS or the toolkit onto the toolkit's names."""
    key = str(name).strip().lower()
    if key in CLASS_ID:
        return key
    if key in _ALIASES:
        return _ALIASES[key]
    msg = f'unknown cone class {name!r}; expected one of {", ".join(CLASSES)} (or FSOCO/EUFS names)'
    raise ValueError(msg)


def class_from_fsds(code: int) -> str:
    """Toolkit class of an FSDS ``fs_msgs/Cone`` colour code."""
    inv = {v: k for k, v in FSDS_IDS.items()}
    return inv.get(int(code), 'unknown')


@dataclass(frozen=True)
class ConeModel:
    """Geometry of one cone size, in metres, cone frame z up."""

    base_width: float
    height: float
    plate_thickness: float
    body_base_radius: float
    body_top_z: float
    body_top_radius: float
    stripes: tuple[tuple[float, float], ...]

    def body_radius(self, z: np.ndarray | float) -> np.ndarray:
        """Radius of the body at height z (0 outside the body)."""
        z = np.asarray(z, dtype=float)
        frac = (z - self.plate_thickness) / (self.body_top_z - self.plate_thickness)
        r_body = self.body_base_radius + frac * (self.body_top_radius - self.body_base_radius)
        cap = self.body_top_radius * (self.height - z) / (self.height - self.body_top_z)
        r = np.where(z <= self.body_top_z, r_body, cap)
        return np.where((z >= self.plate_thickness) & (z <= self.height), r, 0.0)

    def keypoints_3d(self) -> np.ndarray:
        """The 7 RekTNet keypoints (7, 3) in RekTNet order, in a cone frame facing the viewer.

        The viewer looks along +x; y is left in the image (``L`` keypoints have y > 0),
        z up. All points lie in the plane x = 0 through the body axis, on the silhouette.
        """
        s = self.height / SMALL_SIZE[1]
        z_mt, z_mb, z_b = STRIPE_HIGH_Z * s, STRIPE_LOW_Z * s, self.plate_thickness
        r_mt, r_mb, r_b = (float(self.body_radius(z)) for z in (z_mt, z_mb, z_b + 1e-9))
        return np.array([
            [0.0, 0.0, self.body_top_z],
            [0.0, r_mt, z_mt], [0.0, -r_mt, z_mt],
            [0.0, r_mb, z_mb], [0.0, -r_mb, z_mb],
            [0.0, r_b, z_b], [0.0, -r_b, z_b],
        ])

    def keypoints_image_model(self) -> np.ndarray:
        """Keypoints as OpenCV object points (x right, y down, z toward the camera = 0), (7, 3)."""
        k = self.keypoints_3d()
        return np.stack([-k[:, 1], -k[:, 2], np.zeros(7)], axis=1)


def _model(base: float, height: float, stripes: tuple[tuple[float, float], ...]) -> ConeModel:
    sx, sz = base / SMALL_SIZE[0], height / SMALL_SIZE[1]
    return ConeModel(base, height, PLATE_THICKNESS * sz, BODY_BASE_RADIUS * sx, BODY_TOP_Z * sz,
                     BODY_TOP_RADIUS * sx, stripes)


SMALL = _model(*SMALL_SIZE, stripes=((STRIPE_LOW_Z, STRIPE_HIGH_Z),))
LARGE = _model(*LARGE_SIZE, stripes=((0.16 * 505 / 325, 0.20 * 505 / 325),
                                     (0.235 * 505 / 325, 0.275 * 505 / 325)))

# Body and stripe colours (BGR, as OpenCV draws) for the simulator and overlays.
BODY_BGR = {'blue': (170, 90, 20), 'yellow': (30, 210, 240), 'orange': (20, 120, 250),
            'large_orange': (20, 120, 250), 'unknown': (128, 128, 128)}
STRIPE_BGR = {'blue': (245, 245, 245), 'yellow': (25, 25, 25), 'orange': (245, 245, 245),
              'large_orange': (245, 245, 245), 'unknown': (200, 200, 200)}


def model_for(cls: str) -> ConeModel:
    """The geometry model of a class: large for large_orange, small otherwise."""
    return LARGE if cls == 'large_orange' else SMALL
