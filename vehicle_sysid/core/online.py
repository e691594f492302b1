"""Repeated fits of successive windows, and a running estimate that accumulates them.

:class:`WindowFitter` fits each window on its own (what this window says) and, whenever a
window adds data that no earlier one held, refits the running estimate of
:class:`RunningEstimate` (everything seen so far), the estimate that converges as data
come in.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .errors import SysidError
from .estimation import FitResult, OutputErrorEstimator
from .evidence import wald_difference
from .model import PitchPlaneModel
from .record import Record

__all__ = ['WindowFitter', 'WindowFits', 'RunningEstimate']


class RunningEstimate:
    """The data behind the running estimate: consecutive, non-overlapping windows.

    The running estimate is one output-error fit of every kept window jointly, each with
    its own initial states (multiple shooting): the likelihood of all data so far, not a
    chain of Gaussian approximations.  (A chain of per-window posteriors was tried first:
    with ten coefficients free, each 5-s window's likelihood is a curved valley, and
    multiplying their Gaussian approximations gave standard errors 50x too small.)
    Windows arriving every ``step`` seconds overlap; a window is kept when it starts at
    or after the last kept one ends, so no measurement is counted twice (also when the
    refit does not converge: more data may determine what these could not).  Windows older
    than ``horizon`` seconds are forgotten (None: none), which is how the estimate follows
    a coefficient that changes.
    """

    def __init__(self, horizon: float | None = None) -> None:
        if horizon is not None and not (horizon > 0 and math.isfinite(horizon)):
            msg = f'horizon must be a positive number of seconds, got {horizon!r}'
            raise SysidError(msg)
        self.horizon = horizon
        self.windows: list[Record] = []

    @staticmethod
    def _span(record: Record) -> tuple[float, float]:
        origin = record.time_origin or 0.0
        return origin + float(record.time[0]), origin + float(record.time[-1])

    def offer(self, record: Record) -> bool:
        """Keep ``record`` if it does not overlap the kept ones; True when kept."""
        start, end = self._span(record)
        if self.windows and start < self._span(self.windows[-1])[1] - 1e-6:
            return False
        self.windows.append(record)
        if self.horizon is not None:
            self.windows = [w for w in self.windows if self._span(w)[0] >= end - self.horizon - 1e-6]
        return True

    @property
    def since(self) -> float | None:
        """Absolute time (s) the kept data begin."""
        return self._span(self.windows[0])[0] if self.windows else None


@dataclass
class WindowFits:
    """The two fits of one window: its own, and the running estimate (with the arrival cost)."""

    own: FitResult | None
    own_message: str
    running: FitResult | None
    running_message: str
    #: absolute time (s) the running estimate's data begin (None: this window's start)
    running_since: float | None = None
    #: p-value of "this window agrees with the running estimate so far" (None: not tested)
    agreement_p: float | None = None
    #: Wald statistic behind ``agreement_p`` (chi-square)
    agreement_statistic: float | None = None

    @property
    def contradicts(self) -> bool:
        """The window's data reject the running estimate's coefficients (p < CHANGE_P)."""
        return self.agreement_p is not None and self.agreement_p < CHANGE_P


#: A window whose own estimate differs from the running estimate so far with a Wald
#: tail probability below this contradicts it: the vehicle may have changed.  Measured
#: on 60 windows of six clean 30-s logs (independent truth, ten free, with and without
#: added-mass priors): none below 1e-3, 1-2 below 0.05.
CHANGE_P = 1e-3


class WindowFitter:
    """Fits windows with one estimator; a converged fit becomes the next starting point.

    Each window is fitted on its own (warm-started from the last converged window); a
    window that does not overlap the running estimate's data is added to them and the
    running estimate refitted.  A fit that raises (divergent start, too few samples) or
    does not converge leaves the starting point and the published running estimate
    unchanged, so one bad window cannot poison the next.  Outputs are weighted as the
    paper did, or, when priors are given, by 1 / their noise variance estimated from the
    data (the units priors are in); the standard errors use each output's residual
    variance either way.
    (Noise weights from third differences of noise-free data measure the trajectory's
    curvature instead; with them 5-s windows of a noise-free closed loop did not converge
    from the seed's eta0 in 100 iterations, with the paper's they did in 27-83.)

    Each window is also tested against the running estimate so far (before it joins): the
    Wald statistic of the difference of the two estimates of the free coefficients with
    the sum of their covariances (:func:`~vehicle_sysid.core.evidence.wald_difference`;
    directions neither determines count for nothing).  A likelihood ratio of the window's
    data under the running coefficients would ignore the running estimate's own
    uncertainty: it flagged 5 of 60 windows of clean logs with ten free.
    ``agreement_p`` below :data:`CHANGE_P` says the window contradicts it: the vehicle has
    changed (a coefficient stepped, a fin was damaged) or the model misses something this
    window excites.  The running estimate still takes the window; with a ``horizon`` it
    forgets the old data and follows.

    Parameters
    ----------
    priors : mapping name -> (value, std), optional
        The user's prior knowledge (e.g. added mass from strip theory), in every fit.
    horizon : float, optional
        Seconds of data the running estimate keeps (None: all).
    """

    def __init__(self, model: PitchPlaneModel, initial: Mapping[str, float], free: Sequence[str] | None = None,
                 estimate_initial_state: str | Sequence[str] = ('chi0', 'theta0', 'q0', 'xi0'), warm_start: bool = True,
                 max_iterations: int = 100, executor: Executor | None = None,
                 priors: Mapping[str, tuple[float, float]] | None = None, horizon: float | None = None) -> None:
        self.model = model
        # a window is short (no multiple shooting) and its intervals are linearised (cheap)
        self.estimator = OutputErrorEstimator(model, free=free, estimate_initial_state=estimate_initial_state, segments=None,
                                              intervals='linearised', input_check=False,
                                              weights='noise' if priors else 'paper', max_iterations=max_iterations,
                                              priors=priors)
        self.running = RunningEstimate(horizon)
        self._running: FitResult | None = None  # the last converged running estimate
        self.initial = model.parameter_vector(initial)
        self.start = self.initial.copy()
        self.running_start = self.initial.copy()
        self.warm_start = warm_start
        # fits run in ``executor`` (a process pool keeps a ROS node's callbacks free of the GIL)
        self.executor = executor
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # absolute times, fitted states

    def _start_state(self, record: Record) -> Record:
        """Give the record the state the last fit predicts at its start (overlapping windows).

        Mid-manoeuvre, a start from rest would put an unstable vehicle's simulation on a
        diverging path; the last window's fitted trajectory knows where the vehicle was.
        Rates stay estimated; only their starting values come from here.
        """
        origin = record.time_origin
        if record.initial_state is not None or self._last is None or origin is None:
            return record
        times, states = self._last
        if not times[0] <= origin <= times[-1]:
            return record
        x0 = np.array([np.interp(origin, times, states[:, k]) for k in range(4)])
        pitch0 = record.pitch[0] if np.isfinite(record.pitch[0]) else x0[1]
        depth0 = record.depth[0] / self.model.vehicle.length if np.isfinite(record.depth[0]) else x0[3]
        x0[1], x0[3] = pitch0, depth0
        return record.with_initial_state(x0)

    def fit(self, record: Record) -> WindowFits:
        """The window's own fit, its agreement with the running estimate so far, and the
        running estimate's refit when this window added data."""
        own, own_message = self.fit_own(record)
        agreement = self.agreement(own)
        running, message = self.fit_running(record, own)
        return WindowFits(own, own_message, running, message, self.running.since,
                          *(agreement if agreement is not None else (None, None)))

    def agreement(self, own: FitResult | None) -> tuple[float, float] | None:
        """(p-value, Wald statistic) of the window's own converged estimate against the
        running estimate so far; None before a running estimate exists or when the
        window's fit did not converge."""
        if self._running is None or own is None or not own.converged:
            return None
        test = wald_difference(own, self._running, self.model.parameter_names)
        return (test.p_value, test.statistic) if test.dof else None

    def fit_own(self, record: Record) -> tuple[FitResult | None, str]:
        """The window on its own (warm-started from the last converged window)."""
        origin = record.time_origin if record.time_origin is not None else 0.0
        own, own_message = self._run(_fit_one, self.estimator, self._start_state(record), self.start)
        if own is not None and own.converged and self.warm_start and np.all(np.isfinite(own.values)):
            self.start = own.values.copy()
            if own.trajectories:
                self._last = (record.time + origin, own.trajectories[0].states[:, :4].copy())
        return own, own_message

    def fit_running(self, record: Record, own: FitResult | None = None) -> tuple[FitResult | None, str]:
        """Refit the running estimate if ``record`` adds data; (None, why) when it does not.

        A window joins with the starting state its own fit found, and every kept window
        then carries the state the last converged running fit found for it.
        """
        x0 = own.initial_states[0] if own is not None and own.initial_states else None
        if not self.running.offer(record.with_initial_state(x0)):
            return None, 'window overlaps the running estimate\'s data'
        running, message = self._run(_fit_one, self.estimator, self.running.windows, self.running_start)
        if running is None or not running.converged or not np.all(np.isfinite(running.values)):
            # the data stay: with the next window's, they may determine what this fit could not
            return running, message
        self.running_start = running.values.copy()
        self._running = running
        self.running.windows = [w.with_initial_state(x) for w, x in zip(self.running.windows, running.initial_states)]
        return running, message

    def _run(self, function, estimator, records, start) -> tuple[FitResult | None, str]:
        """Fit from ``start``; when that diverges, once more from the user's initial values."""
        message = ''
        for begin in (start, self.initial) if not np.array_equal(start, self.initial) else (start,):
            try:
                result = (function(estimator, records, begin) if self.executor is None
                          else self.executor.submit(function, estimator, records, begin).result())
            except SysidError as err:
                message = str(err)
                continue
            return result, result.message
        return None, message

    def diagnose(self, record: Record, candidates: Sequence[str] | None = None) -> tuple[dict | None, str]:
        """Residual diagnosis of one window: (summary, message).

        Starts from the user's initial coefficients, not the last estimate: a window's fit
        bends the coefficients to mimic a missing effect, and the diagnosis needs a start
        that has not.  Windows longer than 7.5 s are fitted as 5-s segments.  The summary
        is :func:`~vehicle_sysid.core.diagnosis.diagnosis_summary`'s; None when the window
        could not be diagnosed (the message says why).
        """
        args = (self.model, self._start_state(record), self.model.as_dict(self.initial), self.estimator.free, candidates)
        try:
            if self.executor is None:
                return _diagnose(*args), ''
            return self.executor.submit(_diagnose, *args).result(), ''
        except SysidError as err:
            return None, str(err)


def _diagnose(model: PitchPlaneModel, record: Record, start: Mapping[str, float], free: Sequence[str],
              candidates: Sequence[str] | None) -> dict:
    """Module-level so that a process pool can run it."""
    from .diagnosis import diagnose, diagnosis_summary

    return diagnosis_summary(diagnose(record, model, start, candidates=candidates, segment=5.0,
                                      estimator_options={'free': list(free)}))


def _fit_one(estimator: OutputErrorEstimator, records: Record | list[Record], start: np.ndarray) -> FitResult:
    """Module-level so that a process pool can run it."""
    return estimator.fit(records, start)
