"""What a log path may be, checked before anything opens it.

Opening a FIFO without a writer blocks forever and reading ``/dev/zero`` never ends, so
a reader first asks the file system what the path is and refuses anything but a regular
file (or, for bags, a directory).
"""

from __future__ import annotations

import stat
from pathlib import Path

from .errors import ReaderError

__all__ = ['check_readable_file']

_KINDS = ((stat.S_ISFIFO, 'a FIFO'), (stat.S_ISCHR, 'a character device'), (stat.S_ISBLK, 'a block device'),
          (stat.S_ISSOCK, 'a socket'), (stat.S_ISDIR, 'a directory'))


def check_readable_file(path: Path, directory_ok: bool = False) -> None:
    """Raise :class:`ReaderError` unless ``path`` is an existing regular file (or a directory if allowed)."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError as err:
        raise ReaderError(f'{path}: no such file' + (' or directory' if directory_ok else '')) from err
    except OSError as err:
        raise ReaderError(f'{path}: cannot open ({err.strerror or err})') from err
    if stat.S_ISREG(mode) or (directory_ok and stat.S_ISDIR(mode)):
        return
    kind = next((name for test, name in _KINDS if test(mode)), 'not a regular file')
    raise ReaderError(f'{path}: is {kind}, not a log file')
