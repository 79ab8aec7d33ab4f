"""Streaming a dataset and its runs into one MCAP file with Foxglove's schemas.

Frames are written as they are read, in time order: a frame's images (their bytes as stored),
cloud, transforms, labels and every run's results for that frame, then the next frame, so
memory holds one frame's files and the runs' tables, never the recording. Whole-run items
(maps, trajectories, paths) are logged once at the first frame's time. Channel names are
``/fsai/dataset/<what>`` for the recording and ``/fsai/<run>/<what>`` for each run folder.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fsai_tools.cones import BODY_BGR, LARGE, SMALL
from fsai_tools.datasets.tables import DatasetError
from fsai_tools.foxglove import messages as mk
from fsai_tools.foxglove import wire
from fsai_tools.foxglove.layout import layout
from fsai_tools.foxglove.mcapfile import McapWriter, Piece
from fsai_tools.foxglove.runs import (
    Columns,
    FoxgloveError,
    Run,
    channel_part,
    check_run,
    find_runs,
    load,
    reference_map,
)
from fsai_tools.foxglove.schemas import schema
from fsai_tools.foxglove.source import Source
from fsai_tools.outputs import atomic_output, check_output

DS = '/fsai/dataset'
MAX_POSES = 4000          # a trajectory message holds at most this many poses (evenly thinned)
ERROR_SCHEMA = {
    'title': 'fsai.DepthError', 'type': 'object',
    'description': "A depth tier's range error over the labelled cones of one frame (percent).",
    'properties': {'avg_error_pct': {'type': 'number'}, 'max_error_pct': {'type': 'number'},
                   'n': {'type': 'integer'}},
    'required': ['avg_error_pct', 'max_error_pct', 'n'],
}


@dataclass
class ExportSummary:
    """What the export wrote."""

    out: Path
    layout: Path
    frames: int
    runs: list[str]
    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    def lines(self) -> list[str]:
        """The human summary."""
        n = sum(self.counts.values())
        return [f'wrote {self.out}: {self.frames} frames, {len(self.counts)} channels, '
                f'{n} messages ({self.seconds:.1f} s)',
                f'  runs: {", ".join(self.runs) if self.runs else "none"}',
                f'  layout: {self.layout} (Foxglove: Layouts > Import from file)']


def layout_path(out: Path) -> Path:
    """``FILE.layout.json`` beside ``FILE.mcap``."""
    out = Path(out)
    stem = out.stem if out.suffix.lower() == '.mcap' else out.name
    return out.with_name(f'{stem}.layout.json')


class _Channels:
    """Channels created on first use in the MCAP file, with a message count per topic."""

    def __init__(self, writer: McapWriter) -> None:
        self._w = writer
        self._open: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.schemas: dict[str, str] = {}

    def _channel(self, topic: str, name: str, encoding: str, data: bytes,
                 message_encoding: str) -> int:
        sid = self._schema_ids.get(name)
        if sid is None:
            sid = self._schema_ids[name] = self._w.schema(name, encoding, data)
        cid = self._open[topic] = self._w.channel(topic, sid, message_encoding)
        self.schemas[topic] = name
        self.counts[topic] = 0
        return cid

    def log(self, topic: str, message: str, t_ns: int, *pieces: Piece) -> None:
        """A protobuf message (its encoded pieces) with the schema of ``foxglove.<message>``."""
        cid = self._open.get(topic)
        if cid is None:
            cid = self._channel(topic, f'foxglove.{message}', 'protobuf', schema(message),
                                'protobuf')
        self._w.message(cid, t_ns, pieces)
        self.counts[topic] += 1

    def log_json(self, topic: str, json_schema: dict[str, Any], data: bytes, t_ns: int) -> None:
        """A JSON message (its encoded bytes) with its JSON schema."""
        cid = self._open.get(topic)
        if cid is None:
            cid = self._channel(topic, str(json_schema['title']), 'jsonschema',
                                json.dumps(json_schema).encode(), 'json')
        self._w.message(cid, t_ns, (data,))
        self.counts[topic] += 1


def _thin(arr: np.ndarray, n: int = MAX_POSES) -> np.ndarray:
    if len(arr) <= n:
        return arr
    idx = np.unique(np.linspace(0, len(arr) - 1, n).round().astype(int))
    out: np.ndarray = arr[idx]
    return out


def _rgba(cls: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """Class body colours (n, 4), 0 to 1."""
    out = np.ones((len(cls), 4))        # white: a class the toolkit does not know
    if len(cls):
        names = [str(c) for c in cls.tolist()]
        arr = np.asarray(names, object)
        for name in dict.fromkeys(names):
            if name in BODY_BGR:
                b, g, r = BODY_BGR[name]
                out[arr == name, :3] = (r / 255, g / 255, b / 255)
    out[:, 3] = alpha
    return out


def _cones(x: np.ndarray, y: np.ndarray, cls: np.ndarray, alpha: float = 1.0,
           knocked: np.ndarray | None = None, rgba: np.ndarray | None = None) -> bytes:
    """Cones of the cone model's size standing at (x, y) (on their side when knocked over)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    cls = np.asarray(cls, object)
    n = len(x)
    large = cls == 'large_orange'
    width = np.where(large, LARGE.base_width, SMALL.base_width)
    height = np.where(large, LARGE.height, SMALL.height)
    top = np.where(large, 2 * LARGE.body_top_radius / LARGE.base_width,
                   2 * SMALL.body_top_radius / SMALL.base_width)
    ko = np.zeros(n, bool) if knocked is None else np.asarray(knocked, bool)
    quat = np.zeros((n, 4))
    quat[:, 3] = 1.0
    quat[ko] = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))
    z = np.where(ko, width / 2, height / 2)
    return wire.cylinders(x, y, z, np.column_stack([width, width, height]), quat, top,
                          _rgba(cls, alpha) if rgba is None else rgba)


