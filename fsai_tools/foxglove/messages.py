"""Foxglove messages built from the toolkit's tables: boxes, keypoints, cones, σ ellipses,
paths, poses, frame transforms and point clouds. No file I/O here."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from foxglove import messages as fm

from fsai_tools.cones import BODY_BGR, model_for
from fsai_tools.geometry import matrix_to_quat

MAP_FRAME = 'map'
BASE_FRAME = 'base_link'
WHITE = fm.Color(r=1.0, g=1.0, b=1.0, a=1.0)
BLACK = fm.Color(r=0.0, g=0.0, b=0.0, a=0.6)


def stamp(t_ns: int) -> fm.Timestamp:
    """A message timestamp from ns since the epoch."""
    t = int(t_ns)
    return fm.Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000)


def class_colour(cls: str, alpha: float = 1.0) -> fm.Color:
    """The cone class's body colour (the simulator's and the overlays')."""
    b, g, r = BODY_BGR.get(str(cls), (255, 255, 255))
    return fm.Color(r=r / 255, g=g / 255, b=b / 255, a=alpha)


def error_colour(rel_error: float) -> tuple[float, float, float, float]:
    """RGBA: green under 5 %, yellow under 10 %, orange under 20 %, red above (Table 1's bins)."""
    for lim, rgb in ((0.05, (0.1, 0.85, 0.1)), (0.10, (0.95, 0.85, 0.1)), (0.20, (1.0, 0.55, 0.0))):
        if rel_error < lim:
            return (*rgb, 1.0)
    return (0.95, 0.1, 0.1, 1.0)


def yaw_quat(yaw: float) -> fm.Quaternion:
    """The rotation about z by yaw."""
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> fm.Pose:
    """A planar pose."""
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)),
                   orientation=yaw_quat(float(yaw)))


def transform(t_ns: int, parent: str, child: str, matrix: np.ndarray) -> fm.FrameTransform:
    """``T_parent_child`` (4x4) as a FrameTransform."""
    q = matrix_to_quat(np.asarray(matrix, float)[:3, :3])
    t = np.asarray(matrix, float)[:3, 3]
    return fm.FrameTransform(timestamp=stamp(t_ns), parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=t[0], y=t[1], z=t[2]),
                             rotation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def planar_transform(t_ns: int, parent: str, child: str, x: float, y: float,
                     yaw: float) -> fm.FrameTransform:
    """A planar pose as a FrameTransform."""
    return fm.FrameTransform(timestamp=stamp(t_ns), parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=float(x), y=float(y), z=0.0),
                             rotation=yaw_quat(float(yaw)))


def box(x1: float, y1: float, x2: float, y2: float, colour: fm.Color,
        thickness: float = 2.0) -> fm.PointsAnnotation:
    """A box outline in image pixels."""
    pts = [fm.Point2(x=float(u), y=float(v)) for u, v in ((x1, y1), (x2, y1), (x2, y2), (x1, y2))]
    return fm.PointsAnnotation(type=fm.PointsAnnotationType.LineLoop, points=pts,
                               outline_color=colour, thickness=thickness)


def points_2d(uv: np.ndarray, colour: fm.Color, size: float = 4.0) -> fm.PointsAnnotation:
    """Image points (keypoints) drawn as dots."""
    pts = [fm.Point2(x=float(u), y=float(v)) for u, v in np.asarray(uv, float).reshape(-1, 2)]
    return fm.PointsAnnotation(type=fm.PointsAnnotationType.Points, points=pts,
                               outline_color=colour, fill_color=colour, thickness=size)


def text_2d(u: float, v: float, text: str, colour: fm.Color = WHITE,
            size: float = 14.0) -> fm.TextAnnotation:
    """A text label at a pixel (its bottom-left corner)."""
    return fm.TextAnnotation(position=fm.Point2(x=float(u), y=float(v)), text=text,
                             font_size=size, text_color=colour, background_color=BLACK)


def cone(x: float, y: float, cls: str, alpha: float = 1.0,
         knocked_over: bool = False) -> fm.CylinderPrimitive:
    """A cone of the cone model's size (base plate width, total height) standing on the ground
    at (x, y), or lying along x when knocked over."""
    m = model_for(str(cls))
    top = 2 * m.body_top_radius / m.base_width
    size = fm.Vector3(x=m.base_width, y=m.base_width, z=m.height)
    if knocked_over:   # the body axis along x, the centroid over (x, y)
        q = fm.Quaternion(x=0.0, y=math.sqrt(0.5), z=0.0, w=math.sqrt(0.5))
        p = fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=m.base_width / 2),
                    orientation=q)
    else:
        p = pose(x, y, 0.0, m.height / 2)
    return fm.CylinderPrimitive(pose=p, size=size, bottom_scale=1.0, top_scale=top,
                                color=class_colour(cls, alpha))


