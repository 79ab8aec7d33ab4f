"""The dataset on disk: create (atomically), open, validate.

A dataset is written into a temporary sibling folder and renamed into place when
complete, so a failed ingest leaves nothing behind. It is never changed afterwards.
"""

from __future__ import annotations

import json
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from fsai_tools import __version__
from fsai_tools.datasets.decode import CLOUD_DTYPE, to_bgr
from fsai_tools.errors import FsaiError
from fsai_tools.outputs import AtomicOutput
from fsai_tools.rig import Rig, RigError, load_rig, save_rig

SCHEMA_VERSION = 1
_AGAIN = 'the dataset is damaged: ingest its source again'
KP_COLS = [f'kp{i}_{a}' for i in range(7) for a in ('u', 'v')]
LABEL_COLUMNS = {
    'frame': 'int64', 'label': 'int64', 'cls': 'object', 'x1': 'float64', 'y1': 'float64',
    'x2': 'float64', 'y2': 'float64', 'rx1': 'float64', 'ry1': 'float64', 'rx2': 'float64',
    'ry2': 'float64', **{c: 'float64' for c in KP_COLS}, 'pos_x': 'float64', 'pos_y': 'float64',
    'pos_z': 'float64', 'cone_id': 'int64', 'visible_fraction': 'float64',
    'knocked_over': 'bool', 'truncated': 'bool', 'occluded': 'float64', 'displaced': 'bool',
    'source': 'object',
}
FRAME_COLUMNS = ['frame', 't_ns', 'left', 'left_encoding', 'right', 'right_encoding', 'cloud',
                 'dt_right_ms', 'dt_cloud_ms', 'odom_x', 'odom_y', 'odom_yaw', 'true_x', 'true_y',
                 'true_yaw']
ODOM_COLUMNS = ['t_ns', 'source', 'x', 'y', 'z', 'qx', 'qy', 'qz', 'qw', 'yaw', 'vx', 'vy', 'wz',
                'var_x', 'var_y', 'var_yaw']


class DatasetError(FsaiError):
    """A dataset is missing, incomplete or of another schema."""


# The column kinds a table must have: i integer, f number (integer or float), b bool, O any
FRAME_KINDS = {'frame': 'i', 't_ns': 'i', 'left': 'O', 'left_encoding': 'O', 'right': 'O',
               'right_encoding': 'O', 'cloud': 'O', 'dt_right_ms': 'f', 'dt_cloud_ms': 'f'}
LABEL_KINDS = {c: {'int64': 'i', 'float64': 'f', 'bool': 'b', 'object': 'O'}[t]
               for c, t in LABEL_COLUMNS.items()}
ODOM_KINDS = {'t_ns': 'i', 'source': 'O', 'x': 'f', 'y': 'f', 'yaw': 'f'}
_KIND_OK = {'i': 'iu', 'f': 'iuf', 'b': 'b', 'O': 'OSUiufb'}
_KIND_NAME = {'i': 'integers', 'f': 'numbers', 'b': 'booleans', 'O': 'values'}


def read_table(path: Path, kinds: dict[str, str] | None = None,
               hint: str = 'write it again with fsai') -> pd.DataFrame:
    """A parquet table, checked: unreadable, cut or missing columns are one-line errors.

    ``kinds`` maps each required column to its kind (i, f, b or O); ``hint`` says what
    to do about a bad file.
    """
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
    for col, kind in (kinds or {}).items():
        if col not in df.columns:
            msg = f'{path}: no column {col!r}; {hint}'
            raise DatasetError(msg)
        if len(df) and df[col].dtype.kind not in _KIND_OK[kind]:
            msg = (f'{path}: column {col!r} holds {df[col].dtype}, not {_KIND_NAME[kind]}; '
                   f'{hint}')
            raise DatasetError(msg)
    return df


def read_json(path: Path, hint: str = 'write it again with fsai') -> Any:
    """A JSON file; unreadable or invalid JSON is a one-line error naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        msg = f'{path}: missing; {hint}'
        raise DatasetError(msg) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        msg = f'{path}: not valid JSON ({err}); {hint}'
        raise DatasetError(msg) from None


def empty_labels() -> pd.DataFrame:
    """An empty labels table with the schema's columns and types."""
    return pd.DataFrame({c: pd.Series(dtype=t) for c, t in LABEL_COLUMNS.items()})


def normalize_labels(rows: list[dict[str, Any]] | pd.DataFrame) -> pd.DataFrame:
    """Fill missing label columns with their defaults and fix the types."""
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

    def _submit(self, fn: object, *args: object) -> None:
        while len(self._pending) >= self.max_pending:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(fn, *args))

    def write_bytes(self, rel: str, data: object) -> None:
        """Write a byte buffer (bytes, memoryview or uint8 array) in the background."""
        self._submit(_write_buffer, self.tmp / rel, data)

    def save_array(self, rel: str, arr: np.ndarray) -> None:
        """np.save an array in the background."""
        self._submit(np.save, self.tmp / rel, arr)

    def flush(self) -> None:
        """Wait for every background write; re-raise the first failure."""
        while self._pending:
            self._pending.popleft().result()

    def path(self, rel: str) -> Path:
        """Absolute path of a file inside the dataset being written."""
        return self.tmp / rel

    def commit(self, meta: dict[str, Any], frames: pd.DataFrame, labels: pd.DataFrame,
               odometry: pd.DataFrame, rig: Rig | None) -> Path:
        """Write the tables and dataset.json, then rename into place."""
        self.flush()
        frames = frames.reindex(columns=FRAME_COLUMNS)
        frames.to_parquet(self.tmp / 'frames.parquet', index=False)
        normalize_labels(labels).to_parquet(self.tmp / 'labels.parquet', index=False)
        odometry.reindex(columns=ODOM_COLUMNS).to_parquet(self.tmp / 'odometry.parquet',
                                                          index=False)
        if rig is not None:
            save_rig(rig, self.tmp / 'rig.yaml')
        meta = {'schema_version': SCHEMA_VERSION, 'tool': f'fsai-tools {__version__}',
                'created_unix': round(time.time(), 3), **meta}
        (self.tmp / 'dataset.json').write_text(json.dumps(meta, indent=2, default=str))
        return self._job.commit()


