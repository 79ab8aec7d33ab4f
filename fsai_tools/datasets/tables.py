"""Tables as columns of arrays, written to parquet as pandas writes them, without pandas.

``fsai ingest`` builds its tables column by column; importing pandas to write them would
cost a new process more than the whole ingest of a small bag. :func:`write_parquet` writes
the bytes ``pd.DataFrame(columns).to_parquet(path, index=False)`` writes (the same Arrow
schema and the same ``pandas`` schema metadata), so every reader, pandas included, reads
them as before.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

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


def _bits(mask: np.ndarray) -> Any:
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
        arr = pa.Array.from_buffers(typ, len(vals), [_bits(valid) if nulls else None,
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
        return (pa.Array.from_buffers(pa.bool_(), n, [None, _bits(a)]),
                {'pandas_type': name, 'numpy_type': name})
    a = np.ascontiguousarray(a, dtype=name)
    nan = np.isnan(a) if name == 'float64' else np.zeros(n, bool)
    nulls = int(nan.sum())
    typ = pa.float64() if name == 'float64' else pa.int64()
    arr = pa.Array.from_buffers(typ, n, [_bits(~nan) if nulls else None, pa.py_buffer(a)], nulls)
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
