"""Weighted output-error identification (seed Eqs. 8-15) with two step rules.

The cost is the paper's Eq. (8), ``eps = sum_i phi_i^T A phi_i`` over all measured
cells, with ``phi`` the difference between simulated and measured [pitch (rad), depth (m)]
and ``A = diag(weights)``.  The paper's ``a22 = 25, a44 = 1`` on (theta, xi = depth/l) are
``weights = (25, 1/l^2)`` on (pitch, depth): the default.

Step rules
----------
``lm`` (default)
    Levenberg-Marquardt with Marquardt/More scaling ``D = sqrt(max diag J^T J)``, the
    Nielsen damping update and the step solved as the least-squares problem
    ``[J; sqrt(lambda) D] d = [-r; 0]`` (no normal equations: the information matrix of
    this problem has condition numbers near 1e8, whose square would lose every digit).
``paper``
    Eq. (15): ``(2 J^T A J + lambda I) d = -mu g`` with ``lambda = max|g|`` and
    ``mu = 0.5`` if lambda > 1 else ``1/(1 + lambda)``, stop when ``max|g| < 1e-3``.  The
    paper always took the step; here a step that raises the cost or diverges is
    retried with ten times the damping (the paper reports monotone descent, which this
    only enforces).

A trial whose simulation diverges (the true vehicle is open-loop unstable) is a
rejected step, never NaN in a result.  Non-convergence is reported in the result
(``converged``, ``message``), not raised.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from .errors import DataError, ModelError, SimulationDiverged
from .model import PitchPlaneModel
from .record import Record
from .simulation import HOLDS, InputSignal, Trajectory, simulate, with_sensitivities

__all__ = ['OutputErrorEstimator', 'FitResult', 'STEP_RULES', 'INITIAL_STATE_NAMES', 'fit_percent', 'paper_weights']

STEP_RULES = ('lm', 'paper')
INITIAL_STATE_NAMES = ('chi0', 'theta0', 'q0', 'xi0')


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
    free : tuple of str
        Estimated parameters (model parameters then initial states).
    correlation : ndarray (n_free, n_free)
    initial_states : list of ndarray (4,)
        [chi0, theta0, q0, xi0] used or estimated for each record.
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
    fit_percent : dict
        {'pitch': %, 'depth': %} over all records.
    trajectories : list of Trajectory
        Simulated records at the result.
    residual_jacobian : ndarray (n_cells, n_free)
        Weighted sensitivity matrix at the result (for identifiability analysis).
    residuals : ndarray (n_cells,)
        Weighted residuals at the result.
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
    trajectories: list[Trajectory] = field(repr=False, default_factory=list)
    residual_jacobian: np.ndarray | None = field(repr=False, default=None)
    residuals: np.ndarray | None = field(repr=False, default=None)
    n_cells: int = 0
    stage_iterations: list[int] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.converged

    def value(self, name: str) -> float:
        return float(self.values[self.parameter_names.index(name)])

    def as_dict(self) -> dict[str, dict[str, float]]:
        """{name: {'value': v, 'std': s}} for every model parameter."""
        return {n: {'value': float(v), 'std': float(s)} for n, v, s in zip(self.parameter_names, self.values, self.std)}


ProgressCallback = Callable[[int, float, float], None]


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
    estimate_initial_state : sequence of str
        Which of ``chi0, theta0, q0, xi0`` to estimate per record.  States a record does
        not give are taken from its first measurements (theta0, xi0) or zero (chi0, q0).
    weights : (w_pitch, w_depth) or 'paper'
        Diagonal of A in Eq. (8) for [pitch (rad), depth (m)].
    step_rule : {'lm', 'paper'}
    max_iterations : int
    ftol, xtol, gtol : float
        LM stopping tolerances: relative cost reduction, relative scaled step, scaled
        gradient.  The paper rule stops on ``max|g| < paper_gtol`` (1e-3 in the paper).
    hold : {'zoh', 'linear'}
        Elevator between rows.
    max_step : float
        Longest RK4 step (s).
    physical_only : bool
        Reject trial points whose mass matrix is not positive definite (no real
        vehicle has one); on by default.
    initial_damping : float
        Starting LM damping, relative to the scaled information matrix.
    geodesic : bool
        Add Transtrum's geodesic acceleration to LM steps (one more simulation per try).
    horizons : 'auto', None or increasing seconds
        Continuation over the record length: fit the first ``h`` seconds, then longer
        spans, warm-starting each from the last, before the whole record.  An open-loop
        unstable vehicle simulated with a poor guess drifts exponentially away from the
        data, making the full-record cost surface rugged; on short spans it is nearly
        quadratic.  ``'auto'``: ``first_horizon`` growing by 1.5x; ``None``: whole
        record only.  Intermediate stages stop at relative reduction ``stage_ftol``.
    first_horizon : float
        First span for ``'auto'`` (s); about the unstable pole's time constant.
    """

    def __init__(
        self,
        model: PitchPlaneModel | None = None,
        *,
        free: Sequence[str] | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        estimate_initial_state: Sequence[str] = (),
        weights: tuple[float, float] | str = 'paper',
        step_rule: str = 'lm',
        max_iterations: int = 200,
        ftol: float = 1e-6,
        xtol: float = 1e-10,
        gtol: float = 1e-12,
        paper_gtol: float = 1e-3,
        hold: str = 'zoh',
        max_step: float = 0.05,
        physical_only: bool = True,
        initial_damping: float = 1e-3,
        geodesic: bool = False,
        horizons: str | Sequence[float] | None = 'auto',
        first_horizon: float = 1.6,
        stage_ftol: float = 1e-2,
    ) -> None:
        self.model = model if model is not None else PitchPlaneModel()
        if not isinstance(self.model, PitchPlaneModel):
            msg = f'model must be a PitchPlaneModel, got {type(model).__name__}'
            raise ModelError(msg)
        names = self.model.parameter_names
        self.free = tuple(names if free is None else free)
        if not self.free and not estimate_initial_state:
            msg = 'free: nothing to estimate (no free parameters and no initial states)'
            raise ModelError(msg)
        for name in self.free:
            self.model.index(name)
        if len(set(self.free)) != len(self.free):
            msg = f'free: parameters listed twice in {", ".join(self.free)}'
            raise ModelError(msg)
        self.bounds = dict(bounds or {})
        for name, pair in self.bounds.items():
            if name not in self.free:
                msg = f'bounds: {name!r} is not a free parameter'
                raise ModelError(msg)
            lo, hi = (float(v) for v in pair)
            if not lo < hi:
                msg = f'bounds: {name!r} needs low < high, got ({lo}, {hi})'
                raise ModelError(msg)
        bad = [s for s in estimate_initial_state if s not in INITIAL_STATE_NAMES]
        if bad:
            msg = f'estimate_initial_state: unknown state(s) {", ".join(bad)}; choose from {", ".join(INITIAL_STATE_NAMES)}'
            raise ModelError(msg)
        self.estimate_initial_state = tuple(s for s in INITIAL_STATE_NAMES if s in estimate_initial_state)
        if isinstance(weights, str):
            if weights != 'paper':
                msg = f"weights must be 'paper' or two positive numbers, got {weights!r}"
                raise ModelError(msg)
            weights = paper_weights(self.model)
        w = tuple(float(v) for v in weights)
        if len(w) != 2 or not all(v > 0 and math.isfinite(v) for v in w):
            msg = f'weights must be two positive finite numbers (pitch, depth), got {weights!r}'
            raise ModelError(msg)
        self.weights = w
        if step_rule not in STEP_RULES:
            msg = f'step_rule must be one of {", ".join(STEP_RULES)}, got {step_rule!r}'
            raise ModelError(msg)
        self.step_rule = step_rule
        if not (isinstance(max_iterations, int) and max_iterations >= 1):
            msg = f'max_iterations must be a positive integer, got {max_iterations!r}'
            raise ModelError(msg)
        self.max_iterations = max_iterations
        for label, tol in (('ftol', ftol), ('xtol', xtol), ('gtol', gtol), ('paper_gtol', paper_gtol)):
            if not (tol >= 0 and math.isfinite(tol)):
                msg = f'{label} must be a non-negative number, got {tol!r}'
                raise ModelError(msg)
        self.ftol, self.xtol, self.gtol, self.paper_gtol = ftol, xtol, gtol, paper_gtol
        if hold not in HOLDS:
            msg = f'hold must be one of {", ".join(HOLDS)}, got {hold!r}'
            raise ModelError(msg)
        self.hold = hold
        if not (max_step > 0 and math.isfinite(max_step)):
            msg = f'max_step must be positive, got {max_step!r}'
            raise ModelError(msg)
        self.max_step = max_step
        self.physical_only = bool(physical_only)
        if not (initial_damping > 0 and math.isfinite(initial_damping)):
            msg = f'initial_damping must be positive, got {initial_damping!r}'
            raise ModelError(msg)
        self.initial_damping = initial_damping
        self.geodesic = bool(geodesic)
        if not (first_horizon > 0 and math.isfinite(first_horizon)):
            msg = f'first_horizon must be a positive number of seconds, got {first_horizon!r}'
            raise ModelError(msg)
        if isinstance(horizons, str):
            if horizons != 'auto':
                msg = f"horizons must be 'auto', None or a list of seconds, got {horizons!r}"
                raise ModelError(msg)
        elif horizons is not None:
            horizons = tuple(float(h) for h in horizons)
            if not all(h > 0 for h in horizons) or list(horizons) != sorted(horizons):
                msg = f'horizons must be increasing positive seconds, got {horizons!r}'
                raise ModelError(msg)
        self.horizons = horizons
        self.first_horizon = float(first_horizon)
        self.stage_ftol = float(stage_ftol)

    # ------------------------------------------------------------------ problem set-up
    def _initial_states(self, records: Sequence[Record]) -> tuple[list[np.ndarray], list[list[str]]]:
        """Starting [chi0, theta0, q0, xi0] per record and which of them are estimated."""
        length = self.model.vehicle.length
        starts, estimated = [], []
        for rec in records:
            est = list(self.estimate_initial_state)
            if rec.initial_state is not None:
                starts.append(rec.initial_state.copy())
            else:
                x0 = np.zeros(4)
                for col, arr, scale, name in ((1, rec.pitch, 1.0, 'theta0'), (3, rec.depth, 1.0 / length, 'xi0')):
                    if np.isfinite(arr[0]):
                        x0[col] = arr[0] * scale
                    else:
                        ok = np.flatnonzero(np.isfinite(arr))
                        x0[col] = arr[ok[0]] * scale if ok.size else 0.0
                        if name not in est:
                            est.append(name)
                starts.append(x0)
            estimated.append([s for s in INITIAL_STATE_NAMES if s in est])
        return starts, estimated

    def _stage_spans(self, recs: Sequence[Record]) -> list[float | None]:
        """Spans (s) of the continuation stages; None is the whole record."""
        longest = max(float(r.time[-1] - r.time[0]) for r in recs)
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
            The simulation at the initial values already diverges.
        """
        t_start = _time.perf_counter()
        recs = [records] if isinstance(records, Record) else list(records)
        if not recs or not all(isinstance(r, Record) for r in recs):
            msg = 'records: expected one or more Record objects'
            raise DataError(msg)
        spans = self._stage_spans(recs)
        done = simulations = 0
        stage_iterations: list[int] = []
        start, start_states = initial, None
        result = None
        longest = max(float(r.time[-1] - r.time[0]) for r in recs)
        last_span = 0.0
        while spans:
            span = spans[0]
            stage = recs if span is None else [_head(r, span) for r in recs]
            n_unknown = len(self.free) + len(self.estimate_initial_state) * len(recs)
            if span is not None and sum(r.n_measurements for r in stage) <= n_unknown:
                spans.pop(0)
                continue  # too short a span to say anything: go to a longer one
            counter = (lambda it, c, lam, base=done: progress(base + it, c, lam)) if progress else None
            ftol = self.ftol if span is None else max(self.ftol, self.stage_ftol)
            try:
                result = self._fit_stage(stage, start, counter, ftol, start_states)
            except SimulationDiverged:
                # the last stage's result diverges on this longer span: go halfway first
                target = longest if span is None else span
                if result is None or target - last_span < 0.2:
                    raise
                spans.insert(0, (last_span + target) / 2)
                continue
            spans.pop(0)
            last_span = longest if span is None else span
            stage_iterations.append(result.iterations)
            done += result.iterations
            simulations += result.n_simulations
            start, start_states = result.values, result.initial_states
        if len(stage_iterations) > 1:
            # report the whole-record cost at the user's starting point, not the first stage's
            try:
                result.cost_initial = self._fit_stage(recs, initial, None, self.ftol, None, cost_only=True)
            except SimulationDiverged:
                result.cost_initial = math.inf  # the start diverges on the whole record; stages got round it
            if result.cost_initial < result.cost:
                # the short spans led into a worse valley than the start itself (noisy data, a
                # good start): fit the whole record from the start as well and keep the better
                direct = self._fit_stage(recs, initial, progress, self.ftol, None)
                stage_iterations.append(direct.iterations)
                done += direct.iterations
                simulations += direct.n_simulations
                if direct.cost < result.cost:
                    direct.cost_initial = result.cost_initial
                    result = direct
        result.iterations = done
        result.n_simulations = simulations
        result.stage_iterations = stage_iterations
        result.elapsed_s = _time.perf_counter() - t_start
        return result

    def _fit_stage(
        self,
        records: Sequence[Record],
        initial: Mapping[str, float] | np.ndarray | None,
        progress: ProgressCallback | None,
        ftol: float,
        start_states: list[np.ndarray] | None,
        cost_only: bool = False,
    ):
        """One continuation stage (or, with ``cost_only``, just the cost at ``initial``)."""
        t_start = _time.perf_counter()
        recs = list(records)
        model = self.model
        if initial is None:
            p0 = model.parameter_vector()
        elif isinstance(initial, Mapping):
            p0 = model.parameter_vector(initial)
        else:
            p0 = np.array(initial, dtype=float)
            if p0.shape != (model.n_parameters,):
                msg = f'initial has {p0.size} values, model has {model.n_parameters} parameters'
                raise ModelError(msg)
        if not np.all(np.isfinite(p0)):
            msg = 'initial parameter values must be finite'
            raise ModelError(msg)
        free_idx = np.array([model.index(n) for n in self.free], dtype=int)
        starts, est_states = self._initial_states(recs)
        if start_states is not None:
            starts = [x.copy() for x in start_states]
        free_names = list(self.free)
        for k, names in enumerate(est_states):
            suffix = '' if len(recs) == 1 else f'[{k}]'
            free_names += [n + suffix for n in names]
        n_free = len(free_names)
        n_cells = sum(r.n_measurements for r in recs)
        if n_cells <= n_free:
            msg = f'{n_cells} measured values for {n_free} free parameters: need more samples than parameters'
            raise DataError(msg)
        lo = np.full(n_free, -np.inf)
        hi = np.full(n_free, np.inf)
        for j, name in enumerate(self.free):
            if name in self.bounds:
                lo[j], hi[j] = self.bounds[name]
        theta0 = np.concatenate([p0[free_idx], *[s[[INITIAL_STATE_NAMES.index(n) for n in e]] for s, e in zip(starts, est_states)]])
        if np.any(theta0 < lo) or np.any(theta0 > hi):
            j = int(np.flatnonzero((theta0 < lo) | (theta0 > hi))[0])
            msg = f'initial value of {free_names[j]} = {theta0[j]:g} is outside its bounds ({lo[j]:g}, {hi[j]:g})'
            raise ModelError(msg)
        sqrt_w = np.sqrt(np.array(self.weights))
        masks = [np.isfinite(r.measurements) for r in recs]

        def unpack(theta: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
            p = p0.copy()
            p[free_idx] = theta[: free_idx.size]
            x0s, pos = [], free_idx.size
            for s, e in zip(starts, est_states):
                x = s.copy()
                for n in e:
                    x[INITIAL_STATE_NAMES.index(n)] = theta[pos]
                    pos += 1
                x0s.append(x)
            return p, x0s

        n_sims = 0

        # commands before a record's first row (a segment of a longer log), for a delay
        histories = [None if 'command_history' not in r.extra else InputSignal(*r.extra['command_history'], hold=self.hold)
                     for r in recs]
        # ... and up to its first row, for a servo's starting angle
        starts_after = [None if h is None else (h.times[h.times <= r.time[0]], h.values[h.times <= r.time[0]])
                        for h, r in zip(histories, recs)]

        # The last trial's trajectories with their stage states: when the step rule accepts
        # the trial, its Jacobian is computed from them without integrating the states again.
        last_trial: dict[str, object] = {'theta': None}

        def evaluate(theta: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None, list[Trajectory]]:
            nonlocal n_sims
            p, x0s = unpack(theta)
            if self.physical_only:
                why = model.physical_violation(p)
                if why is not None:
                    # an unphysical trial is rejected like a divergent one
                    raise _Unphysical(why)
            # full starting states (a servo settled by the command history) and their d / d p
            full_starts = [model.initial_state_with_sensitivity(x0, float(rec.elevator[0]), after, p)
                           for rec, x0, after in zip(recs, x0s, starts_after)]
            if jacobian and last_trial['theta'] is not None and np.array_equal(last_trial['theta'], theta):
                trajs = last_trial['trajectories']
            else:
                trajs = []
                for rec, (full_x0, _), history in zip(recs, full_starts, histories):
                    n_sims += 1
                    trajs.append(simulate(model, p, rec.time, rec.elevator, full_x0, max_step=self.max_step, hold=self.hold,
                                          command_history=history, keep_stages=True))
            if jacobian:
                trajs = with_sensitivities(model, trajs, initial_state_columns=[bool(e) for e in est_states],
                                           initial_sensitivities=[d if d.any() else None for _, d in full_starts])
            res_parts, jac_parts = [], []
            pos = free_idx.size
            for rec, tr, mask, e in zip(recs, trajs, masks, est_states):
                diff = (tr.outputs - rec.measurements) * sqrt_w
                res_parts.append(diff[mask])
                if jacobian:
                    sens = tr.output_sensitivities * sqrt_w[None, :, None]
                    block = np.zeros((int(mask.sum()), n_free))
                    block[:, : free_idx.size] = sens[:, :, free_idx][mask]
                    if e:
                        cols = [model.n_parameters + INITIAL_STATE_NAMES.index(n) for n in e]
                        block[:, pos : pos + len(e)] = sens[:, :, cols][mask]
                        pos += len(e)
                    jac_parts.append(block)
            r = np.concatenate(res_parts)
            if not jacobian:
                last_trial['theta'], last_trial['trajectories'] = theta.copy(), trajs
            return r, (np.concatenate(jac_parts) if jacobian else None), trajs

        # weighted sum of squared measurements: residuals below 1e-12 of it are round-off
        evaluate.data_energy = float(sum(np.sum((np.nan_to_num(r.measurements) * sqrt_w) ** 2) for r in recs))
        p_start, _ = unpack(theta0)
        shown = ', '.join(f'{n}={v:.6g}' for n, v in zip(model.parameter_names, p_start))
        try:
            r, jac, trajs = evaluate(theta0, True)
        except _Unphysical as err:
            msg = f'the initial parameter set is not a physical vehicle ({err}); initial set: {shown}'
            raise ModelError(msg) from err
        except SimulationDiverged as err:
            msg = f'the simulation from the initial parameter set diverges ({err}); initial set: {shown}'
            raise SimulationDiverged(msg, err.time, err.state_name) from err
        cost0 = float(r @ r)
        if cost_only:
            return cost0
        if self.step_rule == 'lm':
            outcome = self._levenberg_marquardt(theta0, r, jac, trajs, evaluate, lo, hi, progress, ftol)
        else:
            outcome = self._paper_rule(theta0, r, jac, trajs, evaluate, lo, hi, progress)
        theta, r, jac, trajs, history, iterations, converged, message = outcome
        p, x0s = unpack(theta)
        std_free, corr = _covariance(r, jac, masks, n_free)
        std = np.zeros(model.n_parameters)
        std[free_idx] = std_free[: free_idx.size]
        x0_std, pos = [], free_idx.size
        for e in est_states:
            s = np.zeros(4)
            for n in e:
                s[INITIAL_STATE_NAMES.index(n)] = std_free[pos]
                pos += 1
            x0_std.append(s)
        if converged and not np.all(np.isfinite(std_free)):
            loose = [n for n, sd in zip(free_names, std_free) if not np.isfinite(sd)]
            hint = ' (the elevator is constant: nothing excites the dynamics)' if all(np.ptp(rec.elevator) == 0 for rec in recs) else ''
            converged = False
            message = f'not identifiable from these data{hint}: {", ".join(loose)} undetermined'
        measured = np.concatenate([rec.measurements for rec in recs])
        simulated = np.concatenate([tr.outputs for tr in trajs])
        fits = {name: fit_percent(measured[:, k], simulated[:, k]) for k, name in enumerate(model.output_names)}
        return FitResult(
            parameter_names=model.parameter_names, values=p, std=std, free=tuple(free_names), correlation=corr,
            initial_states=x0s, initial_state_std=x0_std, cost=float(r @ r), cost_initial=cost0,
            cost_history=history, iterations=iterations, n_simulations=n_sims, converged=converged,
            message=message, fit_percent=fits, elapsed_s=_time.perf_counter() - t_start, step_rule=self.step_rule,
            trajectories=trajs, residual_jacobian=jac, residuals=r, n_cells=n_cells,
        )

    # ------------------------------------------------------------------ step rules
    def _levenberg_marquardt(self, theta, r, jac, trajs, evaluate, lo, hi, progress, ftol):
        cost = float(r @ r)
        history = [cost]
        scale = np.sqrt(np.maximum(np.sum(jac**2, axis=0), 1e-300))
        lam, nu = self.initial_damping, 2.0
        n = theta.size
        for iteration in range(1, self.max_iterations + 1):
            if cost == 0.0:
                return theta, r, jac, trajs, history, iteration - 1, True, 'exact fit (cost is zero)'
            grad = jac.T @ r
            if np.max(np.abs(grad) / scale) <= self.gtol * math.sqrt(cost):
                return theta, r, jac, trajs, history, iteration - 1, True, 'scaled gradient below gtol'
            while True:
                aug = np.vstack([jac, np.diag(math.sqrt(lam) * scale)])
                rhs = np.concatenate([-r, np.zeros(n)])
                step = np.linalg.lstsq(aug, rhs, rcond=None)[0]
                if self.geodesic:
                    # Transtrum's geodesic acceleration: second-order correction along the
                    # valley, from one extra simulation at a short probe along the step
                    probe = 0.1
                    try:
                        r_probe, _, _ = evaluate(theta + probe * step, False)
                        r_vv = (2 / probe) * ((r_probe - r) / probe - jac @ step)
                        accel = np.linalg.lstsq(aug, np.concatenate([-r_vv, np.zeros(n)]), rcond=None)[0]
                        if 2 * np.linalg.norm(scale * accel) <= 0.75 * np.linalg.norm(scale * step):
                            step = step + 0.5 * accel
                    except (SimulationDiverged, ModelError):
                        pass
                trial = np.clip(theta + step, lo, hi)
                step = trial - theta
                predicted = cost - float(np.sum((r + jac @ step) ** 2))
                small_step = np.linalg.norm(scale * step) <= self.xtol * (np.linalg.norm(scale * theta) + self.xtol)
                try:
                    r_new, _, _ = evaluate(trial, False)
                    cost_new = float(r_new @ r_new)
                except (SimulationDiverged, ModelError):  # divergent or singular trial: rejected
                    cost_new = math.inf
                rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
                if rho > 0 and math.isfinite(cost_new):
                    break
                if small_step:
                    # Nothing lowers the cost.  If even the undamped Gauss-Newton step
                    # promises nothing measurable, this is the optimum at working precision;
                    # otherwise it is a stall (e.g. against the physical boundary).
                    gn = np.linalg.lstsq(jac, -r, rcond=None)[0]
                    promised = cost - float(np.sum((r + jac @ gn) ** 2))
                    if promised <= 1e-10 * cost or cost <= 1e-24 * evaluate.data_energy:
                        return theta, r, jac, trajs, history, iteration - 1, True, 'optimum reached at working precision'
                    return theta, r, jac, trajs, history, iteration - 1, False, 'stalled: no step of any size lowers the cost'
                lam *= nu
                nu *= 2
                if lam > 1e16:
                    return theta, r, jac, trajs, history, iteration - 1, False, 'no step lowers the cost (damping exhausted)'
            # Nielsen's update, but leaving damping fast when the quadratic model is good:
            # near the optimum of this ill-conditioned problem a slow decrease costs tens of
            # iterations crawling along the valley.
            lam *= 0.1 if rho > 0.75 else max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            theta = trial
            r, jac, trajs = evaluate(theta, True)
            scale = np.maximum(scale, np.sqrt(np.sum(jac**2, axis=0)))
            reduction = cost - cost_new
            cost = float(r @ r)
            history.append(cost)
            if progress is not None:
                progress(iteration, cost, lam)
            if reduction <= ftol * cost and predicted <= ftol * cost:
                return theta, r, jac, trajs, history, iteration, True, 'relative cost reduction below ftol'
            if small_step:
                return theta, r, jac, trajs, history, iteration, True, 'step below xtol'
        return theta, r, jac, trajs, history, self.max_iterations, False, f'maximum of {self.max_iterations} iterations reached'

    def _paper_rule(self, theta, r, jac, trajs, evaluate, lo, hi, progress):
        cost = float(r @ r)
        history = [cost]
        n = theta.size
        for iteration in range(1, self.max_iterations + 1):
            grad = 2 * jac.T @ r
            lam = float(np.max(np.abs(grad)))
            if lam < self.paper_gtol:
                return theta, r, jac, trajs, history, iteration - 1, True, f'max |d eps/d eta| below {self.paper_gtol:g} (paper criterion)'
            mu = 0.5 if lam > 1 else 1 / (1 + lam)
            hess = 2 * jac.T @ jac
            damping = lam
            for _attempt in range(30):
                try:
                    step = np.linalg.solve(hess + damping * np.eye(n), -mu * grad)
                except np.linalg.LinAlgError:
                    damping *= 10
                    continue
                trial = np.clip(theta + step, lo, hi)
                try:
                    r_new, jac_new, trajs_new = evaluate(trial, True)
                    cost_new = float(r_new @ r_new)
                except (SimulationDiverged, ModelError):
                    cost_new = math.inf
                if cost_new <= cost:
                    break
                damping *= 10
            else:
                return theta, r, jac, trajs, history, iteration - 1, False, 'no step lowers the cost'
            theta, r, jac, trajs, cost = trial, r_new, jac_new, trajs_new, cost_new
            history.append(cost)
            if progress is not None:
                progress(iteration, cost, damping)
        return theta, r, jac, trajs, history, self.max_iterations, False, f'maximum of {self.max_iterations} iterations reached'


class _Unphysical(SimulationDiverged):
    """A trial point whose mass matrix no real vehicle has (rejected like a divergence)."""

    def __init__(self, why: str) -> None:
        super().__init__(why, 0.0, 'parameters')


def _head(record: Record, span: float) -> Record:
    """The first ``span`` seconds of ``record``."""
    keep = record.time <= record.time[0] + span + 1e-9
    return Record(record.time[keep], record.elevator[keep], record.pitch[keep], record.depth[keep],
                  record.initial_state, record.name, extra=record.extra)


def _covariance(r: np.ndarray, jac: np.ndarray, masks: list[np.ndarray], n_free: int) -> tuple[np.ndarray, np.ndarray]:
    """Standard errors and correlations from the Gauss-Newton information matrix.

    Each output's residual variance is estimated separately (the weights need not be the
    inverse noise variances), giving the sandwich
    ``(J^T J)^-1 J^T diag(s_o^2) J (J^T J)^-1``, which is ``s^2 (J^T J)^-1`` when they are.
    Directions whose singular value is below 1e-12 of the largest get infinite errors.
    """
    output_of_cell = np.concatenate([np.nonzero(m)[1] for m in masks])
    n_cells = r.size
    dof = max(n_cells - n_free, 1)
    var = np.zeros(n_cells)
    for o in (0, 1):
        sel = output_of_cell == o
        if sel.any():
            var[sel] = float(r[sel] @ r[sel]) / (dof * sel.sum() / n_cells)
    # rank is judged on unit-norm columns: raw columns differ by many orders of magnitude
    norms = np.linalg.norm(jac, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    u, s, vt = np.linalg.svd(jac / norms, full_matrices=False)
    keep = s > 1e-12 * s[0] if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
    # J^+ = D^-1 V S^-1 U^T restricted to determined directions
    pinv = ((vt[keep].T / s[keep]) @ u[:, keep].T) / norms[:, None]
    cov = (pinv * var) @ pinv.T
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not keep.all():
        # parameters touching an undetermined direction have no finite error bar
        loose = np.any(np.abs(vt[~keep]) > 1e-8, axis=0)
        std = np.where(loose, np.inf, std)
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(std, std)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return std, np.clip(corr, -1.0, 1.0)
