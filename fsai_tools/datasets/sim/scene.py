"""The simulated scene: every cone as a posed instance of the one cone model.

Cones are placed from the track; a seeded share is knocked over (lying on its side) or
displaced. Each cone has a mesh (for the camera) and exact ray intersection (for the
LiDAR) of the same shape: base plate box, truncated conical body, small cap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fsai_tools.cones import BODY_BGR, STRIPE_BGR, ConeModel, model_for
from fsai_tools.datasets.sim.track import Track
from fsai_tools.geometry import invert_T, make_T, rpy_to_matrix

PLATE_BGR = (38, 38, 38)
SEGMENTS = 24


@dataclass
class SceneCone:
    """One cone in the map frame."""

    cone_id: int
    cls: str
    T_map_cone: np.ndarray
    knocked_over: bool
    displaced: bool

    @property
    def model(self) -> ConeModel:
        """Its geometry."""
        return model_for(self.cls)

    @property
    def position(self) -> np.ndarray:
        """Ground point under the body axis (upright) or under the centroid (knocked over)."""
        if not self.knocked_over:
            return self.T_map_cone[:2, 3].copy()
        centroid = self.T_map_cone[:3, :3] @ np.array([0, 0, self.model.height * 0.3]) + \
            self.T_map_cone[:3, 3]
        return centroid[:2]


@dataclass
class SceneConfig:
    """Seeded scene events."""

    knocked_share: float = 0.05
    displaced_share: float = 0.05
    displacement_m: tuple[float, float] = (0.2, 0.5)


@lru_cache(maxsize=16)
def _levels(model: ConeModel) -> tuple[np.ndarray, np.ndarray, list[bool]]:
    """Heights and radii of the body rings, and whether each band is a stripe (computed once
    a model, read-only: every LiDAR ray test reads them)."""
    z = [model.plate_thickness]
    for lo, hi in model.stripes:
        z += [lo, hi]
    z += [model.body_top_z, model.height]
    z = np.array(z)
    r = model.body_radius(z - 1e-9)
    r[0] = model.body_base_radius
    r[-1] = 0.0
    stripe = []
    for i in range(len(z) - 1):
        mid = (z[i] + z[i + 1]) / 2
        stripe.append(any(lo <= mid <= hi for lo, hi in model.stripes))
    z.flags.writeable = r.flags.writeable = False      # shared by every caller
    return z, r, stripe


@lru_cache(maxsize=8)
def cone_mesh(cls: str) -> tuple[np.ndarray, list[tuple[tuple[int, ...], tuple[int, int, int],
                                                        np.ndarray]]]:
    """Vertices (V, 3) in the cone frame and faces (vertex ids, BGR, outward normal)."""
    m = model_for(cls)
    z, r, stripe = _levels(m)
    ang = np.linspace(0, 2 * math.pi, SEGMENTS, endpoint=False)
    verts = []
    ring_ids = []
    for zi, ri in zip(z, r):
        ids = []
        for a in ang:
            ids.append(len(verts))
            verts.append((ri * math.cos(a), ri * math.sin(a), zi))
        ring_ids.append(ids)
    faces = []
    body, band = BODY_BGR[cls], STRIPE_BGR[cls]
    for i in range(len(z) - 1):
        colour = band if stripe[i] else body
        slope = (r[i] - r[i + 1]) / max(z[i + 1] - z[i], 1e-9)
        for k in range(SEGMENTS):
            k2 = (k + 1) % SEGMENTS
            a = (ang[k] + ang[k2] + (2 * math.pi if k2 == 0 else 0)) / 2
            n = np.array([math.cos(a), math.sin(a), slope])
            n /= np.linalg.norm(n)
            ids = (ring_ids[i][k], ring_ids[i][k2], ring_ids[i + 1][k2], ring_ids[i + 1][k])
            faces.append((ids, colour, n))
    # base plate: a box
    hw, t = m.base_width / 2, m.plate_thickness
    base = len(verts)
    for zz in (0.0, t):
        for x, y in ((-hw, -hw), (hw, -hw), (hw, hw), (-hw, hw)):
            verts.append((x, y, zz))
    top = (base + 4, base + 5, base + 6, base + 7)
    faces.append((top, PLATE_BGR, np.array([0.0, 0.0, 1.0])))
    faces.append(((base + 3, base + 2, base + 1, base), PLATE_BGR, np.array([0.0, 0.0, -1.0])))
    for k, n in enumerate(([0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0])):
        k2 = (k + 1) % 4
        faces.append(((base + k, base + k2, base + 4 + k2, base + 4 + k), PLATE_BGR,
                      np.array(n, float)))
    return np.array(verts), faces


def ray_hits(model: ConeModel, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance along unit rays (cone frame, (N, 3) origins and directions) to the cone, inf
    if none."""
    n = len(o)
    best = np.full(n, np.inf)
    z, r, _ = _levels(model)
    # body: piecewise frustums between successive levels
    for i in range(len(z) - 1):
        z0, z1, r0, r1 = z[i], z[i + 1], r[i], r[i + 1]
        s = (r1 - r0) / (z1 - z0)
        # (ox + t dx)^2 + (oy + t dy)^2 = (r0 + s (oz + t dz - z0))^2
        k0 = r0 + s * (o[:, 2] - z0)
        ks = s * d[:, 2]
        a = d[:, 0] ** 2 + d[:, 1] ** 2 - ks ** 2
        b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1] - k0 * ks)
        c = o[:, 0] ** 2 + o[:, 1] ** 2 - k0 ** 2
        disc = b * b - 4 * a * c
        ok = (disc >= 0) & (np.abs(a) > 1e-12)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        for sign in (-1.0, 1.0):
            t = np.where(ok, (-b + sign * sq) / np.where(ok, 2 * a, 1.0), np.inf)
            with np.errstate(invalid='ignore'):     # inf * 0 on a level ray: NaN, no hit
                zz = o[:, 2] + t * d[:, 2]
                valid = ok & (t > 1e-6) & (zz >= z0) & (zz <= z1) & (k0 + ks * t >= 0)
            best = np.where(valid & (t < best), t, best)
    # plate: slab test against the box
    hw, th = model.base_width / 2, model.plate_thickness
    lo = np.array([-hw, -hw, 0.0])
    hi = np.array([hw, hw, th])
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmax > 1e-6)
    t = np.where(tmin > 1e-6, tmin, tmax)
    best = np.where(hit & (t < best), t, best)
    return best


