"""Stereo camera rendering: textured ground, sky, and every cone as a shaded mesh.

Cones are drawn far to near so nearer cones occlude farther ones; an id buffer drawn
with the same polygons gives each cone's own pixels, from which its box, visible
fraction and truncation are labelled. Texture for stereo matching comes from the
stripes, the base plate, the shading and the ground, never from noise on the cones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from fsai_tools.datasets.sim.scene import SceneCone, cone_mesh
from fsai_tools.geometry import invert_T, project
from fsai_tools.rig import Camera

TEX_SIZE = 1024
TEX_RES = 0.01          # metres per ground texel
SUN = np.array([0.35, 0.25, 0.90]) / np.linalg.norm([0.35, 0.25, 0.90])
SKY_TOP = np.array([205.0, 160.0, 120.0])      # BGR
SKY_HORIZON = np.array([230.0, 215.0, 200.0])
MIN_LABEL_PIXELS = 30
MAX_CONE_RANGE = 60.0


def ground_texture(seed: int) -> np.ndarray:
    """A seeded asphalt-like tile (TEX_SIZE square, BGR), seamless under wrapping."""
    rng = np.random.default_rng(seed + 104729)
    acc = np.zeros((TEX_SIZE, TEX_SIZE), np.float32)
    for scale, amp in ((64, 18.0), (16, 12.0), (4, 10.0), (1, 9.0)):
        n = TEX_SIZE // scale
        noise = rng.normal(0, 1, (n, n)).astype(np.float32)
        up = cv2.resize(np.tile(noise, (3, 3)), (3 * TEX_SIZE, 3 * TEX_SIZE),
                        interpolation=cv2.INTER_CUBIC)[TEX_SIZE:2 * TEX_SIZE, TEX_SIZE:2 * TEX_SIZE]
        acc += amp * up
    grey = np.clip(105 + acc, 30, 200)
    tex = np.stack([grey * 1.0, grey * 0.98, grey * 0.95], axis=2)
    return tex.astype(np.uint8)


@dataclass
class ConeView:
    """What one camera saw of one cone."""

    index: int
    box: np.ndarray            # x1 y1 x2 y2 of its visible pixels
    visible_fraction: float
    truncated: bool
    keypoints: np.ndarray      # (7, 2), NaN for knocked-over cones
    pixels: int


class Renderer:
    """Renders the scene for any camera and vehicle pose."""

    def __init__(self, cones: list[SceneCone], seed: int) -> None:
        self.cones = cones
        self.tex = ground_texture(seed)
        self._sky_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self.centres = np.array([c.T_map_cone[:3, 3] for c in cones]) if cones else np.zeros((0, 3))
        self.world = []
        self.face_centres: list[np.ndarray] = []
        for c in cones:
            verts, faces = cone_mesh(c.cls)
            r, t = c.T_map_cone[:3, :3], c.T_map_cone[:3, 3]
            normals = np.array([f[2] for f in faces]) @ r.T
            shade = 0.5 + 0.5 * np.clip(normals @ SUN, 0, 1)
            colours = np.array([f[1] for f in faces], float) * shade[:, None]
            idx = [np.array(f[0]) for f in faces]
            world = verts @ r.T + t
            self.world.append((world, idx, normals, colours))
            # the faces' centres do not move: computed once here, not on every render
            self.face_centres.append(np.array([world[f].mean(axis=0) for f in idx]))

    def _sky(self, cam: Camera, r_map_cam: np.ndarray, height: float
             ) -> tuple[np.ndarray, np.ndarray]:
        """Sky-and-haze image and per-pixel ground weight; constant while the car stays level."""
        key = (cam.width, cam.height, *np.round(cam.K.ravel(), 6), *np.round(r_map_cam[2], 9),
               round(height, 6))
        hit = self._sky_cache.get(key)
        if hit is not None:
            return hit
        k = cam.K
        u = (np.arange(cam.width, dtype=np.float32) - k[0, 2]) / k[0, 0]
        v = (np.arange(cam.height, dtype=np.float32) - k[1, 2]) / k[1, 1]
        # the ray's z in the map frame is linear in the pixel coordinates
        dz = r_map_cam[2, 0] * u[None, :] + r_map_cam[2, 1] * v[:, None] + r_map_cam[2, 2]
        dist = np.where(dz < -1e-4, height / np.maximum(-dz, 1e-4), np.inf)
        weight = np.where(dz < -1e-4, np.exp(-dist / 90.0), 0.0).astype(np.float32)
        elev = np.clip(dz, 0, 0.6)[..., None] / 0.6
        sky = (SKY_HORIZON + (SKY_TOP - SKY_HORIZON) * elev).astype(np.uint8)
        hit = (np.ascontiguousarray(sky), weight)
        self._sky_cache[key] = hit
        return hit

    def _background(self, cam: Camera, t_map_cam: np.ndarray) -> np.ndarray:
        t_cam_map = invert_T(t_map_cam)
        r, tr = t_cam_map[:3, :3], t_cam_map[:3, 3]
        cam_pos = t_map_cam[:3, 3]
        period = TEX_SIZE * TEX_RES
        ox = math.floor(cam_pos[0] / period) * period
        oy = math.floor(cam_pos[1] / period) * period
        h_img_world = cam.K @ np.column_stack([r[:, 0], r[:, 1], tr])
        s = np.array([[TEX_RES, 0, ox], [0, TEX_RES, oy], [0, 0, 1.0]])
        ground = cv2.warpPerspective(self.tex, h_img_world @ s, (cam.width, cam.height),
                                     flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        sky, weight = self._sky(cam, t_map_cam[:3, :3], float(cam_pos[2]))
        return cv2.blendLinear(ground, sky, weight, 1.0 - weight)

    def render(self, cam: Camera, t_map_base: np.ndarray, exposure: float = 1.0,
               blur_px: float = 0.0, skip: frozenset[int] = frozenset()
               ) -> tuple[np.ndarray, list[ConeView]]:
        """Image (BGR uint8) and the view of every cone with enough visible pixels.

        ``skip`` leaves cones (by index) out; ``self.last_ids`` holds the id buffer
        (cone index + 1 per pixel, 0 for ground and sky) of the last render.
        """
        t_map_cam = t_map_base @ cam.T_base_cam
        t_cam_map = invert_T(t_map_cam)
        cam_pos = t_map_cam[:3, 3]
        img = self._background(cam, t_map_cam)
        ids = np.zeros((cam.height, cam.width), np.int32)
        if len(self.cones):
            c_cam = self.centres @ t_cam_map[:3, :3].T + t_cam_map[:3, 3]
            dist = np.linalg.norm(self.centres[:, :2] - cam_pos[:2], axis=1)
            near = np.nonzero((c_cam[:, 2] > 0.4) & (dist < MAX_CONE_RANGE))[0]
            order = near[np.argsort(-dist[near])]
        else:
            order = []
        k = cam.K
        drawn: dict[int, tuple[np.ndarray, int]] = {}
        for i in order:
            if int(i) in skip:
                continue
            verts, faces, normals, colours = self.world[i]
            vc = verts @ t_cam_map[:3, :3].T + t_cam_map[:3, 3]
            if vc[:, 2].min() < 0.2:
                continue
            uv, _ = project(k, vc)
            lo, hi = np.floor(uv.min(axis=0)).astype(int) - 1, np.ceil(uv.max(axis=0)).astype(int) + 2
            if hi[0] < 0 or hi[1] < 0 or lo[0] >= cam.width or lo[1] >= cam.height:
                continue
            fixed = np.round((uv - lo) * 16).astype(np.int32)
            mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
            centres = self.face_centres[i]
            facing = np.einsum('ij,ij->i', normals, centres - cam_pos) < 0
            depth = np.linalg.norm(centres - cam_pos, axis=1)
            for f in sorted(np.nonzero(facing)[0], key=lambda j: -depth[j]):
                poly = fixed[faces[f]]
                cv2.fillConvexPoly(mask, poly, 1, cv2.LINE_8, 4)
                off = poly + (lo * 16).astype(np.int32)
                cv2.fillConvexPoly(img, off, colours[f].tolist(), cv2.LINE_8, 4)
                cv2.fillConvexPoly(ids, off, int(i) + 1, cv2.LINE_8, 4)
            drawn[int(i)] = (lo, int(mask.sum()))
        self.last_ids = ids
        views = []
        for i, (lo, full) in drawn.items():
            view = self._view(cam, ids, i, lo, full, t_cam_map, cam_pos)
            if view is not None:
                views.append(view)
        if exposure != 1.0:
            img = cv2.convertScaleAbs(img, alpha=exposure)
        if blur_px > 0.5:
            n = int(round(blur_px)) | 1
            kern = np.zeros((n, n), np.float32)
            kern[n // 2, :] = 1.0 / n
            img = cv2.filter2D(img, -1, kern)
        return img, views

    def geometric_views(self, cam: Camera, t_map_base: np.ndarray) -> list[ConeView]:
        """The views of cones in front of the camera and inside its image, without drawing.

        For ``fsai simulate --no-cameras``: no occlusion test (a cone hidden behind another
        is still labelled); the box is the bounds of the projected mesh clipped to the image,
        ``visible_fraction`` the share of that bound inside the image, ``pixels`` its area.
        """
        t_map_cam = t_map_base @ cam.T_base_cam
        t_cam_map = invert_T(t_map_cam)
        cam_pos = t_map_cam[:3, 3]
        views = []
        for i, cone in enumerate(self.cones):
            if np.linalg.norm(self.centres[i, :2] - cam_pos[:2]) >= MAX_CONE_RANGE:
                continue
            vc = self.world[i][0] @ t_cam_map[:3, :3].T + t_cam_map[:3, 3]
            if vc[:, 2].min() < 0.2:
                continue
            uv = np.stack([cam.K[0, 0] * vc[:, 0] / vc[:, 2] + cam.K[0, 2],
                           cam.K[1, 1] * vc[:, 1] / vc[:, 2] + cam.K[1, 2]], axis=1)
            full = np.array([*uv.min(axis=0), *uv.max(axis=0)])
            box = np.clip(full, 0, [cam.width, cam.height, cam.width, cam.height])
            area = float(np.prod(np.maximum(box[2:] - box[:2], 0)))
            if area < MIN_LABEL_PIXELS:
                continue
            frac = area / max(float(np.prod(full[2:] - full[:2])), 1e-9)
            kp = np.full((7, 2), np.nan)
            if not cone.knocked_over:
                kp = project_keypoints(cone, cam, t_cam_map, cam_pos)
            views.append(ConeView(i, box, min(1.0, frac), bool(frac < 1.0), kp, int(area)))
        return views

    def _view(self, cam: Camera, ids: np.ndarray, i: int, lo: np.ndarray, full: int,
              t_cam_map: np.ndarray, cam_pos: np.ndarray) -> ConeView | None:
        verts = self.world[i][0]
        vc = verts @ t_cam_map[:3, :3].T + t_cam_map[:3, 3]
        uv, _ = project(cam.K, vc)
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        x1 = min(int(np.ceil(uv[:, 0].max())) + 2, cam.width)
        y1 = min(int(np.ceil(uv[:, 1].max())) + 2, cam.height)
        crop = ids[y0:y1, x0:x1] == i + 1
        n = int(crop.sum())
        if n < MIN_LABEL_PIXELS:
            return None
        rows = np.nonzero(crop.any(axis=1))[0]
        cols = np.nonzero(crop.any(axis=0))[0]
        box = np.array([x0 + cols[0], y0 + rows[0], x0 + cols[-1] + 1, y0 + rows[-1] + 1], float)
        truncated = bool(uv[:, 0].min() < 0 or uv[:, 1].min() < 0 or
                         uv[:, 0].max() > cam.width - 1 or uv[:, 1].max() > cam.height - 1)
        cone = self.cones[i]
        kp = np.full((7, 2), np.nan)
        if not cone.knocked_over:
            kp = project_keypoints(cone, cam, t_cam_map, cam_pos)
        return ConeView(i, box, min(1.0, n / max(full, 1)), truncated, kp, n)


def project_keypoints(cone: SceneCone, cam: Camera, t_cam_map: np.ndarray, cam_pos: np.ndarray
                      ) -> np.ndarray:
    """The 7 keypoints of an upright cone on the silhouette this camera sees, (7, 2) pixels."""
    kp = cone.model.keypoints_3d()
    base = cone.T_map_cone[:3, 3]
    v = base[:2] - cam_pos[:2]
    v = v / max(np.linalg.norm(v), 1e-9)
    fwd = np.array([v[0], v[1], 0.0])
    left = np.array([-v[1], v[0], 0.0])
    world = base + kp[:, :1] * fwd + kp[:, 1:2] * left + kp[:, 2:3] * np.array([0, 0, 1.0])
    pc = world @ t_cam_map[:3, :3].T + t_cam_map[:3, 3]
    return project(cam.K, pc)[0]
