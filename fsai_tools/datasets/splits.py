"""How a recording is split for fitting and evaluation: contiguous time blocks.

Neighbouring frames are nearly the same picture, so a random split leaks; every split in
the toolkit is by contiguous time blocks of the left image stamps.
"""

from __future__ import annotations

import numpy as np

N_BLOCKS = 6


def time_blocks(t_ns: np.ndarray, n_blocks: int = N_BLOCKS) -> np.ndarray:
    """Contiguous time-block index (0..n_blocks-1) of each time stamp."""
    t = np.asarray(t_ns, dtype=np.int64)
    if len(t) == 0:
        return np.zeros(0, int)
    edges = np.linspace(t.min(), t.max() + 1, n_blocks + 1)
    return np.clip(np.searchsorted(edges, t, side='right') - 1, 0, n_blocks - 1)


def held_out(t_ns: np.ndarray, n_blocks: int = N_BLOCKS) -> np.ndarray:
    """True for stamps in the odd time blocks (held out), False in the even ones (fitted):
    the split of fit-curve and of eval-depth when it fits its own curve."""
    return time_blocks(t_ns, n_blocks) % 2 == 1
