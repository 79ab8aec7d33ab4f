"""The dataset as the export reads it: its tables as numpy columns (pyarrow, no pandas), its
rig and cone map, and its images and sweeps as byte ranges of their files, so the writer
copies them into the MCAP as stored. No message encoding here.

The checks are the dataset's own (:mod:`~fsai_tools.datasets.tables`, and
:func:`~fsai_tools.datasets.paths.contained` for every path ``frames.parquet`` names). A
dataset that keeps fsai's old Hesai frame has its sweeps turned on reading
(:meth:`fsai_tools.datasets.dataset.Dataset.read_sweep`), so they are read through it.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np

from fsai_tools.datasets.paths import contained
from fsai_tools.datasets.tables import (
    AGAIN,
    FRAME_KINDS,
    LABEL_KINDS,
    ODOM_KINDS,
    DatasetError,
    open_meta,
    read_columns,
    read_rig,
)
from fsai_tools.foxglove import csvs
from fsai_tools.foxglove.mcapfile import FileRange

OLD_HESAI_FRAME = 'fsai-old-hesai'       # fsai_tools.datasets.packets.OLD_HESAI_FRAME


class Source:
    """A dataset folder opened for the export."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.meta = open_meta(self.root)
        self.frames = read_columns(self.root / 'frames.parquet', FRAME_KINDS, AGAIN)
        self._labels: dict[str, np.ndarray] | None = None
        self._odometry: dict[str, np.ndarray] | None = None
        self._rig: Any = False
        self._base = os.path.abspath(self.root)
        self._dirs: set[str] = set()          # folders checked to lie inside the dataset
        self._dataset: Any = None

    @property
    def labels(self) -> dict[str, np.ndarray]:
        """labels.parquet."""
        if self._labels is None:
            self._labels = read_columns(self.root / 'labels.parquet', LABEL_KINDS, AGAIN)
        return self._labels

    @property
    def odometry(self) -> dict[str, np.ndarray]:
        """odometry.parquet."""
        if self._odometry is None:
            self._odometry = read_columns(self.root / 'odometry.parquet', ODOM_KINDS, AGAIN)
        return self._odometry

    @property
    def rig(self) -> Any:
        """The rig (:class:`fsai_tools.rig.Rig`) or None for image sets without one."""
        if self._rig is False:
            self._rig = read_rig(self.root)
        return self._rig

    @property
    def lidar_only(self) -> bool:
        """Frames are LiDAR sweeps with no camera."""
        return self.meta.get('frames_from') == 'lidar'

    def cone_map(self) -> dict[str, np.ndarray] | None:
        """map.csv: cls, x, y; None without one."""
        path = self.root / 'map.csv'
        return csvs.read_cone_map(path, DatasetError) if path.is_file() else None

    def file(self, rel: str) -> tuple[Path, int]:
        """A file ``frames.parquet`` names, checked to lie inside the dataset (symlinks
        included), and its size."""
        if isinstance(rel, str) and rel and '\x00' not in rel:
            path = os.path.normpath(os.path.join(self._base, rel))
            if os.path.dirname(path) in self._dirs:
                try:
                    st = os.lstat(path)
                except OSError:
                    st = None
                if st is not None and not stat.S_ISLNK(st.st_mode):
                    return Path(path), st.st_size
        checked = contained(self.root, rel, self.root / 'frames.parquet')
        try:
            st = os.stat(checked)
        except OSError as err:
            raise DatasetError(f'{checked}: cannot be read ({err.strerror}); {AGAIN}') from None
        if not os.path.islink(checked):   # its folder's real path lies inside the dataset
            self._dirs.add(os.path.dirname(os.path.abspath(checked)))
        return checked, st.st_size

    def image(self, rel: str) -> FileRange:
        """A stored JPEG or PNG: its whole file."""
        path, size = self.file(rel)
        return FileRange(path, 0, size)

    def sweep(self, rel: str) -> tuple[np.dtype[Any], FileRange | bytes]:
        """A sweep's dtype and its points' bytes as stored: the .npy file's data range, or,
        where the dataset's clouds must be turned on reading (old Hesai frame), the turned
        array's bytes."""
        if self.meta.get('cloud_frame') in (None, OLD_HESAI_FRAME):
            arr = self._turned(rel)
            return arr.dtype, np.ascontiguousarray(arr).tobytes()
        path, size = self.file(rel)
        dtype, offset, need = _npy_header(path, size)
        if dtype.names is None or not {'x', 'y', 'z'} <= set(dtype.names):
            raise DatasetError(f'{path}: not a point cloud array (no x, y, z fields); {AGAIN}')
        return dtype, FileRange(path, offset, need)

    def raw_image(self, frame: int, side: str) -> np.ndarray | None:
        """A frame's image stored as .npy (BGR or mono), through the dataset's reader."""
        img: np.ndarray | None = self._full().load_image(frame, side)
        return img

    def _turned(self, rel: str) -> np.ndarray:
        arr: np.ndarray = self._full().read_sweep(rel, as_stored=True)
        return arr

    def _full(self) -> Any:
        if self._dataset is None:       # the pandas reader, for the rare slow cases only
            from fsai_tools.datasets.dataset import Dataset

            self._dataset = Dataset(self.root)
        return self._dataset


_SHAPE = re.compile(r"'shape':\s*\((\d+),?\)")
_HEADERS: dict[str, tuple[np.dtype[Any], bool]] = {}


def _npy_header(path: Path, size: int) -> tuple[np.dtype[Any], int, int]:
    """dtype, data offset and data length of a one-dimensional .npy file, checked against its
    size. Sweeps differ only in their length, so each header form is parsed (by numpy) once."""
    try:
        with open(path, 'rb') as fh:
            head = fh.read(12)
            if head[:6] != b'\x93NUMPY' or head[6] not in (1, 2, 3):
                raise ValueError('not a .npy file (no \\x93NUMPY magic)')
            if head[6] == 1:
                n, offset = int.from_bytes(head[8:10], 'little'), 10
            else:
                n, offset = int.from_bytes(head[8:12], 'little'), 12
            fh.seek(offset)
            text = fh.read(n).decode('latin1')
        offset += n
        m = _SHAPE.search(text)
        if m is None:
            raise ValueError(f'header {text.strip()[:60]!r} is not of one-dimensional points')
        form = text[:m.start()] + text[m.end():]
        if form not in _HEADERS:
            fmt = np.lib.format
            with open(path, 'rb') as fh:
                version = fmt.read_magic(fh)
                read = (fmt.read_array_header_1_0 if version == (1, 0)
                        else fmt.read_array_header_2_0)
                _shape, fortran, dtype = read(fh)
            _HEADERS[form] = (dtype, fortran)
        dtype, _fortran = _HEADERS[form]
        shape = int(m.group(1))
    except (OSError, ValueError, SyntaxError, UnicodeDecodeError) as err:
        why = ' '.join(str(err).split())[:100]
        raise DatasetError(f'{path}: not a point cloud array ({why}); {AGAIN}') from None
    need = shape * dtype.itemsize
    if dtype.hasobject or size < offset + need:
        raise DatasetError(f'{path}: its header promises {shape} {dtype} ({offset + need} '
                           f'bytes) but the file has {size}; {AGAIN}')
    return dtype, offset, need
