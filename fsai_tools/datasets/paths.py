"""Containment of paths read from inside an input (annotation files, CSVs, dataset tables).

Every path an input names is resolved against the folder of its set or dataset and must stay
inside it, symlinks included: a COCO ``file_name`` of ``../../secret/x.jpg``, an absolute
path, or a symlink in a YOLO folder pointing at ``/etc`` is refused with one line naming the
file that holds the reference. ``follow_symlinks`` (``fsai ingest --follow-symlinks``) lets
symlinks point anywhere, but a path written in a file still may not climb out with ``..``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from fsai_tools.errors import FsaiError


class ContainmentError(FsaiError):
    """A path named inside an input points outside its set or dataset folder."""


def _inside(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def contained(root: Path, rel: str | os.PathLike[str], where: str | os.PathLike[str],
              follow_symlinks: bool = False) -> Path:
    """``root / rel``, refused when it leaves ``root``.

    Args:
        root: the set or dataset folder the path must stay in.
        rel: the path as the input names it (relative; an absolute one must lie inside root).
        where: the file that names the path (for the message), e.g. ``annotations.json``.
        follow_symlinks: let a symlink inside root point anywhere.

    Returns:
        The path to open: ``root / rel`` with ``..`` folded (not resolved, so the
        caller's names stay as the input has them).

    Raises:
        ContainmentError: the path leaves root, lexically or through a symlink.
    """
    if not isinstance(rel, (str, os.PathLike)) or not str(rel).strip() or '\x00' in str(rel):
        msg = f'{where}: path {rel!r} is not a file name; name a file inside {root}'
        raise ContainmentError(msg)
    base = Path(os.path.abspath(root))
    lexical = Path(os.path.normpath(base / rel))
    if not _inside(lexical, base):
        msg = (f'{where}: path {str(rel)!r} points outside {root}; every file it names must '
               f'lie inside that folder (copy it there and name it relatively)')
        raise ContainmentError(msg)
    if not follow_symlinks:
        real = Path(os.path.realpath(lexical))
        if not _inside(real, Path(os.path.realpath(base))):
            msg = (f'{where}: {str(rel)!r} is a symlink to {real}, outside {root}; copy the file '
                   'into the folder or pass --follow-symlinks')
            raise ContainmentError(msg)
    return lexical


def walk_files(root: Path, follow_symlinks: bool = False, within: Path | None = None
               ) -> Iterator[Path]:
    """Every file under root (sorted per folder), each checked with :func:`contained`.

    A symlink (to a file or a folder) pointing outside ``within`` (default: root) is refused
    unless ``follow_symlinks``; a symlinked folder inside it is not walked twice.
    """
    root = Path(root)
    within = root if within is None else Path(within)
    seen: set[str] = set()
    todo = [root]
    while todo:
        folder = todo.pop()
        real = os.path.realpath(folder)
        if real in seen:
            continue
        seen.add(real)
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError as err:
            msg = f'{folder}: cannot be listed ({err.strerror})'
            raise ContainmentError(msg) from None
        subdirs = []
        for entry in entries:
            path = Path(entry.path)
            if entry.is_symlink():
                contained(within, path.relative_to(within), path, follow_symlinks)
                if not path.exists():
                    continue  # a dangling link names no file
            if entry.is_dir():
                subdirs.append(path)
            elif entry.is_file():
                yield path
        todo.extend(reversed(subdirs))
