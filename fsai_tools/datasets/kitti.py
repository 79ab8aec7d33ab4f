"""The KITTI 3D-object layout, read (``fsai ingest KITTI_DIR``) and written
(``fsai export DATASET --format kitti``).

Layout (one folder, or its ``training/`` split), frames named by six digits::

    calib/NNNNNN.txt     P0..P3 (3x4), R0_rect (3x3), Tr_velo_to_cam (3x4), Tr_imu_to_velo
    image_2/NNNNNN.png   left camera (rectified); image_3/ the right camera
    velodyne/NNNNNN.bin  float32 points, columns named by --point-fields (x,y,z,intensity)
    label_2/NNNNNN.txt   15 fields a line: type truncated occluded alpha x1 y1 x2 y2 h w l x y z
                         rotation_y; (x, y, z) is the 3D box's bottom centre in the rectified
                         camera-0 frame (x right, y down, z forward)
    poses.txt            optional, KITTI odometry: camera-0 pose of each frame, 3x4 row-major
    times.txt            optional, seconds of each frame

The exporter also writes ``fsai/`` beside them (``fsai.json`` and tables of what KITTI has no
field for: base_link's pose, keypoints, right boxes, occluded fractions, cone ids, odometry),
which ingest reads back so that a dataset makes the round trip whole; a third-party folder
without it is ingested from the KITTI files alone (base_link then as :func:`_derived_base`).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from fsai_tools.cones import CLASSES, FSOCO_NAMES, model_for, normalize_class
from fsai_tools.datasets import decode
from fsai_tools.datasets.dataset import (
    LABEL_COLUMNS,
    Dataset,
    DatasetWriter,
    normalize_labels,
    read_image,
    utc_iso,
)
from fsai_tools.errors import FsaiError, UsageError
from fsai_tools.geometry import R_OPTICAL_BODY, invert_T, make_T, transform_points
from fsai_tools.progress import progress_bar
from fsai_tools.rig import Camera, Lidar, Rig

if TYPE_CHECKING:
    import pandas as pd

SIDECAR = 'fsai'
SIDECAR_SCHEMA = 'fsai-kitti/1'
DEFAULT_FIELDS = ('x', 'y', 'z', 'intensity')
KNOWN_FIELDS = ('x', 'y', 'z', 'intensity', 'ring', 'time', 'return_type')
FRAME_DT_S = 0.1                     # frames apart when there is no times.txt
LABEL_FIELDS = 15
# Class spellings found in FS teams' KITTI exports (lower case), beyond the toolkit's own.
DEFAULT_CLASSES = {'blue': 'blue', 'yellow': 'yellow', 'orange': 'orange',
                   'orangebig': 'large_orange', 'bigorange': 'large_orange',
                   'big_orange': 'large_orange', 'large_orange_cone': 'large_orange'}
_CALIB_ALIASES = {'R_rect': 'R0_rect', 'Tr_velo_cam': 'Tr_velo_to_cam',
                  'Tr_imu_velo': 'Tr_imu_to_velo'}
_CALIB_SIZES = {'P0': 12, 'P1': 12, 'P2': 12, 'P3': 12, 'R0_rect': 9, 'Tr_velo_to_cam': 12,
                'Tr_imu_to_velo': 12}
# Occluded fractions <-> KITTI's levels (0 visible, 1 partly, 2 largely, 3 unknown).
OCCLUDED_LEVELS = (0.1, 0.5)         # level 0 below 10 % (the toolkit's bad cone), 1 below 50 %
LEVEL_FRACTION = {0: 0.0, 1: 0.1, 2: 0.5}


class KittiError(FsaiError):
    """A KITTI folder cannot be read or written."""


# ---------------------------------------------------------------------------- calib

def read_calib(path: Path) -> dict[str, np.ndarray]:
    """A KITTI calib file: ``KEY: numbers`` lines (4x4 homogeneous for the 3x4/3x3 ones)."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        msg = f'{path}: cannot be read as a KITTI calib text file ({err})'
        raise KittiError(msg) from None
    out: dict[str, np.ndarray] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(':')
        key = _CALIB_ALIASES.get(key.strip(), key.strip())
        try:
            vals = np.array([float(v) for v in rest.split()])
        except ValueError:
            vals = np.array([np.nan])
        if not sep or key not in _CALIB_SIZES:
            continue                       # other keys (e.g. raw KITTI's S_xx) are not used
        if vals.size != _CALIB_SIZES[key] or not np.isfinite(vals).all():
            msg = (f'{path}: line {n}: {key} needs {_CALIB_SIZES[key]} finite numbers, '
                   f'got {rest.strip()[:60]!r}')
            raise KittiError(msg)
        m = np.eye(4)
        if vals.size == 9:
            m[:3, :3] = vals.reshape(3, 3)
        else:
            m[:3, :] = vals.reshape(3, 4)
        out[key] = m
    return out


def calib_text(calib: dict[str, np.ndarray]) -> str:
    """The calib file as KITTI writes it (``P2: 12 numbers`` ...), in KITTI's line order."""
    lines = []
    for key in ('P0', 'P1', 'P2', 'P3', 'R0_rect', 'Tr_velo_to_cam', 'Tr_imu_to_velo'):
        if key in calib:
            m = calib[key][:3, :3] if key == 'R0_rect' else calib[key][:3, :]
            lines.append(f'{key}: ' + ' '.join(_num(0.0 if abs(v) < 1e-12 else v)
                                               for v in m.ravel()))
    return '\n'.join(lines) + '\n'


