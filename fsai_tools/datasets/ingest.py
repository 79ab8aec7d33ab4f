"""``fsai ingest``: bags and image sets into a dataset (see DESIGN.md, "The dataset on disk")."""

from __future__ import annotations

import math
import weakref
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fsai_tools import cones as cone_defs
from fsai_tools.progress import on_terminal, progress_bar
from fsai_tools.datasets import cdr, decode
from fsai_tools.datasets import msgtypes as mt
from fsai_tools.datasets.bags import BagError, BagSource
from fsai_tools.datasets.dataset import (FRAME_COLUMNS, DatasetWriter, label_columns,
                                         normalize_labels, utc_iso)
from fsai_tools.datasets.tables import lexsort_rows
from fsai_tools.datasets.labels import IMAGE_SUFFIXES, LabelledImage, read_labels
from fsai_tools.datasets.mapcsv import read_map, write_map
from fsai_tools.datasets.packets import PACKET_TYPES, frame_of, make_decoder
from fsai_tools.datasets.sync import FrameSync, PendingFrame
from fsai_tools.datasets.topics import TopicPlan, plan_topics
from fsai_tools.datasets.truth import TruthBuilder
from fsai_tools.errors import FsaiError, UsageError
from fsai_tools.outputs import check_output
from fsai_tools.geometry import geodetic_to_enu, interpolate_poses, yaw_of_quat
from fsai_tools.rig import (Lidar, Rig, RigError, baseline_from_info, camera_from_info,
                            default_rig, load_rig)
from fsai_tools.geometry import make_T

# frames.parquet's columns as a frame's row holds them (a camera frame), before the poses
_ROW_COLUMNS = [c for c in FRAME_COLUMNS if not c.startswith(('odom_', 'true_'))]

@dataclass
class IngestOptions:
    """What ``fsai ingest`` was asked to do."""

    out: Path
    rig: Path | None = None
    map_csv: Path | None = None
    labels: Path | None = None
    static_csv: Path | None = None
    overrides: dict[str, str | None] = field(default_factory=dict)
    tolerance_ms: float = 20.0
    require: tuple[str, ...] = ()
    skip_bad: bool = False
    force: bool = False
    progress: bool = True
    label_range_m: float = 40.0
    follow_symlinks: bool = False
    frames_from: str | None = None        # 'left' or 'lidar'; None: left when there is a camera
    lidar_calibration: Path | None = None
    lidar_model: str | None = None
    point_fields: str | None = None       # KITTI velodyne/*.bin columns (default x,y,z,intensity)
    classes: Path | None = None           # KITTI label types -> classes (YAML)
    sources: tuple[Path, ...] = ()

    def inputs(self) -> tuple[Path, ...]:
        """Every path read: the output may never be, contain or lie inside one of them."""
        named = (self.rig, self.map_csv, self.labels, self.static_csv, self.lidar_calibration,
                 self.classes)
        return (*self.sources, *(Path(p) for p in named if p is not None))


@dataclass
class IngestReport:
    """What was found, used and skipped."""

    out: Path
    counts: Counter = field(default_factory=Counter)
    topics: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """What ``ingest --json`` writes."""
        return {'out': str(self.out), 'counts': dict(self.counts), 'topics': self.topics,
                'notes': self.notes}

    def lines(self) -> list[str]:
        """A human summary."""
        c = self.counts
        out = [f'dataset {self.out}: {c["frames"]} frames ({c["frames_with_right"]} with right '
               f'image, {c["frames_with_cloud"]} with cloud), {c["labels"]} labels, '
               f'{c["odometry"]} odometry and {c["truth_poses"]} true poses']
        for role, topic in self.topics.items():
            out.append(f'  {role:12s} {topic}')
        skipped = {k: v for k, v in c.items() if k.startswith(('skipped_', 'dropped_', 'bad_',
                                                                'empty_', 'recovered', 'lost_'))
                   and v}
        for k, v in sorted(skipped.items()):
            out.append(f'  {k.replace("_", " ")}: {v}')
        out += [f'  note: {n}' for n in self.notes]
        return out


class IngestError(FsaiError):
    """Ingest cannot produce a dataset from this input."""


def _stamp(msg: Any) -> int:
    """Header stamp (ns) of a message, as rosbags gives it or as :mod:`cdr` reads it."""
    return msg.stamp_ns if isinstance(msg, cdr.CompressedBytes) else decode.stamp_ns(msg.header)


def _tf_tree(transforms: dict[tuple[str, str], np.ndarray], root: str) -> dict[str, np.ndarray]:
    """T_root_frame for every frame reachable from root through parent->child edges."""
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (parent, child), t in transforms.items():
        edges.setdefault(parent, []).append((child, t))
        edges.setdefault(child, []).append((parent, np.linalg.inv(t)))
    out = {root: np.eye(4)}
    todo = [root]
    while todo:
        frame = todo.pop()
        for nxt, t in edges.get(frame, []):
            if nxt not in out:
                out[nxt] = out[frame] @ t
                todo.append(nxt)
    return out


