"""Writing outputs atomically: one helper for every command that writes a folder or a file.

``atomic_output(out, force=..., inputs=[...], kind='dir'|'file')`` is a context manager
that yields a temporary path beside ``out`` to build in. Before anything is created it
refuses, with one line, an ``out`` that exists (without ``force``), that is of the other
kind, or that is, contains or lies inside one of the ``inputs``. It then takes an
``flock`` lock on ``.NAME.lock`` beside ``out`` (the kernel releases it when the process
dies, so a killed run never leaves a stale lock and a concurrent writer fails fast),
sweeps the temporary leftovers of dead runs, and yields a temporary name unique to this
run (pid and random). On success the temporary is renamed into place (``os.replace`` for a
file); on any exception, KeyboardInterrupt and SIGTERM included, it is removed.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import secrets
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Literal

from fsai_tools.errors import FsaiError

Kind = Literal['dir', 'file']


class OutputError(FsaiError):
    """An output cannot be written where it was asked for."""


def _abs(p: Path) -> Path:
    return Path(os.path.abspath(Path(p).expanduser()))


def _real(p: Path) -> Path:
    return Path(p).expanduser().resolve()


def _overlap(out: Path, inputs: Iterable[Path | str | None]) -> tuple[Path, str] | None:
    """The first input that ``out`` is, contains or lies inside, with how."""
    out_r = _real(out)
    for raw in inputs:
        if raw is None or str(raw) in ('', 'gt'):
            continue
        p = Path(raw)
        p_r = _real(p)  # an input not there yet (a cache) is compared by its name
        if out_r == p_r:
            return p, 'is'
        if out_r.is_relative_to(p_r):
            return p, 'lies inside'
        if p_r.is_relative_to(out_r):
            return p, 'contains'
    return None


def check_output(out: Path, force: bool, inputs: Iterable[Path | str | None] = (),
                 kind: Kind = 'dir', error: type[FsaiError] = OutputError,
                 option: str = '--out') -> Path:
    """Refuse ``out`` before any work: exists without force, wrong kind, overlaps an input."""
    shown = Path(out)
    out = _abs(out)
    hit = _overlap(out, inputs)
    if hit is not None:
        p, how = hit
        msg = (f'{option} {shown}: {how} the input {p}; an output may never replace or hold an '
               'input: choose another path')
        raise error(msg)
    if out.is_symlink() and not out.exists():
        msg = f'{option} {shown}: a dangling link; remove it or choose another path'
        raise error(msg)
    if out.exists():
        if kind == 'file' and out.is_dir():
            msg = f'{option} {shown}: is a folder; give a file name'
            raise error(msg)
        if kind == 'dir' and not out.is_dir():
            msg = f'{option} {shown}: is a file, not a folder; choose another path'
            raise error(msg)
        if not force:
            msg = f'{shown}: exists already; pass --force to replace it'
            raise error(msg)
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        msg = f'{option} {shown}: {parent} is a file, not a folder; choose another path'
        raise error(msg)
    return out


def _lock(path: Path, out: Path, option: str, error: type[FsaiError]) -> int:
    """An exclusive ``flock`` on ``path`` (which stays the file it names), or a refusal."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                msg = (f'{option} {out}: another fsai run is writing it (lock {path} held); '
                       'wait for it to finish or choose another path')
                raise error(msg) from None
            raise
        # the previous holder may have removed the file between our open and our lock
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def leftovers(out: Path) -> list[Path]:
    """Temporary siblings of ``out`` that a run left (its own while it runs, a dead run's after)."""
    out = _abs(out)
    if not out.parent.is_dir():
        return []
    pats = (f'.{out.name}.tmp*', f'.{out.name}.old-*')
    return sorted({p for pat in pats for p in out.parent.glob(pat)})


