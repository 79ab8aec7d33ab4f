"""Cone maps as EUFS track CSV (``tag,x,y,direction,x_variance,y_variance,xy_covariance``).

FSDS's header-less 7-column CSV and maps in latitude/longitude (``tag,latitude,longitude``)
are read too. Rows are returned in file order: a cone's track id is its row index among
the cone rows (``car_start`` and ``midpoint`` rows are not cones).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fsai_tools.cones import EUFS_TAGS, normalize_class
from fsai_tools.errors import FsaiError

EUFS_COLUMNS = ['tag', 'x', 'y', 'direction', 'x_variance', 'y_variance', 'xy_covariance']
NON_CONE_TAGS = {'car_start', 'midpoint'}


if TYPE_CHECKING:
    import pandas as pd


class MapError(FsaiError):
    """A cone map file is unusable."""


def read_map(path: Path | str) -> pd.DataFrame:
    """Read a cone map; returns columns cone_id, cls, x, y (plus lat/lon when given)."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        msg = f'{path}: map file not found'
        raise MapError(msg)
    try:
        text = path.read_text().strip().splitlines()
    except UnicodeDecodeError:
        msg = f'{path}: not a text file; a cone map is an EUFS CSV (tag,x,y,...)'
        raise MapError(msg) from None
    if not text:
        msg = f'{path}: empty map file'
        raise MapError(msg)
    first = text[0].lower().replace(' ', '')
    try:
        if first.startswith('tag,') or 'latitude' in first:
            df = pd.read_csv(path)
            df.columns = [c.strip().lower() for c in df.columns]
        else:
            df = pd.read_csv(path, header=None)
            df = df.iloc[:, :3]
            df.columns = ['tag', 'x', 'y']
    except (pd.errors.ParserError, ValueError) as err:
        msg = f'{path}: not a cone map CSV ({err})'
        raise MapError(msg) from None
    if 'tag' not in df:
        msg = f'{path}: no tag column (expected EUFS columns {",".join(EUFS_COLUMNS)})'
        raise MapError(msg)
    df['tag'] = df['tag'].astype(str).str.strip().str.lower()
    extra = df[df['tag'].isin(NON_CONE_TAGS)]
    cones = df[~df['tag'].isin(NON_CONE_TAGS)].reset_index(drop=True)
    try:
        cls = [normalize_class(t) for t in cones['tag']]
    except ValueError as err:
        msg = f'{path}: {err}'
        raise MapError(msg) from None
    out = pd.DataFrame({'cone_id': np.arange(len(cones)), 'cls': cls})
    if 'latitude' in cones and 'longitude' in cones:
        out['lat'] = cones['latitude'].astype(float)
        out['lon'] = cones['longitude'].astype(float)
        out['x'] = np.nan
        out['y'] = np.nan
    else:
        for c in ('x', 'y'):
            if c not in cones:
                msg = f'{path}: no {c} column'
                raise MapError(msg)
            out[c] = pd.to_numeric(cones[c], errors='coerce')
        if out[['x', 'y']].isna().any().any():
            bad = int(out[['x', 'y']].isna().any(axis=1).idxmax())
            msg = f'{path}: cone row {bad} has a non-numeric x or y'
            raise MapError(msg)
    out.attrs['car_start'] = extra[extra['tag'] == 'car_start'][['x', 'y', 'direction']].to_numpy(
    ).tolist() if 'direction' in extra else []
    return out


def _csv_cell(v: Any) -> str:
    """A value as pandas' ``to_csv`` writes it (NaN empty, floats in their shortest form)."""
    if isinstance(v, (float, np.floating)):
        return '' if v != v else repr(float(v))
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return str(v)


def write_map(path: Path | str, cones: Any) -> None:
    """Write cones (columns cls, x, y, optional x_variance...; a table or a dict of columns)
    as an EUFS track CSV, the bytes ``pandas.DataFrame.to_csv(index=False)`` wrote."""
    n = len(cones['cls'])

    def col(name: str, default: float) -> list[Any]:
        return list(np.asarray(cones[name])) if name in cones else [default] * n

    cols = [[EUFS_TAGS[c] for c in cones['cls']],
            list(np.round(np.asarray(cones['x'], dtype=float), 4)),
            list(np.round(np.asarray(cones['y'], dtype=float), 4)), [0] * n,
            col('x_variance', 0.01), col('y_variance', 0.01), col('xy_covariance', 0.0)]
    lines = [','.join(EUFS_COLUMNS)]
    lines += [','.join(_csv_cell(c[i]) for c in cols) for i in range(n)]
    Path(path).write_text('\n'.join(lines) + '\n')
