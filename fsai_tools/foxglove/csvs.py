"""The CSV files the export reads (cone maps, planned paths, driven laps) as numpy columns,
with the standard library's csv reader: the export starts without pandas.

Cone maps follow :func:`fsai_tools.datasets.mapcsv.read_map`: EUFS columns
(``tag,x,y,...``) or FSDS's header-less ``tag,x,y``, ``car_start`` and ``midpoint`` rows left
out, class names normalised, maps in latitude/longitude with no x, y.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from fsai_tools.cones import normalize_class
from fsai_tools.datasets.tables import to_numpy
from fsai_tools.errors import FsaiError

NON_CONE_TAGS = {'car_start', 'midpoint'}


def _rows(path: Path, error: type[FsaiError], hint: str) -> list[list[str]]:
    try:
        with open(path, newline='') as fh:
            return [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except FileNotFoundError:
        raise error(f'{path}: missing; {hint}') from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        why = ' '.join(str(err).split())[:100]
        raise error(f'{path}: not a readable CSV ({why}); {hint}') from None


def read_columns(path: Path, numeric: list[str], error: type[FsaiError], hint: str,
                 text: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Columns of a CSV with a header (pyarrow's CSV reader): ``numeric`` as floats (each value
    a number), ``text`` as strings; a missing column or a non-number is one line naming the
    file."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    try:
        table = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(
            column_types={c: pa.string() for c in text}))
    except FileNotFoundError:
        raise error(f'{path}: missing; {hint}') from None
    except (pa.ArrowException, OSError) as err:
        why = ' '.join(str(err).split())[:100]
        raise error(f'{path}: not a readable CSV ({why}); {hint}') from None
    out: dict[str, np.ndarray] = {}
    for name in [*text, *numeric]:
        if name not in table.column_names:
            raise error(f'{path}: no column {name!r}; {hint}')
        col = table.column(name)
        if name in text:
            out[name] = np.asarray(col.to_pylist(), object)
            continue
        arr = to_numpy(col) if pa.types.is_integer(col.type) or pa.types.is_floating(
            col.type) or col.type == pa.null() and not len(col) else None
        if arr is None or (arr.dtype.kind == 'f' and np.isnan(arr).any()):
            raise error(f'{path}: a non-numeric value in {", ".join(numeric)}; {hint}')
        out[name] = arr.astype(float)
    return out


def read_cone_map(path: Path, error: type[FsaiError],
                  variances: bool = False) -> dict[str, np.ndarray]:
    """A cone map: ``cls``, ``x``, ``y`` (NaN for a latitude/longitude map), with
    ``variances`` also ``cov_xx``, ``cov_xy``, ``cov_yy`` (NaN where the file has none)."""
    rows = _rows(path, error, 'a cone map is an EUFS CSV (tag,x,y,...)')
    if not rows:
        raise error(f'{path}: empty map file')
    first = ','.join(rows[0]).lower().replace(' ', '')
    if first.startswith('tag,') or 'latitude' in first:
        head, body = [c.strip().lower() for c in rows[0]], rows[1:]
    else:
        head, body = ['tag', 'x', 'y'], [r[:3] for r in rows]
    if 'tag' not in head:
        raise error(f'{path}: no tag column (expected EUFS columns tag,x,y,direction,...)')

    def col(name: str) -> list[str] | None:
        if name not in head:
            return None
        i = head.index(name)
        return [r[i].strip() if i < len(r) else '' for r in body]

    tags = [t.lower() for t in col('tag') or []]
    keep = [k for k, t in enumerate(tags) if t not in NON_CONE_TAGS]
    try:
        cls = [normalize_class(tags[k]) for k in keep]
    except ValueError as err:
        raise error(f'{path}: {err}') from None
    out: dict[str, np.ndarray] = {'cls': np.asarray(cls, object)}
    lat = 'latitude' in head and 'longitude' in head
    for c in ('x', 'y'):
        values = col(c)
        if values is None and not lat:
            raise error(f'{path}: no {c} column')
        out[c] = np.full(len(keep), np.nan) if lat or values is None else _floats(
            [values[k] for k in keep])
        if not lat and np.isnan(out[c]).any():
            bad = int(np.flatnonzero(np.isnan(out[c]))[0])
            raise error(f'{path}: cone row {bad} has a non-numeric x or y')
    if variances:
        for key, name in (('cov_xx', 'x_variance'), ('cov_xy', 'xy_covariance'),
                          ('cov_yy', 'y_variance')):
            values = col(name)
            out[key] = np.full(len(keep), np.nan) if values is None else _floats(
                [values[k] for k in keep])
    return out


def _floats(values: list[str]) -> np.ndarray:
    out = np.full(len(values), np.nan)
    for i, v in enumerate(values):
        try:
            out[i] = float(v)
        except ValueError:
            pass
    return out
