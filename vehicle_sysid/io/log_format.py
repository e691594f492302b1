"""Logs as loggers write them, read through a format file.

A format file is YAML (read with the bounded safe loader of :mod:`.yaml_file`)::

    delimiter: whitespace      # ',' (default), ';', 'tab' or 'whitespace'
    header: false              # true (default): the first row names the columns
    comment: '#'               # lines starting with it are skipped (default '#')
    columns:                   # a header name, or a 1-based column index
      time: 1
      elevator: [16, 17]       # a list is averaged (port and starboard fins)
      pitch: 6
      depth: 4
      speed: 11                # optional: forward speed (the fit integrates Gamma(t) = U(t) / l)
    units: {time: s, elevator: deg, pitch: deg, depth: m, speed: m/s}
                               # time s|ms; angles rad|deg; depth m|ft; speed m/s|knots
    sign: {pitch: -1}          # +1 or -1 per column, to meet nose-up + and depth down +
    missing: [999, nan]        # values that mean "not measured"
    resolution: {depth: 0.1}   # quantisation step in the column's unit (the noise model
                               # then never assumes less than step^2 / 12)
    submerged: {depth: 0.5, min_duration: 5.0}
                               # fit only where the depth stays >= 0.5 m for >= 5 s

A row without a time or an elevator is left out and counted (``Record.notes``); a
missing pitch or depth is "not measured at this time"; a speed must be on every row.  Every problem with the file or
the log is one :class:`ReaderError` naming the key, or the line and column.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import DataError
from ..core.record import Record
from .errors import ReaderError
from .files import check_readable_file
from .yaml_file import read_yaml_mapping, short

__all__ = ['LogFormat', 'read_log_format', 'read_formatted_log', 'submerged_spans', 'speed_note']

_DELIMITERS = {',': ',', ';': ';', 'tab': '\t', 'whitespace': None}
_QUANTITIES = ('time', 'elevator', 'pitch', 'depth', 'speed')
_REQUIRED = ('time', 'elevator', 'pitch', 'depth')
#: unit -> factor to SI, per quantity
_UNITS = {
    'time': {'s': 1.0, 'ms': 1e-3},
    'elevator': {'rad': 1.0, 'deg': math.pi / 180},
    'pitch': {'rad': 1.0, 'deg': math.pi / 180},
    'depth': {'m': 1.0, 'ft': 0.3048},
    'speed': {'m/s': 1.0, 'knots': 1852.0 / 3600.0},
}
_KEYS = ('delimiter', 'header', 'comment', 'columns', 'units', 'sign', 'missing', 'resolution', 'submerged')
#: longest line read (characters): a logger's row is a few hundred
MAX_LINE = 100_000


@dataclass(frozen=True)
class LogFormat:
    """A parsed format file (see the module docstring); ``columns`` values are names or 0-based indices."""

    columns: dict[str, tuple[str | int, ...]]
    delimiter: str | None = ','
    header: bool = True
    comment: str = '#'
    factors: dict[str, float] = field(default_factory=dict)
    signs: dict[str, float] = field(default_factory=dict)
    missing: tuple[float, ...] = ()
    resolution: dict[str, float] = field(default_factory=dict)
    submerged: tuple[float, float] | None = None
    source: str = 'format'


def read_log_format(path: str | Path) -> LogFormat:
    """Read and check a format file.

    Raises
    ------
    ReaderError
        Unknown key, missing column, unknown unit, bad sign, delimiter or value.
    """
    data = read_yaml_mapping(path)
    where = str(path)
    unknown = [k for k in data if k not in _KEYS]
    if unknown:
        raise ReaderError(f'{where}: unknown key {short(unknown[0])} (known: {", ".join(_KEYS)})')
    delimiter = data.get('delimiter', ',')
    if not isinstance(delimiter, str) or delimiter not in _DELIMITERS:  # a mapping or list is unhashable
        raise ReaderError(f"{where}: delimiter must be one of ',', ';', 'tab', 'whitespace', got {short(delimiter)}")
    header = data.get('header', True)
    if not isinstance(header, bool):
        raise ReaderError(f'{where}: header must be true or false, got {short(header)}')
    comment = data.get('comment', '#')
    if not isinstance(comment, str):
        raise ReaderError(f'{where}: comment must be a string, got {short(comment)}')
    columns = _columns(data.get('columns'), header, where)
    factors = _units(_mapping(data, 'units', where), where)
    signs = {}
    for name, value in _mapping(data, 'sign', where).items():
        _known_quantity(name, 'sign', where)
        if value not in (1, -1) or isinstance(value, bool):
            raise ReaderError(f'{where}: sign of {name} must be 1 or -1, got {short(value)}')
        signs[name] = float(value)
    missing = _missing(data.get('missing', []), where)
    resolution = {}
    for name, value in _mapping(data, 'resolution', where).items():
        if name not in ('pitch', 'depth'):
            raise ReaderError(f'{where}: resolution is for pitch and depth, got {short(name)}')
        resolution[name] = _positive(value, f'resolution of {name}', where) * factors.get(name, 1.0)
    submerged = None
    if 'submerged' in data:
        sub = _mapping(data, 'submerged', where)
        if set(sub) != {'depth', 'min_duration'}:
            raise ReaderError(f'{where}: submerged needs exactly depth (m) and min_duration (s), got {short(sorted(sub, key=str))}')
        submerged = (_positive(sub['depth'], 'submerged depth', where), _positive(sub['min_duration'], 'submerged min_duration', where))
    return LogFormat(columns, _DELIMITERS[delimiter], header, comment, factors, signs, missing, resolution, submerged, where)


def _mapping(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ReaderError(f'{where}: {key} must be a mapping, got {short(value)}')
    return value


def _known_quantity(name: Any, key: str, where: str) -> None:
    if name not in _QUANTITIES:
        raise ReaderError(f'{where}: {key}: unknown quantity {short(name)} (known: {", ".join(_QUANTITIES)})')


def _columns(value: Any, header: bool, where: str) -> dict[str, tuple[str | int, ...]]:
    if not isinstance(value, dict):
        raise ReaderError(f'{where}: columns must map time, elevator, pitch, depth (and optionally speed) to columns')
    for name in value:
        _known_quantity(name, 'columns', where)
    missing = [q for q in _REQUIRED if q not in value]
    if missing:
        raise ReaderError(f'{where}: columns: {", ".join(missing)} not given')
    out = {}
    for name, spec in value.items():
        specs = spec if isinstance(spec, list) and name == 'elevator' else [spec]
        if not specs:
            raise ReaderError(f'{where}: columns: {name} is an empty list')
        parsed: list[str | int] = []
        for s in specs:
            if isinstance(s, bool) or not isinstance(s, (int, str)):
                raise ReaderError(f'{where}: columns: {name} must be a column name or a 1-based index, got {short(s)}')
            if isinstance(s, int):
                if s < 1:
                    raise ReaderError(f'{where}: columns: {name} index must be >= 1 (1-based), got {s}')
                parsed.append(s - 1)
            elif not header:
                raise ReaderError(f'{where}: columns: {name} is named {short(s)} but the log has no header (header: false); use an index')
            else:
                parsed.append(s.strip())
        out[name] = tuple(parsed)
    return out


def _units(units: dict, where: str) -> dict[str, float]:
    factors = {}
    for name, unit in units.items():
        _known_quantity(name, 'units', where)
        if not isinstance(unit, str) or unit not in _UNITS[name]:
            raise ReaderError(f'{where}: unit of {name} must be one of {", ".join(_UNITS[name])}, got {short(unit)}')
        factors[name] = _UNITS[name][unit]
    return factors


def _missing(value: Any, where: str) -> tuple[float, ...]:
    """The numbers that mean "not measured" (NaN, 'nan' and empty cells always do)."""
    values = value if isinstance(value, list) else [value]
    numbers = []
    for v in values:
        if isinstance(v, str) and v.strip().lower() == 'nan' or (isinstance(v, float) and math.isnan(v)):
            continue
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            numbers.append(float(v))
        else:
            raise ReaderError(f'{where}: missing must list numbers (or nan), got {short(v)}')
    return tuple(numbers)


def _positive(value: Any, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ReaderError(f'{where}: {what} must be a positive number, got {short(value)}')
    return float(value)


# ---------------------------------------------------------------------------- reading a log
def read_formatted_log(path: str | Path, fmt: LogFormat) -> Record:
    """Read ``path`` through ``fmt``: the record in SI units and the stated signs (a speed column in ``speed``).

    Raises
    ------
    ReaderError
        The file cannot be read, a named column is not in the header, a row is shorter
        than a column index, or a cell is not a number (naming the line and column).
    """
    path = Path(path)
    check_readable_file(path)
    try:
        text = path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError as err:
        raise ReaderError(f'{path}: not UTF-8 text ({err.reason} at byte {err.start})') from err
    except OSError as err:
        raise ReaderError(f'{path}: cannot open ({err.strerror or err})') from err
    rows = _rows(text, fmt, path)
    if fmt.header:
        if not rows:
            raise ReaderError(f'{path}: empty file (expected a header row)')
        (_, header), rows = rows[0], rows[1:]
        index = _header_index(header, fmt, path)
    else:
        index = {q: tuple(int(c) for c in cols) for q, cols in fmt.columns.items()}
    if not rows:
        raise ReaderError(f'{path}: no data rows')
    values, notes = _table(rows, index, fmt, path)
    try:
        record = Record(values['time'], values['elevator'], values['pitch'], values['depth'], name=str(path),
                        notes=tuple(notes), resolution=(fmt.resolution.get('pitch', 0.0), fmt.resolution.get('depth', 0.0)),
                        speed=values.get('speed'))
    except DataError as err:
        raise ReaderError(str(err)) from err
    return record


def _rows(text: str, fmt: LogFormat, path: Path) -> list[tuple[int, list[str]]]:
    out = []
    lines = io.StringIO(text)
    reader = (enumerate((ln.split() for ln in lines), 1) if fmt.delimiter is None
              else enumerate(csv.reader(lines, delimiter=fmt.delimiter), 1))
    try:
        for line_no, fields in reader:
            if not fields or not any(f.strip() for f in fields):
                continue
            if fmt.comment and fields[0].lstrip().startswith(fmt.comment):
                continue
            if sum(len(f) for f in fields) > MAX_LINE:
                raise ReaderError(f'{path}: line {line_no} is longer than {MAX_LINE} characters: not a log row')
            out.append((line_no, fields))
    except csv.Error as err:
        raise ReaderError(f'{path}: malformed {fmt.delimiter!r}-delimited text ({err})') from err
    return out


def _header_index(header: list[str], fmt: LogFormat, path: Path) -> dict[str, tuple[int, ...]]:
    names = [h.strip() for h in header]
    index = {}
    for quantity, cols in fmt.columns.items():
        found = []
        for c in cols:
            if isinstance(c, int):
                found.append(c)
            elif c in names:
                found.append(names.index(c))
            else:
                raise ReaderError(f'{path}: column {c!r} ({quantity}) is not in the header (it has {short(names)})')
        index[quantity] = tuple(found)
    return index


def _table(rows: list[tuple[int, list[str]]], index: dict[str, tuple[int, ...]], fmt: LogFormat,
           path: Path) -> tuple[dict[str, np.ndarray], list[str]]:
    width = max(c for cols in index.values() for c in cols) + 1
    out: dict[str, list[float]] = {q: [] for q in index}
    skipped = {'time': 0, 'elevator': 0}
    partial = 0
    for line_no, fields in rows:
        if len(fields) < width:
            short_of = next(q for q, cols in index.items() if max(cols) >= len(fields))
            raise ReaderError(f'{path}: line {line_no} has {len(fields)} fields; column {max(index[short_of]) + 1} '
                              f'({short_of}) is beyond it (wrong delimiter?)')
        row = {q: [_cell(fields[c], line_no, c, q, fmt, path) for c in cols] for q, cols in index.items()}
        gone = next((q for q in ('time', 'elevator') if all(math.isnan(v) for v in row[q])), None)
        if gone:
            skipped[gone] += 1
            continue
        elevators = [v for v in row['elevator'] if not math.isnan(v)]
        partial += len(elevators) < len(row['elevator'])
        for q in index:
            vals = elevators if q == 'elevator' else row[q]
            out[q].append(sum(vals) / len(vals))  # one or two cells: no NumPy call per cell
    notes = [f'{n} row(s) without a {q} left out' for q, n in skipped.items() if n]
    if partial:
        notes.append(f'{partial} row(s) with some elevator columns missing: the others averaged')
    arrays = {q: np.array(vals) * fmt.factors.get(q, 1.0) * fmt.signs.get(q, 1.0) for q, vals in out.items()}
    if 'speed' in arrays:
        arrays['speed'] = _filled_speed(arrays['speed'], notes)
    return arrays, notes


def _filled_speed(speed: np.ndarray, notes: list[str]) -> np.ndarray | None:
    """A speed on every row: a missing one takes the last logged before it (the first logged before any)."""
    known = np.isfinite(speed)
    if not known.any():
        notes.append('the speed column holds no value: the vehicle file\'s speed is used')
        return None
    if not known.all():
        notes.append(f'{int((~known).sum())} row(s) without a speed take the last one logged')
        index = np.maximum.accumulate(np.where(known, np.arange(speed.size), 0))
        index[: int(np.argmax(known))] = int(np.argmax(known))
        speed = speed[index]
    return speed


def _cell(text: str, line_no: int, column: int, quantity: str, fmt: LogFormat, path: Path) -> float:
    cell = text.strip()
    if cell == '' or cell.lower() in ('nan', 'na', 'n/a'):
        return math.nan
    try:
        value = float(cell)
    except ValueError:
        raise ReaderError(f'{path}: line {line_no}, column {column + 1} ({quantity}): not a number: {cell[:40]!r}') from None
    if value in fmt.missing or math.isnan(value):
        return math.nan
    if not math.isfinite(value):
        raise ReaderError(f'{path}: line {line_no}, column {column + 1} ({quantity}) is {cell[:40]!r}')
    return value


# ---------------------------------------------------------------------------- spans and speed
def submerged_spans(record: Record, depth: float, min_duration: float) -> list[tuple[float, float]]:
    """Spans (s) where the measured depth stays >= ``depth`` (m) for at least ``min_duration`` s.

    Rows without a depth measurement take the state of the last one measured; the spans
    are closed intervals of row times.
    """
    measured = np.isfinite(record.depth)
    if not measured.any():
        return []
    idx = np.maximum.accumulate(np.where(measured, np.arange(record.time.size), 0))
    below = np.where(measured[idx], record.depth[idx] >= depth, False)
    spans, start = [], None
    for k, flag in enumerate(below):
        if flag and start is None:
            start = k
        if start is not None and (not flag or k == below.size - 1):
            end = k if flag else k - 1
            if record.time[end] - record.time[start] >= min_duration:
                spans.append((float(record.time[start]), float(record.time[end])))
            start = None
    return spans


def speed_note(speed: np.ndarray | None, model_speed: float) -> str | None:
    """What the fit does with a logged forward speed unlike the vehicle file's U (None: nothing to say)."""
    if speed is None:
        return None
    lo, med, hi = np.percentile(speed, [5, 50, 95])
    if max(abs(lo - model_speed), abs(hi - model_speed)) <= 0.1 * model_speed:
        return None
    return (f'the logged forward speed is {lo:.3g}-{hi:.3g} m/s (5-95 %, median {med:.3g}; the vehicle file says '
            f'{model_speed:.3g}): the fit integrates Gamma(t) = U(t) / l')