def _knocked_pose(cls: str, x: float, y: float, heading: float) -> np.ndarray:
    """A cone lying on its side, tip towards ``heading``, resting on its plate edge and tip."""
    m = model_for(cls)
    tilt = math.pi / 2 - math.atan2(m.base_width / 2, m.height)
    rot = rpy_to_matrix(0, 0, heading) @ rpy_to_matrix(0.0, tilt, 0.0)
    verts, _ = cone_mesh(cls)
    lift = -float((verts @ rot.T)[:, 2].min())
    return make_T(rot, [x, y, lift])


def build_scene(track: Track, seed: int, cfg: SceneConfig | None = None) -> list[SceneCone]:
    """Scene cones from a track, with seeded knocked-over and displaced cones."""
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng(seed + 7919)
    out = []
    for row in track.cones.itertuples():
        x, y = float(row.x), float(row.y)
        u = rng.random(4)
        knocked = bool(u[0] < cfg.knocked_share) and row.cls != 'large_orange'
        displaced = bool(u[1] < cfg.displaced_share) and not knocked
        yaw = float(u[2] * 2 * math.pi)
        if displaced:
            dist = cfg.displacement_m[0] + u[3] * (cfg.displacement_m[1] - cfg.displacement_m[0])
            ang = rng.uniform(0, 2 * math.pi)
            x, y = x + dist * math.cos(ang), y + dist * math.sin(ang)
        t = _knocked_pose(row.cls, x, y, yaw) if knocked else make_T(rpy_to_matrix(0, 0, yaw),
                                                                    [x, y, 0.0])
        out.append(SceneCone(int(row.cone_id), row.cls, t, knocked, displaced))
    return out


def cone_frames(cones: list[SceneCone]) -> np.ndarray:
    """(N, 4, 4) T_cone_map of every cone, for ray tests."""
    return np.stack([invert_T(c.T_map_cone) for c in cones]) if cones else np.zeros((0, 4, 4))
