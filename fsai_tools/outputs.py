"""Writing output folders atomically: built in a temporary sibling, then renamed."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

from fsai_tools.errors import FsaiError


def write_atomic(out: Path, force: bool, build: Callable[[Path], None],
                 error: type[FsaiError] = FsaiError) -> Path:
    """Build ``out`` in a temporary folder, then rename it; refuse to overwrite without force."""
    out = Path(out)
    if out.exists() and not force:
        msg = f'{out}: exists already; pass --force to replace it'
        raise error(msg)
    tmp = out.parent / f'.{out.name}.tmp'
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        build(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out