def line_list(segments: np.ndarray, colour: fm.Color, thickness: float = 0.04,
              z: float = 0.05) -> fm.LinePrimitive:
    """Segments (n, 4: x0, y0, x1, y1) as one line-list primitive slightly above the ground."""
    seg = np.asarray(segments, float).reshape(-1, 4)
    pts = [fm.Point3(x=a, y=b, z=z) for s in seg for a, b in ((s[0], s[1]), (s[2], s[3]))]
    return fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, pose=pose(0, 0),
                            thickness=thickness, scale_invariant=False, points=pts, color=colour)


def line_strip(xy: np.ndarray, colours: Sequence[fm.Color] | None = None,
               colour: fm.Color = WHITE, thickness: float = 0.08,
               z: float = 0.02, loop: bool = False) -> fm.LinePrimitive:
    """A polyline through xy (n, 2), one colour or one per point."""
    pts = [fm.Point3(x=float(a), y=float(b), z=z) for a, b in np.asarray(xy, float).reshape(-1, 2)]
    kind = fm.LinePrimitiveLineType.LineLoop if loop else fm.LinePrimitiveLineType.LineStrip
    return fm.LinePrimitive(type=kind, pose=pose(0, 0), thickness=thickness,
                            scale_invariant=False, points=pts, color=colour,
                            colors=list(colours or []))


def ellipse(x: float, y: float, cov: np.ndarray, n_sigma: float, colour: fm.Color,
            n: int = 36) -> fm.LinePrimitive:
    """The n-σ ellipse of a 2x2 position covariance, as a closed line on the ground."""
    w, v = np.linalg.eigh(np.asarray(cov, float).reshape(2, 2))
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    circle = np.stack([np.cos(a), np.sin(a)], axis=1) * (n_sigma * np.sqrt(np.clip(w, 0, None)))
    xy = circle @ v.T + [x, y]
    return line_strip(xy, colour=colour, thickness=0.02, z=0.01, loop=True)


def speed_colours(v: np.ndarray) -> list[fm.Color]:
    """Blue (slow) to red (fast) over the path's speed range."""
    v = np.asarray(v, float)
    span = float(np.ptp(v)) if len(v) else 0.0
    t = (v - v.min()) / span if span > 0 else np.zeros(len(v))
    return [fm.Color(r=float(s), g=0.2, b=float(1 - s), a=1.0) for s in t]


def entity(t_ns: int, frame_id: str, ident: str, *, cylinders: Sequence[fm.CylinderPrimitive] = (),
           lines: Sequence[fm.LinePrimitive] = (),
           texts: Sequence[fm.TextPrimitive] = ()) -> fm.SceneEntity:
    """One scene entity; a later one with the same id replaces it."""
    return fm.SceneEntity(timestamp=stamp(t_ns), frame_id=frame_id, id=ident,
                          frame_locked=frame_id != MAP_FRAME, cylinders=list(cylinders),
                          lines=list(lines), texts=list(texts))


def scene(*entities: fm.SceneEntity) -> fm.SceneUpdate:
    """A scene update that replaces the entities of the same id."""
    return fm.SceneUpdate(entities=list(entities))


def poses_in_frame(t_ns: int, xy_yaw: np.ndarray, frame_id: str = MAP_FRAME) -> fm.PosesInFrame:
    """A trajectory (n, 3: x, y, yaw) as PosesInFrame."""
    arr = np.asarray(xy_yaw, float).reshape(-1, 3)
    return fm.PosesInFrame(timestamp=stamp(t_ns), frame_id=frame_id,
                           poses=[pose(x, y, yaw) for x, y, yaw in arr])


_T = fm.PackedElementFieldNumericType
_NUMERIC = {'f4': _T.Float32, 'f8': _T.Float64, 'u1': _T.Uint8, 'i1': _T.Int8, 'u2': _T.Uint16,
            'i2': _T.Int16, 'u4': _T.Uint32, 'i4': _T.Int32}


def point_cloud(sweep: np.ndarray, t_ns: int, frame_id: str) -> fm.PointCloud:
    """A structured sweep array (x, y, z, intensity, ring, time, ...) as a PointCloud whose data
    is the array's own bytes (little-endian numeric fields; 64-bit integers are left out)."""
    arr = np.ascontiguousarray(sweep)
    fields = []
    for name, (dt, offset, *_rest) in (arr.dtype.fields or {}).items():
        key = f'{dt.kind}{dt.itemsize}'
        if key in _NUMERIC and dt.byteorder in ('<', '=', '|'):
            fields.append(fm.PackedElementField(name=name, offset=int(offset), type=_NUMERIC[key]))
    return fm.PointCloud(timestamp=stamp(t_ns), frame_id=frame_id, pose=pose(0, 0),
                         point_stride=int(arr.dtype.itemsize), fields=fields,
                         data=arr.tobytes())
