"""The depth package's one exception type."""

from __future__ import annotations

from fsai_tools.errors import FsaiError


class DepthError(FsaiError):
    """A depth tier cannot run on this input (bad curve file, missing sensor, unknown tier)."""
