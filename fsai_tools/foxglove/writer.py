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
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.cones import BODY_BGR, LARGE, SMALL
from fsai_tools.datasets.dataset import Dataset, DatasetError
from fsai_tools.foxglove import messages as mk
from fsai_tools.foxglove import wire
from fsai_tools.foxglove.layout import layout
from fsai_tools.foxglove.runs import FoxgloveError, Run, check_run, find_runs, load, reference_map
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
    """Channels created on first use, with a message count per topic."""

    def __init__(self, context: Any) -> None:
        import foxglove.channels as fc

        self._fc = fc
        self._ctx = context
        self._open: dict[str, Any] = {}
        self._schemas: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.schemas: dict[str, str] = {}

    def log(self, topic: str, msg: Any, t_ns: int) -> None:
        ch = self._open.get(topic)
        if ch is None:
            name = type(msg).__name__
            ch = getattr(self._fc, f'{name}Channel')(topic, context=self._ctx)
            self._open[topic] = ch
            self.schemas[topic] = f'foxglove.{name}'
        ch.log(msg, log_time=int(t_ns))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def log_json(self, topic: str, schema: dict[str, Any], data: dict[str, Any],
                 t_ns: int) -> None:
        import foxglove

        ch = self._open.get(topic)
        if ch is None:
            sch = foxglove.Schema(name=str(schema['title']), encoding='jsonschema',
                                  data=json.dumps(schema).encode())
            ch = foxglove.Channel(topic, schema=sch, message_encoding='json', context=self._ctx)
            self._open[topic] = ch
            self.schemas[topic] = str(schema['title'])
        ch.log(json.dumps(data).encode(), log_time=int(t_ns))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def log_raw(self, topic: str, message: str, data: bytes, t_ns: int) -> None:
        """A message encoded here (:mod:`~fsai_tools.foxglove.wire`) with the schema of
        ``foxglove.<message>`` as the SDK carries it."""
        import foxglove

        ch = self._open.get(topic)
        if ch is None:
            if message not in self._schemas:   # the SDK's schema, from an unattached channel
                scratch = getattr(self._fc, f'{message}Channel')(
                    f'/schema/{message}', context=foxglove.Context())
                self._schemas[message] = scratch.schema()
            ch = foxglove.Channel(topic, schema=self._schemas[message],
                                  message_encoding='protobuf', context=self._ctx)
            self._open[topic] = ch
            self.schemas[topic] = f'foxglove.{message}'
        ch.log(data, log_time=int(t_ns))
        self.counts[topic] = self.counts.get(topic, 0) + 1


def _thin(arr: np.ndarray, n: int = MAX_POSES) -> np.ndarray:
    if len(arr) <= n:
        return arr
    idx = np.unique(np.linspace(0, len(arr) - 1, n).round().astype(int))
    return arr[idx]


def _by_frame(frames: np.ndarray) -> dict[int, np.ndarray]:
    """Row indices of each frame number (in row order)."""
    frames = np.asarray(frames, np.int64)
    if not len(frames):
        return {}
    order = np.argsort(frames, kind='stable')
    f = frames[order]
    uniq, start = np.unique(f, return_index=True)
    end = np.r_[start[1:], len(f)]
    return {int(u): order[a:b] for u, a, b in zip(uniq, start, end)}


_NONE = np.zeros(0, np.int64)


def _rgba(cls: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """Class body colours (n, 4), 0 to 1."""
    out = np.ones((len(cls), 4))        # white: a class the toolkit does not know
    if len(cls):
        names, inv = np.unique(np.asarray(cls, object).astype(str), return_inverse=True)
        table = np.ones((len(names), 3))
        for i, name in enumerate(names):
            if name in BODY_BGR:
                b, g, r = BODY_BGR[name]
                table[i] = (r / 255, g / 255, b / 255)
        out[:, :3] = table[inv.reshape(-1)]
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


def _map_scene(t_ns: int, ident: str, df: pd.DataFrame) -> bytes:
    return _scene(t_ns, mk.MAP_FRAME, ident, _cones(df['x'].to_numpy(float),
                                                   df['y'].to_numpy(float),
                                                   df['cls'].to_numpy(object)))


def _ellipse_xyz(x: float, y: float, cov: np.ndarray, n_sigma: float, n: int = 36) -> np.ndarray:
    """The n-σ ellipse of a 2x2 covariance as a closed ring of points on the ground."""
    w, v = np.linalg.eigh(np.asarray(cov, float).reshape(2, 2))
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1) * (n_sigma * np.sqrt(np.clip(w, 0, None)))
    xy = ring @ v.T + [x, y]
    return np.column_stack([xy, np.full(n, 0.01)])


