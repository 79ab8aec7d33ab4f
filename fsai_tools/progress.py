"""Progress bars: one helper, so a bar is drawn only where a person watches it.

A bar goes to stderr only when it is a terminal; in CI logs, pipes and files there is no
carriage-return flood. ``enabled=False`` (``--quiet``) turns it off on a terminal too.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tqdm import tqdm


def on_terminal() -> bool:
    """Whether stderr is a terminal."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stderr
        return False


def progress_bar(iterable: Iterable[Any] | None = None, *, enabled: bool = True,
             **kwargs: Any) -> tqdm:
    """A tqdm bar (``leave=False``) that is drawn only when enabled and on a terminal."""
    from tqdm import tqdm  # (imported on use: a tenth of a second for a short command)

    kwargs.setdefault('leave', False)
    return tqdm(iterable, disable=not (enabled and on_terminal()), **kwargs)
