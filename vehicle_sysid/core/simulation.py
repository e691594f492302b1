"""Fixed-step RK4 simulation of a model, with forward sensitivities (seed Eqs. 5, 11-12).

The integration grid is aligned with the log rows: each interval between two rows is cut
into equal steps no longer than ``max_step`` (the paper: 0.05 s), so samples fall on grid
points and the held elevator changes only at grid points.

Sensitivities ``S = dx/d(eta, x0)`` obey ``dS/dt = (df/dx) S + df/d(eta)`` with
``S(0) = [0 | I]`` and are integrated with the same RK4 stages as the state, using the
Jacobians at each stage's state; this is the discrete sensitivity of the RK4 scheme to
O(h^4) and matches finite differences of the simulator closely.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import kernel
from .errors import DataError, SimulationDiverged, SysidError
from .model import PitchPlaneModel

__all__ = ['InputSignal', 'Trajectory', 'simulate', 'simulate_with_sensitivities', 'with_sensitivities', 'DEFAULT_STATE_LIMITS', 'HOLDS']

HOLDS = ('zoh', 'linear')

#: A trajectory leaving these bounds is declared divergent.  theta beyond 80 degrees or a
#: heave speed above the forward speed breaks the model's small-angle-of-attack premise.
DEFAULT_STATE_LIMITS = {'chi': 1.0, 'theta': math.radians(80.0), 'q': 3.0}


class InputSignal:
    """Elevator command between log rows: zero-order hold (``zoh``) or ``linear``.

    Parameters
    ----------
    times : ndarray (N,)
        Strictly increasing row times (s).
    values : ndarray (N,)
        Elevator command (rad) at those times.
    hold : {'zoh', 'linear'}
    """

    def __init__(self, times: np.ndarray, values: np.ndarray, hold: str = 'zoh') -> None:
        if hold not in HOLDS:
            msg = f'hold must be one of {", ".join(HOLDS)}, got {hold!r}'
            raise DataError(msg)
        self.times = np.asarray(times, dtype=float)
        self.values = np.asarray(values, dtype=float)
        self.hold = hold

    def value(self, t: float) -> float:
        """Command at ``t`` with this signal's hold; constant beyond the ends."""
        ts, vs = self.times, self.values
        if t <= ts[0]:
            return float(vs[0])
        if t >= ts[-1]:
            return float(vs[-1])
        i = int(np.searchsorted(ts, t, side='right')) - 1
        if self.hold == 'zoh':
            return float(vs[i])
        w = (t - ts[i]) / (ts[i + 1] - ts[i])
        return float(vs[i] + w * (vs[i + 1] - vs[i]))


@dataclass
class Trajectory:
    """Result of a simulation at the log rows.

    Attributes
    ----------
    times : ndarray (N,)
    states : ndarray (N, n_states)
    outputs : ndarray (N, 2)
        Pitch (rad), depth (m).
    output_sensitivities : ndarray (N, 2, n_columns) or None
        d outputs / d columns; columns are the model parameters followed, when requested,
        by the four base initial states [chi0, theta0, q0, xi0].
    """

    times: np.ndarray
    states: np.ndarray
    outputs: np.ndarray
    output_sensitivities: np.ndarray | None = None
    # the stage states of a ``keep_stages`` simulation, for :func:`with_sensitivities`
    _path: object = field(default=None, repr=False, compare=False)

    def __getstate__(self) -> dict:
        # the stage states hold the model evaluated at p (closures): not sent between processes
        return {**self.__dict__, '_path': None}


#: Most RK4 steps one simulation may take (10^7: 139 hours at 0.05 s, about 1 GB of
#: states and sensitivities); beyond, a gap between rows is refused rather than bridged.
MAX_STEPS = 10_000_000
#: A row spacing this many times the median one is named as "a gap" in that refusal.
GAP_FACTOR = 10


