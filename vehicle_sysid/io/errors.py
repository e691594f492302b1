"""Errors of the readers and writers."""

from __future__ import annotations

from ..core.errors import SysidError

__all__ = ['ReaderError', 'WriterError']


class ReaderError(SysidError, ValueError):
    """A file could not be read; the message names the file and what is wrong."""


class WriterError(SysidError, OSError):
    """A file could not be written."""
