"""Camera labels from the reference map: each map cone in view projected through the rig
with the cone model, nearer cones covering farther ones (an id buffer, as the simulator
labels its renders), the detector's box where one matches the projection, and the colour
vote over all frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from fsai_tools.cones import model_for
from fsai_tools.geometry import FloatArray, IntArray, box_iou, invert_T, project, transform_points
from fsai_tools.rig import Camera

MIN_PIXELS = 30          # fewer visible pixels: not labelled (the simulator's threshold)
MATCH_IOU = 0.5          # a detector box matching the projection this well is the label's box
CIRCLE = 16
BEHIND_M = 1.0           # a cone's centre this far behind the near limit cannot be in view
PLATE_MEAN_HALF_WIDTH = 4 / math.pi   # a square's mean width over all yaws / its side
NEAR_M = 0.2             # an outline point nearer the camera plane than this: not labelled


@dataclass
class ProjectedCone:
    """One map cone as the left camera sees it in one frame."""

    index: int              # row in the map
    box: FloatArray         # visible pixels' box (x1, y1, x2, y2)
    full_box: FloatArray    # the whole projected model, unclipped
    visible_fraction: float
    truncated: bool
    range_m: float


def _silhouette_points(cls: str, xy: FloatArray, lying_yaw: float | None = None) -> FloatArray:
    """3D points (base_link) whose convex hull is the cone model's outline: the plate's
    corners at its bottom and top, rings at the body's foot and top; with ``lying_yaw``
    (the long axis in base_link, rad) the cone lies on its side along it."""
    if lying_yaw is not None:
        out: FloatArray = _lying(cls, round(lying_yaw % math.pi, 3)) + [xy[0], xy[1], 0.0]
        return out
    pts: FloatArray = _silhouette(cls) + [xy[0], xy[1], 0.0]
    return pts


@cache
def _lying(cls: str, yaw: float) -> FloatArray:
    """The outline points of a cone lying on its side with its axis along ``yaw`` (rad),
    resting on its plate's rim and its tip (the simulator's knocked-over pose), its
    centroid (0.3 of the height up the axis, where the simulator puts a lying cone's
    position) over the origin (read-only). Its plate is the square itself: a lying cone's
    plate stands on an edge."""
    m = model_for(cls)
    tilt = math.pi / 2 - math.atan2(m.base_width / 2, m.height)
    c, s = math.cos(tilt), math.sin(tilt)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ \
        np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    # the simulator lays a cone down with its square plate's edges level (no roll about
    # its axis): the plate's own corners here, not the upright outline's yaw-mean disc
    h = m.base_width / 2
    sq = np.array([[x, y] for x in (-h, h) for y in (-h, h)])
    plate = np.vstack([np.column_stack([sq, np.full(4, z)]) for z in (0.0, m.plate_thickness)])
    body = _silhouette(cls)[2 * CIRCLE:]
    pts: FloatArray = np.vstack([plate, body]) @ rot.T
    centroid = rot @ np.array([0.0, 0.0, 0.3 * m.height])
    out: FloatArray = np.asarray(pts - [centroid[0], centroid[1], pts[:, 2].min()], float)
    out.flags.writeable = False
    return out


@cache
def _silhouette(cls: str) -> FloatArray:
    """The outline points of a cone class standing at the origin (read-only).

    The square base plate's yaw is unknown (a cone stands however it was put down), so the
    plate is a disc of the square's mean half-width over all yaws, (4 / pi) x half its side:
    a plate at a random yaw reaches that far towards the camera on average, further than an
    axis-aligned one (whose near edge made near boxes' bottoms too high: 2.8 px short at
    0-5 m against the simulator's boxes, whose cones stand at random yaws)."""
    m = model_for(cls)
    r_plate = PLATE_MEAN_HALF_WIDTH * m.base_width / 2
    a = np.linspace(0, 2 * math.pi, CIRCLE, endpoint=False)
    rings = [np.column_stack([r * np.cos(a), r * np.sin(a), np.full(CIRCLE, z)])
             for r, z in ((r_plate, 0.0), (r_plate, m.plate_thickness),
                          (m.body_base_radius, m.plate_thickness),
                          (m.body_top_radius, m.body_top_z))]
    tip = np.array([[0.0, 0.0, m.height]])
    pts: FloatArray = np.vstack([*rings, tip])
    pts.flags.writeable = False
    return pts


def project_cones(cam: Camera, cls: list[str], xy: FloatArray, max_range: float,
                  lying_yaw: FloatArray | None = None) -> list[ProjectedCone]:
    """The cones (vehicle-frame ground points) in view, far to near drawn into an id buffer;
    each one's visible box, visible fraction and truncation. ``lying_yaw`` (per cone, NaN
    standing) gives knocked-over cones' long axes in base_link: they are drawn lying."""
    t_cam_base = invert_T(cam.T_base_cam)
    cam_xy = cam.T_base_cam[:2, 3]
    rng = np.hypot(xy[:, 0] - cam_xy[0], xy[:, 1] - cam_xy[1]) if len(xy) else np.zeros(0)
    ids = np.zeros((cam.height, cam.width), np.int32)
    drawn: dict[int, tuple[FloatArray, IntArray, int]] = {}
    # depth of each cone's foot in the camera: far behind the near limit, none of its
    # outline (under 1 m across) can be in front of it, so it is skipped unprojected
    depth = (xy @ t_cam_base[2, :2] + t_cam_base[2, 3]) if len(xy) else np.zeros(0)
    for i in np.argsort(-rng, kind='stable'):
        if rng[i] > max_range or depth[i] < NEAR_M - BEHIND_M:
            continue
        ly = None if lying_yaw is None or not np.isfinite(lying_yaw[i]) else float(lying_yaw[i])
        pc = transform_points(t_cam_base, _silhouette_points(cls[i], xy[i], ly))
        if pc[:, 2].min() < NEAR_M:
            continue
        uv, _ = project(cam.K, pc)
        full = np.array([*uv.min(axis=0), *uv.max(axis=0)])
        if full[2] < 0 or full[3] < 0 or full[0] >= cam.width or full[1] >= cam.height:
            continue
        lo = np.floor(full[:2]).astype(int) - 1
        hi = np.ceil(full[2:]).astype(int) + 2
        hull = cv2.convexHull(np.round((uv - lo) * 16).astype(np.int32))
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_8, 4)
        n_full = int(mask.sum())          # the whole outline, also outside the image
        c0 = np.maximum(lo, 0)
        c1 = np.minimum(hi, [cam.width, cam.height])
        sub = mask[c0[1] - lo[1]:c1[1] - lo[1], c0[0] - lo[0]:c1[0] - lo[0]] > 0
        ids[c0[1]:c1[1], c0[0]:c1[0]][sub] = int(i) + 1
        drawn[int(i)] = (full, np.array([*c0, *c1]), n_full)
    out = []
    for i, (full, crop, n_full) in drawn.items():
        sel = ids[crop[1]:crop[3], crop[0]:crop[2]] == i + 1
        n = int(sel.sum())
        if n < MIN_PIXELS:
            continue
        rows = np.nonzero(sel.any(axis=1))[0]
        cols = np.nonzero(sel.any(axis=0))[0]
        box = np.array([crop[0] + cols[0], crop[1] + rows[0], crop[0] + cols[-1] + 1,
                        crop[1] + rows[-1] + 1], float)
        trunc = bool(full[0] < 0 or full[1] < 0 or full[2] > cam.width - 1
                     or full[3] > cam.height - 1)
        out.append(ProjectedCone(i, box, full, min(1.0, n / max(n_full, 1)), trunc,
                                 float(rng[i])))
    return out


