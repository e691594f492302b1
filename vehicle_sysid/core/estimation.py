"""Weighted output-error identification (seed Eqs. 8-15): the estimator and its result.

The cost is the paper's Eq. (8), ``eps = sum_i phi_i^T A phi_i`` over all measured
cells, with ``phi`` the difference between simulated and measured [pitch (rad), depth (m)]
and ``A = diag(weights)``.  The paper's ``a22 = 25, a44 = 1`` on (theta, xi = depth/l) are
``weights = (25, 1/l^2)`` on (pitch, depth): ``weights='paper'``.  ``weights='noise'``
uses 1 / each output's noise variance estimated from its measurements
(:func:`~vehicle_sysid.core.noise.noise_weights`), so that the cost is in chi-square units.

A fit is four steps, each in its own module:

- the problem (:mod:`.problem`): which numbers are estimated, residuals and their exact
  Jacobian from the forward sensitivities;
- the step rule (:mod:`.step_rules`): scaled Levenberg-Marquardt (default) or the
  paper's Eq. (15), convergence judged in chi-square units;
- around them, here: multiple shooting of long records (``segments``) and continuation
  over the record length (``horizons``), with a fall-back to the whole record from the
  user's start when the stages go astray;
- the uncertainty (:mod:`.uncertainty`): covariance, linearity check, profile intervals.

Non-convergence is reported in the result (``converged``, ``message``), not raised.
"""

from __future__ import annotations

import copy
import functools
import math
import time as _time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from .errors import DataError, ModelError, SimulationDiverged
from .model import PitchPlaneModel
from .noise import noise_weights
from .prior import GaussianPrior
from .problem import INITIAL_STATE_NAMES, OutputErrorProblem, ParameterLayout, Unphysical, check_initial, starting_states
from .record import Record, split_record
from .simulation import HOLDS, Trajectory
from .step_rules import ColumnBlocks, LMSettings, StepOutcome, levenberg_marquardt, paper_rule
from .uncertainty import (
    LINEARITY_BAND,
    Interval,
    check_linearity,
    covariance,
    determination_verdict,
    linearised_interval,
    profile_interval,
    relative_half_width,
    z_value,
)

__all__ = ['OutputErrorEstimator', 'FitResult', 'STEP_RULES', 'INITIAL_STATE_NAMES', 'INTERVAL_METHODS', 'fit_percent',
           'paper_weights']

STEP_RULES = ('lm', 'paper')
INTERVAL_METHODS = ('auto', 'linearised', 'profile', 'none')
#: a record is fitted as segments when longer than this many segment spans
SHOOTING_FACTOR = 1.5
PRIORS_NEED_NOISE_WEIGHTS = ("priors need weights='noise' or 1 / noise variance: with the paper's weights their units "
                             "do not match the cost's")
#: a fitted coefficient this many prior standard deviations from its prior is reported
PRIOR_CONFLICT = 5.0
#: body lengths travelled in the first continuation span (1.6 s for the seed torpedo)
FIRST_HORIZON_LENGTHS = 6.56
#: iteration cap of the first pass when the segments are chosen automatically
FIRST_PASS_ITERATIONS = 40
#: seconds a stable start is first fitted on, to learn whether the vehicle is unstable
PROBE_SPAN = 8.0
#: iteration cap of each profile point's refit (they start next to the last one)
PROFILE_ITERATIONS = 15
#: e-foldings of the fastest unstable pole allowed in one segment (e^3 = 20x growth)
SHOOTING_EFOLDS = 3.0


#: largest dense Jacobian a fit may build (bytes); with its copies the fit stays under 2 GB
MAX_JACOBIAN_BYTES = 400e6


def _check_size(recs: Sequence[Record], n_free: int) -> None:
    """Refuse, before anything is allocated, a fit whose Jacobian (cells x free) would not fit in memory.

    A long log cut into segments gets four initial states per segment, so the Jacobian
    grows with the square of the log's length (a 50 000-s log: 10^4 segments, 4 10^4
    columns, 2 10^6 rows).
    """
    cells = sum(rec.n_measurements for rec in recs)
    need = 8.0 * cells * n_free
    if need > MAX_JACOBIAN_BYTES:
        msg = (f'this log is too long to fit at once ({cells} measurements, {n_free} free parameters with the '
               f'segments\' initial states: a {need / 1e9:.1f} GB Jacobian, limit {MAX_JACOBIAN_BYTES / 1e9:.1f} GB); '
               'fit spans of it (--span START:END) or pieces of it (vehicle-sysid batch)')
        raise DataError(msg)


def paper_weights(model: PitchPlaneModel) -> tuple[float, float]:
    """The seed's a22 = 25 (per rad^2 of pitch) and a44 = 1 (per unit xi^2) on [pitch, depth (m)]."""
    return (25.0, 1.0 / model.vehicle.length**2)


def fit_percent(measured: np.ndarray, simulated: np.ndarray) -> float:
    """MATLAB ``compare`` fit: 100 (1 - ||y - yhat|| / ||y - mean(y)||), over measured cells."""
    ok = np.isfinite(measured)
    if ok.sum() < 2:
        return float('nan')
    y, yhat = measured[ok], simulated[ok]
    spread = np.linalg.norm(y - y.mean())
    if spread == 0:
        return float('nan')
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / spread))


