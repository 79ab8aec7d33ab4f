"""The weights shipped with the toolkit (see data/weights/README.md).

``yolov5n-fs`` (real frames and simulated runs) is the default detector; ``yolov5n-sim``
(simulated runs only) stays for comparison and for the sim-only Table 1.
"""

from __future__ import annotations

from pathlib import Path

from fsai_tools.errors import FsaiError

WEIGHTS_DIR = Path(__file__).parent / 'data' / 'weights'
SHIPPED = {'yolov5n-fs': 'yolov5n-fs.pt', 'yolov5n-sim': 'yolov5n-sim.pt',
           'rektnet-sim': 'rektnet-sim.pt'}
DEFAULT_DETECTOR = 'yolov5n-fs'


def shipped(name: str) -> Path:
    """The path of a shipped weights file by name (yolov5n-fs, yolov5n-sim, rektnet-sim)."""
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
