"""Time-aligned windows of live samples, with an account of every sample.

Samples arrive per quantity ('elevator', 'pitch', 'depth') with a stamp (s).  Every
sample received ends up counted exactly once as *used* (it lay in a window that was
fitted), *dropped* with a reason, or is still *buffered*:

    received = used + sum(dropped.values()) + buffered

A window ``[end - length, end]`` is cut whenever the newest stamp passes ``end``; then
``end`` advances by ``step``.  A window is rejected (its samples keep the reason unless
a later window uses them) when it has fewer than ``min_samples`` measurements, a gap
longer than ``max_gap`` between measurements, or no elevator command at its start.  A
stamp more than ``max_gap`` older than the newest (time jumped backwards, e.g. a bag
replayed in a loop) starts a new epoch: the buffer is flushed, never mixed across the jump.

A stamp more than ``max_jump`` ahead of the newest is held back, not believed at once
(with the other samples of its stamp): if the next later sample follows it within
``max_jump``, the stream really jumped (a pause in a recording) and they are taken; if
the next sample is elsewhere (back near the old newest), it was one bad stamp (a clock
glitch, a hostile publisher) and they are dropped as ``stamp far ahead of the stream``.  Windows that would hold no
sample at all (across a real jump) are skipped,
not cut: a jump of a day must not make tens of thousands of empty windows.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .alignment import record_from_samples
from .errors import DataError, ModelError
from .record import Record

__all__ = ['SampleWindows', 'Window', 'KINDS']

KINDS = ('elevator', 'pitch', 'depth')


@dataclass
class Window:
    """A window cut from the buffer: a Record (or the reason it was rejected)."""

    start: float
    end: float
    record: Record | None
    reason: str
    samples: int
    ids: tuple[list[int], ...]

    @property
    def ok(self) -> bool:
        return self.record is not None


def _check_seconds(**values: object) -> None:
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
            raise ModelError(f'window {name} must be a positive number of seconds, got {value!r}')


def _check_step(length: float, step: float) -> None:
    if step > length:
        raise ModelError(f'window step ({step} s) longer than the window ({length} s) would skip data')


class SampleWindows:
    """Buffer of samples cut into overlapping windows (module docstring)."""

    def __init__(self, length: float = 5.0, step: float = 1.0, min_samples: int = 20, max_gap: float = 0.5,
                 max_jump: float | None = None) -> None:
        max_jump = length if max_jump is None else max_jump
        _check_seconds(length=length, step=step, max_gap=max_gap, max_jump=max_jump)
        if not (isinstance(min_samples, int) and min_samples >= 1):
            msg = f'min_samples must be a positive integer, got {min_samples!r}'
            raise ModelError(msg)
        _check_step(length, step)
        self.length, self.step, self.min_samples, self.max_gap = float(length), float(step), min_samples, float(max_gap)
        self.max_jump = float(max_jump)
        self._held: list[tuple[str, float, float]] = []  # samples far ahead of the stream, not yet believed
        self.received: Counter[str] = Counter()
        self.used: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self._buf: dict[str, list[tuple[float, float, int]]] = {k: [] for k in KINDS}
        self._fate: dict[int, str] = {}  # sample id -> reason it would be dropped now
        self._used_ids: set[int] = set()
        self._pending_ids: set[int] = set()  # in a window handed out for fitting, outcome not known yet
        self._next_id = 0
        self._newest = -math.inf
        self._next_end: float | None = None
        self.epochs = 0

    # ------------------------------------------------------------------ input
    def add(self, kind: str, stamp: float, value: float) -> str | None:
        """Add one sample; returns the reason it was dropped at once, or None."""
        if kind not in KINDS:
            msg = f'unknown sample kind {kind!r}'
            raise ModelError(msg)
        self.received[kind] += 1
        if not (math.isfinite(stamp) and math.isfinite(value)):
            return self._drop_now('not finite')
        if self._held:
            held_stamp = self._held[0][1]
            if abs(stamp - held_stamp) <= 1e-9:
                self._held.append((kind, stamp, value))  # the rest of the same message
                return None
            held, self._held = self._held, []
            if held_stamp < stamp <= held_stamp + self.max_jump:
                for sample in held:  # the stream did jump: the held samples were the first after it
                    self._accept(*sample)
            else:
                self.dropped['stamp far ahead of the stream'] += len(held)
        if math.isfinite(self._newest) and stamp > self._newest + self.max_jump:
            self._held = [(kind, stamp, value)]
            return None
        return self._accept(kind, stamp, value)

    def _accept(self, kind: str, stamp: float, value: float) -> str | None:
        """Buffer a sample (or drop it: out of order, duplicate); a stamp far behind starts a new epoch."""
        buf = self._buf[kind]
        if stamp < self._newest - self.max_gap:
            self._new_epoch('time jumped backwards')
            buf = self._buf[kind]  # the epoch change replaced the buffers
        elif buf and stamp < buf[-1][0]:
            return self._drop_now('stamp out of order')
        elif buf and stamp == buf[-1][0]:
            return self._drop_now('duplicate stamp')
        sid = self._next_id
        self._next_id += 1
        buf.append((stamp, value, sid))
        self._fate[sid] = 'never in a window'
        self._newest = max(self._newest, stamp)
        if self._next_end is None:
            self._next_end = stamp + self.length
        return None

    def resize(self, length: float, step: float) -> None:
        """New window length and step (s) from the next sample on: what is buffered is flushed
        (counted as 'flushed: window resized'), and the windows start again with the next sample.

        Raises
        ------
        ModelError
            A length or step that is not a positive number, or a step longer than the window.
        """
        _check_seconds(length=length, step=step)
        _check_step(length, step)
        follows = self.max_jump == self.length  # the default: a jump is "far" beyond one window
        self._new_epoch('window resized')
        self.length, self.step = float(length), float(step)
        if follows:
            self.max_jump = self.length

    def refuse(self, kind: str, reason: str) -> str:
        """Count a sample that arrived but cannot enter any window (e.g. no clock to stamp it)."""
        self.received[kind] += 1
        return self._drop_now(reason)

    def _drop_now(self, reason: str) -> str:
        self.dropped[reason] += 1
        return reason

    def _new_epoch(self, reason: str) -> None:
        if self._held:
            self.dropped[f'flushed: {reason}'] += len(self._held)
            self._held = []
        for kind in KINDS:
            for _, _, sid in self._buf[kind]:
                self._retire(kind, sid, f'flushed: {reason}')
            self._buf[kind] = []
        self._pending_ids.clear()
        self._newest = -math.inf
        self._next_end = None
        self.epochs += 1

    def _retire(self, kind: str, sid: int, reason: str | None = None) -> None:
        if sid in self._used_ids:
            self.used[kind] += 1
            self._used_ids.discard(sid)
        else:
            self.dropped[reason or self._fate.get(sid, 'never in a window')] += 1
        self._fate.pop(sid, None)

    def break_epoch(self, reason: str) -> None:
        """Start a new epoch (e.g. the input went silent): nothing buffered is mixed with what follows."""
        if self.buffered:
            self._new_epoch(reason)

    # ------------------------------------------------------------------ windows
    def due(self) -> bool:
        return self._next_end is not None and self._newest >= self._next_end

    def cut(self) -> Window | None:
        """The next window if its end has passed, else None."""
        if not self.due():
            return None
        self._skip_empty()
        if not self.due():
            return None  # the first window with data has not ended yet
        end = self._next_end
        start = end - self.length
        self._next_end = end + self.step
        ids: list[list[int]] = []
        series = {}
        for kind in KINDS:
            rows = [(t, v, sid) for t, v, sid in self._buf[kind] if start - 1e-9 <= t <= end + 1e-9]
            ids.append([sid for *_, sid in rows])
            series[kind] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))
        reason = self._check(series, start)
        record = None
        if not reason:
            try:
                record = record_from_samples(*series['elevator'], *series['pitch'], *series['depth'],
                                             name=f'window {start:.3f}-{end:.3f} s')
            except DataError as err:
                reason = str(err)
        if reason:
            for group in ids:
                for sid in group:
                    if sid not in self._used_ids:
                        self._fate[sid] = f'window rejected: {reason.split(":")[0]}'
        else:
            # kept until the fit reports back (mark_used / mark_failed)
            for group in ids:
                self._pending_ids.update(group)
        self._expire(start + self.step)
        n = sum(len(g) for g in ids[1:])
        return Window(start, end, record, reason, n, tuple(ids))

    def _skip_empty(self) -> None:
        """Move the next window's end forward, in whole steps, until the window holds a sample."""
        start = self._next_end - self.length
        first = min((t for b in self._buf.values() for t, _, _ in b if t >= start - 1e-9), default=None)
        if first is not None and first > self._next_end + 1e-9:
            self._next_end += math.ceil((first - self._next_end) / self.step - 1e-9) * self.step

    def _check(self, series: dict[str, tuple[np.ndarray, np.ndarray]], start: float) -> str:
        et = series['elevator'][0]
        meas = np.sort(np.concatenate([series['pitch'][0], series['depth'][0]]))
        n = int(series['pitch'][0].size + series['depth'][0].size)
        if et.size == 0 or et[0] > start + self.max_gap:
            return 'no elevator command at the window start'
        if n < self.min_samples:
            return f'too few samples ({n} < {self.min_samples})'
        times = np.unique(np.concatenate([et, meas]))
        edges = np.concatenate([[start], times])
        if np.max(np.diff(edges)) > self.max_gap:
            return f'gap in the data ({np.max(np.diff(edges)):.3g} s > {self.max_gap:g} s)'
        return ''

    def mark_used(self, window: Window) -> None:
        """Record that ``window`` was fitted: its samples count as used."""
        for group in window.ids:
            self._used_ids.update(group)
            self._pending_ids.difference_update(group)
        self._expire(window.start + self.step)

    def mark_failed(self, window: Window, reason: str) -> None:
        """Record that fitting ``window`` failed or did not converge."""
        for group in window.ids:
            for sid in group:
                if sid not in self._used_ids:
                    self._fate[sid] = f'fit failed: {reason}'
            self._pending_ids.difference_update(group)
        self._expire(window.start + self.step)

    def _expire(self, before: float) -> None:
        for kind in KINDS:
            keep = []
            for t, v, sid in self._buf[kind]:
                if t < before - 1e-9 and sid not in self._pending_ids:
                    self._retire(kind, sid)
                else:
                    keep.append((t, v, sid))
            self._buf[kind] = keep

    def flush(self, reason: str = 'pending at shutdown') -> None:
        """Retire everything buffered (used if it was in a fitted window)."""
        if self._held:
            self.dropped[reason] += len(self._held)
            self._held = []
        for kind in KINDS:
            for _, _, sid in self._buf[kind]:
                self._retire(kind, sid, reason)
            self._buf[kind] = []
        self._pending_ids.clear()

    @property
    def buffered(self) -> int:
        return sum(len(b) for b in self._buf.values()) + len(self._held)

    def accounting(self) -> dict[str, object]:
        received = sum(self.received.values())
        used = sum(self.used.values())
        dropped = sum(self.dropped.values())
        return {'received': received, 'used': used, 'dropped': dict(self.dropped), 'buffered': self.buffered,
                'balanced': received == used + dropped + self.buffered}