def _grid_steps(times: np.ndarray, max_step: float) -> np.ndarray:
    spans = np.diff(times)
    steps = np.maximum(1, np.ceil(spans / max_step - 1e-9))
    if float(steps.sum()) > MAX_STEPS:
        k = int(np.argmax(spans))
        gap = f'; the longest gap between rows is {spans[k]:.6g} s (rows {k + 1}-{k + 2} of {times.size})' \
            if spans[k] > GAP_FACTOR * float(np.median(spans)) else ''
        msg = (f'{times[-1] - times[0]:.6g} s of record would take {steps.sum():.3g} RK4 steps of {max_step:g} s, more than '
               f'{MAX_STEPS:.0e}{gap}: cut the log there (or into shorter parts) and fit the parts together')
        raise DataError(msg)
    return steps.astype(int)


def _check_inputs(model: PitchPlaneModel, times: np.ndarray, elevator: np.ndarray, x0: np.ndarray, max_step: float) -> None:
    if times.ndim != 1 or times.size < 2:
        msg = f'need at least 2 sample times, got {times.size}'
        raise DataError(msg)
    if elevator.shape != times.shape:
        msg = f'elevator has shape {elevator.shape}, times have {times.shape}'
        raise DataError(msg)
    if not np.isfinite(elevator).all():
        msg = 'times and elevator must be finite'
        raise DataError(msg)
    if x0.shape != (model.n_states,):
        msg = f'initial state has shape {x0.shape}, model has {model.n_states} states'
        raise DataError(msg)
    if not (max_step > 0 and math.isfinite(max_step)):
        msg = f'max_step must be a positive number of seconds, got {max_step!r}'
        raise DataError(msg)


def _check_limits(x: np.ndarray, t: float, limits: dict[str, float], names: Sequence[str]) -> None:
    # chi, theta, q are x[0..2]; the other states are only checked to be finite.
    xs = x.tolist()  # Python floats: a few element tests cost less than NumPy calls
    if abs(xs[0]) <= limits['chi'] and abs(xs[1]) <= limits['theta'] and abs(xs[2]) <= limits['q'] and math.isfinite(sum(xs)):
        return  # the usual case, in one test; the checks below name the culprit (and pass a sum that only overflowed)
    for i, key in enumerate(('chi', 'theta', 'q')):
        if not abs(x[i]) <= limits[key]:  # also catches NaN
            msg = f'simulation diverged at t = {t:.3f} s: {names[i]} = {x[i]:.4g} beyond {limits[key]:.4g}'
            raise SimulationDiverged(msg, t, names[i])
    if not np.all(np.isfinite(x)):
        bad = names[int(np.flatnonzero(~np.isfinite(x))[0])]
        msg = f'simulation diverged at t = {t:.3f} s: {bad} is not finite'
        raise SimulationDiverged(msg, t, bad)


def simulate(
    model: PitchPlaneModel,
    p: np.ndarray,
    times: np.ndarray,
    elevator: np.ndarray,
    x0: np.ndarray,
    *,
    max_step: float = 0.05,
    hold: str = 'zoh',
    limits: dict[str, float] | None = None,
    command_history: InputSignal | None = None,
    keep_stages: bool = False,
    speed_ratio: np.ndarray | None = None,
) -> Trajectory:
    """Simulate ``model`` at parameters ``p`` over the log rows ``times``.

    Parameters
    ----------
    p : ndarray (n_parameters,)
    times, elevator : ndarray (N,)
        Row times (s) and elevator command (rad).
    x0 : ndarray (n_states,)
        State at ``times[0]`` (see :meth:`PitchPlaneModel.initial_state`).
    command_history : InputSignal, optional
        What effects that look back in time (a transport delay) read; default the
        command of these rows.  A closed loop stepping one row at a time passes its
        whole history here.
    keep_stages : bool
        Keep the RK4 stage states, so that :func:`with_sensitivities` can add the
        sensitivities later without integrating again.
    speed_ratio : ndarray (N,), optional
        A measured forward speed over the vehicle's, U(t) / U, on every row (linear
        between rows): Gamma varies in time (coefficient form only).

    Raises
    ------
    SimulationDiverged
        When the state leaves ``limits`` (default :data:`DEFAULT_STATE_LIMITS`).
    """
    return _integrate(model, p, times, elevator, x0, max_step, hold, limits, sensitivities=False, initial_state_columns=False,
                      command_history=command_history, keep_stages=keep_stages, speed_ratio=speed_ratio)