class _BagIngest:
    """State of one bag ingest."""

    def __init__(self, sources: list[Path], opts: IngestOptions) -> None:
        self.opts = opts
        self.report = IngestReport(opts.out)
        self.c = self.report.counts
        self.source = BagSource(sources, skip_bad=opts.skip_bad)
        self.plan: TopicPlan = plan_topics(self.source.topics, opts.overrides)
        self.lidar_frames = opts.frames_from == 'lidar' or (
            opts.frames_from is None and self.plan.left is None and self.plan.lidar is not None)
        if self.lidar_frames:
            self._lidar_only_plan(sources)
        self.report.topics = self.plan.describe()
        self.packets = None
        if self.plan.lidar and self.source.topics[self.plan.lidar].msgtype in PACKET_TYPES:
            self.packets = make_decoder(self.source.topics[self.plan.lidar].msgtype,
                                        self.plan.lidar, opts.lidar_calibration,
                                        opts.lidar_model, opts.skip_bad)
        if self.plan.left is None and not self.lidar_frames:
            have = ', '.join(f'{n} ({t.msgtype})' for n, t in self.source.topics.items()) or 'none'
            msg = (f'{sources[0]}: no image topic (sensor_msgs/Image or CompressedImage) found; '
                   f'topics: {have}; name one with --left'
                   + (', or make a frame per LiDAR sweep with --frames-from lidar'
                      if self.plan.lidar else ''))
            raise BagError(msg)
        for req in opts.require:
            role = {'right': self.plan.right, 'lidar': self.plan.lidar}.get(req, 'x')
            if role is None:
                msg = f'{sources[0]}: --require {req} but the bag has no {req} topic'
                raise BagError(msg)
        self.infos: dict[str, Any] = {}
        self.tf: dict[tuple[str, str], np.ndarray] = {}
        self.cloud_frame = ''
        self.sizes: dict[str, tuple[int, int]] = {}
        self.odom_rows: list[tuple[int, str, tuple[float, ...]]] = []  # t_ns, source, values
        self.label_msgs: dict[int, list[Any]] = {}
        self.truth_cones: list[tuple[int, list[tuple[str, float, float]]]] = []
        self.map_rows: list[tuple[str, float, float]] | None = None
        self.stack_rows: list[dict[str, Any]] = []
        self.stack_map: list[tuple[str, float, float]] | None = None
        self.fixes: list[tuple[int, float, float, float]] = []
        self.imu: list[tuple[int, float]] = []
        self.frames: list[dict[str, Any]] = []
        self.cloud_files: dict[int, tuple[weakref.ref[np.ndarray], str]] = {}
        self.noted: set[str] = set()
        self.writer: DatasetWriter | None = None
        self.pose_sources = self._pose_sources()

    def _lidar_only_plan(self, sources: list[Path]) -> None:
        """A frame per LiDAR sweep: camera topics are not used."""
        if self.plan.lidar is None:
            msg = (f'{sources[0]}: --frames-from lidar but the bag has no LiDAR topic '
                   f'(PointCloud2, {", ".join(PACKET_TYPES)}); name one with --lidar')
            raise BagError(msg)
        for req in self.opts.require:
            if req == 'right':
                msg = '--require right: frames from LiDAR sweeps have no camera images'
                raise BagError(msg)
        if self.plan.left is not None:
            self.report.notes.append(f'--frames-from lidar: a frame per sweep of '
                                     f'{self.plan.lidar}; camera topics are not used')
        else:
            self.report.notes.append(f'no camera topic: a frame per LiDAR sweep of '
                                     f'{self.plan.lidar} (a LiDAR-only dataset)')
        for role in ('left', 'right', 'left_info', 'right_info', 'labels'):
            setattr(self.plan, role, None)

    # ------------------------------------------------------------------ per message
    def _size_ok(self, side: str, m: Any, w: int, h: int) -> bool:
        """Whether a frame's header size is within the pixel limit and that of the side's
        first frame (which the rig is checked against); else it is counted and skipped."""
        where = f'{m.topic} at t={m.t_ns / 1e9:.3f} s'
        try:
            decode.check_size(w, h, where)
        except decode.ImageSizeError as err:
            self.c[f'skipped_{side}_images_over_pixel_limit'] += 1
            self._note_once(f'over_{side}', str(err))
            return False
        have = self.sizes.setdefault(side, (w, h))
        if have != (w, h):
            self.c[f'skipped_{side}_images_wrong_size'] += 1
            self._note_once(f'size_{side}', f'{where}: {w}x{h} pixels where the recording\'s '
                            f'{side} images are {have[0]}x{have[1]}; such frames are skipped')
            return False
        return True

    def _note_once(self, key: str, note: str) -> None:
        if key not in self.noted:
            self.noted.add(key)
            self.report.notes.append(note)

    def _image_item(self, side: str, m: Any) -> tuple[str, Any] | None:
        if m.msgtype == mt.COMPRESSED:   # a CompressedBytes, or rosbags' message
            size = decode.image_size(m.msg.data)  # from the header: nothing is decoded
            if size is None:
                self.c[f'bad_{side}_images'] += 1
                return None
            kind, w, h = size
            if kind == 'bmp':  # a CompressedImage is JPEG or PNG
                self.c[f'bad_{side}_images'] += 1
                return None
            if not self._size_ok(side, m, w, h):
                return None
            return kind, m.msg.data
        try:
            arr, enc = decode.image_array(m.msg)
        except decode.DecodeError:
            self.c[f'bad_{side}_images'] += 1
            return None
        if not self._size_ok(side, m, arr.shape[1], arr.shape[0]):
            return None
        return enc, arr

    def _fast_readers(self) -> dict[str, Any]:
        """The direct CDR readers for this bag (:mod:`cdr`): those of labels, clouds, camera
        infos and cone arrays only where every recording defines them as they are read."""
        fast = dict(cdr.FAST)
        stores = self.source.typestores()
        if stores:
            checked = [cdr.checked_readers(ts.fielddefs) for ts in stores]
            fast.update({k: v for k, v in checked[0].items() if all(k in c for c in checked)})
        return fast

    def _pose_sources(self) -> dict[str, str]:
        """Pose topics to their odometry source, where no earlier branch of
        :meth:`_on_message` takes the topic (the bulk of a bag's messages: tried first)."""
        p = self.plan
        before = {p.left, p.right, p.lidar, p.left_info, p.right_info, p.tf_static}
        out: dict[str, str] = {}
        for topic, source in ((p.odom, 'odom'), (p.truth_pose, 'truth'),
                              (p.stack_pose, 'recorded')):   # a later role wins, as before
            if topic is not None and topic not in before:
                out[topic] = source
        return out

    def _on_pose(self, m: Any) -> None:
        """An odometry, pose or true-pose message: one row of the odometry table."""
        p, msg = self.plan, m.msg
        source = self.pose_sources.get(m.topic) or {
            p.odom: 'odom', p.truth_pose: 'truth', p.stack_pose: 'recorded'}[m.topic]
        if isinstance(msg, cdr.OdometryRow):    # read directly from its bytes
            self.odom_rows.append((msg.stamp_ns, source, msg.values))
            return
        if m.msgtype in (mt.POSE_STAMPED, mt.POSE_COV_STAMPED):
            pose = msg.pose.pose if m.msgtype == mt.POSE_COV_STAMPED else msg.pose
            t, row = decode.stamp_ns(msg.header), decode.pose_row(pose)
        else:
            t, row = decode.stamp_ns(msg.header), decode.odometry_row(msg)
        self.odom_rows.append((t, source, tuple(row.get(c, np.nan) for c in cdr.ODOM_VALUES)))

    def _on_message(self, m: Any, sync: FrameSync) -> None:
        if m.topic in self.pose_sources:
            self._on_pose(m)
            return
        p, msg = self.plan, m.msg
        if m.topic == p.left:
            item = self._image_item('left', m)
            if item is not None:
                sync.add_left(_stamp(msg), item)
        elif m.topic == p.right:
            item = self._image_item('right', m)
            if item is not None:
                sync.add('right', _stamp(msg), item)
        elif m.topic == p.lidar and self.packets is not None:
            for sw in self.packets.feed(msg, m.t_ns):
                self._on_sweep(sw, sync)
        elif m.topic == p.lidar:
            try:
                pts, dropped = decode.cloud_array(msg)
            except decode.DecodeError:
                self.c['bad_clouds'] += 1
                return
            self.cloud_frame = self.cloud_frame or msg.header.frame_id
            self.c['dropped_nan_points'] += dropped
            if len(pts) == 0:
                self.c['empty_clouds'] += 1
            if self.lidar_frames:
                self._lidar_frame(decode.stamp_ns(msg.header), pts)
            else:
                sync.add('cloud', decode.stamp_ns(msg.header), pts)
        elif m.topic in (p.left_info, p.right_info):
            self.infos.setdefault('left' if m.topic == p.left_info else 'right', msg)
        elif m.topic == p.tf_static:
            for tr in msg.transforms:
                self.tf[(tr.header.frame_id.lstrip('/'), tr.child_frame_id.lstrip('/'))] = \
                    decode.transform_matrix(tr.transform)
        elif m.topic in (p.odom, p.truth_pose, p.stack_pose):
            self._on_pose(m)
        elif m.topic == p.labels:
            if isinstance(msg, cdr.LabelRows):    # read directly from its bytes
                self.label_msgs[msg.stamp_ns] = msg.rows
            else:
                self.label_msgs[decode.stamp_ns(msg.header)] = list(msg.labels)
        elif m.topic == p.truth_map:
            if m.msgtype == mt.FSDS_TRACK:
                self.map_rows = [(cone_defs.class_from_fsds(c.color), c.location.x, c.location.y)
                                 for c in msg.track]
            else:
                self.map_rows = decode.cone_array_rows(msg)
        elif m.topic == p.truth_cones:
            self.truth_cones.append((decode.stamp_ns(msg.header), decode.cone_array_rows(msg)))
        elif m.topic == p.stack_map:
            self.stack_map = decode.cone_array_rows(msg)
        elif m.topic in p.stack_cones:
            t = decode.stamp_ns(msg.header)
            for cls, x, y in decode.cone_array_rows(msg):
                self.stack_rows.append({'t_ns': t, 'topic': m.topic, 'cls': cls, 'x': x, 'y': y,
                                        'frame_id': msg.header.frame_id})
        elif m.topic == p.navsat:
            if msg.status.status >= 0 and math.isfinite(msg.latitude):
                self.fixes.append((decode.stamp_ns(msg.header), msg.latitude, msg.longitude,
                                   msg.altitude))
        elif m.topic == p.imu:
            o = msg.orientation
            self.imu.append((decode.stamp_ns(msg.header), yaw_of_quat((o.x, o.y, o.z, o.w))))

    def _on_sweep(self, sw: Any, sync: FrameSync) -> None:
        """A sweep decoded from packets: a frame of its own, or attached to a camera frame."""
        self.cloud_frame = self.cloud_frame or sw.frame_id
        self.c['sweeps_decoded'] += 1
        if len(sw.points) == 0:
            self.c['empty_clouds'] += 1
        if self.lidar_frames:
            self._lidar_frame(sw.stamp_ns, sw.points)
        else:
            sync.add('cloud', sw.stamp_ns, sw.points)

    def _lidar_frame(self, t_ns: int, pts: np.ndarray) -> None:
        """A frame of a LiDAR-only dataset: the sweep, stamped at its start."""
        idx = len(self.frames)
        rel = f'clouds/{idx:06d}.npy'
        self.writer.save_array(rel, pts)
        self.frames.append({'frame': idx, 't_ns': int(t_ns), 'left': '', 'left_encoding': '',
                            'right': '', 'right_encoding': '', 'cloud': rel,
                            'dt_right_ms': np.nan, 'dt_cloud_ms': 0.0})
        self.c['frames_with_cloud'] += 1

    # ------------------------------------------------------------------ frames
    def _write_image(self, writer: DatasetWriter, side: str, frame: int, item: tuple[str, Any]
                     ) -> tuple[str, str]:
        enc, data = item
        if enc in ('jpg', 'png'):
            rel = f'images/{side}/{frame:06d}.{enc}'
            writer.write_bytes(rel, data)
            return rel, enc
        rel = f'images/{side}/{frame:06d}.npy'
        writer.save_array(rel, data)
        return rel, enc

    def _finish_frame(self, writer: DatasetWriter, f: PendingFrame) -> None:
        has_right, has_cloud = 'right' in f.best, 'cloud' in f.best
        if ('right' in self.opts.require and not has_right) or (
                'lidar' in self.opts.require and not has_cloud):
            self.c['dropped_incomplete_frames'] += 1
            return
        idx = len(self.frames)
        left, left_enc = self._write_image(writer, 'left', idx, f.left)
        row = {'frame': idx, 't_ns': f.t_ns, 'left': left, 'left_encoding': left_enc,
               'right': '', 'right_encoding': '', 'cloud': '', 'dt_right_ms': np.nan,
               'dt_cloud_ms': np.nan}
        if has_right:
            row['right'], row['right_encoding'] = self._write_image(writer, 'right', idx,
                                                                    f.best['right'][2])
            row['dt_right_ms'] = f.best['right'][1] / 1e6
            self.c['frames_with_right'] += 1
        if has_cloud:
            row['cloud'] = self._cloud_file(writer, idx, f.best['cloud'][2])
            row['dt_cloud_ms'] = f.best['cloud'][1] / 1e6
            self.c['frames_with_cloud'] += 1
        # the nearest sweep beyond the tolerance, kept for calib-check (tiers use 'cloud' only)
        row['cloud_in_tolerance'] = has_cloud
        row['nearest_cloud'], row['dt_nearest_cloud_ms'] = row['cloud'], row['dt_cloud_ms']
        far = f.beyond_tolerance('cloud')
        if far is not None:
            row['nearest_cloud'] = self._cloud_file(writer, idx, far[1])
            row['dt_nearest_cloud_ms'] = far[0] / 1e6
        self.frames.append(row)

    def _cloud_file(self, writer: DatasetWriter, frame: int, pts: np.ndarray) -> str:
        """The file of a sweep, written once: named after the first frame that uses it; later
        frames given the same sweep (a camera faster than the LiDAR, or a sweep beyond the
        tolerance kept as the nearest) refer to that file."""
        key = id(pts)
        have = self.cloud_files.get(key)
        if have is not None and have[0]() is pts:
            return have[1]
        rel = f'clouds/{frame:06d}.npy'
        writer.save_array(rel, pts)
        self.cloud_files[key] = (weakref.ref(pts), rel)
        if len(self.cloud_files) > 256:   # sweeps no pending frame can still be given
            self.cloud_files = {k: v for k, v in self.cloud_files.items() if v[0]() is not None}
        self.c['cloud_files'] += 1
        return rel

    # ------------------------------------------------------------------ rig
    def _rig(self) -> Rig:
        if self.lidar_frames and self.opts.rig is None:
            return self._lidar_rig()
        if self.opts.rig is not None:
            rig = load_rig(self.opts.rig)
            src = f'--rig {self.opts.rig}'
        elif 'left' in self.infos:
            rig = self._rig_from_bag()
            src = 'the bag'
        else:
            rig = default_rig()
            src = 'the default rig'
            self.report.notes.append('no camera_info in the bag: using the default ZED 2i + VLP16 '
                                     'rig; pass --rig RIG.yaml with the real calibration')
        for side, (w, h) in self.sizes.items():
            if getattr(rig, side) is None:
                if side == 'right':
                    self.report.notes.append(f'rig from {src} has no right camera: right images '
                                             'are kept but stereo steps will skip')
                continue
            rig.check_image_size(side, w, h, f'{self.plan.left if side == "left" else self.plan.right}')
        return rig

    def _lidar_model(self) -> str:
        """The LiDAR's model: the packet decoder's, else the VLP16 the default rig holds."""
        return getattr(self.packets, 'model', None) or (
            'Pandar40P' if self.packets is not None else 'VLP16')

    def _lidar_rig(self) -> Rig:
        """The LiDAR of a LiDAR-only dataset, mounted as /tf_static says (else at base_link)."""
        tree = _tf_tree(self.tf, 'base_link')
        lid = self.cloud_frame.lstrip('/') or 'lidar'
        model = self._lidar_model()
        if lid in tree:
            return Rig(name='from-bag', lidar=Lidar(tree[lid], model, lid))
        self.report.notes.append(f'no /tf_static chain from base_link to LiDAR frame {lid!r}: '
                                 'base_link is taken as the LiDAR frame; pass --rig with '
                                 'lidar.T_base_lidar for the real mounting')
        return Rig(name='lidar-only', lidar=Lidar(np.eye(4), model, lid))

    def _rig_from_bag(self) -> Rig:
        tree = _tf_tree(self.tf, 'base_link')
        if len(tree) == 1 and 'base_footprint' in {f for pair in self.tf for f in pair}:
            tree = _tf_tree(self.tf, 'base_footprint')
        rig = Rig(name='from-bag')
        info = self.infos['left']
        fid = info.header.frame_id.lstrip('/')
        if fid not in tree:
            msg = (f'{self.plan.left_info}: no /tf_static chain from base_link to camera frame '
                   f'{fid!r}; pass --rig RIG.yaml')
            raise RigError(msg)
        rig.left = camera_from_info(info, tree[fid], fid)
        if 'right' in self.infos:
            rinfo = self.infos['right']
            rfid = rinfo.header.frame_id.lstrip('/')
            if rfid in tree and rfid != fid:
                t_right = tree[rfid]
            else:
                b = baseline_from_info(rinfo)
                if b <= 0:
                    msg = (f'{self.plan.right_info}: no tf for {rfid!r} and P[3] gives no baseline; '
                           'pass --rig RIG.yaml')
                    raise RigError(msg)
                t_right = tree[fid] @ make_T(np.eye(3), [b, 0.0, 0.0])
            rig.right = camera_from_info(rinfo, t_right, rfid)
        lid = self.cloud_frame.lstrip('/')
        if lid and lid in tree:
            rig.lidar = Lidar(tree[lid], self._lidar_model(), lid)
        elif self.plan.lidar:
            self.report.notes.append(f'no /tf_static chain from base_link to LiDAR frame {lid!r}: '
                                     'the rig has no LiDAR; pass --rig to use the clouds')
        return rig

    # ------------------------------------------------------------------ run
    def run(self) -> IngestReport:
        try:
            return self._run()
        except FsaiError as err:
            damaged = [r for r in self.source.stats.recovered if 'damaged' in r]
            if damaged:  # say what the salvage lost: it may be why nothing usable is left
                raise type(err)(f'{err} (after salvaging {damaged[0]})') from None
            raise

    def _run(self) -> IngestReport:
        opts = self.opts
        given = [o for o, v in (('--labels', opts.labels), ('--static', opts.static_csv)) if v]
        if self.plan.labels and given:
            msg = (f'{given[0]}: {self.source.paths[0]} has a labels topic ({self.plan.labels}) '
                   f'whose labels are used; {given[0]} would be ignored: drop it')
            raise UsageError(msg)
        total = sum(self.source.topics[t].count for t in self.plan.topics())
        sync = FrameSync(int(opts.tolerance_ms * 1e6))
        # Files are written as frames complete: a writer thread's hand-offs cost more CPU
        # than the writes it would overlap (the bag's bytes are already mapped, not read).
        with DatasetWriter(opts.out, force=opts.force, inputs=opts.inputs(),
                           background=False) as writer:
            self.writer = writer
            bar = (progress_bar(total=total, unit='msg', desc='ingest')
                   if opts.progress and on_terminal() else None)   # (no tqdm import unseen)
            with self.source:
                n = 0
                start_ns = 0                # the recording's first message (set below)
                for m in self.source.messages(self.plan.topics(), self._fast_readers()):
                    if n == 0:
                        start_ns = m.t_ns
                    self._on_message(m, sync)
                    if sync.pending and sync.pending[0].t_ns < m.t_ns - sync.tol_ns - sync.slack_ns:
                        for f in sync.release(m.t_ns):
                            self._finish_frame(writer, f)
                    n += 1
                    if n % 64 == 0 and bar is not None:
                        bar.update(64)
                for sw in self.packets.finish() if self.packets is not None else []:
                    self._on_sweep(sw, sync)
                for f in sync.release(None):
                    self._finish_frame(writer, f)
            if bar is not None:
                bar.close()
            if self.packets is not None:
                self.c['packets_decoded'] = self.packets.stats.packets
                self.c['bad_packets_skipped'] = self.packets.stats.bad_packets
                self.report.notes += self.packets.stats.examples[:3]
            self.c['duplicate_left_stamps'] += sync.duplicates
            self.report.notes += sync.tolerance_warnings()
            if not self.frames:
                msg = (f'{self.source.paths[0]}: no usable frame on '
                       f'{self.plan.lidar if self.lidar_frames else self.plan.left}')
                raise IngestError(msg)
            rig = self._rig()
            frames = self._frame_table()
            odom = self._odometry()
            self._frame_poses(frames, odom)
            labels = self._labels(frames, rig, writer)
            self._stack_outputs(frames, writer)
            self.c['frames'] = len(frames['frame'])
            self.c['labels'] = len(labels['label'])
            sources = np.asarray(odom['source'], dtype=object)
            self.c['odometry'] = int((sources == 'odom').sum())
            self.c['truth_poses'] = int((sources == 'truth').sum())
            self.c['recovered_files'] = len(self.source.stats.recovered)
            self.c['bad_messages_skipped'] = self.source.stats.bad_messages
            self.c['skipped_damaged_chunks'] = self.source.stats.damaged_chunks
            self.c['skipped_damaged_records'] = self.source.stats.damaged_records
            self.c['lost_damaged_messages'] = self.source.stats.lost_messages
            self.report.notes += [f'recovered {r}' for r in self.source.stats.recovered]
            meta = {'kind': 'bag', 'sources': [str(p) for p in self.source.paths],
                    'topics': self.report.topics, 'counts': dict(self.c),
                    'notes': self.report.notes, 'tolerance_ms': opts.tolerance_ms,
                    'truth': self.truth_sources,
                    'frames_from': 'lidar' if self.lidar_frames else 'left',
                    **({'cloud_frame': frame_of(self.source.topics[self.plan.lidar].msgtype)}
                       if self.plan.lidar else {}),
                    'start_time': utc_iso(start_ns)}
            writer.commit(meta, frames, labels, odom, rig)
        return self.report

    def _frame_table(self) -> Any:
        """The frames as columns (a camera frame's rows hold every column), else a table."""
        if all(len(r) == len(_ROW_COLUMNS) for r in self.frames) and all(
                c in self.frames[0] for c in _ROW_COLUMNS):
            cols: dict[str, Any] = {}
            for c in _ROW_COLUMNS:
                vals = [r[c] for r in self.frames]
                cols[c] = vals if isinstance(vals[0], str) else np.array(vals)
            return cols
        import pandas as pd

        return pd.DataFrame(self.frames)

    def _odometry(self) -> Any:
        """The odometry rows as columns sorted by source and time (a table when empty)."""
        rows = list(self.odom_rows)
        if self.fixes:
            fx = np.array(self.fixes, dtype=float)
            origin = (fx[0, 1], fx[0, 2], fx[0, 3])
            self.enu_origin = origin
            enu = geodetic_to_enu(fx[:, 1], fx[:, 2], fx[:, 3], origin)
            if self.imu:
                im = np.array(self.imu, dtype=float)
                idx = np.clip(np.searchsorted(im[:, 0], fx[:, 0]), 0, len(im) - 1)
                yaw = im[idx, 1]
            else:
                yaw = np.full(len(fx), np.nan)
                self.report.notes.append('NavSatFix without an orientation source: true heading '
                                         'unknown')
            nan = np.nan
            for i in range(len(fx)):
                rows.append((int(fx[i, 0]), 'truth', (enu[i, 0], enu[i, 1], enu[i, 2], nan, nan,
                                                      nan, nan, yaw[i], *(nan,) * 6)))
        if not rows:
            import pandas as pd

            return pd.DataFrame(columns=['t_ns', 'source'])
        t_ns = np.array([r[0] for r in rows], dtype=np.int64)
        source = np.array([r[1] for r in rows], dtype=object)
        values = np.array([r[2] for r in rows], dtype=float).reshape(len(rows), -1)
        order = lexsort_rows([source, t_ns])
        out: dict[str, Any] = {'t_ns': t_ns[order], 'source': source[order].tolist()}
        for i, c in enumerate(cdr.ODOM_VALUES):
            out[c] = np.ascontiguousarray(values[order, i])
        return out

    def _frame_poses(self, frames: Any, odom: Any) -> None:
        src_col = np.asarray(odom['source'], dtype=object) if len(odom['source']) else None
        for src, prefix in (('odom', 'odom'), ('truth', 'true')):
            sel = src_col == src if src_col is not None else None
            t, x, y, yaw = (np.asarray(odom[k])[sel] if sel is not None else np.array([])
                            for k in ('t_ns', 'x', 'y', 'yaw'))
            poses = interpolate_poses(np.asarray(frames['t_ns']), t, x, y, yaw)
            frames[f'{prefix}_x'], frames[f'{prefix}_y'], frames[f'{prefix}_yaw'] = poses.T

    def _labels(self, frames: Any, rig: Rig, writer: DatasetWriter) -> Any:
        builder = TruthBuilder(rig, self.opts.label_range_m)
        self.truth_sources: list[str] = []
        if self.label_msgs:
            self.truth_sources.append(f'labels topic {self.plan.labels}')
            rows: Any = builder.label_columns(frames, self.label_msgs) or []
            self.c['skipped_label_msgs_without_frame'] = builder.unmatched
        else:
            import pandas as pd

            table = frames if not isinstance(frames, dict) else pd.DataFrame(frames)
            cone_map = self._map()
            if cone_map is not None:
                write_map(writer.path('map.csv'), cone_map)
            boxes = None
            if self.opts.labels is not None:
                boxes = read_labels(self.opts.labels, follow_symlinks=self.opts.follow_symlinks)
                self.truth_sources.append(f'boxes from {self.opts.labels}')
            static = None
            if self.opts.static_csv is not None:
                static = builder.read_static(self.opts.static_csv)
                self.truth_sources.append(f'static distances from {self.opts.static_csv}')
            if cone_map is not None:
                self.truth_sources.append('map + true pose')
            elif self.truth_cones:
                self.truth_sources.append(f'visible cones topic {self.plan.truth_cones}')
            if isinstance(cone_map, dict):
                cone_map = pd.DataFrame(cone_map)
            rows = builder.from_positions(table, cone_map, static, self.truth_cones, boxes)
            self.c['skipped_label_files_without_frame'] = builder.unmatched
        if self.label_msgs and (self.map_rows is not None or self.opts.map_csv is not None):
            cone_map = self._map()
            if self.opts.map_csv is None:
                cone_map = builder.remap_map_ids(rows, frames, cone_map)
            write_map(writer.path('map.csv'), cone_map)
        if isinstance(rows, dict):
            return label_columns(rows)
        return normalize_labels(rows)  # commit keeps an already normal table as it is

    def _map(self) -> Any:
        """The cone map: --map's table, or the map topic's cones as columns; None."""
        if self.opts.map_csv is not None:
            cone_map = read_map(self.opts.map_csv)
            if 'lat' in cone_map:
                if not self.fixes:
                    msg = f'{self.opts.map_csv}: a latitude/longitude map needs a NavSatFix topic'
                    raise IngestError(msg)
                enu = geodetic_to_enu(cone_map['lat'], cone_map['lon'],
                                      np.full(len(cone_map), self.enu_origin[2]), self.enu_origin)
                cone_map['x'], cone_map['y'] = enu[:, 0], enu[:, 1]
            return cone_map
        if self.map_rows is not None:
            return {'cone_id': np.arange(len(self.map_rows)),
                    'cls': [r[0] for r in self.map_rows],
                    'x': np.array([r[1] for r in self.map_rows], dtype=float),
                    'y': np.array([r[2] for r in self.map_rows], dtype=float)}
        return None

    def _stack_outputs(self, frames: Any, writer: DatasetWriter) -> None:
        from fsai_tools.datasets import tables

        if self.stack_rows:
            rows = self.stack_rows
            df: dict[str, Any] = {
                't_ns': np.array([r['t_ns'] for r in rows], dtype=np.int64),
                'topic': [r['topic'] for r in rows], 'cls': [r['cls'] for r in rows],
                'x': np.array([r['x'] for r in rows], dtype=float),
                'y': np.array([r['y'] for r in rows], dtype=float),
                'frame_id': [r['frame_id'] for r in rows]}
            t = np.asarray(frames['t_ns'])
            idx = np.clip(np.searchsorted(t, df['t_ns']), 1, len(t) - 1) if len(t) > 1 \
                else np.zeros(len(rows), int)
            if len(t) > 1:
                prev_closer = np.abs(t[idx - 1] - df['t_ns']) < np.abs(t[idx] - df['t_ns'])
                idx = np.where(prev_closer, idx - 1, idx)
            df['frame'] = np.asarray(frames['frame'])[idx].astype(np.int64)
            df['dt_ms'] = (df['t_ns'] - t[idx]) / 1e6
            tables.write_parquet(writer.path('recorded_cones.parquet'), df,
                                 {'topic': tables.STR, 'cls': tables.STR,
                                  'frame_id': tables.STR})
            self.c['recorded_cones'] = len(rows)
        if self.stack_map:
            m = self.stack_map
            write_map(writer.path('recorded_map.csv'), {
                'cls': [r[0] for r in m], 'x': np.array([r[1] for r in m], dtype=float),
                'y': np.array([r[2] for r in m], dtype=float)})
            self.c['recorded_map_cones'] = len(self.stack_map)