@dataclass
class FitResult:
    """Outcome of :meth:`OutputErrorEstimator.fit`.

    Attributes
    ----------
    parameter_names : tuple of str
        All model parameters, in model order.
    values : ndarray (n_p,)
        Fitted values (fixed ones as given).
    std : ndarray (n_p,)
        Standard errors (0 for fixed parameters, inf for directions the data cannot
        determine).
    intervals : list of Interval (n_p,)
        Confidence intervals at ``level``; ``method`` says which method gave each
        (``fixed`` for parameters not estimated).
    free : tuple of str
        Estimated parameters (model parameters then initial states).
    correlation : ndarray (n_free, n_free)
    initial_states : list of ndarray (4,)
        [chi0, theta0, q0, xi0] used or estimated for each record fitted (each segment).
    initial_state_std : list of ndarray (4,)
    cost, cost_initial : float
        Eq. (8) at the result and at the start.
    cost_history : list of float
        Cost after each iteration (index 0: initial).
    iterations, n_simulations : int
        Iterations over all continuation stages (``stage_iterations`` per stage).
    converged : bool
    message : str
        Why the iteration stopped.
    gap_chi2 : float
        Decrease the Gauss-Newton step still promised at the end, in residual variances.
    fit_percent : dict
        {'pitch': %, 'depth': %} over all records.
    segments : list of (start s, end s)
        The spans fitted each with its own initial state (one per record unless a long
        record was cut for multiple shooting).
    segment_span : float or None
        The ``span`` records were cut with (:func:`~vehicle_sysid.core.record.split_record`);
        None when they were fitted whole.
    strategy : str
        How the result was reached (continuation stages, the whole record, segments).
    warnings : list of str
        What the user should know about these data or this result.
    determination : str
        One line: which coefficients the data determine and which not.
    trajectories : list of Trajectory
        Simulated records at the result.
    residual_jacobian : ndarray (n_cells, n_free)
        Weighted sensitivity matrix at the result (for identifiability analysis).
    residuals : ndarray (n_cells,)
        Weighted residuals at the result (prior rows last).
    row_kind : ndarray (n_cells,)
        Per residual row: 0 pitch, 1 depth, 2 a prior's row.
    """

    parameter_names: tuple[str, ...]
    values: np.ndarray
    std: np.ndarray
    free: tuple[str, ...]
    correlation: np.ndarray
    initial_states: list[np.ndarray]
    initial_state_std: list[np.ndarray]
    cost: float
    cost_initial: float
    cost_history: list[float]
    iterations: int
    n_simulations: int
    converged: bool
    message: str
    fit_percent: dict[str, float]
    elapsed_s: float
    step_rule: str
    intervals: list[Interval] = field(default_factory=list)
    level: float = 0.95
    gap_chi2: float = math.nan
    segments: list[tuple[float, float]] = field(default_factory=list)
    segment_span: float | None = None
    strategy: str = ''
    warnings: list[str] = field(default_factory=list)
    determination: str = ''
    trajectories: list[Trajectory] = field(repr=False, default_factory=list)
    residual_jacobian: np.ndarray | None = field(repr=False, default=None)
    residuals: np.ndarray | None = field(repr=False, default=None)
    covariance: np.ndarray | None = field(repr=False, default=None)
    row_kind: np.ndarray | None = field(repr=False, default=None)
    n_cells: int = 0
    stage_iterations: list[int] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.converged

    def value(self, name: str) -> float:
        return float(self.values[self.parameter_names.index(name)])

    def interval(self, name: str) -> Interval:
        return self.intervals[self.parameter_names.index(name)]

    def as_dict(self) -> dict[str, dict[str, float]]:
        """{name: {'value': v, 'std': s}} for every model parameter."""
        return {n: {'value': float(v), 'std': float(s)} for n, v, s in zip(self.parameter_names, self.values, self.std)}


ProgressCallback = Callable[[int, float, float], None]


@dataclass
class _Solution:
    """One solved stage: the problem it was posed as and where the step rule stopped."""

    problem: OutputErrorProblem
    outcome: StepOutcome
    cost_initial: float


