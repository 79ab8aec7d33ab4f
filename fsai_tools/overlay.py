"""``fsai show``: overlay pictures of a dataset's frames (boxes, keypoints, LiDAR points)."""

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
    """The left image of a frame with its labels and projected LiDAR points drawn on it."""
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
