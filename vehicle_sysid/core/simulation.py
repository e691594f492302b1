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

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import DataError, SimulationDiverged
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
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(elevator))):
        msg = 'times and elevator must be finite'
        raise DataError(msg)
    if np.any(np.diff(times) <= 0):
        msg = 'times must be strictly increasing'
        raise DataError(msg)
    if x0.shape != (model.n_states,):
        msg = f'initial state has shape {x0.shape}, model has {model.n_states} states'
        raise DataError(msg)
    if not (max_step > 0 and math.isfinite(max_step)):
        msg = f'max_step must be a positive number of seconds, got {max_step!r}'
        raise DataError(msg)


def _check_limits(x: np.ndarray, t: float, limits: dict[str, float], names: Sequence[str]) -> None:
    # chi, theta, q are x[0..2]; only non-finite values are checked elsewhere.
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


def _step_grid(times: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per RK4 step: its size h (s), its start time (s) and the log interval (row) it lies in."""
    rows = np.repeat(np.arange(steps.size), steps)
    h_step = np.repeat(np.diff(times) / steps, steps)
    t_step = times[rows] + h_step * _step_in_row(steps, rows)
    return h_step, t_step, rows


def _step_in_row(steps: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """0, 1, ... steps[i] - 1 for each log interval i, concatenated (as floats)."""
    first = np.cumsum(steps) - steps
    return (np.arange(rows.size) - first[rows]).astype(float)


def _checked_ratio(speed_ratio: np.ndarray, times: np.ndarray) -> np.ndarray:
    r = np.asarray(speed_ratio, dtype=float)
    if r.shape != times.shape or not np.all(np.isfinite(r) & (r > 0)):
        msg = f'speed_ratio must be positive and finite on every row ({times.size}), got shape {r.shape}'
        raise DataError(msg)
    return r


def _stage_inputs(elevator: np.ndarray, steps: np.ndarray, linear: bool) -> np.ndarray:
    """Held command at the 3 distinct RK4 stage times (start, middle, end) of every step; (n_steps, 3)."""
    rows = np.repeat(np.arange(steps.size), steps)
    if not linear:
        return np.repeat(elevator[rows][:, None], 3, axis=1)
    k = _step_in_row(steps, rows)
    n_sub = steps[rows].astype(float)
    u0, du = elevator[rows], (elevator[rows + 1] - elevator[rows])
    frac = np.stack([k / n_sub, (k + 0.5) / n_sub, (k + 1) / n_sub], axis=1)
    return u0[:, None] + du[:, None] * frac


def _integrate_states(
    dyn: object, times: np.ndarray, steps: np.ndarray, u_stage: np.ndarray, x0: np.ndarray,
    lim: dict[str, float], names: Sequence[str], signal: InputSignal, keep_stages: bool,
    r_stage: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
    """RK4 of the state alone.  Returns states at rows, and, when asked, the stage states
    (n_steps, 4, n_x) and stage times (n_steps, 4) the sensitivity pass re-uses; also the step sizes."""
    n_rows, n_x = times.size, x0.size
    n_steps = int(steps.sum())
    h_step, t_step, _ = _step_grid(times, steps)
    states = np.empty((n_rows, n_x))
    states[0] = x0
    stage_x = np.empty((n_steps, 4, n_x)) if keep_stages else None
    stage_t = np.stack([t_step, t_step + h_step / 2, t_step + h_step / 2, t_step + h_step], axis=1) if keep_stages else None
    row_end = np.cumsum(steps)
    fin_offset = dyn.base_dynamics_with_fin_offset
    if fin_offset is not None and n_x == 4 and r_stage is None:
        # Unrolled scalar RK4 of Eq. (4): about 10x faster than NumPy on 4-element arrays.
        (g0, g1, g2, g3), (d0, d1), (n0, n1, n2, n3) = dyn.base_constants()
        if fin_offset:
            u_stage = u_stage + fin_offset
        v = dyn.model.vehicle
        mzg, wb, wzg, wxg, gam = v.m * v.zg, v.W - v.B, v.W * v.zg, v.W * v.xg, v.Gamma
        sin, cos = math.sin, math.cos

        def f(c: float, th: float, q: float, u: float) -> tuple[float, float, float, float]:
            st, ct = sin(th), cos(th)
            h1 = mzg * q * q + wb * ct
            h2 = -mzg * c * q - wzg * st - wxg * ct
            return (g0 * c + g1 * q + d0 * u + n0 * h1 + n1 * h2, q,
                    g2 * c + g3 * q + d1 * u + n2 * h1 + n3 * h2, -gam * st + c * ct)

        c, th, q, xi = (float(a) for a in x0)
        chi_lim, th_lim, q_lim = lim['chi'], lim['theta'], lim['q']
        row_end_list = row_end.tolist()
        stage_list: list = []
        row = 0
        hs, us = h_step.tolist(), u_stage.tolist()
        for j in range(n_steps):
            h = hs[j]
            ua, um, ub = us[j]
            k1 = f(c, th, q, ua)
            x2 = (c + h / 2 * k1[0], th + h / 2 * k1[1], q + h / 2 * k1[2], xi + h / 2 * k1[3])
            k2 = f(x2[0], x2[1], x2[2], um)
            x3 = (c + h / 2 * k2[0], th + h / 2 * k2[1], q + h / 2 * k2[2], xi + h / 2 * k2[3])
            k3 = f(x3[0], x3[1], x3[2], um)
            x4 = (c + h * k3[0], th + h * k3[1], q + h * k3[2], xi + h * k3[3])
            k4 = f(x4[0], x4[1], x4[2], ub)
            if keep_stages:
                stage_list.append(((c, th, q, xi), x2, x3, x4))
            w = h / 6
            c += w * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            th += w * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            q += w * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            xi += w * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
            if j + 1 == row_end_list[row]:
                row += 1
                states[row] = (c, th, q, xi)
                # "not <=" also catches NaN; the full check names the culprit
                if not (abs(c) <= chi_lim and abs(th) <= th_lim and abs(q) <= q_lim and abs(xi) < math.inf):
                    _check_limits(states[row], float(times[row]), lim, names)
        if keep_stages:
            stage_x = np.array(stage_list)
        return states, stage_x, stage_t, h_step

    terms = dyn.scalar_effect_terms() if n_x <= 5 and r_stage is None else None
    if terms is not None:
        return _integrate_states_scalar_effects(dyn, terms, times, steps, u_stage, x0, lim, names, keep_stages,
                                                h_step, t_step, stage_t, row_end)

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
    return states, stage_x, stage_t, h_step


def _integrate_states_scalar_effects(
    dyn: object, terms: tuple, times: np.ndarray, steps: np.ndarray, u_stage: np.ndarray, x0: np.ndarray,
    lim: dict[str, float], names: Sequence[str], keep_stages: bool,
    h_step: np.ndarray, t_step: np.ndarray, stage_t: np.ndarray | None, row_end: np.ndarray,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
    """The unrolled RK4 with effects' forces and servo in plain floats (their scalar twins).

    Same arithmetic as the vectorised right-hand side; a fifth component is the servo
    state when there is one (otherwise carried as a dummy).
    """
    forces, servo_term = terms
    servo, servo_p = servo_term if servo_term is not None else (None, ())
    (g0, g1, g2, g3), (d0, d1), (n0, n1, n2, n3) = dyn.base_constants()
    offset = dyn.fin_offset
    v = dyn.model.vehicle
    mzg, wb, wzg, wxg, gam = v.m * v.zg, v.W - v.B, v.W * v.zg, v.W * v.xg, v.Gamma
    sin, cos = math.sin, math.cos
    n_x = x0.size
    has_servo = servo is not None

    def f(t: float, c: float, th: float, q: float, xi: float, s: float, u: float) -> tuple[float, float, float, float, float]:
        delta = (s if has_servo else u) + offset
        st, ct = sin(th), cos(th)
        h1 = mzg * q * q + wb * ct
        h2 = -mzg * c * q - wzg * st - wxg * ct
        for force, pf in forces:
            fz, fm = force(t, c, th, q, delta, pf)
            h1 += fz
            h2 += fm
        return (g0 * c + g1 * q + d0 * delta + n0 * h1 + n1 * h2, q,
                g2 * c + g3 * q + d1 * delta + n2 * h1 + n3 * h2, -gam * st + c * ct,
                servo(u, s, servo_p) if has_servo else 0.0)

    states = np.empty((times.size, n_x))
    states[0] = x0
    c, th, q, xi = (float(a) for a in x0[:4])
    s = float(x0[4]) if has_servo else 0.0
    chi_lim, th_lim, q_lim = lim['chi'], lim['theta'], lim['q']
    row_end_list = row_end.tolist()
    stage_list: list = []
    row = 0
    hs, ts, us = h_step.tolist(), t_step.tolist(), u_stage.tolist()
    # written out per state: zip/tuple comprehensions cost more than the arithmetic here
    for j in range(len(hs)):
        h, t = hs[j], ts[j]
        h2 = h / 2
        ua, um, ub = us[j]
        a0, a1, a2, a3, a4 = f(t, c, th, q, xi, s, ua)
        x2 = (c + h2 * a0, th + h2 * a1, q + h2 * a2, xi + h2 * a3, s + h2 * a4)
        b0, b1, b2, b3, b4 = f(t + h2, *x2, um)
        x3 = (c + h2 * b0, th + h2 * b1, q + h2 * b2, xi + h2 * b3, s + h2 * b4)
        e0, e1, e2, e3, e4 = f(t + h2, *x3, um)
        x4 = (c + h * e0, th + h * e1, q + h * e2, xi + h * e3, s + h * e4)
        g0_, g1_, g2_, g3_, g4_ = f(t + h, *x4, ub)
        if keep_stages:
            stage_list.append(((c, th, q, xi, s)[:n_x], x2[:n_x], x3[:n_x], x4[:n_x]))
        w = h / 6
        c += w * (a0 + 2 * b0 + 2 * e0 + g0_)
        th += w * (a1 + 2 * b1 + 2 * e1 + g1_)
        q += w * (a2 + 2 * b2 + 2 * e2 + g2_)
        xi += w * (a3 + 2 * b3 + 2 * e3 + g3_)
        s += w * (a4 + 2 * b4 + 2 * e4 + g4_)
        if j + 1 == row_end_list[row]:
            row += 1
            states[row] = (c, th, q, xi, s)[:n_x]
            if not (abs(c) <= chi_lim and abs(th) <= th_lim and abs(q) <= q_lim and abs(xi) < math.inf):
                _check_limits(states[row], float(times[row]), lim, names)
    stage_x = np.array(stage_list) if keep_stages else None
    return states, stage_x, stage_t, h_step


@dataclass
class _Path:
    """What the sensitivity pass needs from a state integration: the model at ``p``, the
    grid, the stage commands and the stage states."""

    dyn: object
    p: np.ndarray
    steps: np.ndarray
    u_stage: np.ndarray
    du_stage: np.ndarray | None
    stage_x: np.ndarray
    stage_t: np.ndarray
    h_step: np.ndarray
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
    steps = _grid_steps(times, max_step)
    u_stage = _stage_inputs(elevator, steps, hold == 'linear')
    du_stage = None
    if dyn.reshapes_command:
        # The fins' command (a delay) is known before integrating: compute it at every
        # stage once; the states then integrate like the base model's.
        h, t0, rows = _step_grid(times, steps)
        t3 = np.stack([t0, t0 + h / 2, t0 + h], axis=1)
        interval = np.repeat(np.stack([times[rows], times[rows + 1]], axis=1), 3, axis=0)
        u_flat, du_flat = dyn.fin_command(t3.ravel(), interval, signal)
        u_stage = u_flat.reshape(-1, 3)
        du_stage = du_flat.reshape(-1, 3, model.n_parameters)
    keep = sensitivities or keep_stages
    # a measured speed varies slowly: linear between rows, whatever the elevator's hold
    r_stage = None if speed_ratio is None else _stage_inputs(_checked_ratio(speed_ratio, times), steps, True)
    try:
        states, stage_x, stage_t, h_step = _integrate_states(dyn, times, steps, u_stage, x0, lim, names, signal, keep, r_stage)
    except (ValueError, OverflowError) as err:
        # a state overflowed inside an RK4 step (sin(inf) is a domain error): divergence too
        msg = f'simulation diverged between {times[0]:g} s and {times[-1]:g} s: a state overflowed ({err})'
        raise SimulationDiverged(msg, float('nan'), 'state') from err
    outputs = model.outputs(states, p)
    trajectory = Trajectory(times, states, outputs)
    if keep:
        trajectory._path = _Path(dyn, np.array(p, dtype=float), steps, u_stage, du_stage, stage_x, stage_t, h_step, signal, r_stage)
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

    The paths share the model and parameters; their steps are evaluated together, which
    for the 5-s segments of a log saves most of NumPy's per-call overhead.
    """
    dyn, p, signal = paths[0].dyn, paths[0].p, paths[0].signal
    # Sensitivities: the exact derivative of the RK4 map, step n: S+ = Phi_n S + Psi_n.
    # Jacobians at all 4 stages of all steps are evaluated in one vectorised call, the
    # per-step Phi, Psi composed with batched matmuls; only S+ = Phi S + Psi is sequential.
    n_x, n_p = model.n_states, model.n_parameters
    h_step = np.concatenate([path.h_step for path in paths])
    stage_t = np.concatenate([path.stage_t for path in paths])
    stage_x = np.concatenate([path.stage_x for path in paths])
    n_steps = h_step.size
    u4 = np.concatenate([path.u_stage for path in paths])[:, [0, 1, 1, 2]]
    du4 = None
    if paths[0].du_stage is not None:
        du4 = np.concatenate([path.du_stage for path in paths])[:, [0, 1, 1, 2]].reshape(-1, n_p)
    r4 = None
    if any(path.r_stage is not None for path in paths):
        r4 = np.concatenate([path.r_stage if path.r_stage is not None else np.ones((path.h_step.size, 3))
                             for path in paths])[:, [0, 1, 1, 2]].ravel()
    # the evaluation does not read the signal (a reshaped command arrives as u4, du4)
    _, a, b, _ = dyn.evaluate(stage_t.ravel(), stage_x.reshape(-1, n_x), u4.ravel(), signal, du_dp=du4, ratio=r4)
    a = a.reshape(n_steps, 4, n_x, n_x)
    b = b.reshape(n_steps, 4, n_x, n_p)
    h = h_step[:, None, None]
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
    counts = [path.h_step.size for path in paths]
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
    c = model.output_state_jacobian()
    _, d_offset = model.output_offset(p)
    result = []
    for k, (path, rows, columns, start) in enumerate(zip(paths, n_rows, initial_state_columns, initial_sensitivities)):
        at_rows = np.cumsum(path.steps) - 1
        n_cols = n_p + (4 if columns else 0)
        sens = np.zeros((rows, n_x, n_cols))
        sens[1:, :, :n_p] = big_q[k, at_rows]
        if start is not None:
            sens[0, :, :n_p] = start
            sens[1:, :, :n_p] += big_p[k, at_rows] @ start
        if columns:
            sens[0, :4, n_p:] = np.eye(4)
            sens[1:, :, n_p:] = big_p[k, at_rows][:, :, :4]
        out_sens = c @ sens
        out_sens[:, :, :n_p] += d_offset
        result.append(out_sens)
    return result
