"""``fsai show``: overlay pictures of a dataset's frames (boxes, keypoints, LiDAR points).

Frames without a left image (LiDAR-only datasets) are drawn as a bird's-eye view instead.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from fsai_tools.cones import BODY_BGR
from fsai_tools.datasets.dataset import Dataset, DatasetError
from fsai_tools.errors import UsageError
from fsai_tools.geometry import project, transform_points
from fsai_tools.outputs import atomic_output


def range_colour(r: np.ndarray, max_range: float = 30.0) -> np.ndarray:
    """BGR colours from near (red) to far (blue) for ranges in metres."""
    v = np.clip(r / max_range * 255, 0, 255).astype(np.uint8)
    return cv2.applyColorMap(v.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)


def draw_frame(ds: Dataset, frame: int) -> np.ndarray:
    """The left image of a frame with its labels and projected LiDAR points drawn on it
    (a bird's-eye view for a LiDAR-only frame)."""
    if ds.lidar_only:
        return draw_bev(ds, frame)
    img = ds.load_image(frame, 'left')
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = np.ascontiguousarray(img.copy())
    rig = ds.rig
    cloud = ds.load_cloud(frame)
    if cloud is not None and rig is not None and rig.has('left', 'lidar') and len(cloud):
        pts = np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1).astype(float)
        cam = transform_points(rig.T_cam_lidar, pts)
        uv, z = project(rig.left.K, cam)
        ok = (z > 0.3) & (uv[:, 0] >= 0) & (uv[:, 0] < img.shape[1]) & (uv[:, 1] >= 0) & (
            uv[:, 1] < img.shape[0])
        cols = range_colour(np.linalg.norm(pts[ok], axis=1))
        for (u, v), c in zip(uv[ok].astype(int), cols):
            cv2.circle(img, (int(u), int(v)), 2, tuple(int(x) for x in c), -1)
    labels = ds.labels[ds.labels['frame'] == frame]
    cam_xy = rig.left.T_base_cam[:2, 3] if rig is not None and rig.left is not None else (0, 0)
    for r in labels.itertuples():
        colour = BODY_BGR.get(r.cls, (255, 255, 255))
        if np.isfinite([r.x1, r.y1, r.x2, r.y2]).all():
            p1, p2 = (int(r.x1), int(r.y1)), (int(round(r.x2)), int(round(r.y2)))
            cv2.rectangle(img, p1, p2, colour, 2)
            text = r.cls
            if np.isfinite(r.pos_x):
                text += f' {math.hypot(r.pos_x - cam_xy[0], r.pos_y - cam_xy[1]):.1f}m'
            flags = ''.join(f for f, on in (('K', r.knocked_over), ('T', r.truncated)) if on)
            if flags:
                text += f' [{flags}]'
            cv2.putText(img, text, (p1[0], max(12, p1[1] - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        colour, 1, cv2.LINE_AA)
        for k in range(7):
            u, v = getattr(r, f'kp{k}_u'), getattr(r, f'kp{k}_v')
            if np.isfinite(u) and np.isfinite(v):
                cv2.circle(img, (int(round(u)), int(round(v))), 3, (0, 255, 0), -1)
    cv2.putText(img, f'frame {frame}', (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
    return img


def draw_bev(ds: Dataset, frame: int, size: int = 900) -> np.ndarray:
    """Bird's-eye view of a frame in base_link (x up, y left): the sweep's points coloured by
    ring, the LiDAR's cone clusters (white rings) and the truth cones (filled, by class)."""
    from fsai_tools.evals.common import odometry_interpolator
    from fsai_tools.evals.lidar_detection import frame_clusters

    img = np.full((size, size, 3), 24, np.uint8)
    rig = ds.rig
    cloud = ds.load_cloud(frame)
    t_bl = rig.lidar.T_base_lidar if rig is not None and rig.lidar is not None else np.eye(4)
    pts = np.zeros((0, 3))
    if cloud is not None and len(cloud):
        pts = transform_points(t_bl, np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1)
                               .astype(float))
    flat = np.hypot(pts[:, 0] - t_bl[0, 3], pts[:, 1] - t_bl[1, 3])
    half = float(np.clip(np.percentile(flat, 98) * 1.05 if len(flat) else 20.0, 5.0, 40.0))
    scale = size / (2 * half)
    cx, cy = size / 2 + t_bl[1, 3] * scale, size / 2 + t_bl[0, 3] * scale   # LiDAR centred

    def pix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.stack([cx - np.asarray(y) * scale, cy - np.asarray(x) * scale], axis=-1)

    mid = size // 2
    step = 5.0 if half > 12 else 2.0 if half > 5 else 1.0
    for r in np.arange(step, half * 1.5, step):     # range rings around the LiDAR
        cv2.circle(img, (mid, mid), int(r * scale), (60, 60, 60), 1, cv2.LINE_AA)
        cv2.putText(img, f'{r:g} m', (mid + 3, mid - int(r * scale) - 3),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35, (110, 110, 110), 1, cv2.LINE_AA)
    if len(pts):
        rings = cloud['ring'].astype(int)
        n_rings = max(int(rings.max()) + 1, 2)
        cols = cv2.applyColorMap((rings * (255 // (n_rings - 1))).clip(0, 255).astype(np.uint8)
                                 .reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)
        uv = pix(pts[:, 0], pts[:, 1]).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < size) & (uv[:, 1] >= 0) & (uv[:, 1] < size)
        img[uv[ok, 1], uv[ok, 0]] = cols[ok]
    labels = ds.labels[(ds.labels['frame'] == frame) & ds.labels['pos_x'].notna()]
    for r in labels.itertuples():
        u, v = pix(r.pos_x, r.pos_y).astype(int)
        cv2.circle(img, (int(u), int(v)), max(3, int(0.15 * scale)), BODY_BGR.get(r.cls,
                   (255, 255, 255)), -1, cv2.LINE_AA)
    n_cl = 0
    if cloud is not None and len(cloud) >= 10 and rig is not None and rig.lidar is not None:
        t_ns = int(ds.frames.loc[ds.frames['frame'] == frame, 't_ns'].iloc[0])
        cl = frame_clusters(ds, frame, t_ns, odometry_interpolator(ds.odometry))
        n_cl = len(cl)
        for c in cl.itertuples():
            u, v = pix(c.cx, c.cy).astype(int)
            cv2.circle(img, (int(u), int(v)), max(5, int(0.3 * scale)), (255, 255, 255), 1,
                       cv2.LINE_AA)
    ou, ov = pix(t_bl[0, 3], t_bl[1, 3]).astype(int)
    cv2.drawMarker(img, (int(ou), int(ov)), (255, 255, 255), cv2.MARKER_TRIANGLE_UP, 12, 2)
    lidar = ds.meta.get('topics', {}).get('lidar', 'LiDAR')
    text = [f'frame {frame}: sweep of {lidar}, {len(pts)} points coloured by ring',
            f'{n_cl} LiDAR cone clusters (white rings), {len(labels)} truth cones (filled)',
            f'base_link from above, x up, y left; {half:.0f} m to the edge']
    for k, line in enumerate(text):
        cv2.putText(img, line, (10, 22 + 20 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (230, 230, 230), 1, cv2.LINE_AA)
    return img


def show(ds: Dataset, frames: list[int], out: Path, force: bool = False) -> list[Path]:
    """Write one overlay JPEG per frame into the folder out (atomically: all or nothing)."""
    names = []
    with atomic_output(out, force=force, inputs=[ds.root], kind='dir', error=DatasetError) as tmp:
        for f in frames:
            name = f'frame_{f:06d}.jpg'
            if not cv2.imwrite(str(tmp / name), draw_frame(ds, f), [cv2.IMWRITE_JPEG_QUALITY, 92]):
                msg = f'{out}: cannot write {name}'
                raise DatasetError(msg)
            names.append(name)
    return [Path(out) / n for n in names]


def parse_frames(spec: str | None, available: list[int], default_count: int = 10) -> list[int]:
    """'0,5,10-20,100' into the frame numbers of ``available`` it names; default: spread frames.

    Raises :class:`~fsai_tools.errors.UsageError` naming ``--frames`` and the bad entry.
    """
    if spec is None or not spec.strip():
        if len(available) <= default_count:
            return list(available)
        idx = np.linspace(0, len(available) - 1, default_count).round().astype(int)
        return [available[i] for i in idx]
    out: list[int] = []
    for part in spec.split(','):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition('-')
        try:
            lo = int(a)
            hi = int(b) if sep else lo
        except ValueError:
            msg = (f'--frames {spec!r}: {part!r} is not a frame number or range; '
                   'write e.g. "0,10,20-25"')
            raise UsageError(msg) from None
        if lo < 0 or hi < lo:
            msg = f'--frames {spec!r}: {part!r} is not an increasing range of frames (0 or more)'
            raise UsageError(msg)
        out += [f for f in available if lo <= f <= hi]
    return list(dict.fromkeys(out))
