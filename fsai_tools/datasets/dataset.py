"""The dataset on disk: create (atomically), open, validate.

A dataset is written into a temporary sibling folder and renamed into place when
complete, so a failed ingest leaves nothing behind. It is never changed afterwards.
"""

from __future__ import annotations

import json
import os
import sys
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fsai_tools import __version__
from fsai_tools.datasets.decode import (ImageSizeError, as_sweep, check_size, decode_bounded,
                                        npy_shape, to_bgr)
from fsai_tools.datasets.paths import contained
from fsai_tools.datasets.tables import KP_COLS as KP_COLS  # re-exported (pipelines import it)
from fsai_tools.datasets.tables import (AGAIN, FRAME_COLUMNS, FRAME_KINDS,  # noqa: F401
                                        LABEL_COLUMNS, LABEL_KINDS, ODOM_COLUMNS, ODOM_KINDS,
                                        READABLE_VERSIONS, DatasetError, check_kinds, open_meta,
                                        read_json, read_rig)
from fsai_tools.outputs import AtomicOutput
from fsai_tools.rig import Rig, save_rig

SCHEMA_VERSION = 2        # 2: decoded sweeps carry return_type; frames_from (LiDAR-only)
_AGAIN = AGAIN
# how pandas stored the string columns (see tables.write_parquet)
FRAME_STRINGS = {c: 'str' for c in ('left', 'left_encoding', 'right', 'right_encoding', 'cloud',
                                     'nearest_cloud')}
LABEL_STRINGS = {'cls': 'object', 'source': 'object'}

if TYPE_CHECKING:
    import pandas as pd


def read_table(path: Path, kinds: dict[str, str] | None = None,
               hint: str = 'write it again with fsai') -> pd.DataFrame:
    """A parquet table, checked: unreadable, cut or missing columns are one-line errors.

    ``kinds`` maps each required column to its kind (i, f, b or O); ``hint`` says what
    to do about a bad file.
    """
    import pandas as pd
    import pyarrow as pa

    path = Path(path)
    if not path.is_file():
        msg = f'{path}: missing; {hint}'
        raise DatasetError(msg)
    try:
        df = pd.read_parquet(path)
    except (pa.ArrowException, OSError) as err:
        why = ' '.join(str(err).split())[:120]
        msg = f'{path}: not a readable parquet table ({why}); {hint}'
        raise DatasetError(msg) from None
    check_kinds(path, {c: df[c].dtype for c in df.columns}, len(df), kinds or {}, hint)
    return df


def empty_labels() -> pd.DataFrame:
    """An empty labels table with the schema's columns and types."""
    import pandas as pd

    return pd.DataFrame({c: pd.Series(dtype=t) for c, t in LABEL_COLUMNS.items()})


def normalize_labels(rows: list[dict[str, Any]] | pd.DataFrame) -> pd.DataFrame:
    """Fill missing label columns with their defaults and fix the types."""
    import pandas as pd

    if isinstance(rows, pd.DataFrame) and list(rows.columns) == list(LABEL_COLUMNS) and all(
            str(rows[c].dtype) == t for c, t in LABEL_COLUMNS.items()):
        return rows
    df = pd.DataFrame(rows) if not isinstance(rows, pd.DataFrame) else rows.copy()
    defaults = {'int64': -1, 'float64': np.nan, 'bool': False, 'object': ''}
    for col, typ in LABEL_COLUMNS.items():
        if col not in df:
            df[col] = defaults[typ]
    df = df[list(LABEL_COLUMNS)]
    if len(df):
        df['label'] = np.arange(len(df))
    return df.astype(LABEL_COLUMNS)


def label_columns(cols: dict[str, Any]) -> dict[str, Any]:
    """:func:`normalize_labels` on a dict of columns (equal lengths; a str fills its
    column), without pandas: every schema column, in order, of its type."""
    n = max((len(v) for v in cols.values() if not isinstance(v, str)), default=0)
    defaults = {'int64': -1, 'float64': np.nan, 'bool': False, 'object': ''}
    out: dict[str, Any] = {}
    for col, typ in LABEL_COLUMNS.items():
        v = cols.get(col, defaults[typ])
        if typ == 'object':
            out[col] = [v] * n if isinstance(v, str) else [x if isinstance(x, str) else None
                                                            for x in v]
        elif np.ndim(v) == 0:
            out[col] = np.full(n, v, dtype=typ)
        else:
            out[col] = np.asarray(v).astype(typ)
    if n:
        out['label'] = np.arange(n, dtype=np.int64)
    return out


