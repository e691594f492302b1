"""CSV logs: header row; columns time (s), elevator (rad), pitch (rad), depth (m).

An empty cell in pitch or depth means "not measured at this time"; other columns are
ignored.  Every row must have a time and an elevator command.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ..core.errors import DataError
from ..core.record import Record
from .errors import ReaderError, WriterError
from .files import check_readable_file

__all__ = ['read_csv_log', 'write_csv_log', 'REQUIRED_COLUMNS']

REQUIRED_COLUMNS = ('time', 'elevator', 'pitch', 'depth')


def read_csv_log(path: str | Path) -> Record:
    """Read a CSV log into a :class:`Record` (see the module docstring for the format).

    Raises
    ------
    ReaderError
        Missing file or column, non-numeric cell, NaN/inf, time not increasing,
        a row with a missing time or elevator, no data rows.
    """
    path = Path(path)
    check_readable_file(path)
    try:
        handle = path.open(newline='', encoding='utf-8-sig')  # -sig: Excel's "CSV UTF-8" starts with a BOM
    except OSError as err:
        msg = f'{path}: cannot open ({err.strerror or err})'
        raise ReaderError(msg) from err
    try:
        with handle:
            reader = csv.reader(handle)
            try:
                header = next(reader)
            except StopIteration:
                msg = f'{path}: empty file (expected a header row with {", ".join(REQUIRED_COLUMNS)})'
                raise ReaderError(msg) from None
            names = [h.strip().lower() for h in header]
            missing = [c for c in REQUIRED_COLUMNS if c not in names]
            if missing:
                msg = f'{path}: missing column(s) {", ".join(missing)} (header has {", ".join(h.strip() for h in header) or "nothing"})'
                raise ReaderError(msg)
            twice = [c for c in REQUIRED_COLUMNS if names.count(c) > 1]
            if twice:
                where = ', '.join(f'{c} (columns {", ".join(str(i + 1) for i, n in enumerate(names) if n == c)})' for c in twice)
                msg = f'{path}: column(s) given twice: {where}; keep one'
                raise ReaderError(msg)
            cols = {c: names.index(c) for c in REQUIRED_COLUMNS}
            data: dict[str, list[float]] = {c: [] for c in REQUIRED_COLUMNS}
            for line_no, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                for c in REQUIRED_COLUMNS:
                    k = cols[c]
                    cell = row[k].strip() if k < len(row) else ''
                    if cell == '':
                        if c in ('time', 'elevator'):
                            msg = f'{path}: line {line_no}: empty {c} cell ({c} must be given on every row)'
                            raise ReaderError(msg)
                        data[c].append(math.nan)
                        continue
                    try:
                        value = float(cell)
                    except ValueError:
                        msg = f'{path}: line {line_no}: {c} is not a number: {cell[:40]!r}'
                        raise ReaderError(msg) from None
                    if not math.isfinite(value):
                        msg = f'{path}: line {line_no}: {c} is {cell!r}; write an empty cell for a missing measurement'
                        raise ReaderError(msg)
                    data[c].append(value)
    except UnicodeDecodeError as err:
        msg = f'{path}: not UTF-8 text ({err.reason} at byte {err.start})'
        raise ReaderError(msg) from err
    except csv.Error as err:
        msg = f'{path}: malformed CSV ({err})'
        raise ReaderError(msg) from err
    n = len(data['time'])
    if n == 0:
        msg = f'{path}: no data rows after the header'
        raise ReaderError(msg)
    try:
        return Record(np.array(data['time']), np.array(data['elevator']), np.array(data['pitch']),
                      np.array(data['depth']), name=str(path))
    except DataError as err:
        raise ReaderError(str(err)) from err


def write_csv_log(path: str | Path, record: Record, decimals: int | None = None) -> None:
    """Write ``record`` as a CSV log (missing measurements as empty cells)."""
    def fmt(v: float) -> str:
        if not math.isfinite(v):
            return ''
        return f'{v:.{decimals}f}' if decimals is not None else repr(float(v))

    try:
        with Path(path).open('w', newline='', encoding='utf-8') as handle:
            w = csv.writer(handle)
            w.writerow(REQUIRED_COLUMNS)
            for row in zip(record.time, record.elevator, record.pitch, record.depth):
                w.writerow([repr(float(row[0])), repr(float(row[1])), fmt(row[2]), fmt(row[3])])
    except OSError as err:
        msg = f'{path}: cannot write ({err.strerror or err})'
        raise WriterError(msg) from err