class AtomicOutput:
    """One output being built: :meth:`open`, then :meth:`commit` or :meth:`discard`.

    :func:`atomic_output` is the context-manager form; this class serves writers whose
    build spans several calls (the dataset writer).
    """

    def __init__(self, out: Path | str, force: bool = False,
                 inputs: Iterable[Path | str | None] = (), kind: Kind = 'dir',
                 error: type[FsaiError] = OutputError, option: str = '--out',
                 keep: bool = False) -> None:
        self.out = Path(out)
        self.keep = keep
        self.force = force
        self.inputs = list(inputs)
        self.kind: Kind = kind
        self.error = error
        self.option = option
        self.tmp: Path | None = None
        self._fd: int | None = None
        self._lock_path: Path | None = None
        self._made: list[Path] = []

    def open(self) -> Path:
        """Check, lock, sweep dead runs' leftovers, create the parent; the temporary path."""
        out = check_output(self.out, self.force, self.inputs, self.kind, self.error, self.option)
        self._abs_out = out
        missing = []
        parent = out.parent
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            msg = f'{self.option} {self.out}: cannot create {out.parent} ({err.strerror})'
            raise self.error(msg) from None
        self._made = missing
        self._lock_path = out.parent / f'.{out.name}.lock'
        try:
            self._fd = _lock(self._lock_path, out, self.option, self.error)
        except BaseException:
            self._drop_parents()
            raise
        try:
            # holding the lock: no live run writes temporaries of this output
            for p in leftovers(out):
                _remove(p)
            # a second check under the lock: a concurrent run may have just finished
            check_output(out, self.force, self.inputs, self.kind, self.error, self.option)
            tag = f'{os.getpid()}-{secrets.token_hex(4)}'
            suffix = out.suffix if self.kind == 'file' else ''
            self.tmp = out.parent / f'.{out.name}.tmp-{tag}{suffix}'
            if self.kind == 'dir' and self.keep and out.is_dir():
                shutil.copytree(out, self.tmp, symlinks=True)
            elif self.kind == 'dir':
                self.tmp.mkdir()
        except BaseException:
            self._release()
            self._drop_parents()
            raise
        return self.tmp

    def commit(self) -> Path:
        """Rename the temporary into place (replacing ``out`` with force); release the lock."""
        assert self.tmp is not None, 'open() first'
        out = self._abs_out
        try:
            if self.kind == 'file':
                if not self.tmp.exists():
                    msg = f'{self.option} {self.out}: nothing was written'
                    raise self.error(msg)
                os.replace(self.tmp, out)
            elif out.exists():
                trash = out.parent / f'.{out.name}.old-{os.getpid()}-{secrets.token_hex(4)}'
                out.rename(trash)
                self.tmp.rename(out)
                shutil.rmtree(trash, ignore_errors=True)
            else:
                self.tmp.rename(out)
        except BaseException:
            self.discard()
            raise
        self.tmp = None
        self._release()
        return self.out

    def discard(self) -> None:
        """Remove the temporary and any parent folder this run created; release the lock."""
        if self.tmp is not None:
            _remove(self.tmp)
            self.tmp = None
        self._release()
        self._drop_parents()

    def _release(self) -> None:
        if self._fd is not None:
            if self._lock_path is not None:
                with contextlib.suppress(FileNotFoundError):
                    self._lock_path.unlink()
            os.close(self._fd)
            self._fd = None

    def _drop_parents(self) -> None:
        for p in self._made:
            with contextlib.suppress(OSError):
                p.rmdir()
        self._made = []


@contextlib.contextmanager
def atomic_output(out: Path | str, force: bool = False,
                  inputs: Iterable[Path | str | None] = (), kind: Kind = 'dir',
                  error: type[FsaiError] = OutputError, option: str = '--out',
                  keep: bool = False) -> Iterator[Path]:
    """Build ``out`` in a temporary path beside it; rename on success, remove on any error.

    Refuses (one line, ``error``) an existing ``out`` without ``force``, one of the other
    ``kind``, one that is, contains or lies inside an input, and one another run is writing.
    ``keep`` (a folder with force): the temporary starts as a copy of the existing ``out``
    (a training run continued with ``--resume``).
    """
    job = AtomicOutput(out, force, inputs, kind, error, option, keep)
    tmp = job.open()
    try:
        yield tmp
    except BaseException:
        job.discard()
        raise
    job.commit()


def write_atomic(out: Path, force: bool, build: Callable[[Path], None],
                 error: type[FsaiError] = FsaiError,
                 inputs: Iterable[Path | str | None] = ()) -> Path:
    """Build the folder ``out`` with ``build(tmp)`` (see :func:`atomic_output`)."""
    with atomic_output(out, force=force, inputs=inputs, kind='dir', error=error) as tmp:
        build(tmp)
    return Path(out)


def _json_default(value: object) -> object:
    """numpy scalars and arrays, paths and other objects as JSON can hold them."""
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def write_file(path: Path | str, write: Callable[[Path], object], force: bool = False,
               inputs: Iterable[Path | str | None] = (), option: str = '--out',
               error: type[FsaiError] = OutputError) -> Path:
    """One file written atomically: ``write(tmp)`` fills a temporary that replaces ``path``."""
    with atomic_output(path, force=force, inputs=inputs, kind='file', error=error,
                       option=option) as tmp:
        write(tmp)
    return Path(path)


def write_json(path: Path | str, data: object, force: bool = False,
               inputs: Iterable[Path | str | None] = (), option: str = '--json') -> Path:
    """``data`` as indented JSON in one file written atomically."""
    import json

    text = json.dumps(data, indent=2, default=_json_default)
    return write_file(path, lambda tmp: tmp.write_text(text + '\n'), force, inputs, option)


def check_files(force: bool, inputs: Iterable[Path | str | None],
                files: dict[str, Path | None], outs: Iterable[Path | None] = ()) -> None:
    """Refuse file outputs (option -> path) before any work.

    Two options may not share one file, and no file may lie inside a folder the command
    creates (``outs``: it would change that output after it was written).
    """
    inputs = list(inputs)
    folders = [_abs(Path(o)) for o in outs if o is not None]
    seen: dict[Path, str] = {}
    for option, path in files.items():
        if path is None:
            continue
        key = _abs(Path(path))
        if key in seen:
            msg = f'{option} {path}: {seen[key]} names the same file; give each its own'
            raise OutputError(msg)
        for folder in folders:
            if key == folder or key.is_relative_to(folder):
                msg = (f'{option} {path}: lies inside the output {folder}; write it beside the '
                       'output instead')
                raise OutputError(msg)
        seen[key] = option
        check_output(Path(path), force, inputs, 'file', OutputError, option)
