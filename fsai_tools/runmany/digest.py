"""Digests of output folders with timings removed: the same SPEC on any executor, or a job
and its command run alone, must give the same digests.

Every file is hashed by its bytes, except that JSON files lose their timing fields
(:data:`TIMING_KEYS`), Markdown tables lose their timing columns, and the folder's own
path inside text files is replaced by ``<DIR>`` (run folders record where their dataset is).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

TIMING_KEYS = frozenset({'wall_s', 'runtime_s', 'realtime_factor', 'max_assoc_ms',
                         'mean_update_ms', 'ms_per_frame', 'created_unix', 'seconds'})
TIMING_COLUMNS = ('ms/frame', 'runtime (s)', 'x real time')
SKIP = ('.runmany',)


def strip_timings(v: Any, keys: Iterable[str] = TIMING_KEYS) -> Any:
    """A JSON value without the fields named in ``keys`` (timings), at any depth."""
    keys = frozenset(keys)
    if isinstance(v, dict):
        return {k: strip_timings(x, keys) for k, x in v.items() if k not in keys}
    if isinstance(v, list):
        return [strip_timings(x, keys) for x in v]
    return v


def _markdown(text: str) -> str:
    out, drop = [], set()
    for line in text.splitlines():
        if line.startswith('|'):
            cells = line.strip().strip('|').split('|')
            heads = [c.strip() for c in cells]
            if any(h in TIMING_COLUMNS for h in heads):
                drop = {i for i, h in enumerate(heads) if h in TIMING_COLUMNS}
            line = '|'.join(c for i, c in enumerate(cells) if i not in drop)
        else:
            drop = set()
        out.append(line)
    return '\n'.join(out)


def file_digest(path: Path, root: Path) -> str:
    """sha256 of one file, timings removed (see the module)."""
    data = path.read_bytes()
    if path.suffix in ('.json', '.md', '.csv', '.tex', '.tum', '.txt', '.yaml'):
        try:
            text = data.decode().replace(str(root), '<DIR>')
        except UnicodeDecodeError:
            text = None
        if text is not None:
            if path.suffix == '.json':
                try:
                    text = json.dumps(strip_timings(json.loads(text)), sort_keys=True)
                except ValueError:
                    pass
            elif path.suffix == '.md':
                text = _markdown(text)
            data = text.encode()
    return hashlib.sha256(data).hexdigest()


def folder_digest(root: Path) -> dict[str, str]:
    """{relative path: digest} of every file under root (run-many's own state left out)."""
    root = Path(root).resolve()
    return {str(p.relative_to(root)): file_digest(p, root) for p in sorted(root.rglob('*'))
            if p.is_file() and not any(part in SKIP for part in p.relative_to(root).parts)}
