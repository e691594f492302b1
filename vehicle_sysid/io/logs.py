"""One entry point for a log of any kind: the package's CSV, a bag, or a layout through a format file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..core.record import Record
from .log_format import LogFormat

__all__ = ['read_log']


def read_log(path: str | Path, fmt: LogFormat | None = None, **topics: Any) -> Record:
    """A :class:`Record` from ``path``: through ``fmt`` when given, else a rosbag2 directory,
    a ``.mcap`` / ``.db3`` file (``topics``: ``elevator_topic``, ``pitch_topic``,
    ``depth_topic``) or the package's CSV.  What the reader did to the samples is in
    ``Record.notes``.
    """
    p = Path(path)
    if fmt is not None:
        from .log_format import read_formatted_log

        return read_formatted_log(p, fmt)
    if p.is_dir() or p.suffix in ('.mcap', '.db3'):
        from .bag import read_bag_record  # optional: bag readers need rosbags/mcap

        return read_bag_record(p, **topics)
    from .csv_log import read_csv_log

    return read_csv_log(p)
