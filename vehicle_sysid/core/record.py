"""A measured record: elevator command and pitch/depth measurements on common rows."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .errors import DataError

__all__ = ['Record', 'split_record']


#: the largest |elevator| or |pitch| a record may hold (rad): a half turn
MAX_ANGLE = np.pi


@dataclass
class Record:
    """One manoeuvre's log, on rows of strictly increasing time.

    Attributes
    ----------
    time : ndarray (N,)
        Seconds.
    elevator : ndarray (N,)
        Elevator command (rad), known on every row.
    pitch : ndarray (N,)
        Measured pitch (rad, nose-up positive); NaN where not measured.
    depth : ndarray (N,)
        Measured depth (m, positive down); NaN where not measured.
    initial_state : ndarray (4,) or None
        Known [chi0, theta0, q0, xi0] at ``time[0]``, if any; otherwise the estimator
        starts from the first measurements and estimates what is unknown.
    name : str
        Where the record came from (file name), for messages.
    command_history : (times ndarray, values ndarray) or None
        The elevator commands up to this record's end, from before its first row too (a
        segment of a longer log): what effects that look back in time (a delay) and a
        servo's starting angle read.  None: the record's own rows are all there is.
    time_origin : float or None
        Absolute time (s) of ``time[0]`` when ``time`` was shifted to start at 0 (a live
        window); None when ``time`` is absolute.
    segment_index : int
        0 for a whole record or its first segment; k > 0 for the k-th later segment of a
        longer log (:func:`split_record`), whose starting state nothing gives.
    notes : tuple of str
        What assembling the record did to the samples it was given (duplicates, samples
        out of order or before the first command), for the user to see.
    resolution : (float, float)
        Quantisation step of the pitch (rad) and depth (m) sensors, 0 when not quantised
        (or not known): the noise model never assumes less than step^2 / 12.
    speed : ndarray (N,) or None
        Measured forward speed (m/s) on each row, or None: the vehicle file's constant U.
        A fit then simulates with Gamma(t) = U(t) / l (linear between rows).
    """

    time: np.ndarray
    elevator: np.ndarray
    pitch: np.ndarray
    depth: np.ndarray
    initial_state: np.ndarray | None = None
    name: str = 'record'
    command_history: tuple[np.ndarray, np.ndarray] | None = None
    time_origin: float | None = None
    segment_index: int = 0
    notes: tuple[str, ...] = ()
    resolution: tuple[float, float] = (0.0, 0.0)
    speed: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=float)
        self.elevator = np.asarray(self.elevator, dtype=float)
        self.pitch = np.asarray(self.pitch, dtype=float)
        self.depth = np.asarray(self.depth, dtype=float)
        n = self.time.shape
        if self.time.ndim != 1 or self.time.size < 2:
            msg = f'{self.name}: need at least 2 rows, got {self.time.size}'
            raise DataError(msg)
        for label, arr in (('elevator', self.elevator), ('pitch', self.pitch), ('depth', self.depth)):
            if arr.shape != n:
                msg = f'{self.name}: {label} has {arr.size} values for {self.time.size} times'
                raise DataError(msg)
        if not np.all(np.isfinite(self.time)):
            msg = f'{self.name}: time contains NaN or inf'
            raise DataError(msg)
        steps = np.diff(self.time)
        if np.any(steps <= 0):
            i = int(np.flatnonzero(steps <= 0)[0]) + 1
            msg = f'{self.name}: time is not strictly increasing at row {i + 1} ({self.time[i - 1]:g} s then {self.time[i]:g} s)'
            raise DataError(msg)
        if not np.all(np.isfinite(self.elevator)):
            i = int(np.flatnonzero(~np.isfinite(self.elevator))[0])
            msg = f'{self.name}: elevator is missing or not finite at row {i + 1} (t = {self.time[i]:g} s); the command must be known on every row'
            raise DataError(msg)
        for label, arr in (('pitch', self.pitch), ('depth', self.depth)):
            if np.any(np.isinf(arr)):
                i = int(np.flatnonzero(np.isinf(arr))[0])
                msg = f'{self.name}: {label} is infinite at row {i + 1} (t = {self.time[i]:g} s)'
                raise DataError(msg)
        if self.speed is not None:
            self.speed = np.asarray(self.speed, dtype=float)
            if self.speed.shape != n:
                raise DataError(f'{self.name}: speed has {self.speed.size} values for {self.time.size} times')
            bad = ~(np.isfinite(self.speed) & (self.speed > 0))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise DataError(f'{self.name}: speed {self.speed[i]:g} m/s at row {i + 1} (t = {self.time[i]:g} s) is not a '
                                'positive forward speed (the model needs the speed on every row)')
        # angles beyond a half turn are not a fin deflection or a pitch: most likely degrees
        for label, arr in (('elevator', self.elevator), ('pitch', self.pitch)):
            wild = np.abs(np.nan_to_num(arr)) > MAX_ANGLE
            if np.any(wild):
                i = int(np.flatnonzero(wild)[0])
                msg = (f'{self.name}: {label} {arr[i]:.6g} rad at row {i + 1} (t = {self.time[i]:g} s) is beyond '
                       f'+-{MAX_ANGLE:.4g} rad; angles must be in radians')
                raise DataError(msg)
        if self.initial_state is not None:
            self.initial_state = np.asarray(self.initial_state, dtype=float)
            if self.initial_state.shape != (4,) or not np.all(np.isfinite(self.initial_state)):
                msg = f'{self.name}: initial_state must be 4 finite numbers [chi0, theta0, q0, xi0]'
                raise DataError(msg)

    @property
    def n_measurements(self) -> int:
        """Number of measured values (pitch and depth cells that are not missing)."""
        return int(np.isfinite(self.pitch).sum() + np.isfinite(self.depth).sum())

    @property
    def measurements(self) -> np.ndarray:
        """(N, 2) array [pitch, depth] with NaN where missing."""
        return np.stack([self.pitch, self.depth], axis=1)

    def __len__(self) -> int:
        return int(self.time.size)

    @property
    def duration(self) -> float:
        """Seconds from the first row to the last."""
        return float(self.time[-1] - self.time[0])

    def with_initial_state(self, initial_state: np.ndarray | None) -> 'Record':
        """The same record with this known starting state."""
        return replace(self, initial_state=None if initial_state is None else np.array(initial_state, dtype=float))

    def between(self, start: float, end: float) -> 'Record':
        """The rows from ``start`` to ``end`` s (inclusive), as a record of its own.

        Its starting state is unknown (estimated), and it keeps the commands before it in
        ``command_history`` for effects that look back in time.

        Raises
        ------
        DataError
            Fewer than two rows in the span.
        """
        keep = np.flatnonzero((self.time >= start - 1e-9) & (self.time <= end + 1e-9))
        if keep.size < 2:
            msg = f'{self.name}: the span {start:g}-{end:g} s holds {keep.size} row(s) (the log has {self.time[0]:g}-{self.time[-1]:g} s)'
            raise DataError(msg)
        sl = slice(int(keep[0]), int(keep[-1]) + 1)
        return replace(self, **self._rows(sl), initial_state=None, name=f'{self.name} [{self.time[sl][0]:g}-{self.time[sl][-1]:g} s]',
                       command_history=(self.time[: sl.stop], self.elevator[: sl.stop]),
                       segment_index=self.segment_index + (1 if sl.start > 0 else 0))

    def head(self, span: float) -> 'Record':
        """The first ``span`` seconds of the record (all of it if it is shorter)."""
        return replace(self, **self._rows(self.time <= self.time[0] + span + 1e-9))

    def _rows(self, keep: np.ndarray | slice) -> dict:
        """The row-wise fields restricted to ``keep`` (for ``replace``)."""
        rows = {'time': self.time[keep], 'elevator': self.elevator[keep], 'pitch': self.pitch[keep], 'depth': self.depth[keep]}
        if self.speed is not None:
            rows['speed'] = self.speed[keep]
        return rows


def _segment_rows(t: np.ndarray, edges: np.ndarray) -> list[tuple[int, int]]:
    """Row ranges [lo, hi) of the segments between ``edges``: an interval holding no row
    (inside a gap) gives no segment, and a one-row segment joins its neighbour, so each
    row is in exactly one segment of at least two rows."""
    cuts = np.searchsorted(t, edges[1:-1] - 1e-9)
    bounds = [0, *cuts.tolist(), t.size]
    ranges: list[tuple[int, int]] = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        if hi <= lo:
            continue
        if ranges and (hi - lo < 2 or ranges[-1][1] - ranges[-1][0] < 2):
            ranges[-1] = (ranges[-1][0], hi)
        else:
            ranges.append((lo, hi))
    if len(ranges) > 1 and ranges[-1][1] - ranges[-1][0] < 2:
        last = ranges.pop()
        ranges[-1] = (ranges[-1][0], last[1])
    return ranges


def split_record(record: Record, span: float) -> list[Record]:
    """Cut a record into consecutive segments of about ``span`` seconds (multiple shooting).

    An open-loop unstable vehicle's simulation drifts exponentially from a long record
    for any model error; fitting short segments jointly, each with its own initial state,
    keeps every simulation short.  The last segment absorbs a remainder shorter than half
    a span.  Each row belongs to exactly one segment (a shared row would count a
    measurement twice and correlate neighbouring residuals).  Each segment keeps the
    commands up to its end in ``command_history`` for effects that look back in time.
    """
    if not span > 0:
        msg = f'segment span must be positive, got {span!r}'
        raise DataError(msg)
    t = record.time
    total = float(t[-1] - t[0])
    count = max(1, int(round(total / span)))
    edges = t[0] + np.linspace(0.0, total, count + 1)
    parts = []
    for k, (lo, hi) in enumerate(_segment_rows(t, edges)):
        sl = slice(lo, hi)
        start = record.initial_state if k == 0 else None
        # effects that look back in time (a transport delay) need the commands before the segment
        parts.append(replace(record, **record._rows(sl), initial_state=start, name=f'{record.name} [{t[lo]:.1f}-{t[sl][-1]:.1f} s]',
                             command_history=(t[: sl.stop], record.elevator[: sl.stop]),
                             segment_index=record.segment_index + k))
    return parts
