"""Run folders for the Foxglove export: what kind each is, which dataset it was made from,
and its tables read for the writer.

A run folder is recognised by the file its command writes: ``detections.parquet`` (detect),
``estimates.parquet`` (eval-depth), ``slam.json`` (eval-slam), ``path.csv`` (plan),
``control.json`` (eval-control), or a ``dataset.json`` with a ``reference`` object (the
derived dataset of ``fsai reference``). A folder that is none of these but holds run folders
(the demo's reports folder) stands for all of them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fsai_tools.datasets.tables import DatasetError, read_columns
from fsai_tools.errors import FsaiError, UsageError
from fsai_tools.foxglove import csvs

KINDS = ('detect', 'depth', 'slam', 'plan', 'control', 'reference')
_MARKERS = (('depth', 'estimates.parquet'), ('slam', 'slam.json'),
            ('detect', 'detections.parquet'), ('plan', 'path.csv'), ('control', 'control.json'))
_MAX_DEPTH = 3


class FoxgloveError(FsaiError):
    """The Foxglove export cannot be written from these inputs."""


@dataclass
class Run:
    """A run folder given to the export: its channel name, folder and kind."""

    name: str
    path: Path
    kind: str
    data: dict[str, Any] = field(default_factory=dict)


def run_kind(folder: Path) -> str | None:
    """The kind of a run folder, or None when it is not one."""
    meta = folder / 'dataset.json'
    if meta.is_file():
        try:
            info = json.loads(meta.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        return 'reference' if isinstance(info, dict) and 'reference' in info else None
    for kind, marker in _MARKERS:
        if (folder / marker).is_file():
            return kind
    return None


def channel_part(name: str) -> str:
    """A name usable in a topic and in Foxglove's message paths (letters, digits, _)."""
    out = re.sub(r'[^A-Za-z0-9_]+', '_', name).strip('_')
    return out or 'run'


def find_runs(paths: list[Path]) -> list[Run]:
    """The run folders given (a folder of run folders stands for each of them), uniquely named.

    A path that does not exist, or a folder holding no run, is a usage error naming it.
    """
    found: list[tuple[list[str], Path, str]] = []
    for p in paths:
        p = Path(p)
        if not p.is_dir():
            raise UsageError(f'--runs {p}: not a folder; give run folders written by fsai '
                             '(detect, eval-depth, eval-slam, plan, eval-control, reference)')
        kind = run_kind(p)
        if kind is not None:
            found.append(([p.resolve().name], p, kind))
            continue
        inner = _inner_runs(p, [], 1)
        if not inner:
            raise UsageError(f'--runs {p}: no run folder in it (none holds estimates.parquet, '
                             'slam.json, detections.parquet, path.csv, control.json or a '
                             'reference dataset.json)')
        found.extend(inner)
    runs: list[Run] = []
    used: set[str] = set()
    for parts, p, kind in found:
        if any(p.resolve() == r.path.resolve() for r in runs):
            continue
        name = '/'.join(channel_part(s) for s in parts)
        parent, k = p.resolve().parent, 2
        while name in used or name == 'dataset':   # another run of the same folder name
            name = f'{channel_part(parent.name)}/{name}' if parent.name else f'{name}_{k}'
            parent, k = parent.parent, k + 1
        used.add(name)
        runs.append(Run(name, p, kind))
    return runs


def _inner_runs(folder: Path, prefix: list[str], depth: int) -> list[tuple[list[str], Path, str]]:
    out = []
    for sub in sorted(q for q in folder.iterdir() if q.is_dir() and not q.name.startswith('.')):
        kind = run_kind(sub)
        if kind is not None:
            out.append(([*prefix, sub.name], sub, kind))
        elif depth < _MAX_DEPTH:
            out.extend(_inner_runs(sub, [*prefix, sub.name], depth + 1))
    return out


# -- which dataset a run was made from ---------------------------------------------------------

def _digest(path: Path) -> str:
    h = hashlib.sha256()
    for name in ('dataset.json', 'frames.parquet'):
        f = path / name
        h.update(f.read_bytes() if f.is_file() else b'')
    return h.hexdigest()


