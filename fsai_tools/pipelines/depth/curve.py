"""The monocular depth curve z = a * h^b (z optical-axis depth in m, h box height in px).

Fitted in log space with a robust loss; points more than 3 robust sigmas off are rejected
and reported. Large orange cones get their own curve. The curve records the camera it
was fitted for and is refused for another.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from fsai_tools.cones import LARGE_SIZE, SMALL_SIZE
from fsai_tools.geometry import BoolArray, FloatArray
from fsai_tools.pipelines.depth.errors import DepthError
from fsai_tools.rig import Camera

MIN_POINTS = 10


@dataclass
class CurveFit:
    """One fitted curve."""

    a: float
    b: float
    n: int
    n_rejected: int
    residual_std_log: float
    residual_mad_log: float

    def depth(self, h: FloatArray) -> FloatArray:
        """z for box heights h."""
        h = np.asarray(h, float)
        with np.errstate(divide='ignore', invalid='ignore'):
            z: FloatArray = np.where(h > 0, self.a * np.power(h, self.b), np.nan)
        return z


@dataclass
class Curve:
    """Curves per cone class group, with the camera they belong to."""

    small: CurveFit
    large: CurveFit | None
    camera: dict[str, float]
    per_class: dict[str, CurveFit] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def for_class(self, cls: str) -> CurveFit:
        """The curve used for a class: its own when fitted, else large or small."""
        if cls in self.per_class:
            return self.per_class[cls]
        if cls == 'large_orange':
            if self.large is not None:
                return self.large
            # same law, scaled by the cone's height: z = a h^b with h proportional to size
            s = self.small
            scale = (LARGE_SIZE[1] / SMALL_SIZE[1]) ** (-s.b)
            return CurveFit(s.a * scale, s.b, 0, 0, s.residual_std_log, s.residual_mad_log)
        return self.small

    def depth(self, h: float, cls: str) -> float:
        """z of one box."""
        return float(self.for_class(cls).depth(np.array([h]))[0])

    def check_camera(self, cam: Camera, source: str) -> None:
        """Refuse a curve fitted for another camera or image size."""
        c = self.camera
        if (int(c['width']), int(c['height'])) != (cam.width, cam.height) or abs(
                c['fx'] - cam.fx) > 0.01 * cam.fx:
            msg = (f'{source}: curve fitted for a {int(c["width"])}x{int(c["height"])} camera with '
                   f'fx {c["fx"]:.1f}, this dataset has {cam.width}x{cam.height} with fx '
                   f'{cam.fx:.1f}; fit it again with fsai fit-curve')
            raise DepthError(msg)

    def to_json(self) -> dict[str, Any]:
        """JSON mapping (with a normalized-height form, h / image height, as the paper writes)."""
        def one(f: CurveFit) -> dict[str, Any]:
            d = asdict(f)
            d['a_normalized_height'] = f.a * self.camera['height'] ** f.b
            d['formula'] = f'z = {f.a:.4g} * h^{f.b:.4g}'
            return d
        return {'schema': 'fsai-curve/1', 'camera': self.camera, 'small': one(self.small),
                'large': one(self.large) if self.large else None,
                'per_class': {k: one(v) for k, v in self.per_class.items()}, 'info': self.info}

    def save(self, path: Path) -> None:
        """Write as JSON."""
        Path(path).write_text(json.dumps(self.to_json(), indent=2))


def _fit(h: FloatArray, z: FloatArray) -> tuple[CurveFit, BoolArray]:
    lh, lz = np.log(h), np.log(z)

    def res(p: FloatArray, keep: BoolArray) -> FloatArray:
        r: FloatArray = (p[0] + p[1] * lh[keep]) - lz[keep]
        return r

    keep = np.ones(len(h), bool)
    p0 = np.polyfit(lh, lz, 1)[::-1]
    sol = least_squares(res, p0, args=(keep,), loss='soft_l1', f_scale=0.05)
    r = (sol.x[0] + sol.x[1] * lh) - lz
    mad = 1.4826 * np.median(np.abs(r - np.median(r)))
    keep = np.abs(r) <= max(3 * mad, 0.02)
    if keep.sum() >= MIN_POINTS // 2:
        sol = least_squares(res, sol.x, args=(keep,), loss='soft_l1', f_scale=0.05)
    r = (sol.x[0] + sol.x[1] * lh) - lz
    fit = CurveFit(float(np.exp(sol.x[0])), float(sol.x[1]), int(keep.sum()), int((~keep).sum()),
                   float(np.std(r[keep])), float(1.4826 * np.median(np.abs(r[keep]))))
    return fit, keep


def fit_curve(h: FloatArray, z: FloatArray, cls: npt.NDArray[Any], camera: Camera,
              by_class: bool = False, min_points: int = MIN_POINTS
              ) -> tuple[Curve, dict[str, BoolArray]]:
    """Fit the curves; returns the curve and the inlier mask per point (for reports)."""
    h, z, cls = np.asarray(h, float), np.asarray(z, float), np.asarray(cls)
    bad = ~(np.isfinite(h) & np.isfinite(z))
    if np.any(h[~bad] <= 0) or np.any(z[~bad] <= 0):
        msg = 'cannot fit the curve: non-positive box heights or depths in the data'
        raise DepthError(msg)
    ok = ~bad
    small = ok & (cls != 'large_orange')
    if small.sum() < min_points:
        msg = (f'cannot fit the curve: {int(small.sum())} usable upright, fully visible cones, '
               f'need at least {min_points}; record more cones at several distances')
        raise DepthError(msg)
    inlier = np.zeros(len(h), bool)
    f_small, keep = _fit(h[small], z[small])
    inlier[np.nonzero(small)[0][keep]] = True
    large_sel = ok & (cls == 'large_orange')
    f_large = None
    if large_sel.sum() >= min_points:
        f_large, keep = _fit(h[large_sel], z[large_sel])
        inlier[np.nonzero(large_sel)[0][keep]] = True
    per: dict[str, CurveFit] = {}
    if by_class:
        for c in sorted(set(cls[ok])):
            sel = ok & (cls == c)
            if sel.sum() >= min_points:
                per[str(c)] = _fit(h[sel], z[sel])[0]
    cam = {'width': camera.width, 'height': camera.height, 'fx': camera.fx,
           'fy': float(camera.K[1, 1])}
    return Curve(f_small, f_large, cam, per), {'inlier': inlier}


def load_curve(path: Path) -> Curve:
    """Read a curve JSON written by fit-curve."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        def one(d: dict[str, Any]) -> CurveFit:
            return CurveFit(float(d['a']), float(d['b']), int(d.get('n', 0)),
                            int(d.get('n_rejected', 0)), float(d.get('residual_std_log', 0)),
                            float(d.get('residual_mad_log', 0)))
        large = data.get('large')
        curve = Curve(one(data['small']), None if large is None else one(large), data['camera'],
                      {k: one(v) for k, v in (data.get('per_class') or {}).items()},
                      data.get('info', {}))
        cam = curve.camera
        if not isinstance(cam, dict) or not all(
                isinstance(cam.get(k), (int, float)) and math.isfinite(cam[k]) and cam[k] > 0
                for k in ('width', 'height', 'fx')):
            raise ValueError('camera needs positive width, height and fx')
        fits = [curve.small, curve.large, *curve.per_class.values()]
        if curve.small is None or not all(f is None or (math.isfinite(f.a) and f.a > 0
                                                        and math.isfinite(f.b)) for f in fits):
            raise ValueError('a and b must be finite numbers, a above 0')
    except FileNotFoundError:
        raise DepthError(f'{path}: curve file not found') from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise DepthError(f'{path}: not a curve file written by fsai fit-curve ({err})') from None
    return curve
