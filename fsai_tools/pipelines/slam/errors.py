"""The SLAM package's exception types."""

from __future__ import annotations

from fsai_tools.errors import FsaiError


class SlamError(FsaiError):
    """A SLAM variant failed or gave output that cannot be trusted."""


class VariantUnavailable(SlamError):
    """A variant cannot run on this machine or dataset; eval-slam goes on without it."""


class MrptError(SlamError):
    """kf-slam is missing, failed, or gave output that cannot be trusted."""