class OutputErrorEstimator:
    """Output-error estimator of a :class:`PitchPlaneModel`'s parameters.

    Parameters
    ----------
    model : PitchPlaneModel
    free : sequence of str, optional
        Parameters to estimate; default all of the model's.  The rest stay at the
        initial values given to :meth:`fit`.
    bounds : mapping name -> (low, high), optional
        Box constraints on free parameters (trial points are projected into the box).
    estimate_initial_state : 'auto' or sequence of str
        Which of ``chi0, theta0, q0, xi0`` to estimate per record.  ``'auto'``: every
        state the record does not give as known (``Record.initial_state``): a state
        read from one noisy first sample and then held exact biases the whole fit.
        States not estimated come from the first measurements (theta0, xi0) or zero
        (chi0, q0); segments after a record's first always estimate all four.
    weights : (w_pitch, w_depth), 'paper' or 'noise'
        Diagonal of A in Eq. (8) for [pitch (rad), depth (m)].
    step_rule : {'lm', 'paper'}
    max_iterations : int
    ftol, xtol, gtol : float
        LM stopping tolerances of the continuation stages before the last: relative cost
        reduction, relative scaled step, scaled gradient.  The paper rule stops on
        ``max|g| < paper_gtol`` (1e-3 in the paper).
    chi2_tol : float
        The last stage has converged when the Gauss-Newton step promises less than this
        many residual variances (chi-square units) of further decrease.
    hold : {'zoh', 'linear'}
        Elevator between rows.
    max_step : float
        Longest RK4 step (s).
    physical_only : bool
        Reject trial points whose mass matrix is not positive definite.
    initial_damping : float
        Starting LM damping, relative to the scaled information matrix.
    geodesic : bool
        Add Transtrum's geodesic acceleration to LM steps (one more simulation per try).
    horizons : 'auto', None or increasing seconds
        Continuation over the record length: fit the first ``h`` seconds, then longer
        spans, warm-starting each from the last, before the whole record.  ``'auto'``:
        ``first_horizon`` growing by 1.5x; ``None`` (or ``continuation='off'``): whole
        record only.  When the stages end worse than, or fail where, a whole-record fit
        from the user's start does not, that fit is taken (``strategy`` says so).
    first_horizon : float or 'auto'
        First span for ``'auto'`` (s); ``'auto'``: the time to travel ``FIRST_HORIZON_LENGTHS``
        (6.56) body lengths, 1.6 s for the seed torpedo.
    segments : 'auto', None or seconds
        Multiple shooting: records longer than ``SHOOTING_FACTOR`` segment spans are cut
        into segments fitted jointly, each with its own estimated initial state.
        ``'auto'``: the span in which the starting model's fastest unstable pole grows
        ``e^3``-fold (4.85 s for the seed torpedo); no cutting for a stable model.
    intervals : {'auto', 'linearised', 'profile', 'none'}
        Confidence intervals of the coefficients: ``auto`` checks the linearised
        interval at both ends and computes the profile likelihood where it fails.
    level : float
        Confidence level of the intervals.
    input_check : bool
        When the log's row interval exceeds the vehicle's fastest time constant, give no
        intervals and say why (the elevator between rows is unknown).
    priors : mapping name -> (value, std), optional
        Gaussian prior knowledge of coefficients (e.g. added mass from strip theory).  A
        coefficient with a prior is estimated; the prior adds ``((c - value) / std)^2``
        to the cost, which is only meaningful when the weights are 1 / noise variance
        (``'noise'`` or given): ``'paper'`` weights are refused.
    """

    def __init__(
        self,
        model: PitchPlaneModel | None = None,
        *,
        free: Sequence[str] | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        estimate_initial_state: str | Sequence[str] = 'auto',
        weights: tuple[float, float] | str = 'paper',
        step_rule: str = 'lm',
        max_iterations: int = 200,
        ftol: float = 1e-6,
        xtol: float = 1e-10,
        gtol: float = 1e-12,
        chi2_tol: float = 0.01,
        paper_gtol: float = 1e-3,
        hold: str = 'zoh',
        max_step: float = 0.05,
        physical_only: bool = True,
        initial_damping: float = 1e-3,
        geodesic: bool = False,
        horizons: str | Sequence[float] | None = 'auto',
        first_horizon: float | str = 'auto',
        stage_ftol: float = 1e-2,
        segments: str | float | None = 'auto',
        intervals: str = 'auto',
        level: float = 0.95,
        input_check: bool = True,
        priors: Mapping[str, tuple[float, float]] | None = None,
    ) -> None:
        self.model = model if model is not None else PitchPlaneModel()
        if not isinstance(self.model, PitchPlaneModel):
            msg = f'model must be a PitchPlaneModel, got {type(model).__name__}'
            raise ModelError(msg)
        self.priors = _check_priors(self.model, priors, weights)
        self._prior = GaussianPrior.independent(self.priors) if self.priors else None
        # a coefficient with a prior is estimated (the prior holds it, not a fixed value)
        listed = tuple(self.model.parameter_names if free is None else free)
        self.free = _check_free(self.model, listed + tuple(n for n in self.priors if n not in listed), estimate_initial_state)
        self.bounds = _check_bounds(bounds, self.free)
        self.estimate_initial_state = _check_states(estimate_initial_state)
        self.weights = _check_weights(self.model, weights)
        _check_choice('step_rule', step_rule, STEP_RULES)
        _check_choice('hold', hold, HOLDS)
        _check_choice('intervals', intervals, INTERVAL_METHODS)
        self.step_rule, self.hold, self.intervals = step_rule, hold, intervals
        if not (isinstance(max_iterations, int) and max_iterations >= 1):
            msg = f'max_iterations must be a positive integer, got {max_iterations!r}'
            raise ModelError(msg)
        self.max_iterations = max_iterations
        for label, tol in (('ftol', ftol), ('xtol', xtol), ('gtol', gtol), ('paper_gtol', paper_gtol), ('chi2_tol', chi2_tol)):
            if not (tol >= 0 and math.isfinite(tol)):
                msg = f'{label} must be a non-negative number, got {tol!r}'
                raise ModelError(msg)
        self.ftol, self.xtol, self.gtol, self.paper_gtol, self.chi2_tol = ftol, xtol, gtol, paper_gtol, chi2_tol
        if first_horizon == 'auto':
            # the seed's 1.6 s is 6.6 body lengths travelled; a slower vehicle needs longer spans
            # (the NPS AUV II, U/l = 0.35 1/s: a 1.6-s first stage ran Z_w from -0.30 to +2.7)
            first_horizon = FIRST_HORIZON_LENGTHS / self.model.vehicle.Gamma
        for label, value in (('max_step', max_step), ('initial_damping', initial_damping), ('first_horizon', first_horizon)):
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                extra = " or 'auto'" if label == 'first_horizon' else ''
                msg = f'{label} must be a positive number{extra}, got {value!r}'
                raise ModelError(msg)
        self.max_step, self.initial_damping, self.first_horizon = max_step, initial_damping, float(first_horizon)
        self.physical_only, self.geodesic = bool(physical_only), bool(geodesic)
        self.horizons = _check_horizons(horizons)
        self.stage_ftol = float(stage_ftol)
        if not (segments is None or segments == 'auto' or (isinstance(segments, (int, float)) and segments > 0)):
            msg = f"segments must be 'auto', None or a positive number of seconds, got {segments!r}"
            raise ModelError(msg)
        self.segments = segments
        self.level, self._z = level, z_value(level)
        self._simulations = [0]
        self.input_check = bool(input_check)

    # ------------------------------------------------------------------ fit
    def fit(
        self,
        records: Record | Sequence[Record],
        initial: Mapping[str, float] | np.ndarray | None = None,
        progress: ProgressCallback | None = None,
    ) -> FitResult:
        """Estimate the free parameters from one or several records jointly.

        Parameters
        ----------
        records : Record or sequence of Record
        initial : mapping or ndarray, optional
            Starting values; a mapping overrides the model defaults (seed true set,
            effects absent), an array gives every parameter.
        progress : callable(iteration, cost, lambda), optional
            Called after every iteration (iterations counted across stages).

        Raises
        ------
        DataError
            Too few measurements for the number of free parameters.
        SimulationDiverged
            The simulation at the initial values diverges on every strategy tried.
        """
        t_start = _time.perf_counter()
        recs = [records] if isinstance(records, Record) else list(records)
        if not recs or not all(isinstance(r, Record) for r in recs):
            msg = 'records: expected one or more Record objects'
            raise DataError(msg)
        p0 = check_initial(self.model, initial)
        self._simulations = [0]  # every simulation of this fit, the passes' and the intervals' included
        n_cells = sum(r.n_measurements for r in recs)
        n_free = len(self.free) + sum(len(e) for e in self._estimated_states(recs))
        if n_cells <= n_free:
            msg = f'{n_cells} measured values for {n_free} free parameters: need more samples than parameters'
            raise DataError(msg)
        span = _shooting_span(self.model, p0) if self.segments == 'auto' else self.segments
        if self.segments != 'auto':
            result = self._fit_segmented(recs, p0, span, progress)
        else:
            result = self._fit_auto_segments(recs, p0, span, progress)
        if self.input_check:
            result = self._check_input_sampling(recs, result, p0)
        result.n_simulations = self._simulations[0]  # the passes' and the intervals' too
        result.elapsed_s = _time.perf_counter() - t_start
        return result

    def _check_input_sampling(self, recs: list[Record], result: FitResult, start: np.ndarray) -> FitResult:
        """Withhold the intervals when the elevator is logged too coarsely for the vehicle.

        Between two logged rows the elevator is unknown; the hold (zero-order or linear) is
        a guess that matters when a row interval exceeds the fastest mode's time constant
        (of the fitted model or of the start, whichever is faster).  Measured on 30-s logs
        whose 20-Hz elevator was logged at 5 Hz (docs/coverage.md): the 95 % intervals
        held the truth 29 % of the time even when widened by the difference between a
        zero-order-hold and a linear-hold fit, so none are given; the values stay.
        """
        interval = max(float(np.median(np.diff(r.time))) for r in recs)
        # the start's bandwidth too: a fit to undersampled input can come out slow itself
        # (measured: 0.69 1/s fitted for a 9.6 1/s vehicle logged at 5 Hz)
        rates = [r for r in (_fastest_rate(self.model, result.values), _fastest_rate(self.model, start)) if r is not None]
        fastest = max(rates) if rates else None
        if fastest is None or interval * fastest <= 1.0:
            return result
        for name in self.free:
            k = self.model.index(name)
            result.intervals[k] = Interval(-math.inf, math.inf, 'none')
        result.determination = (f'no intervals: the elevator is logged every {interval:.3g} s, longer than the vehicle\'s '
                                f'fastest time constant ({1 / fastest:.3g} s)')
        result.warnings.append(f'the elevator is logged every {interval:.3g} s, longer than the fastest mode\'s time constant '
                               f'({1 / fastest:.3g} s): between rows it is unknown, and on such logs 95 % intervals held the '
                               f'truth 29 % of the time, so none are given; log the elevator at least every {0.5 / fastest:.2g} s')
        return result

    def _fit_auto_segments(self, recs: list[Record], p0: np.ndarray, span: float | None,
                           progress: ProgressCallback | None) -> FitResult:
        """A first, capped pass cut by the start's instability, then cut by the fitted vehicle's.

        The drift that multiple shooting guards against is the fitted vehicle's, not the
        start's: a stable guess of an unstable vehicle fitted to a 20-s record crawled
        for 200 iterations (measured); cut as the first pass's model says, the same log
        converged in 14-19.  With a start too stable to cut the record, the first pass only fits the first
        ``PROBE_SPAN`` seconds.
        """
        capped = copy.copy(self)
        capped.max_iterations = min(self.max_iterations, FIRST_PASS_ITERATIONS)
        probed = not _cut(recs, span) and max(r.duration for r in recs) > SHOOTING_FACTOR * PROBE_SPAN
        if probed:
            # the start is stable or nearly: the first seconds tell whether the vehicle is
            first = capped._fit_segmented([r.head(PROBE_SPAN) for r in recs], p0, None, None)
            first.converged = False  # a probe, not the answer
            first.strategy = f'a probe of the first {PROBE_SPAN:g} s'
        else:
            first = capped._fit_segmented(recs, p0, span, progress)
        refined = _shooting_span(self.model, first.values)
        if _cut(recs, refined) and (not _cut(recs, span) or refined < span / 1.2):
            span = refined
        elif first.converged or self.max_iterations <= FIRST_PASS_ITERATIONS:
            return first
        try:
            second = self._fit_segmented(recs, first.values if np.all(np.isfinite(first.values)) else p0, span, progress)
        except SimulationDiverged as err:
            if probed:
                # a probe is never the answer: the whole record, uncut, from the user's start
                second = self._fit_segmented(recs, p0, None, progress)
                second.warnings.append(f'a refit in segments of {span:.1f} s diverged ({err}); fitted uncut from the start')
                return second
            first.warnings.append(f'a refit in segments of {span:.1f} s diverged ({err}); kept the first pass')
            return first
        second.iterations += first.iterations
        second.stage_iterations = [*first.stage_iterations, *second.stage_iterations]
        second.cost_initial = first.cost_initial
        second.strategy = f'{second.strategy} (after a first pass: {first.strategy})'
        return second

    def _fit_segmented(self, recs: list[Record], p0: np.ndarray, span: float | None,
                       progress: ProgressCallback | None) -> FitResult:
        """Fit the records, cut into segments of ``span`` seconds where they are longer than that."""
        parts = [part for rec in recs for part in (split_record(rec, span) if _cut(recs, span) and
                                                   rec.duration > SHOOTING_FACTOR * span else [rec])]
        weights = noise_weights(parts) if self.weights == 'noise' else self.weights
        solution, stage_iterations, strategy = self._continuation(parts, p0, weights, progress)
        result = self._result(solution, stage_iterations, strategy)
        if len(parts) > len(recs):
            result.strategy += f'; {len(parts)} segments of about {span:.1f} s, each with its own initial state'
            result.segment_span = float(span)
        return result

    def _stage_spans(self, recs: Sequence[Record]) -> list[float | None]:
        """Spans (s) of the continuation stages; None is the whole record."""
        longest = max(r.duration for r in recs)
        if self.horizons is None or (self.horizons == 'auto' and self.step_rule == 'paper'):
            return [None]  # the paper's rule is reproduced as published: whole record
        if self.horizons == 'auto':
            spans, h = [], self.first_horizon
            while h * 1.5 < longest:
                spans.append(h)
                h *= 1.5
        else:
            spans = [h for h in self.horizons if h < longest]
        return [*spans, None]

    def _continuation(self, recs: list[Record], p0: np.ndarray, weights: tuple[float, float],
                      progress: ProgressCallback | None) -> tuple[_Solution, list[int], str]:
        """Fit over growing spans, then the whole record; fall back to the whole record from p0."""
        spans = self._stage_spans(recs)
        if spans == [None]:
            solution = self._solve(recs, p0, None, weights, True, progress)
            return solution, [solution.outcome.iterations], 'whole record from the start'
        staged, iterations, failure = self._stages(recs, p0, weights, spans, progress)
        if staged is not None and staged.outcome.converged and staged.outcome.evaluation.cost <= staged.cost_initial:
            return staged, iterations, f'continuation over {len(iterations)} spans'
        # the stages failed, stopped short, or ended worse than the start itself: fit the
        # whole record from the user's start and keep the better
        done = sum(iterations)
        counter = (lambda it, c, lam: progress(done + it, c, lam)) if progress else None
        try:
            direct = self._solve(recs, p0, None, weights, True, counter)
        except (SimulationDiverged, ModelError) as err:
            if staged is None:
                if failure and failure != str(err):
                    err.args = (f'{err}; continuation over the record length failed too: {failure}',)
                raise
            return staged, iterations, f'continuation over {len(iterations)} spans (the whole record from the start diverges)'
        iterations = [*iterations, direct.outcome.iterations]
        if staged is None or _better(direct, staged):
            why = failure or ('the stages ended above the start' if staged.outcome.converged else 'the stages did not converge')
            direct.cost_initial = direct.cost_initial if staged is None else staged.cost_initial
            return direct, iterations, f'whole record from the start ({why})'
        return staged, iterations, f'continuation over {len(iterations) - 1} spans (better than the whole record from the start)'

    def _stages(self, recs: list[Record], p0: np.ndarray, weights: tuple[float, float], spans: list[float | None],
                progress: ProgressCallback | None) -> tuple[_Solution | None, list[int], str]:
        """The continuation stages: (last solution or None, iterations per stage, why they failed or '')."""
        longest = max(r.duration for r in recs)
        done, last_span = 0, 0.0
        iterations: list[int] = []
        start, start_states, solution = p0, None, None
        n_unknown = len(self.free) + 4 * len(recs)
        while spans:
            span = spans[0]
            stage = recs if span is None else [r.head(span) for r in recs]
            if span is not None and sum(r.n_measurements for r in stage) <= n_unknown:
                spans.pop(0)
                continue  # too short a span to say anything: go to a longer one
            counter = (lambda it, c, lam, base=done: progress(base + it, c, lam)) if progress else None
            target = longest if span is None else span
            what = 'the initial parameter set' if solution is None else f"the {target:.2f}-s stage's start (the {last_span:.2f}-s stage's result)"
            try:
                solution_next = self._solve(stage, start, start_states, weights, span is None, counter, what)
            except (SimulationDiverged, ModelError) as err:
                # the last stage's result diverges on this longer span: go halfway first
                if solution is None or target - last_span < 0.2:
                    return None, iterations, str(err)
                spans.insert(0, (last_span + target) / 2)
                continue
            solution = solution_next
            spans.pop(0)
            last_span = longest if span is None else span
            iterations.append(solution.outcome.iterations)
            done += solution.outcome.iterations
            start, start_states = solution.problem.layout.unpack(solution.outcome.theta)
        # the whole-record cost at the user's starting point, not the first stage's
        try:
            solution.cost_initial = self._problem(recs, p0, None, weights).evaluate(solution.problem.layout.pack(p0), False).cost
        except SimulationDiverged:
            solution.cost_initial = math.inf  # the start diverges on the whole record; stages got round it
        return solution, iterations, ''

    def _problem(self, recs: Sequence[Record], p_start: np.ndarray, start_states: list[np.ndarray] | None,
                 weights: tuple[float, float]) -> OutputErrorProblem:
        starts, estimated = starting_states(recs, self._estimated_states(recs), self.model.vehicle.length)
        if start_states is not None:
            starts = [x.copy() for x in start_states]
        layout = ParameterLayout.build(self.model, self.free, p_start, starts, estimated)
        _check_size(recs, len(layout.names))
        return OutputErrorProblem(self.model, recs, layout, weights, self.max_step, self.hold, self.physical_only,
                                  self._prior, self._simulations)

    def _estimated_states(self, recs: Sequence[Record]) -> list[list[str]]:
        chosen = self.estimate_initial_state
        out = []
        for rec in recs:
            if rec.segment_index > 0:
                # a later segment of a log has no known start (a state given is a starting point)
                out.append(list(INITIAL_STATE_NAMES))
            elif chosen == 'auto':
                out.append(list(INITIAL_STATE_NAMES) if rec.initial_state is None else [])
            else:
                out.append(list(chosen))
        return out

    def _solve(self, recs: Sequence[Record], p_start: np.ndarray, start_states: list[np.ndarray] | None,
               weights: tuple[float, float], last: bool, progress: ProgressCallback | None,
               what: str = 'the initial parameter set') -> _Solution:
        """One stage: pose the problem, check the start (``what`` names it in errors), run the step rule."""
        problem = self._problem(recs, p_start, start_states, weights)
        layout = problem.layout
        lo, hi = self._box(layout)
        theta0 = layout.pack()
        if np.any(theta0 < lo) or np.any(theta0 > hi):
            j = int(np.flatnonzero((theta0 < lo) | (theta0 > hi))[0])
            msg = f'initial value of {layout.names[j]} = {theta0[j]:g} is outside its bounds ({lo[j]:g}, {hi[j]:g})'
            raise ModelError(msg)
        label = 'initial set' if what == 'the initial parameter set' else 'its values'
        shown = label + ': ' + ', '.join(f'{n}={v:.6g}' for n, v in zip(self.model.parameter_names, p_start))
        try:
            ev0 = problem.evaluate(theta0, True)
        except Unphysical as err:
            msg = f'{what} is not a physical vehicle ({err}); {shown}'
            raise ModelError(msg) from err
        except SimulationDiverged as err:
            msg = f'the simulation from {what} diverges ({err}); {shown}'
            raise SimulationDiverged(msg, err.time, err.state_name) from err
        if self.step_rule == 'paper':
            outcome = paper_rule(problem.evaluate, theta0, ev0, lo, hi, self.max_iterations, self.paper_gtol, progress)
        else:
            boundary = problem.physical_margin if problem.physical_only else None
            outcome = levenberg_marquardt(problem.evaluate, theta0, ev0, lo, hi, self._settings(last), problem.dof,
                                          problem.data_energy, progress, _blocks(problem), boundary)
        return _Solution(problem, outcome, ev0.cost)

    def _settings(self, last: bool) -> LMSettings:
        return LMSettings(max_iterations=self.max_iterations, ftol=self.ftol if last else max(self.ftol, self.stage_ftol),
                          xtol=self.xtol, gtol=self.gtol, chi2_tol=self.chi2_tol if last else None,
                          initial_damping=self.initial_damping, geodesic=self.geodesic)

    def _box(self, layout: ParameterLayout) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.full(layout.size, -np.inf), np.full(layout.size, np.inf)
        for j, name in enumerate(self.free):
            if name in self.bounds:
                lo[j], hi[j] = self.bounds[name]
        return lo, hi

    # ------------------------------------------------------------------ result
    def _result(self, solution: _Solution, stage_iterations: list[int], strategy: str) -> FitResult:
        problem, out = solution.problem, solution.outcome
        layout, model, ev = problem.layout, self.model, out.evaluation
        cov, std_free, corr = covariance(ev.residuals, ev.jacobian, problem.output_of_cell, _blocks(problem))
        p, x0s = layout.unpack(out.theta)
        std = np.zeros(model.n_parameters)
        std[layout.model_index] = std_free[: layout.n_model]
        converged, message, warnings = out.converged, out.message, []
        if converged and not np.all(np.isfinite(std_free)):
            loose = [n for n, sd in zip(layout.names, std_free) if not np.isfinite(sd)]
            constant = all(np.ptp(rec.elevator) == 0 for rec in problem.records)
            hint = ' (the elevator is constant: nothing excites the dynamics)' if constant else ''
            converged = False
            message = f'not identifiable from these data{hint}: {", ".join(loose)} undetermined'
        elif not converged:
            warnings.append(f'the fit did not converge (Gauss-Newton still promises {out.gap_chi2:.3g} chi-square units): '
                            'the intervals are centred on an unconverged point')
        intervals = self._intervals(problem, out, cov, std_free, p)
        measured = np.concatenate([rec.measurements for rec in problem.records])
        simulated = np.concatenate([tr.outputs for tr in ev.trajectories])
        fits = {name: fit_percent(measured[:, k], simulated[:, k]) for k, name in enumerate(model.output_names)}
        coefficients = list(self.free)
        prior_std = self._prior.std() if self._prior is not None else np.zeros(0)
        prior_of = {n: (float(m), float(sd)) for n, m, sd in zip(self._prior.names, self._prior.mean, prior_std)} if self._prior else {}
        prior_ratio = {n: float(std[model.index(n)] / sd) for n, (_, sd) in prior_of.items() if math.isfinite(sd)}
        determination = 'intervals not computed' if self.intervals == 'none' else determination_verdict(
            coefficients, [intervals[model.index(n)] for n in coefficients], [p[model.index(n)] for n in coefficients],
            self.level, prior_ratio)
        for n, (mean, sd) in prior_of.items():
            off = (p[model.index(n)] - mean) / sd
            if abs(off) > PRIOR_CONFLICT:
                warnings.append(f'{n} = {p[model.index(n)]:.4g} is {abs(off):.1f} prior standard deviations from its prior '
                                f'{mean:.4g} +- {sd:.3g}: the data contradict the prior')
        return FitResult(
            parameter_names=model.parameter_names, values=p, std=std, free=layout.names, correlation=corr,
            initial_states=x0s, initial_state_std=layout.state_std(std_free), cost=ev.cost, cost_initial=solution.cost_initial,
            cost_history=out.history, iterations=sum(stage_iterations), n_simulations=problem.simulation_counter[0],
            converged=converged, message=message, fit_percent=fits, elapsed_s=0.0, step_rule=self.step_rule,
            intervals=intervals, level=self.level, gap_chi2=out.gap_chi2,
            segments=[(float(r.time[0]), float(r.time[-1])) for r in problem.records], strategy=strategy,
            warnings=warnings, determination=determination, trajectories=ev.trajectories, residual_jacobian=ev.jacobian,
            residuals=ev.residuals, covariance=cov, row_kind=problem.output_of_cell, n_cells=problem.n_cells, stage_iterations=stage_iterations,
        )

    def _intervals(self, problem: OutputErrorProblem, out: StepOutcome, cov: np.ndarray, std_free: np.ndarray,
                   p: np.ndarray) -> list[Interval]:
        """One interval per model parameter (see :mod:`.uncertainty`)."""
        layout, z = problem.layout, self._z
        intervals = [Interval(float(v), float(v), 'fixed') for v in p]
        cost = out.evaluation.cost
        s2 = cost / max(problem.dof, 1)
        lo, hi = self._box(layout)
        profile_settings = LMSettings(max_iterations=PROFILE_ITERATIONS, chi2_tol=0.05, initial_damping=self.initial_damping)
        for j, k in enumerate(layout.model_index):
            linear = linearised_interval(float(out.theta[j]), float(std_free[j]), z)
            if self.intervals == 'none' or linear.method == 'none' or s2 == 0.0:
                intervals[k] = linear if self.intervals != 'none' else Interval(-math.inf, math.inf, 'none')
                continue
            if self.intervals == 'auto':
                ratio = check_linearity(problem.evaluate, out.theta, cost, cov, j, z, s2)
                if LINEARITY_BAND[0] <= ratio <= LINEARITY_BAND[1]:
                    intervals[k] = linear
                    continue
                if relative_half_width(linear, float(out.theta[j])) >= 1.0:
                    # wider than the value itself and not what the likelihood says: "not
                    # determined", and a profile along so long a valley costs hundreds of
                    # simulations (Table 1: 2.9 s)
                    intervals[k] = Interval(-math.inf, math.inf, 'none')
                    continue
            elif self.intervals == 'linearised':
                intervals[k] = linear
                continue
            intervals[k] = profile_interval(problem.evaluate, out.theta, cost, cov, j, z, s2, lo, hi, profile_settings,
                                            problem.dof)
        return intervals