def camera_of_P(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, centre in the rectified frame) of a rectified projection matrix P = K [I | t]."""
    k = p[:3, :3].copy()
    if k[0, 0] <= 0 or k[1, 1] <= 0 or abs(k[1, 0]) > 1e-9 or abs(k[2, 0]) + abs(k[2, 1]) > 1e-9:
        msg = f'not a rectified pinhole projection (P[:3, :3] = {np.round(k, 3).tolist()})'
        raise ValueError(msg)
    return k, -np.linalg.solve(k, p[:3, 3])


# ---------------------------------------------------------------------------- labels

@dataclass
class KittiLabel:
    """One label line."""

    type: str
    truncated: float
    occluded: int
    alpha: float
    box: np.ndarray                   # x1 y1 x2 y2 (px)
    hwl: np.ndarray                   # height, width, length (m)
    location: np.ndarray              # bottom centre, rectified camera-0 frame (m)
    rotation_y: float
    extra: list[str] = field(default_factory=list)   # a 16th field (score) and beyond


def _text(path: Path) -> str:
    """A KITTI text file's contents; one that cannot be read is refused naming it."""
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        why = getattr(err, 'strerror', None) or type(err).__name__
        raise KittiError(f'{path}: cannot be read as text ({why})') from None


def read_labels(path: Path) -> list[KittiLabel]:
    """A label_2 file; a line with another field count, or non-numbers, is refused."""
    out = []
    for n, line in enumerate(_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < LABEL_FIELDS:
            msg = (f'{path}: line {n} has {len(parts)} fields; a KITTI label line has 15 (type '
                   'truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y)')
            raise KittiError(msg)
        try:
            v = np.array([float(p) for p in parts[1:LABEL_FIELDS]])
        except ValueError:
            msg = f'{path}: line {n}: fields 2 to 15 must be numbers, got {" ".join(parts[1:])!r}'
            raise KittiError(msg) from None
        if not np.isfinite(v).all():
            msg = f'{path}: line {n}: fields 2 to 15 must be finite numbers'
            raise KittiError(msg)
        out.append(KittiLabel(parts[0], v[0], int(v[1]), v[2], v[3:7], v[7:10], v[10:13],
                              v[13], parts[LABEL_FIELDS:]))
    return out


def label_line(lab: KittiLabel) -> str:
    """One label_2 line (numbers at full precision, which KITTI readers parse as floats)."""
    nums = [lab.truncated, lab.occluded, lab.alpha, *lab.box, *lab.hwl, *lab.location,
            lab.rotation_y]
    return ' '.join([lab.type, f'{float(nums[0]):.2f}', str(int(nums[1])),
                     *(_num(v) for v in nums[2:])])


def _num(v: float) -> str:
    v = float(v)
    return '0' if v == 0 else repr(v)


def class_map(path: Path | None) -> dict[str, str]:
    """Label type -> toolkit class: the defaults, then ``--classes MAP.yaml`` (type: class)."""
    out = dict(DEFAULT_CLASSES)
    if path is None:
        return out
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        why = ' '.join(str(err).split())[:100]
        msg = f'{path}: not a readable YAML mapping of label types to classes ({why})'
        raise UsageError(msg) from None
    if not isinstance(data, dict):
        msg = f'{path}: expected a YAML mapping of label types to classes, e.g. "Blue: blue"'
        raise UsageError(msg)
    for k, v in data.items():
        try:
            out[str(k).strip().lower()] = normalize_class(str(v))
        except ValueError as err:
            raise UsageError(f'{path}: {k}: {err}') from None
    return out


def map_class(name: str, classes: dict[str, str]) -> str | None:
    """A label type's toolkit class (None for KITTI's DontCare); ValueError when unknown."""
    key = name.strip().lower()
    if key == 'dontcare':
        return None
    if key in classes:
        return classes[key]
    return normalize_class(key)


def occluded_level(fraction: float) -> int:
    """KITTI's occlusion level of an occluded fraction (3: unknown)."""
    if not math.isfinite(fraction):
        return 3
    return 0 if fraction < OCCLUDED_LEVELS[0] else 1 if fraction < OCCLUDED_LEVELS[1] else 2


def box_dims(cls: str, knocked_over: bool) -> np.ndarray:
    """KITTI's h, w, l of a cone's 3D box from the cone model (a knocked-over cone lies, its
    axis along the box's length)."""
    m = model_for(cls)
    if knocked_over:
        return np.array([m.base_width, m.base_width, m.height])
    return np.array([m.height, m.base_width, m.base_width])


# ---------------------------------------------------------------------------- reading a folder

@dataclass
class KittiFolder:
    """The files of a KITTI folder, checked for matching frame names."""

    root: Path
    names: list[str]
    has: dict[str, bool]
    calib_files: list[Path]

    def path(self, sub: str, name: str) -> Path:
        """A frame's file in a sub-folder (image_2, image_3, velodyne, label_2)."""
        if sub in ('image_2', 'image_3'):
            return self._images[sub][name]
        ext = {'velodyne': '.bin', 'label_2': '.txt'}[sub]
        return self.root / sub / f'{name}{ext}'

    _images: dict[str, dict[str, Path]] = field(default_factory=dict)


SUBFOLDERS = ('image_2', 'image_3', 'velodyne', 'label_2')


def kitti_root(path: Path) -> Path | None:
    """The folder holding the KITTI sub-folders (``path`` or its ``training/``), or None."""
    path = Path(path)
    if not path.is_dir():
        return None
    for cand in (path, path / 'training'):
        if cand.is_dir() and any((cand / s).is_dir() for s in (*SUBFOLDERS, 'calib')):
            return cand
    return None


def is_kitti(path: Path) -> bool:
    """Whether a source is a KITTI 3D-object folder."""
    return kitti_root(path) is not None and not (Path(path) / 'dataset.json').exists()


def _stems(folder: Path, exts: tuple[str, ...]) -> dict[str, Path]:
    return {p.stem: p for p in folder.iterdir() if p.suffix.lower() in exts and p.is_file()}


def scan(path: Path) -> KittiFolder:
    """The folder's frames; missing calib or frame names differing between folders refused."""
    root = kitti_root(path)
    if root is None:
        msg = f'{path}: not a KITTI folder (no calib/, image_2/, velodyne/ or label_2/)'
        raise KittiError(msg)
    has = {s: (root / s).is_dir() for s in SUBFOLDERS}
    if not has['image_2'] and not has['velodyne']:
        msg = f'{root}: a KITTI folder needs image_2/ or velodyne/ (found neither)'
        raise KittiError(msg)
    sets: dict[str, dict[str, Path]] = {}
    for s in SUBFOLDERS:
        if has[s]:
            exts = (('.png', '.jpg', '.jpeg') if s.startswith('image') else
                    ('.bin',) if s == 'velodyne' else ('.txt',))
            sets[s] = _stems(root / s, exts)
    calib_dir = root / 'calib'
    if calib_dir.is_dir():
        sets['calib'] = _stems(calib_dir, ('.txt',))
    elif (root / 'calib.txt').is_file():
        pass
    else:
        msg = (f'{root}: missing calib/ (one calib/NNNNNN.txt per frame with P2, R0_rect and '
               'Tr_velo_to_cam; or calib.txt for the whole sequence)')
        raise KittiError(msg)
    ref = 'image_2' if has['image_2'] else 'velodyne'
    names = sorted(sets[ref])
    if not names:
        msg = f'{root / ref}: no frame files'
        raise KittiError(msg)
    for s, got in sets.items():
        if s == ref:
            continue
        lack = sorted(set(names) - set(got))
        extra = sorted(set(got) - set(names))
        if lack or extra:
            how = (f'{s}/ lacks {_few(lack)} that {ref}/ has' if lack else
                   f'{s}/ has {_few(extra)} that {ref}/ lacks')
            msg = (f'{root}: frame names differ between folders: {how}; every folder needs the '
                   'same frames')
            raise KittiError(msg)
    calib_files = ([sets['calib'][n] for n in names] if 'calib' in sets
                   else [root / 'calib.txt'])
    folder = KittiFolder(root, names, has, calib_files)
    folder._images = {s: sets[s] for s in ('image_2', 'image_3') if s in sets}
    return folder


def _few(names: list[str], n: int = 4) -> str:
    more = f' and {len(names) - n} more' if len(names) > n else ''
    return ', '.join(names[:n]) + more


def one_calib(folder: KittiFolder) -> tuple[dict[str, np.ndarray], Path]:
    """The folder's calibration: every per-frame file must hold the same (one rig a dataset)."""
    first = read_calib(folder.calib_files[0])
    texts: dict[bytes, Path] = {folder.calib_files[0].read_bytes(): folder.calib_files[0]}
    for p in folder.calib_files[1:]:
        data = p.read_bytes()
        if data in texts:
            continue
        other = read_calib(p)
        diff = [k for k in sorted(set(first) | set(other))
                if k not in first or k not in other or not np.allclose(first[k], other[k],
                                                                      rtol=0, atol=1e-9)]
        if diff:
            msg = (f'{p}: {", ".join(diff)} differ from {folder.calib_files[0].name}; a dataset '
                   'has one rig: split the folder by calibration and ingest each part')
            raise KittiError(msg)
        texts[data] = p
    return first, folder.calib_files[0]


def parse_fields(text: str | tuple[str, ...] | None) -> tuple[str, ...]:
    """``--point-fields``: comma-separated column names of the float32 point files."""
    if text is None:
        return DEFAULT_FIELDS
    names = tuple(s.strip() for s in (text.split(',') if isinstance(text, str) else text))
    if any(not n for n in names) or len(set(names)) != len(names):
        msg = f'--point-fields {",".join(names)}: give distinct comma-separated names'
        raise UsageError(msg)
    for req in ('x', 'y', 'z'):
        if req not in names:
            msg = f'--point-fields {",".join(names)}: needs x, y and z'
            raise UsageError(msg)
    return names


def read_points(path: Path, fields: tuple[str, ...]) -> np.ndarray:
    """A velodyne .bin as a cloud (:data:`decode.CLOUD_DTYPE`, or SWEEP_DTYPE with
    return_type); a size the fields do not divide, or a NaN, is refused naming the file."""
    n = len(fields)
    size = path.stat().st_size
    if size % (4 * n):
        fits = [k for k in range(3, 10) if size % (4 * k) == 0]
        hint = (f'sizes that fit: {", ".join(f"{k} columns" for k in fits)}' if fits else
                'no column count from 3 to 9 fits: the file is cut')
        msg = (f'{path}: {size} bytes is not a whole number of points of {n} float32 columns '
               f'(--point-fields {",".join(fields)}); {hint}; give --point-fields to match')
        raise KittiError(msg)
    raw = np.fromfile(path, dtype='<f4').reshape(-1, n)
    xyz = raw[:, [fields.index(c) for c in ('x', 'y', 'z')]]
    if not np.isfinite(xyz).all():
        row = int(np.nonzero(~np.isfinite(xyz).all(axis=1))[0][0])
        msg = (f'{path}: point {row} has a non-finite coordinate (NaN or inf); KITTI point files '
               'hold finite points only: drop them when writing the file')
        raise KittiError(msg)
    dtype = decode.SWEEP_DTYPE if 'return_type' in fields else decode.CLOUD_DTYPE
    out = np.zeros(len(raw), dtype)
    for i, name in enumerate(fields):
        if name in dtype.names:
            col = raw[:, i]
            if name in ('ring', 'return_type'):
                col = np.clip(np.nan_to_num(col), 0, np.iinfo(dtype[name]).max)
            out[name] = col
    return out


def points_bytes(cloud: np.ndarray, fields: tuple[str, ...]) -> bytes:
    """A cloud as KITTI's float32 rows with the named columns (absent fields written as 0)."""
    out = np.zeros((len(cloud), len(fields)), '<f4')
    for i, name in enumerate(fields):
        if name in (cloud.dtype.names or ()):
            out[:, i] = cloud[name]
    return out.tobytes()


# ---------------------------------------------------------------------------- frames

def _derived_base(calib: dict[str, np.ndarray], has_lidar: bool,
                  bottoms_rect: np.ndarray) -> np.ndarray:
    """T_rect_base for a folder without fsai/: base_link's axes those of the LiDAR (x forward,
    y left, z up) or, without one, of the camera turned to them; its origin under the sensor
    on the ground, the ground's height the median of the labels' bottom centres (the sensor's
    own height without labels)."""
    if has_lidar:
        t_rect_sensor = calib['R0_rect'] @ calib['Tr_velo_to_cam']
    else:
        t_rect_sensor = make_T(R_OPTICAL_BODY, np.zeros(3))
    if len(bottoms_rect):
        in_sensor = transform_points(invert_T(t_rect_sensor), bottoms_rect)
        ground = float(np.median(in_sensor[:, 2]))
    else:
        ground = 0.0
    return t_rect_sensor @ make_T(np.eye(3), [0.0, 0.0, ground])


def read_sidecar(root: Path) -> dict[str, Any] | None:
    """The exporter's fsai/fsai.json, or None for a third-party folder."""
    path = root / SIDECAR / 'fsai.json'
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        msg = (f'{path}: not valid JSON ({err}); delete the fsai/ folder to ingest the KITTI '
               'files alone')
        raise KittiError(msg) from None
    if not isinstance(data, dict) or data.get('schema') != SIDECAR_SCHEMA:
        msg = (f'{path}: not an fsai KITTI sidecar ({SIDECAR_SCHEMA}); delete the fsai/ folder '
               'to ingest the KITTI files alone')
        raise KittiError(msg)
    try:
        ok = np.asarray(data['T_rect_base'], float).shape == (4, 4)
    except (KeyError, TypeError, ValueError):
        ok = False
    if not ok:
        msg = (f'{path}: T_rect_base is missing or not a 4x4 matrix; delete the fsai/ folder to '
               'ingest the KITTI files alone')
        raise KittiError(msg)
    return data


def _side_table(path: Path, need: tuple[str, ...]) -> pd.DataFrame | None:
    """A sidecar parquet table with the columns ``need``, or None (unreadable or edited)."""
    import pandas as pd

    try:
        table = pd.read_parquet(path)
    except Exception:  # noqa: BLE001 - pyarrow raises its own types; the file is then not used
        return None
    return table if set(need) <= set(table.columns) else None


def _numbers_file(path: Path, per_line: int, n: int) -> np.ndarray:
    rows = []
    for i, line in enumerate(_text(path).splitlines(), 1):
        if not line.strip():
            continue
        try:
            v = [float(s) for s in line.split()]
        except ValueError:
            v = []
        if len(v) != per_line or not np.isfinite(v).all():
            msg = f'{path}: line {i}: expected {per_line} finite numbers'
            raise KittiError(msg)
        rows.append(v)
    if len(rows) != n:
        msg = f'{path}: {len(rows)} lines for {n} frames; one line a frame'
        raise KittiError(msg)
    return np.array(rows, float).reshape(n, per_line)


# ---------------------------------------------------------------------------- ingest

@dataclass
class KittiOptions:
    """The KITTI-specific ingest options."""

    point_fields: tuple[str, ...] | None = None    # None: fsai/fsai.json's, else x,y,z,intensity
    classes: Path | None = None


def ingest_kitti(source: Path, opts: Any, kopts: KittiOptions) -> Any:
    """A KITTI folder into a dataset (``opts``: :class:`datasets.ingest.IngestOptions`)."""
    import pandas as pd

    from fsai_tools.datasets.ingest import IngestReport
    from fsai_tools.datasets.truth import TruthBuilder

    folder = scan(source)
    root = folder.root
    calib, calib_path = one_calib(folder)
    side = read_sidecar(root)
    report = IngestReport(opts.out)
    c = report.counts
    if folder.has['velodyne'] and 'Tr_velo_to_cam' not in calib:
        msg = (f'{calib_path}: no Tr_velo_to_cam, which the point files of velodyne/ need (the '
               'LiDAR-to-camera extrinsic, 12 numbers)')
        raise KittiError(msg)
    if folder.has['image_2'] and 'P2' not in calib:
        msg = f'{calib_path}: no P2, which the images of image_2/ need (12 numbers)'
        raise KittiError(msg)
    if folder.has['image_3'] and 'P3' not in calib:
        msg = f'{calib_path}: no P3, which the images of image_3/ need (12 numbers)'
        raise KittiError(msg)
    fields = kopts.point_fields or DEFAULT_FIELDS
    if side is not None and kopts.point_fields is None and side.get('point_fields'):
        fields = parse_fields(tuple(str(f) for f in side['point_fields']))
        report.notes.append(f'point columns {",".join(fields)} from {SIDECAR}/fsai.json')
    classes = class_map(kopts.classes)
    labels = _read_all_labels(folder, classes) if folder.has['label_2'] else {}
    r0 = calib.get('R0_rect', np.eye(4))
    calib['R0_rect'] = r0
    if side is not None:
        t_rect_base = np.array(side['T_rect_base'], float)
    else:
        bottoms = np.array([lab.location for labs in labels.values() for lab, _ in labs]
                           ).reshape(-1, 3)
        t_rect_base = _derived_base(calib, folder.has['velodyne'], bottoms)
        report.notes.append('no fsai/ sidecar: base_link has the LiDAR\'s axes (the camera\'s '
                            'turned to x forward, y left, z up without one), on the ground (the '
                            'labels\' median bottom) under the sensor')
    rig = _rig(folder, calib, calib_path, t_rect_base, side)
    n = len(folder.names)
    t_rel = None
    if (root / 'times.txt').is_file():
        t_rel = _numbers_file(root / 'times.txt', 1, n)[:, 0]
    else:
        t_rel = np.arange(n) * FRAME_DT_S
        report.notes.append(f'no times.txt: frames are {FRAME_DT_S:g} s apart')
    start_ns = int(side.get('start_ns', 0)) if side else 0
    t_ns = start_ns + np.round(t_rel * 1e9).astype(np.int64)
    if np.any(np.diff(t_ns) <= 0):
        msg = f'{root / "times.txt"}: times must increase from frame to frame'
        raise KittiError(msg)
    frame_ids = [int(s) if s.isdigit() else i for i, s in enumerate(folder.names)]
    if len(set(frame_ids)) != n:
        frame_ids = list(range(n))
    lidar_only = not folder.has['image_2']
    with DatasetWriter(opts.out, force=opts.force, inputs=opts.inputs()) as writer:
        frames = []
        sizes: dict[str, tuple[int, int]] = {}
        for i, name in enumerate(progress_bar(folder.names, desc='ingest', unit='frame',
                                              enabled=opts.progress)):
            fid = frame_ids[i]
            row: dict[str, Any] = {'frame': fid, 't_ns': int(t_ns[i]), 'left': '',
                                   'left_encoding': '', 'right': '', 'right_encoding': '',
                                   'cloud': '', 'dt_right_ms': np.nan, 'dt_cloud_ms': np.nan}
            for sub, key in (('image_2', 'left'), ('image_3', 'right')):
                if folder.has[sub]:
                    rel, enc = _copy_image(writer, folder.path(sub, name), key, fid, sizes, rig)
                    row[key], row[f'{key}_encoding'] = rel, enc
                    if key == 'right':
                        row['dt_right_ms'] = 0.0
            if folder.has['velodyne']:
                pts = read_points(folder.path('velodyne', name), fields)
                if len(pts):
                    rel = f'clouds/{fid:06d}.npy'
                    writer.save_array(rel, pts)
                    row['cloud'], row['dt_cloud_ms'] = rel, 0.0
                    row['cloud_in_tolerance'], row['nearest_cloud'] = True, rel
                    row['dt_nearest_cloud_ms'] = 0.0
                    c['frames_with_cloud'] += 1
                else:
                    c['empty_clouds'] += 1
            if row['right']:
                c['frames_with_right'] += 1
            frames.append(row)
        df = pd.DataFrame(frames)
        odom = _poses(root, df, rig, t_rect_base, side, report)
        label_rows = _label_rows(folder, labels, frame_ids, t_rect_base, rig, TruthBuilder)
        lab = normalize_labels(label_rows)
        lab = _apply_sidecar(root, side, df, lab, report)
        if side is not None and (root / SIDECAR / 'map.csv').is_file():
            shutil.copyfile(root / SIDECAR / 'map.csv', writer.path('map.csv'))
        c['frames'] = len(df)
        c['labels'] = len(lab)
        c['odometry'] = int((odom['source'] == 'odom').sum()) if len(odom) else 0
        c['truth_poses'] = int((odom['source'] == 'truth').sum()) if len(odom) else 0
        if lidar_only:
            report.notes.append('no image_2/: a frame per sweep of velodyne/ (a LiDAR-only '
                                'dataset)')
        report.topics = {s: str(root / s) for s in SUBFOLDERS if folder.has[s]}
        meta = {'kind': 'kitti', 'sources': [str(source)], 'topics': (
            {'lidar': 'velodyne/'} if lidar_only else report.topics),
            'counts': dict(c), 'notes': report.notes, 'point_fields': list(fields),
            'truth': ['KITTI label_2'] if labels else [],
            'frames_from': 'lidar' if lidar_only else 'left',
            'start_time': utc_iso(int(t_ns[0])), 'kitti_names': folder.names}
        writer.commit(meta, df, lab, odom, rig)
    return report


def _copy_image(writer: DatasetWriter, src: Path, side: str, fid: int,
                sizes: dict[str, tuple[int, int]], rig: Rig) -> tuple[str, str]:
    """An image copied as it is (its size read from the header, nothing decoded)."""
    size = _header_size(src)
    kind, w, h = size
    decode.check_size(w, h, str(src))
    cam = getattr(rig, side)
    if (w, h) != (cam.width, cam.height):
        msg = (f'{src}: {w}x{h} pixels where the first image of {src.parent.name}/ has '
               f'{cam.width}x{cam.height}; one camera a folder')
        raise KittiError(msg)
    rel = f'images/{side}/{fid:06d}.{kind}'
    writer.copy_file(rel, src)
    return rel, kind


def _header_size(src: Path) -> tuple[str, int, int]:
    """(kind, width, height) of a PNG or JPEG file from its first bytes."""
    try:
        with src.open('rb') as fh:
            head = fh.read(1 << 16)
            size = decode.image_size(head)
            if size is None and head[:3] == b'\xff\xd8\xff':     # a JPEG's SOF past 64 kB
                size = decode.image_size(head + fh.read(1 << 20))
    except OSError as err:
        msg = f'{src}: cannot be read ({err.strerror})'
        raise KittiError(msg) from None
    if size is None or size[0] not in ('png', 'jpg'):
        msg = f'{src}: not a PNG or JPEG image'
        raise KittiError(msg)
    return size


def _first_size(folder: KittiFolder, sub: str) -> tuple[int, int]:
    _, w, h = _header_size(folder.path(sub, folder.names[0]))
    return w, h


def _rig(folder: KittiFolder, calib: dict[str, np.ndarray], calib_path: Path,
         t_rect_base: np.ndarray, side: dict[str, Any] | None) -> Rig:
    """The rig: left from P2, right from P3, the LiDAR from Tr_velo_to_cam (with R0_rect)."""
    t_base_rect = invert_T(t_rect_base)
    extra = (side or {}).get('rig', {})
    rig = Rig(name=str(extra.get('name', f'kitti-{folder.root.name}')))
    for sub, key, p in (('image_2', 'left', 'P2'), ('image_3', 'right', 'P3')):
        if not folder.has[sub]:
            continue
        try:
            k, centre = camera_of_P(calib[p])
        except ValueError as err:
            raise KittiError(f'{calib_path}: {p}: {err}') from None
        w, h = _first_size(folder, sub)
        cam_extra = extra.get(key, {})
        d = np.asarray(cam_extra.get('D', np.zeros(5)), float)
        setattr(rig, key, Camera(w, h, k, d, str(cam_extra.get('distortion_model', 'plumb_bob')),
                                 t_base_rect @ make_T(np.eye(3), centre),
                                 str(cam_extra.get('frame_id', f'kitti_{sub}'))))
    if folder.has['velodyne']:
        lid = extra.get('lidar', {})
        t_rect_velo = calib['R0_rect'] @ calib['Tr_velo_to_cam']
        rig.lidar = Lidar(t_base_rect @ t_rect_velo, str(lid.get('model', 'VLP16')),
                          str(lid.get('frame_id', 'velodyne')))
    return rig


def _read_all_labels(folder: KittiFolder, classes: dict[str, str]
                     ) -> dict[str, list[tuple[KittiLabel, str]]]:
    """Every label file, classes mapped; an unknown type is refused listing the types seen."""
    out: dict[str, list[tuple[KittiLabel, str]]] = {}
    unknown: dict[str, Path] = {}
    seen: set[str] = set()
    for name in folder.names:
        path = folder.path('label_2', name)
        rows = []
        for lab in read_labels(path):
            seen.add(lab.type)
            try:
                cls = map_class(lab.type, classes)
            except ValueError:
                unknown.setdefault(lab.type, path)
                continue
            if cls is not None:
                rows.append((lab, cls))
        out[name] = rows
    if unknown:
        first = sorted(unknown)[0]
        msg = (f'{unknown[first]}: unknown label type(s) {", ".join(sorted(unknown))} (types '
               f'seen: {", ".join(sorted(seen))}); map them with --classes MAP.yaml, e.g. '
               f'"{first}: blue" (classes: {", ".join(CLASSES)})')
        raise KittiError(msg)
    return out


def _label_rows(folder: KittiFolder, labels: dict[str, list[tuple[KittiLabel, str]]],
                frame_ids: list[int], t_rect_base: np.ndarray, rig: Rig, builder_cls: Any
                ) -> list[dict[str, Any]]:
    """Label rows: each cone's ground point in base_link, its box (projected when all zero)."""
    t_base_rect = invert_T(t_rect_base)
    builder = builder_cls(rig, math.inf)
    rows = []
    for i, name in enumerate(folder.names):
        for lab, cls in labels.get(name, []):
            pos = transform_points(t_base_rect, lab.location[None, :])[0]
            knocked = bool(lab.hwl[2] > lab.hwl[0])
            box = lab.box.astype(float)
            if rig.left is None:
                box = np.full(4, np.nan)
            elif not np.any(box):
                box = builder.projected_boxes([cls], pos[None, :2])[0][0]
            rows.append({'frame': frame_ids[i], 'cls': cls, 'x1': box[0], 'y1': box[1],
                         'x2': box[2], 'y2': box[3], 'pos_x': pos[0], 'pos_y': pos[1],
                         'pos_z': pos[2], 'knocked_over': knocked,
                         'truncated': bool(lab.truncated > 0),
                         'occluded': LEVEL_FRACTION.get(lab.occluded, np.nan),
                         'visible_fraction': 1.0 - LEVEL_FRACTION.get(lab.occluded, np.nan),
                         'source': 'kitti'})
    return rows


def _poses(root: Path, frames: pd.DataFrame, rig: Rig, t_rect_base: np.ndarray,
           side: dict[str, Any] | None, report: Any) -> pd.DataFrame:
    """odometry.parquet and the frames' pose columns: fsai/'s tables, else poses.txt (true
    poses of base_link in the first frame's base_link)."""
    import pandas as pd

    if side is not None and (root / SIDECAR / 'odometry.parquet').is_file():
        extra = _side_table(root / SIDECAR / 'frames.parquet',
                            ('t_ns', 'odom_x', 'odom_y', 'odom_yaw', 'true_x', 'true_y',
                             'true_yaw', 'dt_right_ms', 'dt_cloud_ms'))
        if extra is not None and len(extra) == len(frames) and np.array_equal(
                extra['t_ns'].to_numpy(), frames['t_ns'].to_numpy()):
            for col in ('odom_x', 'odom_y', 'odom_yaw', 'true_x', 'true_y', 'true_yaw'):
                frames[col] = extra[col].to_numpy(float)
            for col, key in (('dt_right_ms', 'right'), ('dt_cloud_ms', 'cloud')):
                has = frames[key].fillna('') != ''
                frames[col] = np.where(has, extra[col].to_numpy(float), np.nan)
            odo = _side_table(root / SIDECAR / 'odometry.parquet', ('t_ns', 'source', 'x', 'y',
                                                                     'yaw'))
            if odo is not None:
                return odo
        report.notes.append(f'{root / SIDECAR / "frames.parquet"}: its frames do not match the '
                            'folder\'s (edited?): not used')
    for k in ('odom_x', 'odom_y', 'odom_yaw', 'true_x', 'true_y', 'true_yaw'):
        frames[k] = np.nan
    path = root / 'poses.txt'
    if not path.is_file():
        return pd.DataFrame(columns=['t_ns', 'source'])
    p = _numbers_file(path, 12, len(frames))
    t_b_r, t_r_b = invert_T(t_rect_base), t_rect_base
    rows = []
    for i in range(len(frames)):
        t_c0 = np.eye(4)
        t_c0[:3, :] = p[i].reshape(3, 4)
        t = t_b_r @ t_c0 @ t_r_b          # base_link of frame i in base_link of frame 0
        yaw = math.atan2(t[1, 0], t[0, 0])
        rows.append({'t_ns': int(frames['t_ns'].iloc[i]), 'source': 'truth', 'x': t[0, 3],
                     'y': t[1, 3], 'z': t[2, 3], 'yaw': yaw})
        frames.loc[i, ['true_x', 'true_y', 'true_yaw']] = [t[0, 3], t[1, 3], yaw]
    report.notes.append('poses.txt: true poses of base_link, in the first frame\'s base_link')
    return pd.DataFrame(rows)


SIDE_LABEL_COLS = ['rx1', 'ry1', 'rx2', 'ry2', *[f'kp{i}_{a}' for i in range(7) for a in 'uv'],
                   'cone_id', 'visible_fraction', 'occluded', 'displaced', 'source', 'has_box']


def _apply_sidecar(root: Path, side: dict[str, Any] | None, frames: pd.DataFrame,
                   lab: pd.DataFrame, report: Any) -> pd.DataFrame:
    """The label columns KITTI has no field for, from fsai/labels.parquet (same order)."""
    path = root / SIDECAR / 'labels.parquet'
    if side is None or not path.is_file():
        return lab
    extra = _side_table(path, ('frame', 'has_box'))
    if extra is None or len(extra) != len(lab) or not np.array_equal(
            extra['frame'].to_numpy(), lab['frame'].to_numpy()):
        report.notes.append(f'{path}: its rows do not match label_2/ (edited?): not used')
        return lab
    lab = lab.copy()
    for col in SIDE_LABEL_COLS:
        if col == 'has_box':
            lab.loc[~extra['has_box'].to_numpy(), ['x1', 'y1', 'x2', 'y2']] = np.nan
        elif col in extra:
            lab[col] = extra[col].to_numpy()
    return normalize_labels(lab)


# ---------------------------------------------------------------------------- export

def _pose_rows(ds: Dataset) -> np.ndarray | None:
    """(n, 3) x, y, yaw of each frame: true poses, else odometry; None without either."""
    f = ds.frames
    for pre in ('true', 'odom'):
        cols = [f'{pre}_x', f'{pre}_y', f'{pre}_yaw']
        if all(c in f for c in cols) and np.isfinite(f[cols].to_numpy(float)).all():
            return f[cols].to_numpy(float)
    return None


def _virtual_rect(rig: Rig) -> np.ndarray:
    """T_base_rect: the left camera, or (LiDAR-only) a camera at the LiDAR looking forward."""
    if rig.left is not None:
        return rig.left.T_base_cam
    return rig.lidar.T_base_lidar @ make_T(R_OPTICAL_BODY.T, np.zeros(3))


def kitti_calib(rig: Rig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The calib of a rig (rectified frame = the left optical frame) and T_rect_base."""
    t_base_rect = _virtual_rect(rig)
    t_rect_base = invert_T(t_base_rect)
    calib: dict[str, np.ndarray] = {}
    k_left = rig.left.K if rig.left is not None else np.diag([1.0, 1.0, 1.0])
    p_left = np.eye(4)
    p_left[:3, :3] = k_left
    p_right = p_left.copy()
    if rig.right is not None:
        centre = (t_rect_base @ rig.right.T_base_cam)[:3, 3]
        p_right[:3, :3] = rig.right.K
        p_right[:3, 3] = -rig.right.K @ centre
    calib.update(P0=p_left, P1=p_right, P2=p_left, P3=p_right, R0_rect=np.eye(4))
    if rig.lidar is not None:
        calib['Tr_velo_to_cam'] = t_rect_base @ rig.lidar.T_base_lidar
        calib['Tr_imu_to_velo'] = invert_T(rig.lidar.T_base_lidar)   # base_link as the IMU
    return calib, t_rect_base


def export_kitti(ds: Dataset, out: Path, point_fields: tuple[str, ...] = DEFAULT_FIELDS,
                 progress: bool = True) -> None:
    """The KITTI layout of a dataset in ``out`` (a temporary folder the caller renames)."""
    rig = ds.rig
    if rig is None or (rig.left is None and rig.lidar is None):
        msg = f'{ds.root}: the dataset has no rig (rig.yaml) with a camera or a LiDAR to export'
        raise KittiError(msg)
    if rig.left is not None and rig.right is not None and not np.allclose(
            rig.T_left_right[:3, :3], np.eye(3), atol=1e-9):
        msg = (f'{ds.root / "rig.yaml"}: the right camera is turned against the left; KITTI\'s '
               'P3 holds rectified pairs only: rectify the pair first')
        raise KittiError(msg)
    for side, cam in (('left', rig.left), ('right', rig.right)):
        if cam is not None and not ds.lidar_only and np.any(np.asarray(cam.D, float) != 0):
            msg = (f'{ds.root / "rig.yaml"}: the {side} camera has lens distortion '
                   f'({cam.distortion_model}); KITTI\'s P matrices describe undistorted, '
                   'rectified images: rectify the images first')
            raise KittiError(msg)
    calib, t_rect_base = kitti_calib(rig)
    frames = ds.frames.reset_index(drop=True)
    names = [f'{int(f):06d}' for f in frames['frame']]
    has_left = (rig.left is not None and not ds.lidar_only
                and (frames['left'].fillna('') != '').all())
    has_right = has_left and rig.right is not None and (frames['right'].fillna('') != '').all()
    has_cloud = rig.lidar is not None and (frames['cloud'].fillna('') != '').any()
    subs = ['calib', 'label_2'] + (['image_2'] if has_left else []) + (
        ['image_3'] if has_right else []) + (['velodyne'] if has_cloud else [])
    for s in subs + [SIDECAR]:
        (out / s).mkdir()
    text = calib_text(calib)
    labels = ds.labels
    by_frame = {int(f): g for f, g in labels.groupby('frame')}
    t_cam_base = t_rect_base
    for i, row in enumerate(progress_bar(list(frames.itertuples()), desc='export kitti',
                                         unit='frame', enabled=progress)):
        name = names[i]
        (out / 'calib' / f'{name}.txt').write_text(text)
        if has_left:
            _export_image(ds, row, 'left', out / 'image_2', name)
        if has_right:
            _export_image(ds, row, 'right', out / 'image_3', name)
        if has_cloud:
            cloud = ds.load_cloud(int(row.frame))
            data = points_bytes(cloud, point_fields) if cloud is not None else b''
            (out / 'velodyne' / f'{name}.bin').write_bytes(data)
        lines = [label_line(_kitti_label(r, t_cam_base, has_left))
                 for r in by_frame.get(int(row.frame), labels.iloc[:0]).itertuples()]
        (out / 'label_2' / f'{name}.txt').write_text(''.join(f'{ln}\n' for ln in lines))
    t0 = int(frames['t_ns'].iloc[0]) if len(frames) else 0
    (out / 'times.txt').write_text(''.join(f'{(int(t) - t0) / 1e9:.9f}\n'
                                           for t in frames['t_ns']))
    poses = _pose_rows(ds)
    if poses is not None:
        (out / 'poses.txt').write_text(_poses_text(poses, t_rect_base))
    _write_sidecar(ds, out / SIDECAR, t_rect_base, point_fields, t0, has_left)
    _check_export(ds, out, point_fields, names, t_rect_base, has_left)


def _export_image(ds: Dataset, row: Any, side: str, dest: Path, name: str) -> None:
    import cv2

    src = ds.file(getattr(row, side))
    if src.suffix == '.png':
        shutil.copyfile(src, dest / f'{name}.png')
        return
    img = read_image(src, getattr(row, f'{side}_encoding'), ds.expected_size(side))
    cv2.imwrite(str(dest / f'{name}.png'), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])


def _kitti_label(r: Any, t_rect_base: np.ndarray, has_left: bool) -> KittiLabel:
    pos = np.array([r.pos_x, r.pos_y, 0.0 if not np.isfinite(r.pos_z) else r.pos_z])
    loc = transform_points(t_rect_base, pos[None, :])[0]
    box = np.array([r.x1, r.y1, r.x2, r.y2], float)
    if not has_left or not np.isfinite(box).all():
        box = np.zeros(4)
    ry = 0.0
    alpha = (ry - math.atan2(loc[0], loc[2]) + math.pi) % (2 * math.pi) - math.pi
    return KittiLabel(FSOCO_NAMES[r.cls], 1.0 if r.truncated else 0.0,
                      occluded_level(float(r.occluded)), alpha, box,
                      box_dims(r.cls, bool(r.knocked_over)), loc, ry)


def _poses_text(poses: np.ndarray, t_rect_base: np.ndarray) -> str:
    """KITTI odometry poses: camera-0 of frame i in camera-0 of frame 0, 3x4 row-major."""
    def se2(p: np.ndarray) -> np.ndarray:
        c, s = math.cos(p[2]), math.sin(p[2])
        return make_T(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), [p[0], p[1], 0.0])
    first_inv = invert_T(se2(poses[0]))
    t_base_rect = invert_T(t_rect_base)
    lines = []
    for p in poses:
        t = t_rect_base @ first_inv @ se2(p) @ t_base_rect
        lines.append(' '.join(f'{float(v):.9e}' for v in t[:3, :].ravel()))
    return '\n'.join(lines) + '\n'


def _write_sidecar(ds: Dataset, d: Path, t_rect_base: np.ndarray, fields: tuple[str, ...],
                   t0: int, has_left: bool) -> None:
    """fsai/: what KITTI has no field for, so that ingest gives the dataset back whole."""
    rig = ds.rig
    cams = {k: {'D': [float(v) for v in getattr(rig, k).D],
                'distortion_model': getattr(rig, k).distortion_model,
                'frame_id': getattr(rig, k).frame_id}
            for k in ('left', 'right') if getattr(rig, k) is not None}
    extra: dict[str, Any] = {'name': rig.name, **cams}
    if rig.lidar is not None:
        extra['lidar'] = {'model': rig.lidar.model, 'frame_id': rig.lidar.frame_id}
    meta = {'schema': SIDECAR_SCHEMA, 'dataset': str(ds.root), 'start_ns': t0,
            'point_fields': list(fields), 'T_rect_base': t_rect_base.tolist(), 'rig': extra,
            'frames_from': ds.meta.get('frames_from', 'left')}
    (d / 'fsai.json').write_text(json.dumps(meta, indent=1))
    cols = ['frame', 't_ns', 'dt_right_ms', 'dt_cloud_ms', 'odom_x', 'odom_y', 'odom_yaw',
            'true_x', 'true_y', 'true_yaw']
    ds.frames.reindex(columns=cols).to_parquet(d / 'frames.parquet', index=False)
    ds.odometry.to_parquet(d / 'odometry.parquet', index=False)
    lab = ds.labels.sort_values('frame', kind='stable')
    side = lab.reindex(columns=['frame', *[c for c in SIDE_LABEL_COLS if c in LABEL_COLUMNS]])
    side['has_box'] = lab[['x1', 'y1', 'x2', 'y2']].notna().all(axis=1).to_numpy() & has_left
    side.to_parquet(d / 'labels.parquet', index=False)
    if (ds.root / 'map.csv').is_file():
        shutil.copyfile(ds.root / 'map.csv', d / 'map.csv')


def _check_export(ds: Dataset, out: Path, fields: tuple[str, ...], names: list[str],
                  t_rect_base: np.ndarray, has_left: bool) -> None:
    """Read back the first labelled frame: positions within 1 mm, boxes within 0.01 px."""
    lab = ds.labels
    frames = ds.frames.reset_index(drop=True)
    i = next((k for k, f in enumerate(frames['frame']) if (lab['frame'] == f).any()), 0)
    if not names:
        return
    fid = int(frames['frame'].iloc[i])
    want = lab[lab['frame'] == fid]
    got = read_labels(out / 'label_2' / f'{names[i]}.txt')
    t_base_rect = invert_T(t_rect_base)
    if len(got) != len(want):
        msg = (f'{out}: read back, frame {names[i]} holds {len(got)} labels, the dataset '
               f'{len(want)}')
        raise KittiError(msg)
    for r, g in zip(want.itertuples(), got):
        pos = transform_points(t_base_rect, g.location[None, :])[0]
        bad_box = has_left and np.isfinite([r.x1, r.y1, r.x2, r.y2]).all() and np.abs(
            g.box - [r.x1, r.y1, r.x2, r.y2]).max() > 0.01
        off = math.hypot(pos[0] - r.pos_x, pos[1] - r.pos_y)
        if len(got) != len(want) or off > 1e-3 or bad_box:
            msg = f'{out}: read back, frame {names[i]} does not hold the dataset\'s labels'
            raise KittiError(msg)
    if (out / 'velodyne').is_dir():
        cloud = ds.load_cloud(fid)
        back = read_points(out / 'velodyne' / f'{names[i]}.bin', fields)
        if cloud is not None and not np.array_equal(back['x'], cloud['x']):
            msg = f'{out}: read back, velodyne/{names[i]}.bin does not hold the dataset\'s points'
            raise KittiError(msg)