def _scene(t_ns: int, frame_id: str, ident: str, parts: bytes, *more: bytes) -> bytes:
    """A SceneUpdate of one entity (plus entities already encoded)."""
    return wire.entity(t_ns, frame_id, ident, frame_id != mk.MAP_FRAME, parts) + b''.join(more)


def _map_scene(t_ns: int, ident: str, cones: Columns) -> bytes:
    return _scene(t_ns, mk.MAP_FRAME, ident, _cones(cones['x'], cones['y'], cones['cls']))


def _ellipse_xyz(x: float, y: float, cov: np.ndarray, n_sigma: float, n: int = 36) -> np.ndarray:
    """The n-σ ellipse of a 2x2 covariance as a closed ring of points on the ground."""
    w, v = np.linalg.eigh(np.asarray(cov, float).reshape(2, 2))
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1) * (n_sigma * np.sqrt(np.clip(w, 0, None)))
    xy = ring @ v.T + [x, y]
    return np.column_stack([xy, np.full(n, 0.01)])


def _text(v: Any) -> str:
    return v if isinstance(v, str) else ''


class _Export:
    """One export: the dataset, its runs, the channels; :meth:`statics`, :meth:`frame` and
    :meth:`history` log the messages."""

    def __init__(self, ds: Source, runs: list[Run], channels: _Channels) -> None:
        self.ds, self.runs, self.ch = ds, runs, channels
        rig = ds.rig
        self.cams = {}       # the rig's cameras (calibration, mounting)
        for side in ('left', 'right'):
            cam = getattr(rig, side, None) if rig is not None else None
            if cam is not None:
                self.cams[side] = cam
        fr = ds.frames
        # the sides with images (an image set without a rig has images, not cameras)
        self.sides = [s for s in ('left', 'right') if not ds.lidar_only and
                      any(_text(v) for v in fr[s].tolist())]
        self.lidar = rig.lidar if rig is not None else None
        self.cam_frame = {s: (getattr(self.cams.get(s), 'frame_id', '') or f'{s}_camera_optical')
                          for s in ('left', 'right')}
        self.lidar_frame = (self.lidar.frame_id or 'lidar') if self.lidar is not None else 'lidar'
        self.calibration = {s: self._calibration(c) for s, c in self.cams.items()}
        self.mounts = [(self.cam_frame[s], mk.rigid(c.T_base_cam)) for s, c in self.cams.items()]
        if self.lidar is not None:
            self.mounts.append((self.lidar_frame, mk.rigid(self.lidar.T_base_lidar)))
        self.error_topics: dict[str, str] = {}
        lab = ds.labels
        self.lab_cls = np.asarray(lab['cls'], object)
        self.lab_box = np.column_stack([np.asarray(lab[c], float)
                                        for c in ('x1', 'y1', 'x2', 'y2')]).reshape(-1, 4)
        self.lab_kp = np.column_stack([np.asarray(lab[f'kp{i}_{a}'], float) for i in range(7)
                                       for a in ('u', 'v')]).reshape(-1, 14)
        self.lab_pos = np.column_stack([np.asarray(lab['pos_x'], float),
                                        np.asarray(lab['pos_y'], float)]).reshape(-1, 2)
        self.lab_ko = np.asarray([bool(v) for v in lab['knocked_over'].tolist()], bool)
        # with one more row at the end for "no label" (row -1): unknown class, no truth
        self.cls_x = np.append(self.lab_cls, 'unknown')
        self.pos_x = np.vstack([self.lab_pos, [np.nan, np.nan]])
        self.box_x = np.vstack([self.lab_box, [np.nan] * 4])
        self.rgba_est = _rgba(self.cls_x, 0.75)
        ids = np.asarray(lab['label'], np.int64)
        self.lab_of = np.full(int(ids.max()) + 1 if len(ids) else 0, -1, np.int64)
        self.lab_of[ids[ids >= 0]] = np.flatnonzero(ids >= 0)
        # every frame's label cones, boxes and keypoints encoded once, one slice each
        order, ranges = _group(lab['frame'])
        cls, pos, box, kp = (self.lab_cls[order], self.lab_pos[order], self.lab_box[order],
                             self.lab_kp[order])
        known = np.isfinite(pos).all(axis=1)
        self.lab_cones = _slices(_cones(pos[known, 0], pos[known, 1], cls[known], 1.0,
                                        self.lab_ko[order][known]), known, ranges)
        bok = np.isfinite(box).all(axis=1)
        self.lab_boxes = _slices(wire.boxes(box[bok], _rgba(cls[bok]), 2.0), bok, ranges)
        kok = np.isfinite(kp).all(axis=1)
        self.lab_kps = _slices(wire.keypoints(kp[kok], (1.0, 1.0, 1.0, 1.0), 3.0), kok, ranges)
        for run in runs:
            if run.kind == 'depth':
                est = run.data['estimates']
                code = {t: k for k, t in enumerate(run.data['tiers'])}
                order, ranges = _group(np.array([code[str(t)] for t in est['tier'].tolist()],
                                                np.int64))
                rows_of = {run.data['tiers'][k]: order[a:b] for k, (a, b) in ranges.items()}
                run.data['by_tier'] = {}
                run.data['topics'] = [(t, f'/fsai/{run.name}/{_c(t)}') for t in run.data['tiers']]
                for i, t in enumerate(run.data['tiers']):
                    rows = rows_of[t]
                    run.data['by_tier'][t] = self._tier({c: np.asarray(v)[rows]
                                                         for c, v in est.items()}, t, i)
            elif run.kind == 'detect':
                det = run.data['detections']
                order, ranges = _group(det['frame'])
                box = np.column_stack([np.asarray(det[c], float)[order]
                                       for c in ('x1', 'y1', 'x2', 'y2')]).reshape(-1, 4)
                rgba = _rgba(np.asarray(det['cls'], object)[order])
                score = np.asarray(det['score'], float)[order]
                every = np.ones(len(box), bool)
                buf, sizes = wire.texts(box[:, 0], box[:, 1] - 2,
                                        [f'{sc:.2f}' for sc in score.tolist()], rgba, 11.0)
                run.data['arrays'] = (_slices(wire.boxes(box, rgba, 1.0), every, ranges),
                                      _slices(buf, sizes, ranges))

    @staticmethod
    def _calibration(cam: Any) -> bytes:
        k = np.asarray(cam.K, float).reshape(3, 3)
        p = np.hstack([k, np.zeros((3, 1))])
        return wire.calibration_body(
            cam.frame_id or '', int(cam.width), int(cam.height),
            str(cam.distortion_model or 'plumb_bob'), np.ravel(cam.D).tolist(),
            k.ravel().tolist(), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], p.ravel().tolist())

    def _tier(self, g: Columns, tier: str, i: int) -> dict[str, Any]:
        """One tier's estimates encoded once, per frame one slice each: its cones, their
        segments to the labels' true positions, their error texts; and the frame's error
        (JSON)."""
        xy = np.column_stack([np.asarray(g['x'], float), np.asarray(g['y'], float)])
        keep = np.flatnonzero(np.isfinite(xy).all(axis=1))
        order, ranges = _group(np.asarray(g['frame'])[keep])
        rows_kept = keep[order]
        g = {c: np.asarray(v)[rows_kept] for c, v in g.items()}
        xy = xy[rows_kept]
        n = len(xy)
        rows = self.label_row(np.asarray(g['label'], float).astype(np.int64)
                              if n else np.zeros(0, np.int64))
        err = _rel_error(g)
        truth = self.pos_x[rows]
        ok = np.isfinite(truth).all(axis=1)
        seg = np.column_stack([xy[ok], truth[ok]]).reshape(-1, 2)
        pts = wire.points3(np.column_stack([seg, np.full(len(seg), 0.05)]))
        scored = (rows >= 0) & np.isfinite(err)
        texts: dict[int, bytes] = {}
        if 'left' in self.sides:
            box = self.box_x[rows]
            sel = np.flatnonzero(scored & np.isfinite(box[:, [0, 3]]).all(axis=1))
            e = err[sel]
            buf, sizes = wire.texts(box[sel, 0], box[sel, 3] + 13 * (i + 1),
                                    [f'{tier} {100 * x:.1f} %' for x in e.tolist()],
                                    mk.error_colours(e), 12.0)
            every = np.zeros(n, np.int64)
            every[sel] = sizes
            texts = _slices(buf, every, ranges)
        errors = {}
        for f, (a, b) in ranges.items():
            good = err[a:b][scored[a:b]]
            if len(good):
                errors[f] = json.dumps({'avg_error_pct': round(float(100 * good.mean()), 4),
                                        'max_error_pct': round(float(100 * good.max()), 4),
                                        'n': int(len(good))}).encode()
        return {'cones': _slices(_cones(xy[:, 0], xy[:, 1], self.cls_x[rows],
                                        rgba=self.rgba_est[rows]), np.ones(n, bool), ranges),
                'segs': _slices(pts, ok, ranges), 'texts': texts, 'errors': errors}

    def label_row(self, label: np.ndarray) -> np.ndarray:
        """Row in labels.parquet of each label id (-1 where unknown)."""
        label = np.asarray(label, np.int64)
        ok = (label >= 0) & (label < len(self.lab_of))
        out = np.full(len(label), -1, np.int64)
        out[ok] = self.lab_of[label[ok]]
        return out

    # -- whole-recording items, logged once at the first frame's time ----------------------

    def _poses(self, topic: str, t0: int, xy_yaw: np.ndarray) -> None:
        self.ch.log(topic, 'PosesInFrame', t0, wire.poses_in_frame(t0, mk.MAP_FRAME,
                                                                   _thin(xy_yaw)))

    def statics(self, t0: int) -> None:
        ds = self.ds
        cone_map = ds.cone_map()
        if cone_map is not None and len(cone_map['x']) and np.isfinite(
                np.column_stack([cone_map['x'], cone_map['y']])).all():
            self.ch.log(f'{DS}/map', 'SceneUpdate', t0, _map_scene(t0, 'map', cone_map))
        odo = ds.odometry
        src = np.asarray(odo['source'], object)
        pose = np.column_stack([np.asarray(odo[c], float) for c in ('x', 'y', 'yaw')])
        for name, what in (('truth', 'truth'), ('odom', 'odometry'), ('recorded', 'recorded')):
            sel = np.flatnonzero(src == name)
            sel = sel[np.argsort(np.asarray(odo['t_ns'])[sel], kind='stable')]
            sel = sel[np.isfinite(pose[sel]).all(axis=1)]
            if len(sel):
                self._poses(f'{DS}/{what}', t0, pose[sel])
        if 'reference' in ds.meta:
            self._reference(f'{DS}/reference_map', reference_map(ds.root), t0)
        for run in self.runs:
            base = f'/fsai/{run.name}'
            if run.kind == 'slam':
                for v, item in run.data['variants'].items():
                    traj = item['trajectory']
                    if len(traj):
                        self._poses(f'{base}/{_c(v)}/trajectory', t0, traj[:, 1:4])
                    if 'map' in item and len(item['map']['x']):
                        self.ch.log(f'{base}/{_c(v)}/map_final', 'SceneUpdate', t0,
                                    _map_scene(t0, 'map', item['map']))
            elif run.kind == 'plan':
                p = run.data['path']
                xy = np.column_stack([p['x_m'], p['y_m']])
                if len(xy):
                    v = p['speed_mps']
                    span = float(np.ptp(v))
                    k = (v - v.min()) / span if span > 0 else np.zeros(len(v))
                    rgba = np.column_stack([k, np.full(len(k), 0.2), 1 - k, np.ones(len(k))])
                    xyz = np.column_stack([xy, np.full(len(xy), 0.02)])
                    line = wire.line(wire.LINE_STRIP, xyz, (1, 1, 1, 1), 0.08, rgba)
                    self.ch.log(f'{base}/path', 'SceneUpdate', t0,
                                _scene(t0, mk.MAP_FRAME, 'path', line))
            elif run.kind == 'control':
                d = run.data['driven']
                ctl = np.asarray(d['controller'], object).astype(str)
                arr = np.column_stack([d['x_m'], d['y_m'], d['yaw_rad']])
                for name in dict.fromkeys(ctl.tolist()):
                    self._poses(f'{base}/{_c(name)}/driven', t0, arr[ctl == name])
            elif run.kind == 'reference':
                self._reference(f'{base}/reference_map', run.data['reference'], t0)

    def _reference(self, topic: str, ref: Columns, t0: int) -> None:
        """Reference cones with their 1-σ (solid) and 3-σ (faint) position ellipses."""
        lines = []
        rgb_all = _rgba(ref['cls'])[:, :3].tolist()
        for k in range(len(ref['x'])):
            cxy = float(ref['cov_xy'][k])
            cov = np.array([[ref['cov_xx'][k], cxy], [cxy, ref['cov_yy'][k]]], float)
            if not np.isfinite(cov).all():
                continue
            x, y, rgb = float(ref['x'][k]), float(ref['y'][k]), rgb_all[k]
            lines.append(wire.line(wire.LINE_LOOP, _ellipse_xyz(x, y, cov, 1.0),
                                   (*rgb, 1.0), 0.02))
            lines.append(wire.line(wire.LINE_LOOP, _ellipse_xyz(x, y, cov, 3.0),
                                   (*rgb, 0.35), 0.02))
        sig = wire.entity(t0, mk.MAP_FRAME, 'sigma', False, b''.join(lines))
        self.ch.log(topic, 'SceneUpdate', t0, _map_scene(t0, 'cones', ref) + sig)

    # -- one frame ---------------------------------------------------------------------------

    def frame(self, row: dict[str, Any]) -> None:
        f, t = int(row['frame']), int(row['t_ns'])
        ds, ch = self.ds, self.ch
        for side in self.sides:
            self._image(row, side, t)
        rel = _text(row.get('cloud'))
        if rel:
            dtype, data = ds.sweep(rel)
            n = len(data) if isinstance(data, bytes) else data.length
            ch.log(f'{DS}/lidar', 'PointCloud', t,
                   wire.point_cloud_head(t, self.lidar_frame, dtype, n), data)
        self._tf(row, t)
        if 'left' in self.sides:
            ch.log(f'{DS}/labels/boxes', 'ImageAnnotations', t, wire.image_annotations(
                t, self.lab_boxes.get(f, b'') + self.lab_kps.get(f, b'')))
        ch.log(f'{DS}/labels/cones', 'SceneUpdate', t,
               _scene(t, mk.BASE_FRAME, 'labels', self.lab_cones.get(f, b'')))
        for run in self.runs:
            if run.kind == 'detect' and 'left' in self.sides:
                self._detections(run, f, t)
            elif run.kind == 'depth':
                self._estimates(run, f, t)

    def _image(self, row: dict[str, Any], side: str, t: int) -> None:
        rel = _text(row.get(side))
        if not rel:
            return
        frame_id = self.cam_frame[side]
        ext = os.path.splitext(rel)[1].lower()
        if ext in ('.jpg', '.jpeg', '.png'):
            data = self.ds.image(rel)
            fmt = 'png' if ext == '.png' else 'jpeg'
            self.ch.log(f'{DS}/{side}/image', 'CompressedImage', t,
                        wire.compressed_image_head(t, frame_id, fmt, data.length), data)
        else:   # raw frames stored as .npy: the array's bytes, no encode
            arr = self.ds.raw_image(int(row['frame']), side)
            if arr is None:
                return
            arr = np.ascontiguousarray(arr)
            self.ch.log(f'{DS}/{side}/image_raw', 'RawImage', t, wire.raw_image(
                t, frame_id, arr.shape[1], arr.shape[0], 'mono8' if arr.ndim == 2 else 'bgr8',
                int(arr.strides[0]), arr.tobytes()))
        if side in self.calibration:
            self.ch.log(f'{DS}/{side}/calibration', 'CameraCalibration', t,
                        wire.timestamp(1, t), self.calibration[side])

    def _tf(self, row: dict[str, Any], t: int) -> None:
        pose = [row.get(c, math.nan) for c in ('true_x', 'true_y', 'true_yaw')]
        if not all(_finite(v) for v in pose):
            pose = [row.get(c, math.nan) for c in ('odom_x', 'odom_y', 'odom_yaw')]
        tfs = []
        if all(_finite(v) for v in pose):
            x, y, yaw = (float(v) for v in pose)
            tfs.append(wire.frame_transform(t, mk.MAP_FRAME, mk.BASE_FRAME, (x, y, 0.0),
                                            mk.yaw_quat(yaw)))
        for child, (tr, q) in self.mounts:
            tfs.append(wire.frame_transform(t, mk.BASE_FRAME, child, tr, q))
        if tfs:
            self.ch.log(f'{DS}/tf', 'FrameTransforms', t, b''.join(tfs))

    def _detections(self, run: Run, f: int, t: int) -> None:
        boxes, texts = run.data['arrays']
        self.ch.log(f'/fsai/{run.name}/boxes', 'ImageAnnotations', t, wire.image_annotations(
            t, boxes.get(f, b''), texts.get(f, b'')))

    def _estimates(self, run: Run, f: int, t: int) -> None:
        left, log = 'left' in self.sides, self.ch.log
        for tier, base in run.data['topics']:
            m = run.data['by_tier'][tier]
            parts = m['cones'].get(f, b'')
            segs = m['segs'].get(f)
            if segs:     # estimate -> the label's true position, 5 cm above the ground
                parts += wire.line_of(wire.LINE_LIST, segs, (1.0, 1.0, 1.0, 1.0), 0.04)
            log(f'{base}/cones', 'SceneUpdate', t, _scene(t, mk.BASE_FRAME, 'estimates', parts))
            if left:
                log(f'{base}/errors', 'ImageAnnotations', t,
                    wire.image_annotations(t, texts=m['texts'].get(f, b'')))
            error = m['errors'].get(f)
            if error is not None:
                self.error_topics[f'{base}/error'] = f'{run.name} {tier}'
                self.ch.log_json(f'{base}/error', ERROR_SCHEMA, error, t)

    def history(self, t_until: int) -> None:
        """SLAM maps over time: each stored step up to ``t_until`` not yet logged."""
        for run in self.runs:
            if run.kind != 'slam':
                continue
            for v, item in run.data['variants'].items():
                h = item.get('history')
                if h is None or not len(h['t_ns']):
                    continue
                if '_steps' not in item:
                    order, ranges = _group(h['t_ns'])
                    every = np.ones(len(order), bool)
                    maps = _slices(_cones(np.asarray(h['x'], float)[order],
                                          np.asarray(h['y'], float)[order],
                                          np.asarray(h['cls'], object)[order]), every, ranges)
                    item['_steps'] = sorted(maps.items())
                    item['_next'] = 0
                    item['_topic'] = f'/fsai/{run.name}/{_c(v)}/map'
                steps, k = item['_steps'], item['_next']
                while k < len(steps) and steps[k][0] <= t_until:
                    ts, cones = steps[k]
                    self.ch.log(item['_topic'], 'SceneUpdate', ts,
                                _scene(ts, mk.MAP_FRAME, 'map', cones))
                    k += 1
                item['_next'] = k