def _better(a: _Solution, b: _Solution) -> bool:
    """a is better than b: converged beats not converged, then the lower cost."""
    if a.outcome.converged != b.outcome.converged:
        return a.outcome.converged
    return a.outcome.evaluation.cost < b.outcome.evaluation.cost


def _cut(recs: Sequence[Record], span: float | None) -> bool:
    """Whether records are cut into segments of ``span`` seconds."""
    return span is not None and max(r.duration for r in recs) > SHOOTING_FACTOR * span


#: From this many segments with their own starting states on, a fit's least-squares steps
#: eliminate each segment's states block by block (:class:`~.step_rules.ColumnBlocks`),
#: and its Gauss-Newton promise and covariance come from the segments' QR triangles.
#: One LM iteration with two dampings, 200 rows a segment, 11 shared columns
#: (benchmarks/bench_step_solvers.py, medians): 2 segments 0.53 ms against 0.29 for the
#: whole augmented system, 3: 0.62 / 0.52, 4: 0.77 / 0.98, 6: 1.14 / 1.72, 24: 2.9 / 48.
BLOCKS_FROM = 4


def _blocks(problem: OutputErrorProblem) -> ColumnBlocks | None:
    blocks = problem.column_blocks()
    return ColumnBlocks(tuple(blocks), problem.layout.size) if len(blocks) >= BLOCKS_FROM else None


