"""The toolkit's exception types.

Each package raises its own subclass of :class:`FsaiError`; the CLI turns every
``FsaiError`` into a one-line message and an exit code in one place.
"""

from __future__ import annotations


class FsaiError(Exception):
    """A user-facing error: bad input, a missing file, an unusable dataset.

    ``exit_code`` is 1 for unusable data and 2 for bad usage.
    """

    exit_code = 1


class UsageError(FsaiError):
    """The command line asks for something that cannot be done."""

    exit_code = 2


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived: raised in the main thread so every cleanup runs as for Ctrl-C."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum
