"""The dataset's tables and their checks, with no pandas: the columns each table must hold,
``dataset.json`` opened and checked, a parquet table read with pyarrow into numpy columns
(for readers that need columns only, such as the Foxglove export, and start fast), and
columns written to parquet as pandas writes them (``fsai ingest`` builds its tables column by
column; importing pandas to write them would cost a new process more than the whole ingest
of a small bag): :func:`write_parquet` writes the bytes
``pd.DataFrame(columns).to_parquet(path, index=False)`` writes (the same Arrow schema and the
same ``pandas`` schema metadata), so every reader, pandas included, reads them as before.

:mod:`~fsai_tools.datasets.dataset` builds its pandas tables on the same checks.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from fsai_tools.errors import FsaiError

READABLE_VERSIONS = (1, 2)
AGAIN = 'the dataset is damaged: ingest its source again'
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
                 'true_yaw', 'cloud_in_tolerance', 'nearest_cloud', 'dt_nearest_cloud_ms']
ODOM_COLUMNS = ['t_ns', 'source', 'x', 'y', 'z', 'qx', 'qy', 'qz', 'qw', 'yaw', 'vx', 'vy', 'wz',
                'var_x', 'var_y', 'var_yaw']

# The column kinds a table must have: i integer, f number (integer or float), b bool, O any
FRAME_KINDS = {'frame': 'i', 't_ns': 'i', 'left': 'O', 'left_encoding': 'O', 'right': 'O',
               'right_encoding': 'O', 'cloud': 'O', 'dt_right_ms': 'f', 'dt_cloud_ms': 'f'}
LABEL_KINDS = {c: {'int64': 'i', 'float64': 'f', 'bool': 'b', 'object': 'O'}[t]
               for c, t in LABEL_COLUMNS.items()}
ODOM_KINDS = {'t_ns': 'i', 'source': 'O', 'x': 'f', 'y': 'f', 'yaw': 'f'}
KIND_OK = {'i': 'iu', 'f': 'iuf', 'b': 'b', 'O': 'OSUiufb'}
KIND_NAME = {'i': 'integers', 'f': 'numbers', 'b': 'booleans', 'O': 'values'}


class DatasetError(FsaiError):
    """A dataset is missing, incomplete or of another schema."""


def read_rig(root: Path) -> Any:
    """The dataset's ``rig.yaml`` (a :class:`fsai_tools.rig.Rig`), or None for image sets
    without one; a rig that does not load is a one-line :class:`DatasetError`."""
    from fsai_tools.rig import RigError, load_rig

    path = Path(root) / 'rig.yaml'
    try:
        return load_rig(path) if path.is_file() else None
    except RigError as err:
        raise DatasetError(str(err)) from None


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


def open_meta(root: Path) -> dict[str, Any]:
    """``dataset.json`` of a dataset folder, checked: present, an object of a readable schema
    version, with the three tables beside it."""
    meta_path = root / 'dataset.json'
    if not meta_path.is_file():
        msg = f'{root}: not a dataset (no dataset.json); create one with fsai ingest'
        raise DatasetError(msg)
    meta = read_json(meta_path, 'ingest the source again')
    if not isinstance(meta, dict):
        msg = f'{meta_path}: not a dataset description (a JSON object); ingest it again'
        raise DatasetError(msg)
    version = meta.get('schema_version')
    if version not in READABLE_VERSIONS:
        msg = (f'{meta_path}: schema_version {version!r}, this fsai reads '
               f'{", ".join(map(str, READABLE_VERSIONS))}; re-run fsai ingest with this version')
        raise DatasetError(msg)
    for name in ('frames.parquet', 'labels.parquet', 'odometry.parquet'):
        if not (root / name).is_file():
            msg = f'{root / name}: missing; the dataset is incomplete, ingest it again'
            raise DatasetError(msg)
    return meta


def check_kinds(path: Path, dtypes: dict[str, np.dtype[Any]], n_rows: int,
                kinds: dict[str, str], hint: str) -> None:
    """Refuse a table (its columns' numpy dtypes) without a required column or with one of
    another kind, in one line naming the file and the column."""
    for col, kind in kinds.items():
        if col not in dtypes:
            msg = f'{path}: no column {col!r}; {hint}'
            raise DatasetError(msg)
        if n_rows and dtypes[col].kind not in KIND_OK[kind]:
            msg = f'{path}: column {col!r} holds {dtypes[col]}, not {KIND_NAME[kind]}; {hint}'
            raise DatasetError(msg)


def read_columns(path: Path, kinds: dict[str, str] | None = None,
                 hint: str = 'write it again with fsai') -> dict[str, np.ndarray]:
    """A parquet table as numpy columns (pyarrow, no pandas), checked as
    :func:`~fsai_tools.datasets.dataset.read_table` checks it: integers with nulls read as
    floats with NaN, strings and booleans with nulls as objects (None)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        msg = f'{path}: missing; {hint}'
        raise DatasetError(msg)
    try:
        table = pq.ParquetFile(path).read()
        cols = {name: to_numpy(table.column(name)) for name in table.column_names}
    except (pa.ArrowException, OSError) as err:
        why = ' '.join(str(err).split())[:120]
        msg = f'{path}: not a readable parquet table ({why}); {hint}'
        raise DatasetError(msg) from None
    check_kinds(path, {c: a.dtype for c, a in cols.items()}, table.num_rows, kinds or {}, hint)
    return cols


def to_numpy(col: Any) -> np.ndarray:
    """A column as numpy without pandas (which pyarrow's ``to_numpy`` imports): numbers and
    booleans from the arrow buffers, anything else through Python objects."""
    import pyarrow as pa

    kind = col.type
    numeric = pa.types.is_integer(kind) or pa.types.is_floating(kind)
    if not (numeric or pa.types.is_boolean(kind)) or (
            pa.types.is_boolean(kind) and col.null_count):
        values = col.to_pylist()
        if col.null_count and not pa.types.is_boolean(kind):     # as pandas: NaN
            values = [np.nan if v is None else v for v in values]
        return np.asarray(values, object)
    parts = [_primitive(c, pa.types.is_boolean(kind)) for c in col.chunks]
    if not parts:
        return np.zeros(0, bool if pa.types.is_boolean(kind) else _dtype(kind))
    out = np.concatenate(parts) if len(parts) > 1 else parts[0]
    return out


def _dtype(kind: Any) -> np.dtype[Any]:
    import pyarrow as pa

    if pa.types.is_floating(kind):
        return np.dtype(f'<f{kind.bit_width // 8}')
    sign = 'i' if pa.types.is_signed_integer(kind) else 'u'
    return np.dtype(f'<{sign}{kind.bit_width // 8}')


def _bits(buf: Any, offset: int, n: int) -> np.ndarray:
    raw = np.frombuffer(buf, np.uint8)
    return np.unpackbits(raw, bitorder='little')[offset:offset + n].astype(bool)


def _primitive(arr: Any, boolean: bool) -> np.ndarray:
    """One arrow chunk of numbers or booleans; nulls as NaN (integers with nulls as floats)."""
    n, off = len(arr), arr.offset
    validity, values = arr.buffers()[:2]
    if boolean:
        return _bits(values, off, n) if n else np.zeros(0, bool)
    dt = _dtype(arr.type)
    out = np.frombuffer(values, dt, count=n, offset=off * dt.itemsize) if n else np.zeros(0, dt)
    if arr.null_count:
        out = out.astype(float)
        out[~_bits(validity, off, n)] = np.nan
    return out


# ---------------------------------------------------------------- writing, as pandas did

# How pandas stores a string column: its default string dtype (``str``, Arrow large_string)
# or an ``object`` column of str (``astype(object)``, Arrow string).
STR = 'str'
OBJECT = 'object'
_NUMERIC = {'i': 'int64', 'f': 'float64', 'b': 'bool'}


@cache
def _versions() -> tuple[str, str]:
    """(pyarrow's version, pandas' version) as pandas' metadata names them."""
    from importlib.metadata import version

    import pyarrow as pa

    return pa.__version__, version('pandas')


def _bitmap(mask: np.ndarray) -> Any:
    """An Arrow bitmap (validity or bool data) of a bool array."""
    import pyarrow as pa

    return pa.py_buffer(np.packbits(mask, bitorder='little'))


def _column(values: Any, kind: str | None) -> tuple[Any, dict[str, Any]]:
    """An Arrow array of one column and its entry in pandas' metadata, as
    ``pa.Table.from_pandas`` makes them (NaN and None are nulls). Built from buffers:
    ``pa.array`` would import pandas."""
    import pyarrow as pa

    if kind in (STR, OBJECT):
        vals = list(values)
        valid = np.array([v is not None for v in vals], dtype=bool)
        data = [v.encode() for v in vals if v is not None]
        lengths = np.zeros(len(vals), np.int64)
        lengths[valid] = [len(b) for b in data]
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        typ = pa.large_string() if kind == STR else pa.string()
        offsets = offsets.astype(np.int64 if kind == STR else np.int32)
        nulls = int((~valid).sum())
        arr = pa.Array.from_buffers(typ, len(vals), [_bitmap(valid) if nulls else None,
                                                     pa.py_buffer(offsets),
                                                     pa.py_buffer(b''.join(data))], nulls)
        entry = ({'pandas_type': 'object', 'numpy_type': 'str'} if kind == STR
                 else {'pandas_type': 'unicode', 'numpy_type': 'object'})
        return arr, entry
    a = np.asarray(values)
    name = _NUMERIC.get(a.dtype.kind) if a.dtype.itemsize == 8 or a.dtype.kind == 'b' else None
    if name is None or a.ndim != 1:
        msg = f'column of {a.dtype} ({a.ndim}-D): not a table column this writer knows'
        raise TypeError(msg)
    n = len(a)
    if name == 'bool':
        return (pa.Array.from_buffers(pa.bool_(), n, [None, _bitmap(a)]),
                {'pandas_type': name, 'numpy_type': name})
    a = np.ascontiguousarray(a, dtype=name)
    nan = np.isnan(a) if name == 'float64' else np.zeros(n, bool)
    nulls = int(nan.sum())
    typ = pa.float64() if name == 'float64' else pa.int64()
    arr = pa.Array.from_buffers(typ, n, [_bitmap(~nan) if nulls else None, pa.py_buffer(a)], nulls)
    return arr, {'pandas_type': name, 'numpy_type': name}


def write_parquet(path: Path, columns: dict[str, Any], kinds: dict[str, str] | None = None
                  ) -> None:
    """Write columns (1-D int64, float64 or bool arrays; sequences of str, or None for
    missing, named in ``kinds`` as :data:`STR` or :data:`OBJECT`) as pandas would."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    kinds = kinds or {}
    arrays, entries = [], []
    for name, values in columns.items():
        arr, entry = _column(values, kinds.get(name))
        arrays.append(arr)
        entries.append({'name': name, 'field_name': name, **entry, 'metadata': None})
    arrow_v, pandas_v = _versions()
    meta = {'index_columns': [], 'column_indexes': [], 'columns': entries, 'attributes': {},
            'creator': {'library': 'pyarrow', 'version': arrow_v}, 'pandas_version': pandas_v}
    schema = pa.schema([pa.field(n, a.type) for n, a in zip(columns, arrays)],
                       metadata={b'pandas': json.dumps(meta).encode()})
    table = pa.Table.from_arrays(arrays, schema=schema)
    pq.write_table(table, str(path), compression='snappy')


def lexsort_rows(keys: list[np.ndarray]) -> np.ndarray:
    """The stable order of rows sorted by several keys, the first most significant (as
    pandas' ``sort_values(keys, kind='stable')``); string keys sort as Python str."""
    codes = []
    for k in keys:
        k = np.asarray(k)
        if k.dtype.kind in 'OUS':
            _, inv = np.unique(k.astype(str), return_inverse=True)
            k = inv
        codes.append(k)
    return np.lexsort(codes[::-1]) if codes and len(codes[0]) else np.arange(0)