def _same(a: Path, b: Path) -> bool:
    """The same dataset: the same folder, or a copy of it (same dataset.json and frames)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    return (a / 'dataset.json').is_file() and (b / 'dataset.json').is_file() and \
        _digest(a) == _digest(b)


def derived_from(ds: Path) -> Path | None:
    """The parent a derived dataset names in its dataset.json (relative to it), or None."""
    try:
        info = json.loads((ds / 'dataset.json').read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    parent = info.get('derived_from') if isinstance(info, dict) else None
    if not parent:
        return None
    p = Path(str(parent))
    return p if p.is_absolute() else ds / p


def related(a: Path, b: Path) -> bool:
    """Whether datasets a and b share their frames: the same, or one derived from the other."""
    pa, pb = derived_from(a), derived_from(b)
    return _same(a, b) or (pb is not None and _same(a, pb)) or (pa is not None and _same(pa, b)) \
        or (pa is not None and pb is not None and _same(pa, pb))


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FoxgloveError(f'{path}: not valid JSON ({err}); write the run again') from None


def sources(run: Run) -> list[str]:
    """The datasets (or maps) a run names as what it was made from."""
    p, k = run.path, run.kind
    if k in ('depth', 'slam'):
        info = _json(p / 'summary.json') or {}
        return [str(info['dataset'])] if info.get('dataset') else []
    if k == 'detect':
        info = _json(p / 'detect.json') or {}
        return [str(info['dataset'])] if info.get('dataset') else []
    if k == 'plan':
        info = _json(p / 'plan.json') or {}
        return [str(info[c]) for c in ('map', 'scored_against') if info.get(c)]
    if k == 'control':
        info = _json(p / 'settings.json') or {}
        return [str(info['map'])] if info.get('map') else []
    parent = derived_from(p)
    return [str(parent)] if parent is not None else []


def _looks_like_dataset(src: str) -> bool:
    """A source that names a dataset folder (not a track name, random:SEED or a map CSV)."""
    p = Path(src)
    if (p / 'dataset.json').is_file():
        return True
    return not p.exists() and ('/' in src or os.sep in src) and p.suffix.lower() not in (
        '.csv', '.yaml', '.yml', '.json')


def check_run(dataset: Path, run: Run) -> None:
    """Refuse, in one line naming both datasets, a run made from another dataset."""
    names = [s for s in sources(run) if _looks_like_dataset(s)]
    if run.kind == 'reference' and not names:
        raise FoxgloveError(f'--runs {run.path}: a derived dataset without derived_from in its '
                            'dataset.json; make it again with fsai reference')
    for src in names:
        sp = Path(src)
        if sp.exists():
            ok = related(dataset, sp)
        else:   # moved, or named relative to another working folder: compare the names
            pa = derived_from(dataset)
            ok = sp.name in (dataset.resolve().name, pa.resolve().name if pa else '')
        if not ok:
            raise FoxgloveError(f'--runs {run.path}: made from the dataset {src}, not from '
                                f'{dataset}; export each run with the dataset it was made from')


# -- reading each kind -------------------------------------------------------------------------

def _hint(run: Run) -> str:
    cmd = {'detect': 'fsai detect', 'depth': 'fsai eval-depth', 'slam': 'fsai eval-slam',
           'plan': 'fsai plan', 'control': 'fsai eval-control',
           'reference': 'fsai reference'}[run.kind]
    return f'write the run again with {cmd}'


Columns = dict[str, np.ndarray]


def _table(run: Run, name: str, kinds: dict[str, str]) -> Columns:
    try:
        return read_columns(run.path / name, kinds, _hint(run))
    except DatasetError as err:
        raise FoxgloveError(str(err)) from None


def _csv(run: Run, name: str, numeric: list[str], text: tuple[str, ...] = ()) -> Columns:
    return csvs.read_columns(run.path / name, numeric, FoxgloveError, _hint(run), text)


def read_tum(path: Path) -> np.ndarray:
    """A TUM trajectory as (n, 4): t_ns, x, y, yaw."""
    try:
        raw = np.loadtxt(path, ndmin=2)
    except FileNotFoundError:
        raise FoxgloveError(f'{path}: missing; write the run again with fsai eval-slam') from None
    except ValueError as err:
        raise FoxgloveError(f'{path}: not a TUM trajectory ({err}); write the run again with '
                            'fsai eval-slam') from None
    if raw.size == 0:
        return np.zeros((0, 4))
    if raw.shape[1] != 8 or not np.isfinite(raw).all():
        raise FoxgloveError(f'{path}: not a TUM trajectory (8 finite numbers a line); write the '
                            'run again with fsai eval-slam')
    qx, qy, qz, qw = raw[:, 4:8].T
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    t = np.round(raw[:, 0] * 1e9).astype(np.int64)
    return np.column_stack([t, raw[:, 1], raw[:, 2], yaw])


def load(run: Run) -> Run:
    """Read the tables the writer needs into ``run.data`` (numpy columns)."""
    p, k, d = run.path, run.kind, run.data
    if k == 'detect':
        d['detections'] = _table(run, 'detections.parquet',
                                 {'frame': 'i', 'cls': 'O', 'score': 'f', 'x1': 'f', 'y1': 'f',
                                  'x2': 'f', 'y2': 'f'})
    elif k == 'depth':
        est = _table(run, 'estimates.parquet', {'frame': 'i', 'label': 'i', 'tier': 'O',
                                                 'x': 'f', 'y': 'f'})
        d['estimates'] = est
        d['tiers'] = list(dict.fromkeys(str(t) for t in est['tier'].tolist()))
    elif k == 'slam':
        rows = _json(p / 'slam.json')
        if not isinstance(rows, list):
            raise FoxgloveError(f'{p / "slam.json"}: missing or not a list of rows; {_hint(run)}')
        variants = {}
        for r in rows:
            v = str(r.get('variant', '')) if isinstance(r, dict) else ''
            if not v or not (p / f'{v}.tum').is_file():
                continue
            item: dict[str, Any] = {'trajectory': read_tum(p / f'{v}.tum')}
            if (p / f'{v}_map.csv').is_file():
                item['map'] = csvs.read_cone_map(p / f'{v}_map.csv', FoxgloveError)
            hist = p / f'{v}_map_history.parquet'
            if hist.is_file():
                item['history'] = _table(run, hist.name, {'t_ns': 'i', 'landmark': 'i',
                                                          'cls': 'O', 'x': 'f', 'y': 'f'})
            variants[v] = item
        d['variants'] = variants
    elif k == 'plan':
        d['path'] = _csv(run, 'path.csv', ['x_m', 'y_m', 'speed_mps'])
    elif k == 'control':
        cols = ['t_s', 'x_m', 'y_m', 'yaw_rad']
        if (p / 'driven.csv').is_file():
            d['driven'] = _csv(run, 'driven.csv', cols, ('controller',))
        else:
            d['driven'] = {c: np.zeros(0, object if c == 'controller' else float)
                           for c in ['controller', *cols]}
    else:
        d['reference'] = reference_map(p)
    return run


def reference_map(ds: Path) -> Columns:
    """A derived dataset's reference map: cls, x, y, cov_xx, cov_xy, cov_yy (and n_sightings),
    from reference_map.parquet, else from map.csv's variance columns."""
    pq = ds / 'reference_map.parquet'
    if pq.is_file():
        try:
            df = read_columns(pq, {'x': 'f', 'y': 'f', 'cov_xx': 'f', 'cov_xy': 'f',
                                   'cov_yy': 'f'}, 'make it again with fsai reference')
        except DatasetError as err:
            raise FoxgloveError(str(err)) from None
        n = len(df['x'])
        cls = df.get('class', df.get('cls', np.full(n, 'unknown', object)))
        out = {'cls': np.asarray([str(c) for c in cls.tolist()], object),
               **{c: np.asarray(df[c], float) for c in ('x', 'y', 'cov_xx', 'cov_xy', 'cov_yy')}}
        out['n_sightings'] = df['n_sightings'] if 'n_sightings' in df else np.full(n, -1)
        return out
    mp = ds / 'map.csv'
    if not mp.is_file():
        raise FoxgloveError(f'{ds}: a reference dataset with neither reference_map.parquet nor '
                            'map.csv; make it again with fsai reference')
    out = csvs.read_cone_map(mp, FoxgloveError, variances=True)
    out['n_sightings'] = np.full(len(out['x']), -1)
    return out
