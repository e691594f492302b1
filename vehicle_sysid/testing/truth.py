"""An independent "truth" for tests and benchmarks: the seed's Eq. (4) written afresh.

Nothing here comes from :mod:`vehicle_sysid.core.model`, ``simulation`` or ``effects``:
the equations are transcribed from the seed notes (``/work/shared/seed/NOTES.md``,
"Equations of motion") and integrated with a fixed-step RK4 ten times finer than the
product's (0.005 s against 0.05 s), so a fit to data generated here does not profit
from the product's own discretisation and transcription errors cancelling.

State ``x = [chi, theta, q, xi]``: chi = w/l (1/s), theta pitch (rad, nose-up
positive), q = dtheta/dt (rad/s), xi = depth/l (positive down).  Eq. (4a-b), divided
by rho l^4 (heave) and rho l^5 (pitch)::

    (m - Z_wdot/2) chidot - (m xg + Z_qdot/2) qdot
        = (m + Z_q/2) G q + (Z_w/2) G chi + m zg q^2 + (G^2/2) Z_de d + (W - B) cos(theta) + Fz
    (Iy - M_qdot/2) qdot - (m xg + M_wdot/2) chidot
        = (-m xg + M_q/2) G q + (M_w/2) G chi - m zg chi q + (G^2/2) M_de d
          - W zg sin(theta) - W xg cos(theta) + Fm
    thetadot = q
    xidot = -G sin(theta) + chi cos(theta)

with G = Gamma = U/l, d the fin angle (rad) and (Fz, Fm) extra forces (s^-2) from
:class:`TruthEffects`.  The effects carry the parameter names and meaning of
:mod:`vehicle_sysid.core.effects`, so an estimate can be compared with the truth:

========================  =============================================================
effect                    truth (parameters)
========================  =============================================================
``quadratic_drag``        Fz += (Z_wabsw chi|chi| + Z_qabsq q|q|)/2, Fm likewise with M_*
``actuator_lag``          fin state: d fin/dt = (command - fin) / tau_servo (s)
``actuator_delay``        the fins receive the zero-order-held command at t - delay (s)
``elevator_bias``         fin angle = fin + elevator_bias (rad)
``pitch_sensor_bias``     measured pitch = theta + pitch_bias (rad)
``buoyancy_offset``       Fz += delta_WB cos(theta) (s^-2): W - B differs by delta_WB
``periodic_disturbance``  Fz += Z_wave_c cos(w t) + Z_wave_s sin(w t), Fm likewise, w = omega_wave
========================  =============================================================

The signal path is command -> delay -> servo -> + bias -> fin angle.  The time of the
periodic disturbance is the log's time (the record starts at 0 s).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, fields
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy import linalg, optimize

from ..core.coefficients import COEFFICIENT_NAMES
from ..core.errors import DataError, ModelError, SimulationDiverged
from ..core.vehicle import Vehicle

__all__ = [
    'DEFAULT_STEP', 'EFFECT_PARAMETERS', 'TruthEffects', 'TruthModel', 'TruthTrim', 'TruthTrajectory',
    'ZohCommand', 'rhs', 'integrate', 'trim', 'linearise', 'discrete_lqr', 'checked_coefficients',
]

#: Default RK4 step of the truth (s): ten times finer than the product's 0.05 s.
DEFAULT_STEP = 0.005
#: Breakpoints closer than this (s) are merged (float round-off of k T + delay).
_TIME_TOLERANCE = 1e-9
#: The truth declares divergence beyond these (|chi| 1/s, |theta| rad, |q| rad/s).
_LIMITS = (1.0, math.radians(80.0), 3.0)

#: Each effect's parameters, named as in :mod:`vehicle_sysid.core.effects`.
EFFECT_PARAMETERS: dict[str, tuple[str, ...]] = {
    'quadratic_drag': ('Z_wabsw', 'M_wabsw', 'Z_qabsq', 'M_qabsq'),
    'actuator_lag': ('tau_servo',),
    'actuator_delay': ('delay',),
    'elevator_bias': ('elevator_bias',),
    'pitch_sensor_bias': ('pitch_bias',),
    'buoyancy_offset': ('delta_WB',),
    'periodic_disturbance': ('Z_wave_c', 'Z_wave_s', 'M_wave_c', 'M_wave_s', 'omega_wave'),
}
_REQUIRED = {'actuator_lag': ('tau_servo',), 'periodic_disturbance': ('omega_wave',)}


# ---------------------------------------------------------------------------- effects
@dataclass(frozen=True)
class TruthEffects:
    """Effects present in the truth; every parameter at its "absent" value by default.

    Attributes
    ----------
    declared : tuple of str
        Names of the effects that were declared (see :data:`EFFECT_PARAMETERS`).
    tau_servo : float
        Servo time constant (s); 0 means no servo (the fin follows the command).
    delay : float
        Transport delay of the command (s), any value >= 0.
    elevator_bias, pitch_bias : float
        rad.
    delta_WB : float
        s^-2 (weight minus buoyancy over rho l^4, beyond the vehicle's W - B).
    Z_wabsw, M_wabsw, Z_qabsq, M_qabsq : float
        Quadratic cross-flow drag coefficients (prime system, like Z_w).
    Z_wave_c, Z_wave_s, M_wave_c, M_wave_s : float
        Periodic force amplitudes (s^-2); ``omega_wave`` its angular frequency (rad/s).
    """

    declared: tuple[str, ...] = ()
    tau_servo: float = 0.0
    delay: float = 0.0
    elevator_bias: float = 0.0
    pitch_bias: float = 0.0
    delta_WB: float = 0.0
    Z_wabsw: float = 0.0
    M_wabsw: float = 0.0
    Z_qabsq: float = 0.0
    M_qabsq: float = 0.0
    Z_wave_c: float = 0.0
    Z_wave_s: float = 0.0
    M_wave_c: float = 0.0
    M_wave_s: float = 0.0
    omega_wave: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != 'declared' and not math.isfinite(getattr(self, f.name)):
                raise ModelError(f'truth effect parameter {f.name!r} must be finite, got {getattr(self, f.name)!r}')
        if self.tau_servo < 0 or self.delay < 0:
            raise ModelError(f'tau_servo and delay must be >= 0, got {self.tau_servo!r} and {self.delay!r}')
        if not self.omega_wave > 0:
            raise ModelError(f'omega_wave must be a positive angular frequency, got {self.omega_wave!r}')

    @classmethod
    def from_list(cls, effects: Sequence[tuple[str, Mapping[str, float]]]) -> 'TruthEffects':
        """Build from ``[(name, {parameter: value}), ...]``.

        Parameters not given take their absent value (0), except the required
        ``tau_servo`` (actuator_lag) and ``omega_wave`` (periodic_disturbance).

        Raises
        ------
        ModelError
            Unknown or repeated effect, unknown or missing parameter, bad value.
        """
        values: dict[str, float] = {}
        declared: list[str] = []
        for item in effects:
            name, params = _split_effect(item)
            if name in declared:
                raise ModelError(f'effects: {name!r} declared twice')
            unknown = sorted(set(params) - set(EFFECT_PARAMETERS[name]))
            if unknown:
                raise ModelError(f'effects: {name!r} has no parameter(s) {", ".join(unknown)} (it has {", ".join(EFFECT_PARAMETERS[name])})')
            missing = [p for p in _REQUIRED.get(name, ()) if p not in params]
            if missing:
                raise ModelError(f'effects: {name!r} needs {", ".join(missing)}')
            declared.append(name)
            values.update({k: float(v) for k, v in params.items()})
        if 'actuator_lag' in declared and not values['tau_servo'] > 0:
            raise ModelError(f'effects: actuator_lag needs tau_servo > 0, got {values["tau_servo"]!r}')
        return cls(declared=tuple(declared), **values)

    def parameters(self) -> dict[str, dict[str, float]]:
        """The declared effects' parameters, ``{effect: {parameter: value}}``."""
        return {name: {p: float(getattr(self, p)) for p in EFFECT_PARAMETERS[name]} for name in self.declared}

    @property
    def has_servo(self) -> bool:
        return self.tau_servo > 0

    def forces(self, t: float, chi: float, theta: float, q: float) -> tuple[float, float]:
        """Extra heave force and pitch moment (s^-2) at time ``t`` (s)."""
        fz, fm = self.steady_forces(chi, theta, q)
        if self._waves:
            wz, wm = self.wave(t)
            fz, fm = fz + wz, fm + wm
        return fz, fm

    def steady_forces(self, chi: float, theta: float, q: float) -> tuple[float, float]:
        """The time-independent part of :meth:`forces` (drag and buoyancy offset)."""
        cc, qq = chi * abs(chi), q * abs(q)
        fz = 0.5 * (self.Z_wabsw * cc + self.Z_qabsq * qq) + self.delta_WB * math.cos(theta)
        fm = 0.5 * (self.M_wabsw * cc + self.M_qabsq * qq)
        return fz, fm

    def wave(self, t: float) -> tuple[float, float]:
        """Periodic heave force and pitch moment (s^-2) at ``t`` (s)."""
        c, s = math.cos(self.omega_wave * t), math.sin(self.omega_wave * t)
        return self.Z_wave_c * c + self.Z_wave_s * s, self.M_wave_c * c + self.M_wave_s * s

    @property
    def _waves(self) -> bool:
        return any((self.Z_wave_c, self.Z_wave_s, self.M_wave_c, self.M_wave_s))


def _split_effect(item: object) -> tuple[str, Mapping[str, float]]:
    try:
        name, params = item  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ModelError(f'effects: each item must be (name, {{parameter: value}}), got {item!r}') from None
    if name not in EFFECT_PARAMETERS:
        raise ModelError(f'effects: unknown effect {name!r}; known: {", ".join(EFFECT_PARAMETERS)}')
    if not isinstance(params, Mapping):
        raise ModelError(f'effects: parameters of {name!r} must be a mapping, got {type(params).__name__}')
    return name, params


# ---------------------------------------------------------------------------- rigid body
@dataclass(frozen=True)
class _Body:
    """Eq. (4a-b) constants for one vehicle and coefficient set (see the module docstring)."""

    inv: tuple[float, float, float, float]  # inverse of the 2x2 mass matrix, row-major
    heave: tuple[float, float, float, float, float]  # chi, q, q^2, delta, cos(theta) factors
    pitch: tuple[float, float, float, float, float, float]  # chi, q, chi q, delta, sin, cos factors
    gamma: float

    @classmethod
    def build(cls, vehicle: Vehicle, coefficients: Mapping[str, float]) -> '_Body':
        if not isinstance(vehicle, Vehicle):
            raise ModelError(f'vehicle must be a Vehicle, got {type(vehicle).__name__}')
        c = checked_coefficients(coefficients)
        m, g = vehicle.m, vehicle.Gamma
        a11, a12 = m - c['Z_wdot'] / 2, -(m * vehicle.xg + c['Z_qdot'] / 2)
        a21, a22 = -(m * vehicle.xg + c['M_wdot'] / 2), vehicle.Iy - c['M_qdot'] / 2
        det = a11 * a22 - a12 * a21
        if not (math.isfinite(det) and abs(det) > 1e-12 * (abs(a11 * a22) + abs(a12 * a21))):
            raise ModelError(f'coefficients: the mass matrix is singular (det = {det:.3g})')
        inv = (a22 / det, -a12 / det, -a21 / det, a11 / det)
        heave = (c['Z_w'] / 2 * g, (m + c['Z_q'] / 2) * g, m * vehicle.zg, g * g / 2 * c['Z_de'], vehicle.W - vehicle.B)
        pitch = (c['M_w'] / 2 * g, (-m * vehicle.xg + c['M_q'] / 2) * g, -m * vehicle.zg, g * g / 2 * c['M_de'],
                 -vehicle.W * vehicle.zg, -vehicle.W * vehicle.xg)
        return cls(inv, heave, pitch, g)

    def accelerations(self, chi: float, theta: float, q: float, delta: float, fz: float, fm: float,
                      ratio: float = 1.0) -> tuple[float, float]:
        """(chidot, qdot) from Eq. (4a-b); ``ratio`` = U(t) / U: damping terms scale with it, control with its square."""
        h, p, n = self.heave, self.pitch, self.inv
        st, ct = math.sin(theta), math.cos(theta)
        r2_ = ratio * ratio
        r1 = ratio * (h[0] * chi + h[1] * q) + h[2] * q * q + r2_ * h[3] * delta + h[4] * ct + fz
        r2 = ratio * (p[0] * chi + p[1] * q) + p[2] * chi * q + r2_ * p[3] * delta + p[4] * st + p[5] * ct + fm
        return n[0] * r1 + n[1] * r2, n[2] * r1 + n[3] * r2

    def depth_rate(self, chi: float, theta: float, ratio: float = 1.0) -> float:
        """xidot (1/s)."""
        return -ratio * self.gamma * math.sin(theta) + chi * math.cos(theta)


def checked_coefficients(coefficients: Mapping[str, float]) -> dict[str, float]:
    """The 10 coefficients as floats; ModelError naming what is missing, unknown or not finite."""
    if not isinstance(coefficients, Mapping):
        raise ModelError(f'coefficients must be a mapping of the 10 names, got {type(coefficients).__name__}')
    missing = [n for n in COEFFICIENT_NAMES if n not in coefficients]
    unknown = sorted(set(coefficients) - set(COEFFICIENT_NAMES))
    if missing or unknown:
        raise ModelError(f'coefficients: missing {", ".join(missing) or "none"}, unknown {", ".join(unknown) or "none"}')
    values = {n: float(coefficients[n]) for n in COEFFICIENT_NAMES}
    bad = [n for n, v in values.items() if not math.isfinite(v)]
    if bad:
        raise ModelError(f'coefficients: {", ".join(bad)} not finite')
    return values


def rhs(x: Sequence[float], u: float, vehicle: Vehicle, coeffs: Mapping[str, float], *,
        heave_force: float = 0.0, pitch_moment: float = 0.0) -> np.ndarray:
    """dx/dt of Eq. (4) at one point.

    Parameters
    ----------
    x : sequence (4,)
        [chi (1/s), theta (rad), q (rad/s), xi (1)].
    u : float
        Fin angle (rad).
    vehicle : Vehicle
    coeffs : mapping
        The 10 hydrodynamic coefficients ``Z_wdot ... M_de``.
    heave_force, pitch_moment : float
        Extra right-hand side of Eq. (4a) and (4b) (s^-2).

    Returns
    -------
    ndarray (4,)
        [chidot (1/s^2), thetadot (rad/s), qdot (rad/s^2), xidot (1/s)].
    """
    chi, theta, q, _ = (float(v) for v in x)
    body = _Body.build(vehicle, coeffs)
    chidot, qdot = body.accelerations(chi, theta, q, float(u), heave_force, pitch_moment)
    return np.array([chidot, q, qdot, body.depth_rate(chi, theta)])


# ---------------------------------------------------------------------------- command
class ZohCommand:
    """Zero-order-held elevator command: ``values[k]`` from ``times[k]`` to ``times[k+1]``.

    The first value holds before ``times[0]`` and the last after ``times[-1]``.
    :meth:`append` extends it, so a closed loop can build it as it flies.
    """

    def __init__(self, times: Sequence[float] = (), values: Sequence[float] = ()) -> None:
        self.times: list[float] = []
        self.values: list[float] = []
        for t, v in zip(times, values, strict=True):
            self.append(float(t), float(v))

    def append(self, t: float, value: float) -> None:
        """Hold ``value`` (rad) from ``t`` (s) on; ``t`` must exceed the last time."""
        if self.times and not t > self.times[-1]:
            raise DataError(f'command times must increase: {t!r} after {self.times[-1]!r}')
        if not (math.isfinite(t) and math.isfinite(value)):
            raise DataError(f'command time and value must be finite, got {t!r}, {value!r}')
        self.times.append(t)
        self.values.append(value)

    def at(self, t: float) -> float:
        """The held command at ``t`` (s)."""
        k = bisect.bisect_right(self.times, t) - 1
        return self.values[max(k, 0)]

    def switches(self, a: float, b: float, delay: float) -> list[float]:
        """Instants in (a, b) where the command delayed by ``delay`` changes."""
        lo = bisect.bisect_right(self.times, a - delay)
        hi = bisect.bisect_left(self.times, b - delay)
        return [self.times[k] + delay for k in range(lo, hi)]


# ---------------------------------------------------------------------------- model
@dataclass(frozen=True)
class TruthTrim:
    """Steady level flight (q = 0, constant depth): chi (1/s), theta (rad), elevator command (rad)."""

    chi: float
    theta: float
    elevator: float


class TruthModel:
    """The truth dynamics with its effects, integrated by fixed-step RK4.

    The full state is ``(chi, theta, q, xi, fin)``; ``fin`` is the servo output (rad),
    constant when there is no servo.

    Parameters
    ----------
    vehicle : Vehicle
    coefficients : mapping
        The 10 coefficients.
    effects : TruthEffects, optional
    step : float
        Longest RK4 step (s).
    speed : callable t -> U(t) (m/s), optional
        A forward speed that varies in time (Gamma = U(t) / l at every RK4 stage); default
        the vehicle's constant U.
    """

    def __init__(self, vehicle: Vehicle, coefficients: Mapping[str, float], effects: TruthEffects | None = None,
                 step: float = DEFAULT_STEP, speed: Callable[[float], float] | None = None) -> None:
        if not (isinstance(step, (int, float)) and 0 < step < math.inf):
            raise DataError(f'step must be a positive number of seconds, got {step!r}')
        self.vehicle = vehicle
        self.coefficients = checked_coefficients(coefficients)
        self.effects = effects if effects is not None else TruthEffects()
        if not isinstance(self.effects, TruthEffects):
            raise ModelError(f'effects must be TruthEffects, got {type(self.effects).__name__}')
        self.step = float(step)
        self._body = _Body.build(vehicle, self.coefficients)
        self.speed = speed

    def derivative(self, t: float, x: Sequence[float], command: float) -> tuple[float, float, float, float, float]:
        """d(chi, theta, q, xi, fin)/dt at time ``t`` (s) with the (delayed) fin command (rad)."""
        chi, theta, q, _, fin = x
        e = self.effects
        if e.has_servo:
            fin_dot = (command - fin) / e.tau_servo
            delta = fin + e.elevator_bias
        else:
            fin_dot = 0.0
            delta = command + e.elevator_bias
        fz, fm = e.forces(t, chi, theta, q)
        ratio = 1.0 if self.speed is None else self.speed(t) / self.vehicle.speed
        chidot, qdot = self._body.accelerations(chi, theta, q, delta, fz, fm, ratio)
        return chidot, q, qdot, self._body.depth_rate(chi, theta, ratio), fin_dot

    def fin_angle(self, x: Sequence[float], command: float) -> float:
        """Fin deflection (rad) at state ``x`` when the fins receive ``command`` (rad)."""
        return (x[4] if self.effects.has_servo else command) + self.effects.elevator_bias

    def measure(self, x: Sequence[float]) -> tuple[float, float]:
        """Noise-free measured (pitch rad, depth m) at state ``x``."""
        return x[1] + self.effects.pitch_bias, x[3] * self.vehicle.length

    def advance(self, x: Sequence[float], t0: float, t1: float, command: ZohCommand) -> tuple[float, ...]:
        """State at ``t1`` from ``x`` at ``t0``; the fins receive ``command`` delayed by ``delay``.

        Each interval between command switches is cut into equal steps no longer than
        :attr:`step`, so the RK4 never straddles a discontinuity.

        Raises
        ------
        SimulationDiverged
            When chi, theta or q leaves the model's range or a state is not finite.
        """
        delay = self.effects.delay
        edges = [t0, *command.switches(t0, t1, delay), t1]
        state = tuple(float(v) for v in x)
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a > _TIME_TOLERANCE:
                state = self._rk4(state, a, b, command.at(0.5 * (a + b) - delay))
        _check(state, t1)
        return state

    def _rk4(self, x: tuple[float, ...], a: float, b: float, u: float) -> tuple[float, ...]:
        n = max(1, math.ceil((b - a) / self.step - 1e-9))
        h = (b - a) / n
        f = self.derivative
        for i in range(n):
            t = a + i * h
            k1 = f(t, x, u)
            k2 = f(t + h / 2, [xi + h / 2 * ki for xi, ki in zip(x, k1)], u)
            k3 = f(t + h / 2, [xi + h / 2 * ki for xi, ki in zip(x, k2)], u)
            k4 = f(t + h, [xi + h * ki for xi, ki in zip(x, k3)], u)
            x = tuple(xi + h / 6 * (p + 2 * q + 2 * r + s) for xi, p, q, r, s in zip(x, k1, k2, k3, k4))
        return x

    def trim(self) -> TruthTrim:
        """Steady level flight of this truth (constant forces included, waves left out).

        Solves chidot = qdot = xidot = 0 at q = 0 for chi, theta and the elevator
        command (a servo at rest passes the command through; the bias adds to it).

        Raises
        ------
        ModelError
            When no steady state is found.
        """
        e, body = self.effects, self._body

        def residual(z: np.ndarray) -> list[float]:
            chi, theta, u = (float(v) for v in z)
            fz, fm = e.steady_forces(chi, theta, 0.0)
            a = body.accelerations(chi, theta, 0.0, u + e.elevator_bias, fz, fm)
            return [a[0], a[1], body.depth_rate(chi, theta)]

        z, info, ok, text = optimize.fsolve(residual, np.zeros(3), full_output=True, xtol=1e-14)
        if not np.all(np.isfinite(z)) or max(abs(r) for r in residual(z)) > 1e-12 or abs(z[1]) > 1.0:
            raise ModelError(f'vehicle/coefficients: no steady level flight found ({text.strip()})')
        return TruthTrim(float(z[0]), float(z[1]), float(z[2]))


def _check(x: Sequence[float], t: float) -> None:
    names = ('chi', 'theta', 'q')
    for name, value, limit in zip(names, x, _LIMITS):
        if not abs(value) <= limit:
            raise SimulationDiverged(f'truth diverged at t = {t:.3f} s: {name} = {value:.4g} beyond {limit:.4g}', t, name)
    if not all(math.isfinite(v) for v in x):
        raise SimulationDiverged(f'truth diverged at t = {t:.3f} s: a state is not finite', t, 'xi')


# ---------------------------------------------------------------------------- open loop
@dataclass
class TruthTrajectory:
    """An open-loop truth run at the output times.

    Attributes
    ----------
    times : ndarray (N,)
        s.
    states : ndarray (N, 4)
        [chi, theta, q, xi].
    fin : ndarray (N,)
        Fin deflection (rad) acting at each time (after delay, servo and bias).
    outputs : ndarray (N, 2)
        Noise-free measured pitch (rad, bias included) and depth (m).
    """

    times: np.ndarray
    states: np.ndarray
    fin: np.ndarray
    outputs: np.ndarray = field(repr=False)


def integrate(vehicle: Vehicle, coefficients: Mapping[str, float], x0: Sequence[float],
              command_times: Sequence[float], commands: Sequence[float], output_times: Sequence[float] | None = None,
              *, effects: TruthEffects | Sequence[tuple[str, Mapping[str, float]]] | None = None,
              step: float = DEFAULT_STEP, fin0: float | None = None) -> TruthTrajectory:
    """Integrate the truth open loop under a zero-order-held command.

    Parameters
    ----------
    vehicle : Vehicle
    coefficients : mapping
        The 10 coefficients.
    x0 : sequence (4,)
        [chi0, theta0, q0, xi0] at ``command_times[0]``.
    command_times, commands : sequence (K,)
        Control instants (s, increasing) and the command (rad) held from each.
    output_times : sequence (N,), optional
        Increasing times (s) >= ``command_times[0]``; default ``command_times``.
    effects : TruthEffects or list of (name, params), optional
    step : float
        Longest RK4 step (s).
    fin0 : float, optional
        Initial servo output (rad); default ``commands[0]`` (servo at rest).

    Returns
    -------
    TruthTrajectory
    """
    if not isinstance(effects, TruthEffects):
        effects = TruthEffects.from_list(effects or ())
    model = TruthModel(vehicle, coefficients, effects, step)
    command = ZohCommand(command_times, commands)
    if not command.times:
        raise DataError('command_times: need at least one control instant')
    out = np.asarray(command.times if output_times is None else output_times, dtype=float)
    if out.ndim != 1 or out.size == 0 or np.any(np.diff(out) <= 0) or out[0] < command.times[0] - _TIME_TOLERANCE:
        raise DataError('output_times must be increasing and not before command_times[0]')
    x0 = [float(v) for v in x0]
    if len(x0) != 4:
        raise DataError(f'x0 must be [chi0, theta0, q0, xi0], got {len(x0)} values')
    state = (*x0, float(commands[0] if fin0 is None else fin0))
    t = command.times[0]
    rows = []
    for t_out in out.tolist():
        state = model.advance(state, t, t_out, command) if t_out > t else state
        t = max(t, t_out)
        rows.append(state)
    states = np.array(rows)
    delayed = [command.at(ti - effects.delay) for ti in out.tolist()]
    fin = np.array([model.fin_angle(s, u) for s, u in zip(rows, delayed)])
    outputs = np.array([model.measure(s) for s in rows])
    return TruthTrajectory(out, states[:, :4], fin, outputs)


def trim(vehicle: Vehicle, coefficients: Mapping[str, float], effects: TruthEffects | None = None) -> TruthTrim:
    """Steady level flight of the truth; see :meth:`TruthModel.trim`."""
    return TruthModel(vehicle, coefficients, effects).trim()


def linearise(vehicle: Vehicle, coefficients: Mapping[str, float], operating_point: TruthTrim | None = None,
              relative_step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference linearisation of :func:`rhs` about trim (no effects).

    Returns
    -------
    A : ndarray (4, 4)
        d xdot / d x at the operating point.
    B : ndarray (4,)
        d xdot / d fin angle (per rad).
    """
    op = operating_point or trim(vehicle, coefficients)
    x = np.array([op.chi, op.theta, 0.0, 0.0])

    def f(xx: np.ndarray, uu: float) -> np.ndarray:
        return rhs(xx, uu, vehicle, coefficients)

    a = np.empty((4, 4))
    for j in range(4):
        h = relative_step * max(1.0, abs(x[j]))
        dx = np.zeros(4)
        dx[j] = h
        a[:, j] = (f(x + dx, op.elevator) - f(x - dx, op.elevator)) / (2 * h)
    h = relative_step * max(1.0, abs(op.elevator))
    b = (f(x, op.elevator + h) - f(x, op.elevator - h)) / (2 * h)
    return a, b


def discrete_lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: float, period: float) -> np.ndarray:
    """Gain K (4,) of u = -K x for the zero-order-hold discretisation of (A, B) at ``period`` (s)."""
    n = a.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n] = a, b
    phi = linalg.expm(big * period)
    ad, bd = phi[:n, :n], phi[:n, n:]
    p = linalg.solve_discrete_are(ad, bd, q, np.array([[r]]))
    return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)[0]