def match_detections(boxes: FloatArray, dets: FloatArray, min_iou: float = MATCH_IOU
                     ) -> IntArray:
    """Detector box matched to each projected box (one-to-one, IoU >= ``min_iou``); -1 none."""
    out = np.full(len(boxes), -1)
    if not len(boxes) or not len(dets):
        return out
    iou = box_iou(boxes, dets)
    ri, ci = linear_sum_assignment(-iou)
    for r, c in zip(ri, ci):
        if iou[r, c] >= min_iou:
            out[r] = c
    return out


def colour_votes(boxes: FloatArray, dets: FloatArray) -> IntArray:
    """Per projected box, the detection voting for its colour: among the detections whose
    box holds the projected box's centre, the one of highest IoU; -1 none."""
    out = np.full(len(boxes), -1)
    if not len(boxes) or not len(dets):
        return out
    cu = (boxes[:, 0] + boxes[:, 2]) / 2
    cv = (boxes[:, 1] + boxes[:, 3]) / 2
    holds = ((dets[None, :, 0] <= cu[:, None]) & (cu[:, None] <= dets[None, :, 2])
             & (dets[None, :, 1] <= cv[:, None]) & (cv[:, None] <= dets[None, :, 3]))
    iou = np.where(holds, box_iou(boxes, dets), -1.0)
    best = np.argmax(iou, axis=1)
    ok = iou[np.arange(len(boxes)), best] > 0
    out[ok] = best[ok]
    return out