def simulate_with_sensitivities(
    model: PitchPlaneModel,
    p: np.ndarray,
    times: np.ndarray,
    elevator: np.ndarray,
    x0: np.ndarray,
    *,
    max_step: float = 0.05,
    hold: str = 'zoh',
    limits: dict[str, float] | None = None,
    initial_state_columns: bool = False,
    command_history: InputSignal | None = None,
    initial_sensitivity: np.ndarray | None = None,
    speed_ratio: np.ndarray | None = None,
) -> Trajectory:
    """As :func:`simulate`, also integrating the forward sensitivity equations (Eq. 11).

    ``initial_state_columns`` appends the sensitivities to [chi0, theta0, q0, xi0].
    ``initial_sensitivity`` (n_states, n_parameters) is d x0 / d p when the start depends
    on the parameters (a servo settled by the command history); default zero.
    """
    return _integrate(model, p, times, elevator, x0, max_step, hold, limits, sensitivities=True,
                      initial_state_columns=initial_state_columns, command_history=command_history,
                      initial_sensitivity=initial_sensitivity, speed_ratio=speed_ratio)


@dataclass(frozen=True)
class _Grid:
    """The RK4 grid on one set of row times, shared by every simulation on them (cached
    by :func:`_grid`; its arrays are not to be written to).

    ``steps`` (n_rows - 1,): RK4 steps per log interval; per step (n_steps,): ``rows`` the
    interval it lies in, ``h_step`` its size (s), ``t_step`` its start (s); ``row_end``
    (n_rows - 1,): the steps taken when each row after the first is reached;
    ``stage_t`` (n_steps, 4): the four stage times; ``fraction`` (n_steps, 3): where the
    step's start, middle and end lie within its interval (0-1).
    """

    steps: np.ndarray
    rows: np.ndarray
    h_step: np.ndarray
    t_step: np.ndarray
    row_end: np.ndarray
    stage_t: np.ndarray
    fraction: np.ndarray

    def held(self, values: np.ndarray, linear: bool) -> np.ndarray:
        """``values`` (n_rows,) held at the 3 distinct stage times (start, middle, end) of every step; (n_steps, 3)."""
        at_start = values[self.rows]
        if not linear:
            return np.repeat(at_start[:, None], 3, axis=1)
        return at_start[:, None] + (values[self.rows + 1] - at_start)[:, None] * self.fraction


def _grid(times: np.ndarray, max_step: float) -> _Grid:
    """The grid of ``times`` (checked finite and strictly increasing when first seen)."""
    return _cached_grid(times.tobytes(), float(max_step))


@functools.lru_cache(maxsize=256)  # a 2-minute log's fit has 24 segments, its diagnosis more
def _cached_grid(times_bytes: bytes, max_step: float) -> _Grid:
    times = np.frombuffer(times_bytes, dtype=float)
    if not np.all(np.isfinite(times)):
        msg = 'times and elevator must be finite'
        raise DataError(msg)
    if np.any(np.diff(times) <= 0):
        msg = 'times must be strictly increasing'
        raise DataError(msg)
    steps = _grid_steps(times, max_step)
    rows = np.repeat(np.arange(steps.size), steps)
    row_end = np.cumsum(steps)
    k = (np.arange(rows.size) - (row_end - steps)[rows]).astype(float)  # 0, 1, ... within each interval
    n_sub = steps[rows].astype(float)
    h_step = np.repeat(np.diff(times) / steps, steps)
    t_step = times[rows] + h_step * k
    stage_t = np.stack([t_step, t_step + h_step / 2, t_step + h_step / 2, t_step + h_step], axis=1)
    fraction = np.stack([k / n_sub, (k + 0.5) / n_sub, (k + 1) / n_sub], axis=1)
    return _Grid(steps, rows, h_step, t_step, row_end, stage_t, fraction)


