"""Errors of the batch command."""

from __future__ import annotations

from ..core.errors import SysidError

__all__ = ['BatchError']


class BatchError(SysidError):
    """The batch cannot run: no inputs, an output directory that cannot be used, no scheduler."""
