"""Repeated fits of successive windows, each warm-started from the last good estimate."""

from __future__ import annotations

from concurrent.futures import Executor
from typing import Mapping, Sequence

import numpy as np

from .errors import SysidError
from .estimation import FitResult, OutputErrorEstimator
from .model import PitchPlaneModel
from .record import Record

__all__ = ['WindowFitter']


class WindowFitter:
    """Fits windows with one estimator; a converged fit becomes the next starting point.

    A fit that raises (divergent start, too few samples) or does not converge leaves
    the starting point unchanged, so one bad window cannot poison the next.
    """

    def __init__(self, model: PitchPlaneModel, initial: Mapping[str, float], free: Sequence[str] | None = None,
                 estimate_initial_state: str | Sequence[str] = ('chi0', 'theta0', 'q0', 'xi0'), warm_start: bool = True,
                 max_iterations: int = 100, executor: Executor | None = None) -> None:
        self.model = model
        # a window is short (no multiple shooting) and its intervals are linearised (cheap)
        self.estimator = OutputErrorEstimator(model, free=free, estimate_initial_state=estimate_initial_state, segments=None,
                                              intervals='linearised',
                                              max_iterations=max_iterations)
        self.initial = model.parameter_vector(initial)
        self.start = self.initial.copy()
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

    def fit(self, record: Record) -> tuple[FitResult | None, str]:
        """(result, message); result is None when the window could not be fitted at all."""
        try:
            if self.executor is None:
                result = self.estimator.fit(self._start_state(record), self.start)
            else:
                result = self.executor.submit(_fit, self.estimator, self._start_state(record), self.start).result()
        except SysidError as err:
            return None, str(err)
        if result.converged and self.warm_start and np.all(np.isfinite(result.values)):
            self.start = result.values.copy()
            origin = record.time_origin
            if origin is not None and result.trajectories:
                self._last = (record.time + origin, result.trajectories[0].states[:, :4].copy())
        return result, result.message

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


def _fit(estimator: OutputErrorEstimator, record: Record, start: np.ndarray) -> FitResult:
    """Module-level so that a process pool can run it."""
    return estimator.fit(record, start)
