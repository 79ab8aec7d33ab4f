"""Cone maps as EUFS track CSV (``tag,x,y,direction,x_variance,y_variance,xy_covariance``).

FSDS's header-less 7-column CSV and maps in latitude/longitude (``tag,latitude,longitude``)
are read too. Rows are returned in file order: a cone's track id is its row index among
the cone rows (``car_start`` and ``midpoint`` rows are not cones).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fsai_tools.cones import EUFS_TAGS, normalize_class
from fsai_tools.errors import FsaiError

EUFS_COLUMNS = ['tag', 'x', 'y', 'direction', 'x_variance', 'y_variance', 'xy_covariance']
NON_CONE_TAGS = {'car_start', 'midpoint'}


class MapError(FsaiError):
    """A cone map file is unusable."""


def read_map(path: Path | str) -> pd.DataFrame:
    """Read a cone map; returns columns cone_id, cls, x, y (plus lat/lon when given)."""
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


def write_map(path: Path | str, cones: pd.DataFrame) -> None:
    """Write cones (columns cls, x, y, optional x_variance...) as an EUFS track CSV."""
    df = pd.DataFrame({
        'tag': [EUFS_TAGS[c] for c in cones['cls']],
        'x': np.round(cones['x'].astype(float), 4), 'y': np.round(cones['y'].astype(float), 4),
        'direction': 0,
        'x_variance': cones['x_variance'] if 'x_variance' in cones else 0.01,
        'y_variance': cones['y_variance'] if 'y_variance' in cones else 0.01,
        'xy_covariance': cones['xy_covariance'] if 'xy_covariance' in cones else 0.0,
    })
    df.to_csv(path, index=False)