# ---------------------------------------------------------------------- image sets

def _image_set(source: Path, opts: IngestOptions) -> IngestReport:
    import cv2
    import pandas as pd

    report = IngestReport(opts.out)
    recs: list[LabelledImage] = read_labels(source, follow_symlinks=opts.follow_symlinks)
    rig = load_rig(opts.rig) if opts.rig else None
    frames, rows = [], []
    noted: set[str] = set()

    def skip(key: str, note: str) -> None:
        report.counts[key] += 1
        if key not in noted:
            noted.add(key)
            report.notes.append(note)

    with DatasetWriter(opts.out, force=opts.force, inputs=opts.inputs()) as writer:
        for rec in progress_bar(recs, desc='ingest', unit='img', enabled=opts.progress):
            if rec.image is None or not rec.image.is_file():
                report.counts['skipped_labels_without_image'] += 1
                continue
            data = rec.image.read_bytes()
            size = decode.image_size(data)  # from the header, before any decode
            if size is None:
                report.counts['bad_left_images'] += 1
                continue
            kind, w, h = size
            try:
                decode.check_size(w, h, str(rec.image))
            except decode.ImageSizeError as err:
                skip('skipped_images_over_pixel_limit', str(err))
                continue
            if rig is not None:
                rig.check_image_size('left', w, h, str(rec.image))
            elif rec.width and (w, h) != (rec.width, rec.height):
                skip('skipped_images_wrong_size', f'{rec.image}: {w}x{h} pixels but its '
                     f'annotation says {rec.width}x{rec.height}; such images are skipped')
                continue
            if kind == 'bmp':
                try:
                    img = decode.decode_bounded(data, str(rec.image), (w, h), cv2.IMREAD_COLOR)
                except decode.ImageSizeError:
                    report.counts['bad_left_images'] += 1
                    continue
                kind = 'png'
                data = cv2.imencode('.png', img)[1].tobytes()
            idx = len(frames)
            rel = f'images/left/{idx:06d}.{kind}'
            writer.path(rel).write_bytes(data)
            frames.append({'frame': idx, 't_ns': idx, 'left': rel, 'left_encoding': kind,
                           'right': '', 'right_encoding': '', 'cloud': '', 'source_image':
                           rec.image.name})
            for b in rec.boxes:
                rows.append({'frame': idx, 'source': 'labels', **b})
        if not frames:
            msg = f'{source}: no labelled image could be read'
            raise IngestError(msg)
        df = pd.DataFrame(frames)
        labels = normalize_labels(rows)
        report.counts.update({'frames': len(df), 'labels': len(labels)})
        meta = {'kind': 'image-set', 'sources': [str(source)], 'counts': dict(report.counts),
                'image_names': df['source_image'].tolist()}
        writer.commit(meta, df, labels, pd.DataFrame(columns=['t_ns', 'source']), rig)
    report.topics = {'images': str(source)}
    return report


