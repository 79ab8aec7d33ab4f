"""What the messages say, from the toolkit's values: frame names, rigid transforms as a
translation and a quaternion, the error colours (the protobuf encoding is in
:mod:`~fsai_tools.foxglove.wire`). No file I/O here."""

from __future__ import annotations

import math

import numpy as np

from fsai_tools.geometry import matrix_to_quat

MAP_FRAME = 'map'
BASE_FRAME = 'base_link'


def error_colour(rel_error: float) -> tuple[float, float, float, float]:
    """RGBA: green under 5 %, yellow under 10 %, orange under 20 %, red above (Table 1's bins)."""
    for lim, rgb in ((0.05, (0.1, 0.85, 0.1)), (0.10, (0.95, 0.85, 0.1)), (0.20, (1.0, 0.55, 0.0))):
        if rel_error < lim:
            return (*rgb, 1.0)
    return (0.95, 0.1, 0.1, 1.0)


_BINS = (0.05, 0.10, 0.20)
_BIN_RGBA = np.array([(0.1, 0.85, 0.1, 1.0), (0.95, 0.85, 0.1, 1.0), (1.0, 0.55, 0.0, 1.0),
                      (0.95, 0.1, 0.1, 1.0)])


def error_colours(rel_error: np.ndarray) -> np.ndarray:
    """:func:`error_colour` of each value (n, 4)."""
    e = np.asarray(rel_error, float)
    return _BIN_RGBA[np.searchsorted(np.array(_BINS), e, side='right')]


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """The rotation about z by yaw as (x, y, z, w)."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def rigid(matrix: np.ndarray) -> tuple[tuple[float, float, float],
                                         tuple[float, float, float, float]]:
    """A 4x4 transform as its translation and its rotation (x, y, z, w)."""
    m = np.asarray(matrix, float)
    q = matrix_to_quat(m[:3, :3])
    t = m[:3, 3]
    return ((float(t[0]), float(t[1]), float(t[2])),
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])))