def _checked_ratio(speed_ratio: np.ndarray, times: np.ndarray) -> np.ndarray:
    r = np.asarray(speed_ratio, dtype=float)
    if r.shape != times.shape or not np.all(np.isfinite(r) & (r > 0)):
        msg = f'speed_ratio must be positive and finite on every row ({times.size}), got shape {r.shape}'
        raise DataError(msg)
    return r


def _integrate_states(
    dyn: object, times: np.ndarray, grid: _Grid, u_stage: np.ndarray, x0: np.ndarray,
    lim: dict[str, float], names: Sequence[str], signal: InputSignal, keep_stages: bool,
    r_stage: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """RK4 of the state alone.  Returns states at rows, and, when asked, the stage states
    (n_steps, 4, n_x) the sensitivity pass re-uses."""
    n_x = x0.size
    h_step, t_step, row_end = grid.h_step, grid.t_step, grid.row_end
    fin_offset = dyn.base_dynamics_with_fin_offset
    limits = (lim['chi'], lim['theta'], lim['q'])
    if fin_offset is not None and n_x == 4 and r_stage is None:
        # the base model's loop (core/kernel.py): compiled with numba, else plain Python
        fins = u_stage + fin_offset if fin_offset else u_stage
        states, stage_x, bad = kernel.rk4_states(dyn.kernel_constants, h_step, fins, x0, row_end, limits, keep_stages)
        _check_loop_result(states, bad, times, lim, names)
        return states, stage_x if keep_stages else None

    terms, codes = dyn.kernel_effects if n_x <= 5 and r_stage is None else (None, None)
    if terms is not None:
        # effects with scalar twins: the loop of core/kernel.py, compiled for the library's
        states, stage_x, bad = kernel.rk4_effects_states(dyn.kernel_constants, terms, codes,
                                                         dyn.fin_offset, h_step, t_step, u_stage, x0, row_end, limits,
                                                         keep_stages)
        _check_loop_result(states, bad, times, lim, names)
        return states, stage_x if keep_stages else None
    n_steps = h_step.size
    states = np.empty((times.size, n_x))
    states[0] = x0
    stage_x = np.empty((n_steps, 4, n_x)) if keep_stages else None

    fd = dyn.derivative
    x = np.array(x0, dtype=float)
    row = 0
    unscaled = (None, None, None)  # no measured speed: the model's constant Gamma, no per-point scaling
    for j in range(n_steps):
        h, t = float(h_step[j]), float(t_step[j])
        ua, um, ub = u_stage[j]
        # a measured speed (U(t) / U at the stages) takes this general path
        ra, rm, rb = r_stage[j] if r_stage is not None else unscaled
        k1 = fd(t, x, ua, signal, ra)
        x2 = x + (h / 2) * k1
        k2 = fd(t + h / 2, x2, um, signal, rm)
        x3 = x + (h / 2) * k2
        k3 = fd(t + h / 2, x3, um, signal, rm)
        x4 = x + h * k3
        k4 = fd(t + h, x4, ub, signal, rb)
        if keep_stages:
            stage_x[j] = (x, x2, x3, x4)
        x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        if j + 1 == row_end[row]:
            row += 1
            states[row] = x
            _check_limits(x, float(times[row]), lim, names)
    return states, stage_x


def _check_loop_result(states: np.ndarray, bad: int, times: np.ndarray, lim: dict[str, float], names: Sequence[str]) -> None:
    """Raise for the row ``bad`` a loop of core/kernel.py stopped at (none when -1)."""
    if bad < 0:
        return
    if not np.all(np.isfinite(states[bad])):
        msg = f'simulation diverged between {times[0]:g} s and {times[-1]:g} s: a state overflowed (not finite at {times[bad]:g} s)'
        raise SimulationDiverged(msg, float(times[bad]), names[int(np.flatnonzero(~np.isfinite(states[bad]))[0])])
    _check_limits(states[bad], float(times[bad]), lim, names)


@dataclass
class _Path:
    """What the sensitivity pass needs from a state integration: the model at ``p``, the
    grid, the stage commands and the stage states."""

    dyn: object
    p: np.ndarray
    grid: _Grid
    u_stage: np.ndarray
    du_stage: np.ndarray | None
    stage_x: np.ndarray
    signal: InputSignal
    r_stage: np.ndarray | None = None  # U(t) / U at the 3 stage times of each step (a measured speed)


def _integrate(
    model: PitchPlaneModel,
    p: np.ndarray,
    times: np.ndarray,
    elevator: np.ndarray,
    x0: np.ndarray,
    max_step: float,
    hold: str,
    limits: dict[str, float] | None,
    *,
    sensitivities: bool,
    initial_state_columns: bool,
    command_history: InputSignal | None = None,
    initial_sensitivity: np.ndarray | None = None,
    keep_stages: bool = False,
    speed_ratio: np.ndarray | None = None,
) -> Trajectory:
    times = np.asarray(times, dtype=float)
    elevator = np.asarray(elevator, dtype=float)
    x0 = np.array(x0, dtype=float)
    _check_inputs(model, times, elevator, x0, max_step)
    lim = {**DEFAULT_STATE_LIMITS, **(limits or {})}
    signal = command_history if command_history is not None else InputSignal(times, elevator, hold)
    dyn = model.at(p)
    names = model.state_names
    _check_limits(x0, float(times[0]), lim, names)
    grid = _grid(times, max_step)
    u_stage = grid.held(elevator, hold == 'linear')
    du_stage = None
    if dyn.reshapes_command:
        # The fins' command (a delay) is known before integrating: compute it at every
        # stage once; the states then integrate like the base model's.  Each stage gets its
        # RK4 step's interval: a held command averaged over the delayed step keeps the
        # step's integral of the command exact (3.3x closer to an exact transport delay of
        # 0.171 s on 0.1-s rows than the row interval's average; tests/core/test_effects.py).
        t3 = grid.stage_t[:, [0, 1, 3]]
        interval = np.repeat(np.stack([grid.t_step, grid.t_step + grid.h_step], axis=1), 3, axis=0)
        u_flat, du_flat = dyn.fin_command(t3.ravel(), interval, signal)
        u_stage = u_flat.reshape(-1, 3)
        du_stage = du_flat.reshape(-1, 3, model.n_parameters)
    keep = sensitivities or keep_stages
    # a measured speed varies slowly: linear between rows, whatever the elevator's hold
    r_stage = None if speed_ratio is None else grid.held(_checked_ratio(speed_ratio, times), True)
    try:
        states, stage_x = _integrate_states(dyn, times, grid, u_stage, x0, lim, names, signal, keep, r_stage)
    except SysidError:
        raise  # ours (a divergence; a bad VEHICLE_SYSID_KERNEL), though a ValueError too
    except (ValueError, OverflowError) as err:
        # a state overflowed inside an RK4 step (sin(inf) is a domain error): divergence too
        msg = f'simulation diverged between {times[0]:g} s and {times[-1]:g} s: a state overflowed ({err})'
        raise SimulationDiverged(msg, float('nan'), 'state') from err
    outputs = model.outputs(states, p)
    trajectory = Trajectory(times, states, outputs)
    if keep:
        trajectory._path = _Path(dyn, np.array(p, dtype=float), grid, u_stage, du_stage, stage_x, signal, r_stage)
    if sensitivities:
        trajectory.output_sensitivities = _output_sensitivities(model, [trajectory._path], [times.size], [initial_state_columns],
                                                                [initial_sensitivity])[0]
    return trajectory


def with_sensitivities(
    model: PitchPlaneModel,
    trajectories: Sequence[Trajectory],
    *,
    initial_state_columns: bool | Sequence[bool] = False,
    initial_sensitivities: Sequence[np.ndarray | None] | None = None,
) -> list[Trajectory]:
    """The sensitivities of trajectories simulated with ``simulate(..., keep_stages=True)``.

    The same results as :func:`simulate_with_sensitivities` at the same arguments, without
    integrating the states again (an estimator that accepts a trial point needs its
    Jacobian there), and for several trajectories of one model at one parameter vector
    (the segments of a log) in one vectorised pass.

    Parameters
    ----------
    trajectories : sequence of Trajectory
        Simulated with ``keep_stages=True`` at the same parameters.
    initial_state_columns : bool or one per trajectory
    initial_sensitivities : one (n_states, n_parameters) array or None per trajectory
    """
    trajectories = list(trajectories)
    if not trajectories:
        msg = 'with_sensitivities: no trajectories given'
        raise DataError(msg)
    paths = [getattr(tr, '_path', None) for tr in trajectories]
    if any(path is None for path in paths):
        msg = 'a trajectory kept no stage states: simulate it with keep_stages=True'
        raise DataError(msg)
    if any(not np.array_equal(path.p, paths[0].p) for path in paths):
        msg = 'trajectories simulated at different parameters: give them one at a time'
        raise DataError(msg)
    columns = [initial_state_columns] * len(paths) if isinstance(initial_state_columns, bool) else list(initial_state_columns)
    starts = [None] * len(paths) if initial_sensitivities is None else list(initial_sensitivities)
    if len(columns) != len(paths) or len(starts) != len(paths):
        msg = f'{len(paths)} trajectories, {len(columns)} initial_state_columns, {len(starts)} initial_sensitivities'
        raise DataError(msg)
    sens = _output_sensitivities(model, paths, [tr.times.size for tr in trajectories], columns, starts)
    result = []
    for tr, path, s in zip(trajectories, paths, sens):
        out = Trajectory(tr.times, tr.states, tr.outputs, s)
        out._path = path
        result.append(out)
    return result


def _output_sensitivities(model: PitchPlaneModel, paths: Sequence[_Path], n_rows: Sequence[int],
                          initial_state_columns: Sequence[bool], initial_sensitivities: Sequence[np.ndarray | None]) -> list[np.ndarray]:
    """d outputs / d (parameters, initial states) at the rows of each path; (n_rows, 2, n_columns) each.

    Sensitivities are the exact derivative of the RK4 map.  The base model's come from its
    compiled loop, a model with the library's forces and servo from the compiled loop that
    works out their Jacobians stage by stage (the same bits as the next, 2-3x faster on a
    log's segments); any other model's from its Jacobians at all stages of all paths,
    evaluated in one vectorised call (for the 5-s segments of a log that saves most of
    NumPy's per-call overhead), then propagated step by step compiled, or composed with
    NumPy.
    """
    compiled = _compiled_sensitivities(model, paths, initial_state_columns, initial_sensitivities)
    if compiled is not None:
        return compiled
    sens = _compiled_effect_sensitivities(model, paths, initial_state_columns, initial_sensitivities)
    if sens is None:
        a, b = _stage_jacobians(model, paths)
        counts = [path.grid.h_step.size for path in paths]
        if kernel.compiled(sum(counts)):
            sens = _propagated(model, paths, a, b, initial_state_columns, initial_sensitivities)
        else:
            sens = _composed(model, paths, n_rows, a, b, initial_state_columns, initial_sensitivities)
    return _output_sensitivities_of_states(model, paths[0].p, sens)


def _output_sensitivities_of_states(model: PitchPlaneModel, p: np.ndarray, sens: Sequence[np.ndarray]) -> list[np.ndarray]:
    """d outputs / d columns (n_rows, 2, n_cols) from d states / d columns (n_rows, n_x, n_cols), at ``p``."""
    c = model.output_state_jacobian()
    _, d_offset = model.output_offset(p)
    result = []
    for s in sens:
        out_sens = c @ s
        out_sens[:, :, :model.n_parameters] += d_offset
        result.append(out_sens)
    return result


def _compiled_effect_sensitivities(model: PitchPlaneModel, paths: Sequence[_Path], initial_state_columns: Sequence[bool],
                                   initial_sensitivities: Sequence[np.ndarray | None]) -> list[np.ndarray] | None:
    """d states / d columns at the rows of each path (n_rows, n_x, n_cols) of a model with
    the library's forces and servo, by the compiled loop that works out their Jacobians
    stage by stage; None when an effect is not the library's, with a measured speed, or
    not compiled (then the stage Jacobians are evaluated with NumPy)."""
    dyn = paths[0].dyn
    if model.n_states > 5 or any(path.r_stage is not None for path in paths):
        return None
    _, codes = dyn.kernel_effects
    if codes is None or not kernel.compiled(sum(path.grid.h_step.size for path in paths)):
        return None
    force_slots, servo_slot = dyn.effect_slots
    slots = np.array(force_slots, dtype=np.int64)
    eq17 = model.parametrisation == 'eq17'
    result = []
    for path, columns, start in zip(paths, initial_state_columns, initial_sensitivities):
        s0 = _initial_sensitivity(model.n_states, model.n_parameters, columns, start)
        result.append(kernel.rk4_effects_sensitivities(
            dyn.kernel_constants, eq17, codes, slots, 0 if servo_slot is None else servo_slot, dyn.fin_offset, dyn.fin_offset_derivative,
            path.stage_x, path.grid.stage_t, path.u_stage, path.du_stage, path.grid.h_step, path.grid.row_end, s0))
    return result


def _stage_jacobians(model: PitchPlaneModel, paths: Sequence[_Path]) -> tuple[np.ndarray, np.ndarray]:
    """df/dx (n_steps, 4, n_x, n_x) and df/dp (n_steps, 4, n_x, n_p) at the RK4 stages of all paths."""
    dyn, signal = paths[0].dyn, paths[0].signal
    n_x, n_p = model.n_states, model.n_parameters
    stage_t = np.concatenate([path.grid.stage_t for path in paths])
    stage_x = np.concatenate([path.stage_x for path in paths])
    n_steps = stage_t.shape[0]
    u4 = np.concatenate([path.u_stage for path in paths])[:, [0, 1, 1, 2]]
    du4 = None
    if paths[0].du_stage is not None:
        du4 = np.concatenate([path.du_stage for path in paths])[:, [0, 1, 1, 2]].reshape(-1, n_p)
    r4 = None
    if any(path.r_stage is not None for path in paths):
        r4 = np.concatenate([path.r_stage if path.r_stage is not None else np.ones((path.grid.h_step.size, 3))
                             for path in paths])[:, [0, 1, 1, 2]].ravel()
    # the evaluation does not read the signal (a reshaped command arrives as u4, du4)
    _, a, b, _ = dyn.evaluate(stage_t.ravel(), stage_x.reshape(-1, n_x), u4.ravel(), signal, du_dp=du4, ratio=r4)
    return a.reshape(n_steps, 4, n_x, n_x), b.reshape(n_steps, 4, n_x, n_p)


def _propagated(model: PitchPlaneModel, paths: Sequence[_Path], a: np.ndarray, b: np.ndarray,
                initial_state_columns: Sequence[bool], initial_sensitivities: Sequence[np.ndarray | None]) -> list[np.ndarray]:
    """d states / d columns at the rows of each path (n_rows, n_x, n_cols), by the compiled propagation."""
    n_x, n_p = model.n_states, model.n_parameters
    result, first = [], 0
    for path, columns, start in zip(paths, initial_state_columns, initial_sensitivities):
        n = path.grid.h_step.size
        s0 = _initial_sensitivity(n_x, n_p, columns, start)
        result.append(kernel.propagate(a[first:first + n], b[first:first + n], path.grid.h_step, path.grid.row_end, s0))
        first += n
    return result


def _initial_sensitivity(n_x: int, n_p: int, columns: bool, start: np.ndarray | None) -> np.ndarray:
    """d x0 / d columns (n_x, n_p [+ 4]): ``start`` (d x0 / dp, zero if None), then with
    ``columns`` the four base initial states' own columns."""
    s0 = np.zeros((n_x, n_p + (4 if columns else 0)))
    if start is not None:
        s0[:, :n_p] = start
    if columns:
        s0[:4, n_p:] = np.eye(4)
    return s0


def _composed(model: PitchPlaneModel, paths: Sequence[_Path], n_rows: Sequence[int], a: np.ndarray, b: np.ndarray,
              initial_state_columns: Sequence[bool], initial_sensitivities: Sequence[np.ndarray | None]) -> list[np.ndarray]:
    """d states / d columns at the rows of each path (n_rows, n_x, n_cols), with NumPy: step n
    maps S+ = Phi_n S + Psi_n; the per-step Phi, Psi are composed with batched matmuls and
    then prefix-composed, so that nothing is sequential in Python."""
    n_x, n_p = model.n_states, model.n_parameters
    h = np.concatenate([path.grid.h_step for path in paths])[:, None, None]
    eye = np.eye(n_x)
    a1, a2, a3, a4 = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    p1, q1 = a1, b[:, 0]
    p2 = a2 @ (eye + h / 2 * p1)
    q2 = a2 @ (h / 2 * q1) + b[:, 1]
    p3 = a3 @ (eye + h / 2 * p2)
    q3 = a3 @ (h / 2 * q2) + b[:, 2]
    p4 = a4 @ (eye + h * p3)
    q4 = a4 @ (h * q3) + b[:, 3]
    phi = eye + h / 6 * (p1 + 2 * p2 + 2 * p3 + p4)
    psi = h / 6 * (q1 + 2 * q2 + 2 * q3 + q4)

    # One row per path, padded with identity maps (they leave a prefix unchanged).
    counts = [path.grid.h_step.size for path in paths]
    longest = max(counts)
    big_p = np.broadcast_to(eye, (len(paths), longest, n_x, n_x)).copy()
    big_q = np.zeros((len(paths), longest, n_x, n_p))
    first = 0
    for k, n in enumerate(counts):
        big_p[k, :n], big_q[k, :n] = phi[first:first + n], psi[first:first + n]
        first += n
    # Prefix-compose the affine step maps (Hillis-Steele scan, log2(n_steps) batched
    # matmuls instead of n_steps small ones): after the scan, S_after_step_j = P_j S_0 + Q_j.
    d = 1
    while d < longest:
        new_q = big_q.copy()
        new_q[:, d:] = big_p[:, d:] @ big_q[:, :-d] + big_q[:, d:]
        big_p = np.concatenate([big_p[:, :d], big_p[:, d:] @ big_p[:, :-d]], axis=1)
        big_q = new_q
        d *= 2
    result = []
    for k, (path, rows, columns, start) in enumerate(zip(paths, n_rows, initial_state_columns, initial_sensitivities)):
        at_rows = path.grid.row_end - 1
        sens = np.zeros((rows, n_x, n_p + (4 if columns else 0)))
        sens[1:, :, :n_p] = big_q[k, at_rows]
        if start is not None:
            sens[0, :, :n_p] = start
            sens[1:, :, :n_p] += big_p[k, at_rows] @ start
        if columns:
            sens[0, :4, n_p:] = np.eye(4)
            sens[1:, :, n_p:] = big_p[k, at_rows][:, :, :4]
        result.append(sens)
    return result


def _compiled_sensitivities(model: PitchPlaneModel, paths: Sequence[_Path], initial_state_columns: Sequence[bool],
                            initial_sensitivities: Sequence[np.ndarray | None]) -> list[np.ndarray] | None:
    """The output sensitivities of base-model paths by the compiled loop (core/kernel.py),
    path by path; None when the model has forces or a servo, a measured speed, or numba
    is not in use (then the NumPy pass below applies)."""
    dyn = paths[0].dyn
    fin_offset = dyn.base_dynamics_with_fin_offset
    if fin_offset is None or model.n_states != 4 or any(path.r_stage is not None for path in paths):
        return None
    if not kernel.compiled(sum(path.grid.h_step.size for path in paths)):
        return None
    n_p = model.n_parameters
    k = dyn.kernel_constants
    eq17 = model.parametrisation == 'eq17'
    d_offset = model.output_offset(paths[0].p)[1] if model.offsets_outputs else None
    result = []
    for path, columns, start in zip(paths, initial_state_columns, initial_sensitivities):
        s0 = _initial_sensitivity(4, n_p, columns, start)
        sens = kernel.rk4_sensitivities(k, eq17, path.stage_x, path.u_stage, fin_offset, path.du_stage,
                                        dyn.fin_offset_derivative, path.grid.h_step, path.grid.row_end, s0,
                                        model.vehicle.length)
        if d_offset is not None and d_offset.any():
            sens[:, :, :n_p] += d_offset
        result.append(sens)
    return result