def is_image_set(path: Path) -> bool:
    """Whether a source is an image set (FSOCO, YOLO or COCO) rather than a bag."""
    if path.is_file():
        return path.suffix == '.json'
    if not path.is_dir() or (path / 'metadata.yaml').exists():
        return False
    if any(path.glob('*.mcap')) or any(path.glob('*.db3')):
        return False
    return (path / 'ann').is_dir() or any(path.glob('*/ann')) or (path / 'images').is_dir() or any(
        p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir())


def ingest(sources: list[Path], opts: IngestOptions) -> IngestReport:
    """Ingest bags (any mix of ROS1/ROS2) or one image set into a new dataset."""
    if not sources:
        msg = 'give at least one SOURCE (bag file, rosbag2 folder or image set)'
        raise UsageError(msg)
    for s in sources:
        if not Path(s).exists():
            msg = f'{s}: no such file or folder'
            raise IngestError(msg)
    opts = replace(opts, sources=tuple(Path(s) for s in sources))
    check_output(opts.out, opts.force, opts.inputs(), 'dir', IngestError)
    if opts.static_csv is not None:  # a bad file is refused before the bags are read
        TruthBuilder.read_static(opts.static_csv)
    if opts.labels is not None and not is_image_set(Path(sources[0])):
        read_labels(opts.labels)
    from fsai_tools.datasets import kitti

    if any(kitti.is_kitti(Path(s)) for s in sources):
        if len(sources) > 1:
            msg = 'a KITTI folder is ingested on its own; give it as the only SOURCE'
            raise UsageError(msg)
        given = [o for o, v in (('--rig', opts.rig), ('--map', opts.map_csv),
                                ('--labels', opts.labels), ('--static', opts.static_csv)) if v]
        if given:
            msg = (f'{given[0]}: {sources[0]} is a KITTI folder, whose calib/ and label_2/ are '
                   'used; drop it')
            raise UsageError(msg)
        fields = None if opts.point_fields is None else kitti.parse_fields(opts.point_fields)
        return kitti.ingest_kitti(Path(sources[0]), opts, kitti.KittiOptions(fields, opts.classes))
    for name, value in (('--point-fields', opts.point_fields), ('--classes', opts.classes)):
        if value is not None:
            msg = f'{name} is for KITTI folders (calib/, velodyne/, label_2/); {sources[0]} is not one'
            raise UsageError(msg)
    sets = [s for s in sources if is_image_set(Path(s))]
    if sets:
        if len(sources) > 1:
            msg = 'an image set is ingested on its own; give it as the only SOURCE'
            raise UsageError(msg)
        return _image_set(Path(sources[0]), opts)
    return _BagIngest([Path(s) for s in sources], opts).run()