@dataclass
class DatasetWriter:
    """Builds a dataset in a temporary folder; :meth:`commit` renames it into place.

    The folder, its lock and its refusals (existing without force, overlapping an input)
    are :class:`fsai_tools.outputs.AtomicOutput`'s.
    """

    out: Path
    force: bool = False
    inputs: tuple[Path, ...] = ()
    tmp: Path = field(init=False)
    max_pending: int = 48
    background: bool = True     # False: each write done when asked (no thread hand-offs)
    _job: AtomicOutput = field(init=False, repr=False)
    _pool: ThreadPoolExecutor = field(init=False, repr=False)
    _pending: deque[Future] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self._job = AtomicOutput(self.out, self.force, self.inputs, 'dir', DatasetError)
        self.tmp = self._job.open()
        try:
            for sub in ('images/left', 'images/right', 'clouds'):
                (self.tmp / sub).mkdir(parents=True)
        except BaseException:
            self._job.discard()
            raise
        # File writes run beside the bag reading; at most max_pending buffers are held.
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='fsai-write')
        self._pending = deque()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._job.discard()

    def _submit(self, fn: Any, *args: object) -> None:
        if not self.background:
            fn(*args)
            return
        while len(self._pending) >= self.max_pending:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(fn, *args))

    def write_bytes(self, rel: str, data: object) -> None:
        """Write a byte buffer (bytes, memoryview or uint8 array) in the background."""
        self._submit(_write_buffer, os.path.join(self.tmp, rel), data)

    def copy_file(self, rel: str, src: Path) -> None:
        """Copy a file in as it is, in the background (the kernel's copy, no Python buffer)."""
        import shutil

        self._submit(shutil.copyfile, src, self.tmp / rel)

    def save_array(self, rel: str, arr: np.ndarray) -> None:
        """np.save an array in the background (the same bytes, in one write)."""
        self._submit(_save_npy, os.path.join(self.tmp, rel), arr)

    def flush(self) -> None:
        """Wait for every background write; re-raise the first failure."""
        while self._pending:
            self._pending.popleft().result()

    def path(self, rel: str) -> Path:
        """Absolute path of a file inside the dataset being written."""
        return self.tmp / rel

    def commit(self, meta: dict[str, Any], frames: Any, labels: Any, odometry: Any,
               rig: Rig | None) -> Path:
        """Write the tables and dataset.json, then rename into place.

        A table is a DataFrame, or a dict of columns (see :mod:`tables`) holding every
        column of the schema (labels as :func:`label_columns` gives them), written without
        pandas to the same bytes.
        """
        from fsai_tools.datasets import tables

        self.flush()
        if isinstance(frames, dict):
            tables.write_parquet(self.tmp / 'frames.parquet',
                                 {c: frames[c] for c in FRAME_COLUMNS}, FRAME_STRINGS)
        else:
            frames = frames.reindex(columns=FRAME_COLUMNS)
            frames.to_parquet(self.tmp / 'frames.parquet', index=False)
        if isinstance(labels, dict):
            tables.write_parquet(self.tmp / 'labels.parquet', labels, LABEL_STRINGS)
        else:
            normalize_labels(labels).to_parquet(self.tmp / 'labels.parquet', index=False)
        if isinstance(odometry, dict):
            tables.write_parquet(self.tmp / 'odometry.parquet',
                                 {c: odometry[c] for c in ODOM_COLUMNS}, {'source': tables.STR})
        else:
            odometry.reindex(columns=ODOM_COLUMNS).to_parquet(self.tmp / 'odometry.parquet',
                                                              index=False)
        if rig is not None:
            save_rig(rig, self.tmp / 'rig.yaml')
        # No clock time: the same input and options give the same bytes.
        meta = {'schema_version': SCHEMA_VERSION, 'tool': f'fsai-tools {__version__}', **meta}
        (self.tmp / 'dataset.json').write_text(json.dumps(meta, indent=2, default=str))
        return self._job.commit()


