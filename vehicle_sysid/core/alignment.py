"""Time alignment of asynchronous elevator, pitch and depth samples into a Record.

Rows are the union of all sample times (elevator commands and measurements), starting
at the first elevator command: a measurement before any command cannot be simulated.
The elevator on each row is the last command at or before it (what a zero-order hold
applies); pitch and depth are filled where a sample has that time and missing elsewhere.
Samples closer than ``tolerance`` seconds share a row.
"""

from __future__ import annotations

import numpy as np

from .errors import DataError
from .record import Record

__all__ = ['record_from_samples']


def record_from_samples(
    elevator_times: np.ndarray,
    elevator: np.ndarray,
    pitch_times: np.ndarray,
    pitch: np.ndarray,
    depth_times: np.ndarray,
    depth: np.ndarray,
    name: str = 'samples',
    tolerance: float = 1e-6,
) -> Record:
    """Align samples (times in s, strictly comparable clocks) into a :class:`Record`.

    Raises
    ------
    DataError
        No elevator command, no measurement after the first command, NaN times, or
        every command on one stamp.

    What was merged, reordered or left out is counted in the record's ``notes``.
    """
    arrays, notes = {}, []
    for label, t, v in (('elevator', elevator_times, elevator), ('pitch', pitch_times, pitch), ('depth', depth_times, depth)):
        t = np.asarray(t, dtype=float)
        v = np.asarray(v, dtype=float)
        if t.shape != v.shape or t.ndim != 1:
            msg = f'{name}: {label} has {t.size} times for {v.size} values'
            raise DataError(msg)
        if not np.all(np.isfinite(t)):
            msg = f'{name}: {label} has non-finite time stamps'
            raise DataError(msg)
        backwards = int(np.count_nonzero(np.diff(t) < 0))
        if backwards:
            notes.append(f'{backwards} {label} stamp(s) earlier than the one before; samples put in stamp order')
        order = np.argsort(t, kind='stable')
        arrays[label] = (t[order], v[order])
    et, ev = arrays['elevator']
    if et.size == 0:
        msg = f'{name}: no elevator commands'
        raise DataError(msg)
    if et.size > 1 and et[-1] - et[0] <= tolerance:
        msg = (f'{name}: all {et.size} elevator commands carry the same stamp ({et[0]:g} s): '
               'the header stamps were not set; record with stamped messages or use the log time')
        raise DataError(msg)
    start = et[0]
    rows = np.concatenate([et, *(arrays[k][0][arrays[k][0] >= start] for k in ('pitch', 'depth'))])
    rows = np.unique(rows)
    # merge times closer than the tolerance (clock jitter between topics)
    keep = np.concatenate([[True], np.diff(rows) > tolerance])
    rows = rows[keep]
    idx = np.searchsorted(et, rows + tolerance, side='right') - 1
    elevator_rows = ev[np.maximum(idx, 0)]
    _note_shared_stamps(notes, 'elevator', et, tolerance, 'the last one holds from there')
    out = {}
    for label in ('pitch', 'depth'):
        t, v = arrays[label]
        col = np.full(rows.size, np.nan)
        sel = t >= start - tolerance
        if not sel.all():
            notes.append(f'{int((~sel).sum())} {label} sample(s) before the first elevator command (t = {start:g} s) not used')
        pos = np.clip(np.searchsorted(rows, t[sel] - tolerance), 0, rows.size - 1)
        col[pos] = v[sel]  # a later duplicate on the same row wins
        _note_shared_stamps(notes, label, t[sel], tolerance, 'the later one kept')
        out[label] = col
    if not (np.isfinite(out['pitch']).any() or np.isfinite(out['depth']).any()):
        msg = f'{name}: no pitch or depth measurement at or after the first elevator command (t = {start:g} s)'
        raise DataError(msg)
    return Record(rows - rows[0], elevator_rows, out['pitch'], out['depth'], name=name,
                  time_origin=float(rows[0]), notes=tuple(notes))


def _note_shared_stamps(notes: list[str], label: str, times: np.ndarray, tolerance: float, rule: str) -> None:
    """Count samples that share a row with an earlier one of the same kind (sorted times)."""
    shared = int(np.count_nonzero(np.diff(times) <= tolerance))
    if shared:
        notes.append(f'{shared} {label} sample(s) share a stamp with an earlier one ({rule})')
