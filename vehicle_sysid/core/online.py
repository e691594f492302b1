"""Repeated fits of successive windows, and a running estimate that accumulates them.

:class:`WindowFitter` fits each window on its own (what this window says) and, whenever a
window adds data that no earlier one held, refits the running estimate of
:class:`RunningEstimate` (everything seen so far), the estimate that converges as data
come in.
"""

from __future__ import annotations

import copy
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
from .step_rules import stopped_by_iteration_limit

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

#: A running refit may take this many times a window's iterations (measured on 100
#: random logs, three in four with an effect the model lacks, docs/running_estimate.md:
#: with 1x, 94.3 % of the refits converged; with 3x, 98.5 %, in less time summed, since
#: fewer refits need another start).
RUNNING_ITERATIONS = 3

#: A window starting within this many seconds of where the running estimate's data end
#: continues its trajectory (the windows are cut on the sample grid: usually 0).
CONTINUATION_GAP = 0.25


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
    max_iterations : int
        Iterations of a window's own fit; a running refit may take :data:`RUNNING_ITERATIONS`
        times as many.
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
        # the running refits (all windows so far, on a model that may lack something of the
        # data) crawl where a window's own fit has room: RUNNING_ITERATIONS times the budget
        self.running_estimator = copy.copy(self.estimator)
        self.running_estimator.max_iterations = RUNNING_ITERATIONS * max_iterations
        self.running = RunningEstimate(horizon)
        self._running: FitResult | None = None  # the last converged running estimate
        self._running_end: tuple[float, np.ndarray] | None = None  # where its last window ends: time, state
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

        A refit that does not converge is tried again from other starts
        (:meth:`_running_attempts`): on logs whose truth has an effect the model lacks, the
        joint fit has several valleys, and a window whose own fit stopped early hands over
        a starting state that can put it on a diverging path.  Measured on 200 held-out
        random 25-45 s logs, three in four with an effect the model lacks
        (``benchmarks/bench_running_refits.py``, docs/running_estimate.md): 88.0 % of the
        refits converged from one start, 96.5 % with these, 98.9 % with these and
        :data:`RUNNING_ITERATIONS`.  When none converges, the
        attempt that ran out of iterations with the lowest cost is where the next refit
        starts (it is not published).  Every kept window then carries the state the last
        converged running fit found for it.
        """
        attempts = self._running_attempts(record, own)
        if not self.running.offer(record.with_initial_state(attempts[0][0])):
            return None, 'window overlaps the running estimate\'s data'
        progress: FitResult | None = None
        for x0, coefficients in attempts:
            self.running.windows[-1] = record.with_initial_state(x0)
            running, message = self._run(_fit_one, self.running_estimator, self.running.windows, coefficients)
            if running is not None and np.all(np.isfinite(running.values)):
                if running.converged:
                    self._accept_running(running)
                    return running, message
                if _made_progress(running) and (progress is None or running.cost < progress.cost):
                    progress = running
        # the data stay: with the next window's, they may determine what this fit could not
        if progress is not None:
            self.running_start = progress.values.copy()
            self.running.windows = [w.with_initial_state(x) for w, x in zip(self.running.windows, progress.initial_states)]
        else:
            self.running.windows[-1] = record.with_initial_state(attempts[0][0])
        return running, message

    def _accept_running(self, running: FitResult) -> None:
        """A converged running fit: the published estimate and the next refit's start."""
        self.running_start = running.values.copy()
        self._running = running
        self.running.windows = [w.with_initial_state(x) for w, x in zip(self.running.windows, running.initial_states)]
        self._running_end = self._window_end_state(self.running.windows[-1], running)

    def _running_attempts(self, record: Record, own: FitResult | None) -> list[tuple[np.ndarray | None, np.ndarray]]:
        """(new window's starting state, coefficients) to refit from, most trusted first.

        The window's state: its own converged fit's; the state the last converged running
        fit reaches at the end of the window before it (when the two meet), with this
        window's first pitch and depth; its own unconverged fit's; none (estimated from
        rest) - each from the running estimate's coefficients.  Then the first of these
        from the last converged window's own coefficients.
        """
        own_x0 = own.initial_states[0] if own is not None and own.initial_states else None
        converged = own is not None and own.converged
        continued = self._continuation(record)
        states = [x0 for x0 in (own_x0 if converged else None, continued, None if converged else own_x0) if x0 is not None]
        attempts = [(x0, self.running_start) for x0 in [*states, None]]
        if not np.array_equal(self.start, self.running_start):
            attempts.append((attempts[0][0], self.start))
        return attempts

    def _continuation(self, record: Record) -> np.ndarray | None:
        """The last converged running fit's end state, if ``record`` starts where that ends."""
        if self._running_end is None or record.time_origin is None:
            return None
        end_time, state = self._running_end
        if abs(record.time_origin + float(record.time[0]) - end_time) > CONTINUATION_GAP:
            return None
        x0 = state.copy()
        if np.isfinite(record.pitch[0]):
            x0[1] = record.pitch[0]
        if np.isfinite(record.depth[0]):
            x0[3] = record.depth[0] / self.model.vehicle.length
        return x0

    @staticmethod
    def _window_end_state(window: Record, fit: FitResult) -> tuple[float, np.ndarray] | None:
        """(absolute end time, fitted state there) of the last kept window."""
        if window.time_origin is None or not fit.trajectories:
            return None
        return window.time_origin + float(window.time[-1]), fit.trajectories[-1].states[-1, :4].copy()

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


def _made_progress(fit: FitResult) -> bool:
    """A fit stopped by its iteration limit below where it started: a better start than that."""
    return stopped_by_iteration_limit(fit.message) and fit.cost < fit.cost_initial


def _diagnose(model: PitchPlaneModel, record: Record, start: Mapping[str, float], free: Sequence[str],
              candidates: Sequence[str] | None) -> dict:
    """Module-level so that a process pool can run it."""
    from .diagnosis import diagnose, diagnosis_summary

    return diagnosis_summary(diagnose(record, model, start, candidates=candidates, segment=5.0,
                                      estimator_options={'free': list(free)}))


def _fit_one(estimator: OutputErrorEstimator, records: Record | list[Record], start: np.ndarray) -> FitResult:
    """Module-level so that a process pool can run it."""
    return estimator.fit(records, start)