class Dataset:
    """A dataset opened for reading."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        meta_path = self.root / 'dataset.json'
        if not meta_path.is_file():
            msg = f'{self.root}: not a dataset (no dataset.json); create one with fsai ingest'
            raise DatasetError(msg)
        self.meta = read_json(meta_path, 'ingest the source again')
        if not isinstance(self.meta, dict):
            msg = f'{meta_path}: not a dataset description (a JSON object); ingest it again'
            raise DatasetError(msg)
        version = self.meta.get('schema_version')
        if version != SCHEMA_VERSION:
            msg = (f'{meta_path}: schema_version {version!r}, this fsai reads {SCHEMA_VERSION}; '
                   're-run fsai ingest with this version')
            raise DatasetError(msg)
        for name in ('frames.parquet', 'labels.parquet', 'odometry.parquet'):
            if not (self.root / name).is_file():
                msg = f'{self.root / name}: missing; the dataset is incomplete, ingest it again'
                raise DatasetError(msg)
        self.frames = read_table(self.root / 'frames.parquet', FRAME_KINDS, _AGAIN)
        self._labels: pd.DataFrame | None = None
        self._odometry: pd.DataFrame | None = None
        self._rig: Rig | None | bool = False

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
            path = self.root / 'rig.yaml'
            try:
                self._rig = load_rig(path) if path.is_file() else None
            except RigError as err:
                raise DatasetError(str(err)) from None
        return self._rig  # type: ignore[return-value]

    def map(self) -> pd.DataFrame | None:
        """The ground-truth cone map (EUFS CSV columns) or None."""
        from fsai_tools.datasets.mapcsv import read_map

        path = self.root / 'map.csv'
        return read_map(path) if path.is_file() else None

    def image_path(self, frame: int, side: str = 'left') -> Path | None:
        """Path of a frame's image, or None when it has none."""
        rel = self.frames.loc[self.frames['frame'] == frame, side]
        if rel.empty or not isinstance(rel.iloc[0], str) or not rel.iloc[0]:
            return None
        return self.root / rel.iloc[0]

    def load_image(self, frame: int, side: str = 'left') -> np.ndarray | None:
        """A frame's image as BGR uint8 (mono stays 2-D), or None."""
        row = self.frames.loc[self.frames['frame'] == frame]
        if row.empty:
            msg = f'{self.root}: no frame {frame}'
            raise DatasetError(msg)
        rel, enc = row.iloc[0][side], row.iloc[0][f'{side}_encoding']
        if not isinstance(rel, str) or not rel:
            return None
        return read_image(self.root / rel, enc)

    def load_cloud(self, frame: int) -> np.ndarray | None:
        """A frame's point cloud (structured x, y, z, intensity, ring, time) or None."""
        row = self.frames.loc[self.frames['frame'] == frame]
        rel = row.iloc[0]['cloud'] if not row.empty else ''
        if not isinstance(rel, str) or not rel:
            return None
        path = self.root / rel
        try:
            arr = np.load(path)
            return arr.astype(CLOUD_DTYPE, copy=False)
        except FileNotFoundError:
            msg = f'{path}: missing; {_AGAIN}'
            raise DatasetError(msg) from None
        except (OSError, ValueError, EOFError, TypeError) as err:
            why = ' '.join(str(err).split())[:100]
            msg = f'{path}: not a point cloud array ({why}); {_AGAIN}'
            raise DatasetError(msg) from None

    def summary(self) -> dict[str, Any]:
        """Counts for a human summary."""
        f = self.frames
        return {'frames': len(f), 'with_right': int((f['right'].fillna('') != '').sum()),
                'with_cloud': int((f['cloud'].fillna('') != '').sum()), 'labels': len(self.labels)}


def _write_buffer(path: Path, data: object) -> None:
    with path.open('wb') as fh:
        fh.write(memoryview(np.ascontiguousarray(data, dtype=np.uint8)))


def read_image(path: Path, encoding: str) -> np.ndarray:
    """Read an image file of the dataset (jpg/png as encoded, npy raw with its encoding)."""
    if path.suffix == '.npy':
        try:
            return np.ascontiguousarray(to_bgr(np.load(path), encoding))
        except (OSError, ValueError, EOFError) as err:
            why = ' '.join(str(err).split())[:100]
            msg = f'{path}: not a raw image array ({why}); {_AGAIN}'
            raise DatasetError(msg) from None
    if not path.is_file():
        msg = f'{path}: missing; {_AGAIN}'
        raise DatasetError(msg)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        msg = f'{path}: cannot be decoded as an image; {_AGAIN}'
        raise DatasetError(msg)
    return img