def utc_iso(t_ns: int) -> str:
    """A ROS time stamp (ns since the epoch) as ISO 8601 UTC, e.g. 2026-05-14T09:30:00.000Z."""
    from datetime import datetime, timezone

    dt = datetime.fromtimestamp(int(t_ns) // 1_000_000 / 1000, tz=timezone.utc)
    return dt.strftime('%Y-%m-%dT%H:%M:%S.') + f'{dt.microsecond // 1000:03d}Z'


def parse_utc_iso(text: str) -> int:
    """ISO 8601 (a naive time is UTC) to ns since the epoch; ValueError if it is not one."""
    from datetime import datetime, timezone

    dt = datetime.fromisoformat(text.strip().replace('Z', '+00:00'))
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return int(round(dt.timestamp() * 1e6)) * 1000


class Dataset:
    """A dataset opened for reading."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.meta = open_meta(self.root)
        self.frames = read_table(self.root / 'frames.parquet', FRAME_KINDS, _AGAIN)
        self._labels: pd.DataFrame | None = None
        self._odometry: pd.DataFrame | None = None
        self._rig: Rig | None | bool = False
        self._cloud_frame: str | None = None

    @property
    def labels(self) -> pd.DataFrame:
        """labels.parquet (read on first use)."""
        if self._labels is None:
            self._labels = read_table(self.root / 'labels.parquet', LABEL_KINDS, _AGAIN)
        return self._labels

    @property
    def odometry(self) -> pd.DataFrame:
        """odometry.parquet (read on first use)."""
        if self._odometry is None:
            self._odometry = read_table(self.root / 'odometry.parquet', ODOM_KINDS, _AGAIN)
        return self._odometry

    @property
    def rig(self) -> Rig | None:
        """The rig the dataset was ingested with, or None for image sets without one."""
        if self._rig is False:
            self._rig = read_rig(self.root)
        return self._rig  # type: ignore[return-value]

    def recorded_cones(self) -> pd.DataFrame | None:
        """The car's own published cones (recorded_cones.parquet) or None."""
        path = self.root / 'recorded_cones.parquet'
        if not path.is_file():
            return None
        return read_table(path, {'frame': 'i', 'x': 'f', 'y': 'f'}, 'ingest the bag again')

    def map(self) -> pd.DataFrame | None:
        """The ground-truth cone map (EUFS CSV columns) or None."""
        from fsai_tools.datasets.mapcsv import read_map

        path = self.root / 'map.csv'
        return read_map(path) if path.is_file() else None

    def file(self, rel: str) -> Path:
        """A path named in frames.parquet, refused when it leaves the dataset folder."""
        return contained(self.root, rel, self.root / 'frames.parquet')

    def expected_size(self, side: str) -> tuple[int, int] | None:
        """(width, height) every image of a side must have: the rig's camera, if any."""
        cam = getattr(self.rig, side, None) if self.rig is not None else None
        return None if cam is None else (int(cam.width), int(cam.height))
    @property
    def lidar_only(self) -> bool:
        """Whether frames are LiDAR sweeps with no camera (``ingest --frames-from lidar``)."""
        return self.meta.get('frames_from') == 'lidar'

    def require_camera(self, what: str, side: str = 'left') -> None:
        """Refuse, in one line naming the missing camera, a step that needs images."""
        if self.lidar_only or (self.frames[side].fillna('') == '').all():
            lidar = self.meta.get('topics', {}).get('lidar', 'a LiDAR')
            msg = (f'{self.root}: {what} needs the {side} camera, and this dataset is LiDAR-only '
                   f'(a frame per sweep of {lidar}, no {side} camera image); ingest a recording '
                   'with a camera')
            raise DatasetError(msg)

    def image_path(self, frame: int, side: str = 'left') -> Path | None:
        """Path of a frame's image, or None when it has none."""
        rel = self.frames.loc[self.frames['frame'] == frame, side]
        if rel.empty or not isinstance(rel.iloc[0], str) or not rel.iloc[0]:
            return None
        return self.file(rel.iloc[0])

    def load_image(self, frame: int, side: str = 'left') -> np.ndarray | None:
        """A frame's image as BGR uint8 (mono stays 2-D), or None."""
        row = self.frames.loc[self.frames['frame'] == frame]
        if row.empty:
            msg = f'{self.root}: no frame {frame}'
            raise DatasetError(msg)
        rel, enc = row.iloc[0][side], row.iloc[0][f'{side}_encoding']
        if self.lidar_only:
            self.require_camera('a command that reads images', side)
        if not isinstance(rel, str) or not rel:
            return None
        return read_image(self.file(rel), enc, self.expected_size(side))

    @property
    def cloud_frame(self) -> str:
        """The convention of the stored clouds (``packets.CLOUD_FRAMES``).

        dataset.json records it as ``cloud_frame``; a dataset written before has none, and
        its Pandar sweeps (packets decoded, and a Pandar model in rig.yaml, a Hesai topic
        name or 33-40 rings, which no Velodyne has) are in fsai's old frame.
        """
        if self._cloud_frame is None:
            self._cloud_frame = self._find_cloud_frame()
        return self._cloud_frame

    def _find_cloud_frame(self) -> str:
        from fsai_tools.datasets import packets as pk

        if isinstance(self.meta.get('cloud_frame'), str):
            return str(self.meta['cloud_frame'])
        counts = self.meta.get('counts') or {}
        if not (isinstance(counts, dict) and counts.get('packets_decoded')):
            return pk.POINTCLOUD_FRAME
        topic = str((self.meta.get('topics') or {}).get('lidar', '')).lower()
        try:
            model = self.rig.lidar.model.lower() if self.rig and self.rig.lidar else ''
        except DatasetError:
            model = ''
        hesai = model.startswith('pandar') or 'pandar' in topic or 'hesai' in topic
        if not hesai:       # camera bags recorded a VLP16 model for any packets: the rings
            clouds = self.frames['cloud'].dropna() if 'cloud' in self.frames else []
            rels = [c for c in clouds if isinstance(c, str) and c][:3]
            try:
                top = max((int(np.load(self.file(r))['ring'].max(initial=0)) for r in rels),
                          default=0)
                hesai = 32 <= top < 40
            except (OSError, ValueError, KeyError, IndexError, DatasetError):
                hesai = False
        return pk.OLD_HESAI_FRAME if hesai else pk.VELODYNE_FRAME

    def cloud_frame_note(self) -> str | None:
        """The one line naming clouds stored in fsai's old Hesai frame, else None."""
        from fsai_tools.datasets.packets import OLD_HESAI_FRAME

        if self.cloud_frame != OLD_HESAI_FRAME:
            return None
        return (f'note: {self.root}: its Hesai sweeps were decoded by an older fsai in its own '
                'frame (x to azimuth 0, no cloud_frame in dataset.json): they are read turned '
                "+90 deg about z into the Hesai driver frame its rig and tf expect; ingest the "
                'recording again to store them so')

    def announce_cloud_frame(self) -> None:
        """Print :meth:`cloud_frame_note` once (on stderr; worker processes inherit the mark)."""
        note = self.cloud_frame_note()
        import hashlib

        digest = hashlib.sha1(str(self.root.resolve()).encode()).hexdigest()[:12]
        key = f'FSAI_CLOUD_FRAME_NOTED_{digest}'
        if note is None or os.environ.get(key):
            return
        os.environ[key] = '1'
        print(note, file=sys.stderr)

    def load_cloud(self, frame: int, nearest: bool = False) -> np.ndarray | None:
        """A frame's point cloud (x, y, z, intensity, ring, time, return_type) or None.

        ``nearest`` gives the nearest sweep even beyond ingest's tolerance (column
        ``nearest_cloud``, offset ``dt_nearest_cloud_ms``; older datasets lack them). Clouds
        stored without return_type (from PointCloud2 topics, or version-1 datasets) read with
        return_type 0. Sweeps stored in fsai's old Hesai frame are returned in the Hesai driver
        frame (:attr:`cloud_frame`), with one note on stderr.
        """
        row = self.frames.loc[self.frames['frame'] == frame]
        col = 'nearest_cloud' if nearest and 'nearest_cloud' in self.frames else 'cloud'
        rel = row.iloc[0][col] if not row.empty else ''
        if not isinstance(rel, str) or not rel:
            return None
        return self.read_sweep(rel)

    def read_sweep(self, rel: str, as_stored: bool = False) -> np.ndarray:
        """The sweep file ``rel`` (a frame's ``cloud`` path) in its driver's frame: as
        :data:`SWEEP_DTYPE`, or with ``as_stored`` in the dtype it was stored with (its bytes
        unchanged where no frame turn applies)."""
        path = self.file(rel)
        try:
            npy_shape(path)
            cloud = np.load(path)
            if as_stored and (cloud.dtype.names is None
                              or not {'x', 'y', 'z'} <= set(cloud.dtype.names)):
                raise ValueError('no x, y, z fields')
            if not as_stored:
                cloud = as_sweep(cloud)
        except ImageSizeError as err:
            raise DatasetError(f'{err}; {_AGAIN}') from None
        except FileNotFoundError:
            msg = f'{path}: missing; {_AGAIN}'
            raise DatasetError(msg) from None
        except (OSError, ValueError, EOFError, TypeError) as err:
            why = ' '.join(str(err).split())[:100]
            msg = f'{path}: not a point cloud array ({why}); {_AGAIN}'
            raise DatasetError(msg) from None
        return self.to_driver_frame(cloud)

    def to_driver_frame(self, cloud: np.ndarray) -> np.ndarray:
        """A sweep as stored, turned into its driver's frame where the dataset keeps fsai's
        old Hesai frame (named once on stderr); every reader of stored sweeps goes through it."""
        if self.cloud_frame_note() is not None:
            self.announce_cloud_frame()
            x = cloud['x'].copy()                   # old frame to the Hesai driver frame
            cloud['x'] = -cloud['y']
            cloud['y'] = x
        return cloud

    def summary(self) -> dict[str, Any]:
        """Counts for a human summary."""
        f = self.frames
        return {'frames': len(f), 'with_right': int((f['right'].fillna('') != '').sum()),
                'with_cloud': int((f['cloud'].fillna('') != '').sum()), 'labels': len(self.labels)}


def _write_all(path: Path | str, parts: list[Any]) -> None:
    """Create ``path`` and write the buffers into it, in one system call where it can."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    try:
        views = [memoryview(p).cast('B') for p in parts]
        left = sum(len(v) for v in views)
        while left:
            done = os.writev(fd, views)
            left -= done
            while views and done >= len(views[0]):
                done -= len(views[0])
                views.pop(0)
            if views and done:
                views[0] = views[0][done:]
    finally:
        os.close(fd)


def _write_buffer(path: Path | str, data: object) -> None:
    if not isinstance(data, (bytes, memoryview)) or (
            isinstance(data, memoryview) and not data.c_contiguous):
        data = np.ascontiguousarray(data, dtype=np.uint8)
    _write_all(path, [data])


def _save_npy(path: Path | str, arr: np.ndarray) -> None:
    """What ``np.save(path, arr)`` writes (format 1.0 header, C order), in one write."""
    import io

    head = io.BytesIO()
    try:
        if arr.dtype.hasobject or not arr.flags.c_contiguous:
            raise ValueError('np.save writes it its own way')
        np.lib.format.write_array_header_1_0(head, np.lib.format.header_data_from_array_1_0(arr))
    except ValueError:             # (a header beyond format 1.0 too)
        np.save(path, arr)
        return
    _write_all(path, [head.getbuffer(), arr.reshape(-1).view(np.uint8) if arr.size else b''])


def read_image(path: Path, encoding: str, expect: tuple[int, int] | None = None) -> np.ndarray:
    """Read an image file of the dataset (jpg/png as encoded, npy raw with its encoding).

    The size comes from the header first: over the pixel limit, or another size than
    ``expect`` (the rig's camera), the image is refused before it is decoded.
    """
    if not path.is_file():
        msg = f'{path}: missing; {_AGAIN}'
        raise DatasetError(msg)
    try:
        if path.suffix == '.npy':
            shape, _ = npy_shape(path)
            if len(shape) not in (2, 3):
                msg = f'{path}: a {len(shape)}-D array is not an image'
                raise ImageSizeError(msg)
            check_size(shape[1], shape[0], str(path))
            if expect is not None and (shape[1], shape[0]) != tuple(expect):
                msg = f'{path}: {shape[1]}x{shape[0]} pixels, but {expect[0]}x{expect[1]} expected'
                raise ImageSizeError(msg)
            try:
                return np.ascontiguousarray(to_bgr(np.load(path), encoding))
            except (OSError, ValueError, EOFError) as err:
                why = ' '.join(str(err).split())[:100]
                msg = f'{path}: not a raw image array ({why}); {_AGAIN}'
                raise DatasetError(msg) from None
        try:
            data = path.read_bytes()
        except OSError as err:
            msg = f'{path}: cannot be read ({err.strerror})'
            raise DatasetError(msg) from None
        return decode_bounded(data, str(path), expect)
    except ImageSizeError as err:
        raise DatasetError(f'{err}; {_AGAIN}') from None
