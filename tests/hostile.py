"""Harness of the hostile-input corpus: run one command, check everything a refusal promises.

A :class:`Case` names the command line, the exit code and the text its one stderr line
must hold (the file or option at fault). :func:`run_case` runs it in-process through
:func:`fsai_tools.cli.main` (the real entry point: parsing, the library, the one error
handler) or, with ``subprocess=True``, as ``python -m fsai_tools.cli``, and checks:

- the exit code, and that the top-level bug handler (exit 70) was never reached;
- exactly one stderr line, naming the file or option, and no traceback;
- no temporary leftovers (``.NAME.tmp*``, ``.NAME.old-*``, ``.NAME.lock``) and nothing
  created at all: the case folder holds the same files with the same bytes afterwards;
- the inputs the case names are unchanged, by SHA-256 (every file of a named folder).

Cases build their own bad inputs (``setup``) inside a fresh case folder from a
:class:`World` of good inputs built once per session.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BUG_EXIT = 70
LEFTOVER_MARKS = ('.tmp', '.old-', '.lock')


@dataclass
class World:
    """Good inputs every case may read (never written): built once per test session."""

    root: Path
    bag: Path              # a rosbag2 MCAP folder from fsai simulate
    dataset: Path          # fsai ingest of it
    depth_run: Path        # an eval-depth run folder (lidar tier)
    curve: Path            # a curve.json from fit-curve
    rig: Path              # the default rig as YAML
    track: Path            # an EUFS track CSV
    image_set: Path        # a YOLO image set (images/ + labels/)
    extra: dict[str, Any] = field(default_factory=dict, repr=False)


Args = list[str] | Callable[[World, Path], list[str]]


@dataclass
class Case:
    """One hostile or careless command line and what its refusal must look like."""

    id: str
    args: Args                          # the command line (may use the world and case folder)
    code: int = 1                       # 1 unusable data, 2 bad usage, 0 a salvaged run
    names: str | Callable[[World, Path], str] = ''   # text the stderr line must contain
    setup: Callable[[World, Path], Any] | None = None   # builds bad inputs in the case folder
    check: Callable[[World, Path, str], None] | None = None   # more checks (salvage)
    subprocess: bool = False
    inputs: Callable[[World, Path], list[Path]] | None = None   # extra inputs to hash


def sha(path: Path) -> dict[str, str]:
    """SHA-256 of a file, or of every file under a folder (relative name -> digest)."""
    path = Path(path)
    if path.is_file():
        return {'': hashlib.sha256(path.read_bytes()).hexdigest()}
    if not path.is_dir():
        return {}
    out = {}
    for p in sorted(path.rglob('*')):
        if p.is_file() and not p.is_symlink():
            out[str(p.relative_to(path))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def stat_tree(root: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime_ns) of every file under root: cheap proof that nothing was written."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for name in files + [d for d in dirs if os.path.islink(os.path.join(dirpath, d))]:
            p = os.path.join(dirpath, name)
            st = os.lstat(p)
            out[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns)
        for d in dirs:
            out.setdefault(os.path.relpath(os.path.join(dirpath, d), root) + '/', (0, 0))
    return out


def leftovers(*roots: Path) -> list[str]:
    """Hidden temporary or lock files anywhere under the roots."""
    found = []
    for root in roots:
        for dirpath, dirs, files in os.walk(root):
            for name in dirs + files:
                if name.startswith('.') and any(m in name for m in LEFTOVER_MARKS):
                    found.append(os.path.join(dirpath, name))
    return found


def _paths_in(args: list[str]) -> list[Path]:
    """Existing files and folders named on the command line (the inputs to hash)."""
    out = []
    for a in args:
        for part in (a.split('=', 1)[-1],):
            p = Path(part)
            if part and not part.startswith('-') and p.is_absolute() and p.exists():
                out.append(p)
    return out


def invoke(args: list[str], subprocess_: bool = False, env: dict[str, str] | None = None,
           timeout: float = 120) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``fsai ARGS``, in-process or as a subprocess."""
    if subprocess_:
        full_env = {**os.environ, 'PYTHONPATH': str(ROOT), **(env or {})}
        full_env.pop('FSAI_DEBUG', None)
        res = subprocess.run([sys.executable, '-m', 'fsai_tools.cli', *args], capture_output=True,
                             text=True, check=False, env=full_env, timeout=timeout, cwd=ROOT)
        return res.returncode, res.stdout, res.stderr
    from fsai_tools.cli import main

    out, err = io.StringIO(), io.StringIO()
    old = os.environ.pop('FSAI_DEBUG', None)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(list(args))
    finally:
        if old is not None:
            os.environ['FSAI_DEBUG'] = old
    return code, out.getvalue(), err.getvalue()


def run_case(case: Case, world: World, case_dir: Path) -> None:
    """Build the case's inputs, run it, assert every promise of a refusal (or a salvage)."""
    case_dir.mkdir(parents=True, exist_ok=True)
    if case.setup is not None:
        case.setup(world, case_dir)
    args = case.args(world, case_dir) if callable(case.args) else list(case.args)
    args = [str(a) for a in args]
    hashed = {str(p): sha(p) for p in _paths_in(args) if not _inside(p, world.root)}
    if case.inputs is not None:
        hashed.update({str(p): sha(p) for p in case.inputs(world, case_dir)})
    before_case = stat_tree(case_dir)
    before_world = stat_tree(world.root)
    code, out, err = invoke(args, case.subprocess)
    where = f'[{case.id}] fsai {" ".join(args)}\nstdout: {out[-800:]}\nstderr: {err[-2000:]}'
    assert code != BUG_EXIT and 'internal error' not in err, f'bug handler reached {where}'
    assert 'Traceback' not in err and 'Traceback' not in out, f'traceback {where}'
    assert code == case.code, f'exit {code}, expected {case.code} {where}'
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if case.code != 0:
        assert len(lines) == 1, f'{len(lines)} stderr lines, expected 1 {where}'
        names = case.names(world, case_dir) if callable(case.names) else case.names
        assert str(names) in lines[0], f'stderr does not name {names!r} {where}'
        assert stat_tree(case_dir) == before_case, f'the case folder changed {where}'
    assert stat_tree(world.root) == before_world, f'the shared world changed {where}'
    left = leftovers(case_dir, world.root)
    assert not left, f'leftovers {left} {where}'
    for p, digest in hashed.items():
        assert sha(Path(p)) == digest, f'input {p} changed {where}'
    if case.check is not None:
        case.check(world, case_dir, out)


def _inside(p: Path, root: Path) -> bool:
    try:
        Path(p).resolve().relative_to(Path(root).resolve())
    except ValueError:
        return False
    return True