class _Export:
    """One export: the dataset, its runs, the channels; :meth:`statics`, :meth:`frame` and
    :meth:`history` log the messages."""

    def __init__(self, ds: Dataset, runs: list[Run], channels: _Channels) -> None:
        self.ds, self.runs, self.ch = ds, runs, channels
        rig = ds.rig
        self.cams = {}       # the rig's cameras (calibration, mounting)
        for side in ('left', 'right'):
            cam = getattr(rig, side, None) if rig is not None else None
            if cam is not None:
                self.cams[side] = cam
        # the sides with images (an image set without a rig has images, not cameras)
        self.sides = [s for s in ('left', 'right') if not ds.lidar_only and
                      (ds.frames[s].fillna('').astype(str) != '').any()]
        self.lidar = rig.lidar if rig is not None else None
        self.cam_frame = {s: (getattr(self.cams.get(s), 'frame_id', '') or f'{s}_camera_optical')
                          for s in ('left', 'right')}
        self.lidar_frame = (self.lidar.frame_id or 'lidar') if self.lidar is not None else 'lidar'
        self.error_topics: dict[str, str] = {}
        lab = ds.labels
        self.lab_rows = _by_frame(lab['frame'].to_numpy())
        self.lab_cls = lab['cls'].to_numpy(object)
        self.lab_box = lab[['x1', 'y1', 'x2', 'y2']].to_numpy(float)
        self.lab_kp = lab[[f'kp{i}_{a}' for i in range(7) for a in ('u', 'v')]].to_numpy(float)
        self.lab_pos = lab[['pos_x', 'pos_y']].to_numpy(float)
        self.lab_ko = lab['knocked_over'].to_numpy(bool)
        # with one more row at the end for "no label" (row -1): unknown class, no truth
        self.cls_x = np.append(self.lab_cls, 'unknown')
        self.pos_x = np.vstack([self.lab_pos, [np.nan, np.nan]])
        self.box_x = np.vstack([self.lab_box, [np.nan] * 4])
        self.rgba_est = _rgba(self.cls_x, 0.75)
        ids = lab['label'].to_numpy(np.int64)
        self.lab_of = np.full(int(ids.max()) + 1 if len(ids) else 0, -1, np.int64)
        self.lab_of[ids[ids >= 0]] = np.flatnonzero(ids >= 0)
        # every label's cone, box and keypoints encoded once (b'' where it has none)
        known = np.isfinite(self.lab_pos).all(axis=1)
        self.enc_cone = _per_row(_cones(self.lab_pos[known, 0], self.lab_pos[known, 1],
                                        self.lab_cls[known], 1.0, self.lab_ko[known]), known)
        bok = np.isfinite(self.lab_box).all(axis=1)
        self.enc_box = _per_row(wire.boxes(self.lab_box[bok], _rgba(self.lab_cls[bok]), 2.0), bok)
        kok = np.isfinite(self.lab_kp).all(axis=1)
        self.enc_kp = _per_row(wire.keypoints(self.lab_kp[kok], (1.0, 1.0, 1.0, 1.0), 3.0), kok)
        for run in runs:
            if run.kind == 'depth':
                groups = dict(list(run.data['estimates'].groupby('tier', sort=False)))
                run.data['by_tier'] = {t: self._tier(groups[t], t, i) for i, t in
                                       enumerate(run.data['tiers'])}
            elif run.kind == 'detect':
                det = run.data['detections']
                run.data['arrays'] = (_by_frame(det['frame'].to_numpy()),
                                      det[['x1', 'y1', 'x2', 'y2']].to_numpy(float),
                                      det['score'].to_numpy(float), det['cls'].to_numpy(object))

    def _tier(self, g: pd.DataFrame, tier: str, i: int) -> dict[str, Any]:
        """One tier's estimates encoded once: per row its cone, its segment to the label's
        true position and its error text; rows by frame; the relative errors."""
        g = g[g[['x', 'y']].notna().all(axis=1)]
        xy = g[['x', 'y']].to_numpy(float)
        rows = self.label_row(g['label'].to_numpy(np.int64))
        err = _rel_error(g)
        truth = self.pos_x[rows]
        ok = np.isfinite(truth).all(axis=1)
        seg = np.column_stack([xy[ok], truth[ok]]).reshape(-1, 2)
        pts = wire.points3(np.column_stack([seg, np.full(len(seg), 0.05)]))
        segs = _per_row(pts, ok)
        scored = (rows >= 0) & np.isfinite(err)
        texts = [b''] * len(g)
        if 'left' in self.sides:
            box = self.box_x[rows]
            for k in np.flatnonzero(scored & np.isfinite(box[:, [0, 3]]).all(axis=1)).tolist():
                e = float(err[k])
                texts[k] = wire.text(float(box[k, 0]), float(box[k, 3]) + 13 * (i + 1),
                                     f'{tier} {100 * e:.1f} %', mk.error_colour(e), 12.0)
        return {'at': _by_frame(g['frame'].to_numpy()), 'err': np.where(scored, err, np.nan),
                'cones': _per_row(_cones(xy[:, 0], xy[:, 1], self.cls_x[rows],
                                         rgba=self.rgba_est[rows]), np.ones(len(g), bool)),
                'segs': segs, 'texts': texts}

    def label_row(self, label: np.ndarray) -> np.ndarray:
        """Row in labels.parquet of each label id (-1 where unknown)."""
        label = np.asarray(label, np.int64)
        ok = (label >= 0) & (label < len(self.lab_of))
        out = np.full(len(label), -1, np.int64)
        out[ok] = self.lab_of[label[ok]]
        return out

    # -- whole-recording items, logged once at the first frame's time ----------------------

    def statics(self, t0: int) -> None:
        ds = self.ds
        cone_map = ds.map()
        if cone_map is not None and len(cone_map) and cone_map[['x', 'y']].notna().all().all():
            self.ch.log_raw(f'{DS}/map', 'SceneUpdate', _map_scene(t0, 'map', cone_map), t0)
        odo = ds.odometry
        for src, what in (('truth', 'truth'), ('odom', 'odometry'), ('recorded', 'recorded')):
            sel = odo[odo['source'] == src].sort_values('t_ns') if len(odo) else odo
            sel = sel[np.isfinite(sel[['x', 'y', 'yaw']].to_numpy(float)).all(axis=1)] \
                if len(sel) else sel
            if len(sel):
                self.ch.log(f'{DS}/{what}', mk.poses_in_frame(
                    t0, _thin(sel[['x', 'y', 'yaw']].to_numpy(float))), t0)
        if 'reference' in ds.meta:
            self._reference(f'{DS}/reference_map', reference_map(ds.root), t0)
        for run in self.runs:
            base = f'/fsai/{run.name}'
            if run.kind == 'slam':
                for v, item in run.data['variants'].items():
                    traj = item['trajectory']
                    if len(traj):
                        self.ch.log(f'{base}/{_c(v)}/trajectory',
                                    mk.poses_in_frame(t0, _thin(traj[:, 1:4])), t0)
                    if 'map' in item and len(item['map']):
                        self.ch.log_raw(f'{base}/{_c(v)}/map_final', 'SceneUpdate',
                                        _map_scene(t0, 'map', item['map']), t0)
            elif run.kind == 'plan':
                p = run.data['path']
                xy = p[['x_m', 'y_m']].to_numpy(float)
                if len(xy):
                    v = p['speed_mps'].to_numpy(float)
                    span = float(np.ptp(v))
                    k = (v - v.min()) / span if span > 0 else np.zeros(len(v))
                    rgba = np.column_stack([k, np.full(len(k), 0.2), 1 - k, np.ones(len(k))])
                    xyz = np.column_stack([xy, np.full(len(xy), 0.02)])
                    line = wire.line(wire.LINE_STRIP, xyz, (1, 1, 1, 1), 0.08, rgba)
                    self.ch.log_raw(f'{base}/path', 'SceneUpdate',
                                    _scene(t0, mk.MAP_FRAME, 'path', line), t0)
            elif run.kind == 'control':
                for ctl, g in run.data['driven'].groupby('controller', sort=False):
                    arr = g[['x_m', 'y_m', 'yaw_rad']].to_numpy(float)
                    self.ch.log(f'{base}/{_c(str(ctl))}/driven',
                                mk.poses_in_frame(t0, _thin(arr)), t0)
            elif run.kind == 'reference':
                self._reference(f'{base}/reference_map', run.data['reference'], t0)

    def _reference(self, topic: str, ref: pd.DataFrame, t0: int) -> None:
        """Reference cones with their 1-σ (solid) and 3-σ (faint) position ellipses."""
        lines = []
        for r in ref.itertuples():
            cov = np.array([[r.cov_xx, r.cov_xy], [r.cov_xy, r.cov_yy]], float)
            if not np.isfinite(cov).all():
                continue
            rgb = _rgba(np.array([r.cls], object))[0, :3].tolist()
            lines.append(wire.line(wire.LINE_LOOP, _ellipse_xyz(r.x, r.y, cov, 1.0),
                                   (*rgb, 1.0), 0.02))
            lines.append(wire.line(wire.LINE_LOOP, _ellipse_xyz(r.x, r.y, cov, 3.0),
                                   (*rgb, 0.35), 0.02))
        sig = wire.entity(t0, mk.MAP_FRAME, 'sigma', False, b''.join(lines))
        self.ch.log_raw(topic, 'SceneUpdate', _map_scene(t0, 'cones', ref) + sig, t0)

    # -- one frame ---------------------------------------------------------------------------

    def frame(self, row: Any) -> None:
        f, t = int(row.frame), int(row.t_ns)
        ds = self.ds
        for side in self.sides:
            self._image(row, side, t)
        rel = getattr(row, 'cloud', '')
        if isinstance(rel, str) and rel:
            sweep = ds.read_sweep(rel, as_stored=True)
            self.ch.log(f'{DS}/lidar', mk.point_cloud(sweep, t, self.lidar_frame), t)
        self._tf(row, t)
        rows = self.lab_rows.get(f, _NONE)
        if 'left' in self.sides:
            self.ch.log_raw(f'{DS}/labels/boxes', 'ImageAnnotations', self._label_boxes(rows, t),
                            t)
        cyl = b''.join([self.enc_cone[i] for i in rows.tolist()])
        self.ch.log_raw(f'{DS}/labels/cones', 'SceneUpdate',
                        _scene(t, mk.BASE_FRAME, 'labels', cyl), t)
        for run in self.runs:
            if run.kind == 'detect' and 'left' in self.sides:
                self._detections(run, f, t)
            elif run.kind == 'depth':
                self._estimates(run, f, t)

    def _image(self, row: Any, side: str, t: int) -> None:
        from foxglove import messages as fm

        rel, enc = getattr(row, side), getattr(row, f'{side}_encoding')
        if not isinstance(rel, str) or not rel:
            return
        path = self.ds.file(rel)
        frame_id = self.cam_frame[side]
        if path.suffix.lower() in ('.jpg', '.jpeg', '.png'):
            try:
                data = path.read_bytes()
            except OSError as err:
                raise DatasetError(f'{path}: cannot be read ({err.strerror}); ingest the '
                                   'source again') from None
            fmt = 'png' if path.suffix.lower() == '.png' else 'jpeg'
            msg: Any = fm.CompressedImage(timestamp=mk.stamp(t), frame_id=frame_id, data=data,
                                          format=fmt)
            topic = f'{DS}/{side}/image'
        else:   # raw frames stored as .npy: the array's bytes, no encode
            arr = self.ds.load_image(int(row.frame), side)
            if arr is None:
                return
            arr = np.ascontiguousarray(arr)
            encoding = 'mono8' if arr.ndim == 2 else 'bgr8'
            msg = fm.RawImage(timestamp=mk.stamp(t), frame_id=frame_id, width=arr.shape[1],
                              height=arr.shape[0], encoding=encoding,
                              step=int(arr.strides[0]), data=arr.tobytes())
            topic = f'{DS}/{side}/image_raw'
            del enc
        self.ch.log(topic, msg, t)
        cam = self.cams.get(side)
        if cam is None:
            return
        k = np.asarray(cam.K, float).reshape(3, 3)
        p = np.hstack([k, np.zeros((3, 1))])
        cal = fm.CameraCalibration(timestamp=mk.stamp(t), frame_id=frame_id,
                                   width=int(cam.width), height=int(cam.height),
                                   distortion_model=str(cam.distortion_model or 'plumb_bob'),
                                   D=[float(v) for v in np.ravel(cam.D)],
                                   K=[float(v) for v in k.ravel()],
                                   R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                                   P=[float(v) for v in p.ravel()])
        self.ch.log(f'{DS}/{side}/calibration', cal, t)

    def _tf(self, row: Any, t: int) -> None:
        from foxglove import messages as fm

        pose = [getattr(row, c, math.nan) for c in ('true_x', 'true_y', 'true_yaw')]
        if not all(math.isfinite(float(v)) for v in pose):
            pose = [getattr(row, c, math.nan) for c in ('odom_x', 'odom_y', 'odom_yaw')]
        tfs = []
        if all(math.isfinite(float(v)) for v in pose):
            tfs.append(mk.planar_transform(t, mk.MAP_FRAME, mk.BASE_FRAME, *pose))
        for side, cam in self.cams.items():
            tfs.append(mk.transform(t, mk.BASE_FRAME, self.cam_frame[side], cam.T_base_cam))
        if self.lidar is not None:
            tfs.append(mk.transform(t, mk.BASE_FRAME, self.lidar_frame, self.lidar.T_base_lidar))
        if tfs:
            self.ch.log(f'{DS}/tf', fm.FrameTransforms(transforms=tfs), t)

    def _label_boxes(self, rows: np.ndarray, t: int) -> bytes:
        r = rows.tolist()
        return wire.image_annotations(t, b''.join([self.enc_box[i] for i in r])
                                      + b''.join([self.enc_kp[i] for i in r]))

    def _detections(self, run: Run, f: int, t: int) -> None:
        at, box, score, cls = run.data['arrays']
        idx = at.get(f, _NONE)
        rgba = _rgba(cls[idx])
        texts = b''.join(wire.text(b[0], b[1] - 2, f'{sc:.2f}', c, 11.0)
                         for b, sc, c in zip(box[idx].tolist(), score[idx].tolist(),
                                             rgba.tolist()))
        self.ch.log_raw(f'/fsai/{run.name}/boxes', 'ImageAnnotations', wire.image_annotations(
            t, wire.boxes(box[idx], rgba, 1.0), texts), t)

    def _estimates(self, run: Run, f: int, t: int) -> None:
        for tier in run.data['tiers']:
            base = f'/fsai/{run.name}/{_c(tier)}'
            m = run.data['by_tier'][tier]
            idx = m['at'].get(f, _NONE).tolist()
            parts = b''.join([m['cones'][k] for k in idx])
            segs = b''.join([m['segs'][k] for k in idx])
            if segs:     # estimate -> the label's true position, 5 cm above the ground
                parts += wire.line_of(wire.LINE_LIST, segs, (1.0, 1.0, 1.0, 1.0), 0.04)
            self.ch.log_raw(f'{base}/cones', 'SceneUpdate',
                            _scene(t, mk.BASE_FRAME, 'estimates', parts), t)
            if 'left' in self.sides:
                self.ch.log_raw(f'{base}/errors', 'ImageAnnotations', wire.image_annotations(
                    t, texts=b''.join([m['texts'][k] for k in idx])), t)
            err = m['err'][idx] if idx else m['err'][:0]
            good = err[np.isfinite(err)]
            if len(good):
                self.error_topics[f'{base}/error'] = f'{run.name} {tier}'
                self.ch.log_json(f'{base}/error', ERROR_SCHEMA, {
                    'avg_error_pct': round(float(100 * good.mean()), 4),
                    'max_error_pct': round(float(100 * good.max()), 4), 'n': int(len(good))}, t)

    def history(self, t_until: int) -> None:
        """SLAM maps over time: each stored step up to ``t_until`` not yet logged."""
        for run in self.runs:
            if run.kind != 'slam':
                continue
            for v, item in run.data['variants'].items():
                h = item.get('history')
                if h is None or not len(h):
                    continue
                if '_steps' not in item:
                    item['_steps'] = list(_by_frame(h['t_ns'].to_numpy()).items())
                    item['_enc'] = _per_row(_cones(h['x'].to_numpy(float),
                                                   h['y'].to_numpy(float),
                                                   h['cls'].to_numpy(object)),
                                            np.ones(len(h), bool))
                    item['_next'] = 0
                steps, k = item['_steps'], item['_next']
                enc = item['_enc']
                while k < len(steps) and steps[k][0] <= t_until:
                    ts, idx = steps[k]
                    self.ch.log_raw(f'/fsai/{run.name}/{_c(v)}/map', 'SceneUpdate',
                                    _scene(ts, mk.MAP_FRAME, 'map',
                                           b''.join([enc[i] for i in idx.tolist()])), ts)
                    k += 1
                item['_next'] = k