def _poles(model: PitchPlaneModel, p: np.ndarray) -> np.ndarray | None:
    """Poles (1/s) of the model linearised about its trim at ``p``; None without a trim."""
    poles = _poles_cached(model, np.asarray(p, dtype=float).tobytes())
    return None if poles is None else poles.copy()


@functools.lru_cache(maxsize=32)
def _poles_cached(model: PitchPlaneModel, p_bytes: bytes) -> np.ndarray | None:
    # a fit asks for the poles at its start and its result more than once (the shooting
    # span, the input-sampling check): a trim is a nonlinear solve
    from .linear import linearise, trim

    p = np.frombuffer(p_bytes, dtype=float).copy()
    try:
        a, _, _ = linearise(model, p, trim(model, p))
    except (ModelError, SimulationDiverged):
        return None
    poles = np.linalg.eigvals(a)
    return poles if np.all(np.isfinite(poles)) else None


def _fastest_rate(model: PitchPlaneModel, p: np.ndarray) -> float | None:
    """|fastest pole| of the linearised model (1/s); None without a trim."""
    poles = _poles(model, p)
    return None if poles is None else float(np.max(np.abs(poles)))


def _shooting_span(model: PitchPlaneModel, p: np.ndarray) -> float | None:
    """Seconds in which the fastest unstable pole of the linearised model grows e^3-fold (None: stable)."""
    poles = _poles(model, p)
    growth = -math.inf if poles is None else float(np.max(poles.real))
    if not growth > 1e-3:
        return None
    return float(np.clip(SHOOTING_EFOLDS / growth, 2.0, 20.0))


