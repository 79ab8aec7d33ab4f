"""The weights shipped with the toolkit (trained on simulated runs; see data/weights/README.md)."""

from __future__ import annotations

from pathlib import Path

from fsai_tools.errors import FsaiError

WEIGHTS_DIR = Path(__file__).parent / 'data' / 'weights'
SHIPPED = {'yolov5n-sim': 'yolov5n-sim.pt', 'rektnet-sim': 'rektnet-sim.pt'}


def shipped(name: str) -> Path:
    """The path of a shipped weights file by name (yolov5n-sim, rektnet-sim)."""
    if name not in SHIPPED:
        raise FsaiError(f'{name}: no such shipped weights (there are {", ".join(SHIPPED)})')
    path = WEIGHTS_DIR / SHIPPED[name]
    if not path.is_file():
        raise FsaiError(f'{path}: the shipped weights are missing from this install; '
                        'reinstall the package or train them (see data/weights/README.md)')
    return path


def resolve(value: str | Path) -> Path:
    """A weights argument: a file path, or the name of a shipped file."""
    p = Path(value)
    if not p.exists() and str(value) in SHIPPED:
        return shipped(str(value))
    return p