def _c(name: str) -> str:
    from fsai_tools.foxglove.runs import channel_part
    return channel_part(name)


def _rel_error(est: pd.DataFrame) -> np.ndarray:
    if 'rel_error' in est:
        return est['rel_error'].to_numpy(float)
    if 'range' in est and 'true_range' in est:
        tr = est['true_range'].to_numpy(float)
        return np.abs(est['range'].to_numpy(float) - tr) / tr
    return np.full(len(est), np.nan)


def _per_row(buf: bytes, mask: np.ndarray) -> list[bytes]:
    """Records encoded for the rows where mask holds, spread to one bytes object per row
    (b'' elsewhere)."""
    recs = iter(wire.split(buf, int(mask.sum())))
    return [next(recs) if m else b'' for m in mask.tolist()]


def export_foxglove(dataset: Path, out: Path, runs: list[Path] | tuple[Path, ...] = (),
                    force: bool = False, progress: bool = True,
                    log: Callable[[str], None] | None = None) -> ExportSummary:
    """Write ``out`` (MCAP) and ``FILE.layout.json`` beside it from a dataset and run folders.

    Both are refused before any work when they exist (without ``force``) or overlap an input;
    a run made from another dataset is refused in one line naming both.
    """
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    from fsai_tools.progress import progress_bar

    start = time.perf_counter()
    out, lay = Path(out), layout_path(Path(out))
    inputs = [Path(dataset), *map(Path, runs)]
    check_output(out, force, inputs, 'file', FoxgloveError)
    check_output(lay, force, inputs, 'file', FoxgloveError)
    ds = Dataset(dataset)
    if not len(ds.frames):
        raise DatasetError(f'{dataset}: no frames to export')
    found = find_runs(list(map(Path, runs)))
    for r in found:
        check_run(ds.root, r)
    for r in found:
        load(r)
    frames = ds.frames.sort_values(['t_ns', 'frame'], kind='stable')
    t0 = int(frames['t_ns'].iloc[0])
    # the layout's context is the outer one: the MCAP is renamed into place first, so a
    # failure between the two renames never leaves a layout without its file
    with atomic_output(lay, force, inputs, 'file', FoxgloveError) as tmp_lay, \
            atomic_output(out, force, inputs, 'file', FoxgloveError) as tmp_mcap:
        ctx = foxglove.Context()
        # uncompressed chunks: JPEG and PNG do not compress, clouds by about 10 % (LZ4 doubled
        # the time of writing the demo's file for 7 % of its size)
        opts = MCAPWriteOptions(compression=None, profile='', chunk_size=4 << 20)
        writer = foxglove.open_mcap(tmp_mcap, allow_overwrite=True, context=ctx,
                                    writer_options=opts)
        try:
            ch = _Channels(ctx)
            job = _Export(ds, found, ch)
            job.statics(t0)
            bar = progress_bar(frames.itertuples(index=False), enabled=progress,
                               total=len(frames), desc='export foxglove', unit='frame')
            for row in bar:
                job.history(int(row.t_ns))
                job.frame(row)
            job.history(np.iinfo(np.int64).max)
        finally:
            writer.close()
        img = f'{DS}/left/image' if f'{DS}/left/image' in ch.counts else f'{DS}/left/image_raw'
        doc = layout(ch.schemas, img, f'{DS}/left/calibration', job.error_topics)
        tmp_lay.write_text(json.dumps(doc, indent=1) + '\n')
    summary = ExportSummary(out, lay, len(frames), [f'{r.name} ({r.kind})' for r in found],
                            dict(ch.counts), time.perf_counter() - start)
    if log is not None:
        for line in summary.lines():
            log(line)
    return summary