# ---------------------------------------------------------------------- argument checks
def _check_choice(label: str, value: str, allowed: Sequence[str]) -> None:
    if value not in allowed:
        msg = f'{label} must be one of {", ".join(allowed)}, got {value!r}'
        raise ModelError(msg)


def _check_free(model: PitchPlaneModel, free: Sequence[str] | None, states: str | Sequence[str]) -> tuple[str, ...]:
    names = tuple(model.parameter_names if free is None else free)
    if not names and not states:
        msg = 'free: nothing to estimate (no free parameters and no initial states)'
        raise ModelError(msg)
    for name in names:
        model.index(name)
    if len(set(names)) != len(names):
        msg = f'free: parameters listed twice in {", ".join(names)}'
        raise ModelError(msg)
    return names


def _check_priors(model: PitchPlaneModel, priors: Mapping[str, tuple[float, float]] | None,
                  weights: tuple[float, float] | str) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for name, pair in dict(priors or {}).items():
        if name not in model.parameter_names:
            msg = f'priors: unknown coefficient {name!r}; choose from {", ".join(model.parameter_names)}'
            raise ModelError(msg)
        try:
            value, sd = (float(v) for v in pair)
        except (TypeError, ValueError):
            msg = f'priors: {name!r} needs (value, std), got {pair!r}'
            raise ModelError(msg) from None
        if not math.isfinite(value):
            msg = f'priors: {name!r} value must be finite, got {value!r}'
            raise ModelError(msg)
        if not (sd > 0 and math.isfinite(sd)):
            msg = f'priors: {name!r} std must be a positive finite number, got {sd!r}'
            raise ModelError(msg)
        out[name] = (value, sd)
    if out and isinstance(weights, str) and weights == 'paper':
        raise ModelError(PRIORS_NEED_NOISE_WEIGHTS)
    return out