def _finite(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _c(name: str) -> str:
    return channel_part(name)


def _rel_error(est: Columns) -> np.ndarray:
    if 'rel_error' in est:
        return np.asarray(est['rel_error'], float)
    if 'range' in est and 'true_range' in est:
        tr = np.asarray(est['true_range'], float)
        rel: np.ndarray = np.abs(np.asarray(est['range'], float) - tr) / tr
        return rel
    return np.full(len(est['x']), np.nan)


def _group(keys: np.ndarray) -> tuple[np.ndarray, dict[int, tuple[int, int]]]:
    """The rows in order of their key (stable), and each key's range of rows in that order."""
    keys = np.asarray(keys, np.int64)
    order = np.argsort(keys, kind='stable')
    if not len(keys):
        return order, {}
    uniq, start = np.unique(keys[order], return_index=True)
    end = np.r_[start[1:], len(keys)]
    return order, {int(u): (int(a), int(b)) for u, a, b in zip(uniq.tolist(), start.tolist(),
                                                             end.tolist())}


def _slices(buf: bytes, rows: np.ndarray, ranges: dict[int, tuple[int, int]]) -> dict[int, bytes]:
    """Each key's records as one slice of ``buf``, the records of the rows in order: ``rows``
    is a mask (rows with one record of equal size) or each row's size in bytes."""
    rows = np.asarray(rows)
    if rows.dtype == bool:
        n = int(rows.sum())
        sizes = rows * (len(buf) // n if n else 0)
    else:
        sizes = rows
    off = np.concatenate([[0], np.cumsum(sizes)]).tolist()
    out = {}
    for key, (a, b) in ranges.items():
        if off[b] > off[a]:
            out[key] = buf[off[a]:off[b]]
    return out


def _rows(frames: Columns) -> Iterator[dict[str, Any]]:
    """The frames in time order (then by frame number), one dict of Python values each."""
    order = np.lexsort((np.asarray(frames['frame']), np.asarray(frames['t_ns'])))
    names = list(frames)
    cols = [np.asarray(frames[c])[order].tolist() for c in names]
    for values in zip(*cols):
        yield dict(zip(names, values))


def export_foxglove(dataset: Path, out: Path, runs: list[Path] | tuple[Path, ...] = (),
                    force: bool = False, progress: bool = True,
                    log: Callable[[str], None] | None = None) -> ExportSummary:
    """Write ``out`` (MCAP) and ``FILE.layout.json`` beside it from a dataset and run folders.

    Both are refused before any work when they exist (without ``force``) or overlap an input;
    a run made from another dataset is refused in one line naming both.
    """
    start = time.perf_counter()
    out, lay = Path(out), layout_path(Path(out))
    inputs = [Path(dataset), *map(Path, runs)]
    check_output(out, force, inputs, 'file', FoxgloveError)
    check_output(lay, force, inputs, 'file', FoxgloveError)
    ds = Source(dataset)
    n_frames = len(ds.frames['frame'])
    if not n_frames:
        raise DatasetError(f'{dataset}: no frames to export')
    found = find_runs(list(map(Path, runs)))
    for r in found:
        check_run(ds.root, r)
    for r in found:
        load(r)
    t0 = int(np.min(ds.frames['t_ns']))
    # the layout's context is the outer one: the MCAP is renamed into place first, so a
    # failure between the two renames never leaves a layout without its file
    with atomic_output(lay, force, inputs, 'file', FoxgloveError) as tmp_lay, \
            atomic_output(out, force, inputs, 'file', FoxgloveError) as tmp_mcap:
        # uncompressed chunks: JPEG and PNG do not compress, clouds by about 10 % (LZ4 doubled
        # the time of writing the demo's file for 7 % of its size)
        writer = McapWriter(tmp_mcap)
        try:
            ch = _Channels(writer)
            job = _Export(ds, found, ch)
            job.statics(t0)
            frames: Iterable[dict[str, Any]] = _rows(ds.frames)
            if progress:
                from fsai_tools.progress import progress_bar
                frames = progress_bar(frames, enabled=progress, total=n_frames,
                                      desc='export foxglove', unit='frame')
            for row in frames:
                job.history(int(row['t_ns']))
                job.frame(row)
            job.history(np.iinfo(np.int64).max)
        finally:
            writer.close()
        img = f'{DS}/left/image' if f'{DS}/left/image' in ch.counts else f'{DS}/left/image_raw'
        doc = layout(ch.schemas, img, f'{DS}/left/calibration', job.error_topics)
        tmp_lay.write_text(json.dumps(doc, indent=1) + '\n')
    summary = ExportSummary(out, lay, n_frames, [f'{r.name} ({r.kind})' for r in found],
                            dict(ch.counts), time.perf_counter() - start)
    if log is not None:
        for line in summary.lines():
            log(line)
    return summary