def _check_bounds(bounds: Mapping[str, tuple[float, float]] | None, free: Sequence[str]) -> dict[str, tuple[float, float]]:
    out = {}
    for name, pair in dict(bounds or {}).items():
        if name not in free:
            msg = f'bounds: {name!r} is not a free parameter'
            raise ModelError(msg)
        lo, hi = (float(v) for v in pair)
        if not lo < hi:
            msg = f'bounds: {name!r} needs low < high, got ({lo}, {hi})'
            raise ModelError(msg)
        out[name] = (lo, hi)
    return out


def _check_states(states: str | Sequence[str]) -> str | tuple[str, ...]:
    if isinstance(states, str):
        if states != 'auto':
            msg = f"estimate_initial_state must be 'auto' or a list of {', '.join(INITIAL_STATE_NAMES)}, got {states!r}"
            raise ModelError(msg)
        return states
    bad = [s for s in states if s not in INITIAL_STATE_NAMES]
    if bad:
        msg = f'estimate_initial_state: unknown state(s) {", ".join(bad)}; choose from {", ".join(INITIAL_STATE_NAMES)}'
        raise ModelError(msg)
    return tuple(s for s in INITIAL_STATE_NAMES if s in states)


def _check_weights(model: PitchPlaneModel, weights: tuple[float, float] | str) -> tuple[float, float] | str:
    if isinstance(weights, str):
        if weights not in ('paper', 'noise'):
            msg = f"weights must be 'paper', 'noise' or two positive numbers, got {weights!r}"
            raise ModelError(msg)
        return paper_weights(model) if weights == 'paper' else 'noise'
    w = tuple(float(v) for v in weights)
    if len(w) != 2 or not all(v > 0 and math.isfinite(v) for v in w):
        msg = f'weights must be two positive finite numbers (pitch, depth), got {weights!r}'
        raise ModelError(msg)
    return w


def _check_horizons(horizons: str | Sequence[float] | None) -> str | tuple[float, ...] | None:
    if isinstance(horizons, str):
        if horizons != 'auto':
            msg = f"horizons must be 'auto', None or a list of seconds, got {horizons!r}"
            raise ModelError(msg)
        return horizons
    if horizons is None:
        return None
    out = tuple(float(h) for h in horizons)
    if not all(h > 0 for h in out) or list(out) != sorted(out):
        msg = f'horizons must be increasing positive seconds, got {horizons!r}'
        raise ModelError(msg)
    return out
