"""Library of candidate effects: physically named extensions of the pitch-plane model.

Each is an :class:`~vehicle_sysid.core.effect_base.Effect` with analytic derivatives, so
the estimator fits its parameters (and their standard errors) exactly like the
hydrodynamic coefficients.  Forces are in the units of the r.h.s. of Eq. (4a-b) (s^-2,
i.e. divided by rho l^4 for heave and rho l^5 for pitch, like the paper's terms).

========================  ==================================================  =============================
name                      physics                                             parameters (unit)
========================  ==================================================  =============================
``quadratic_drag``        cross-flow drag, (1/2) Z_w|w| chi|chi| etc.         Z_wabsw, M_wabsw, Z_qabsq, M_qabsq (1)
``actuator_lag``          first-order elevator servo                          tau_servo (s)
``actuator_delay``        pure transport delay of the command                 delay (s)
``elevator_bias``         fin zero offset                                     elevator_bias (rad)
``pitch_sensor_bias``     constant offset on measured pitch                   pitch_bias (rad)
``buoyancy_offset``       W - B differs from the declared value               delta_WB (s^-2)
``periodic_disturbance``  sinusoidal heave force and pitch moment             Z_wave_c, Z_wave_s, M_wave_c, M_wave_s (s^-2), omega_wave (rad/s)
========================  ==================================================  =============================

``actuator_delay`` with a zero-order hold averages the held command over each delayed
RK4 step (exact at whole steps, differentiable in between, the base model at 0).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .effect_base import Effect
from .errors import ModelError

__all__ = [
    'QuadraticDrag', 'ActuatorLag', 'ActuatorDelay', 'ElevatorBias', 'PitchSensorBias', 'BuoyancyOffset',
    'PeriodicDisturbance', 'EFFECT_LIBRARY', 'VISIBLE_EXAMPLES', 'make_effect',
]


# The scalar twins of the effects' hooks: plain float functions, so that the unrolled RK4
# calls them directly and numba compiles them into its loop (core/kernel.py).
def quadratic_drag_forces(t, chi, theta, q, delta, p):
    """(heave force, pitch moment) of :class:`QuadraticDrag` at one point."""
    cc, qq = chi * abs(chi), q * abs(q)
    return 0.5 * (p[0] * cc + p[2] * qq), 0.5 * (p[1] * cc + p[3] * qq)


def first_order_servo(u, s, p):
    """d fin/dt of :class:`ActuatorLag` (tau = p[0] > 0, checked by the callers)."""
    return (u - s) / p[0]


def first_order_settle(values, decay, spans, tau):
    """(fin angle, its derivative with respect to tau) of :class:`ActuatorLag`'s servo
    after the held ``values`` (n + 1), from rest at the first, with ``decay`` = exp(-span /
    tau) and ``spans`` (n) the intervals: exact for a zero-order hold."""
    s, ds = values[0], 0.0
    for i in range(len(decay)):
        u, a, span = values[i], decay[i], spans[i]
        s, ds = u + (s - u) * a, ds * a + (s - u) * a * span / tau**2
    return s, ds


def buoyancy_offset_forces(t, chi, theta, q, delta, p):
    """(heave force, pitch moment) of :class:`BuoyancyOffset` at one point."""
    return p[0] * math.cos(theta), 0.0


def periodic_disturbance_forces(t, chi, theta, q, delta, p):
    """(heave force, pitch moment) of :class:`PeriodicDisturbance` at time ``t``."""
    c, s = math.cos(p[4] * t), math.sin(p[4] * t)
    return p[0] * c + p[1] * s, p[2] * c + p[3] * s


# Their derivatives at one point, for the compiled sensitivities of core/kernel.py: each
# writes d(heave force, pitch moment)/d(chi, theta, q) into ``dx`` (2, 3) and /d its own
# parameters into ``dp`` (2, >= its count), and returns the forces (the scalar twins of
# the derivatives the effects' ``forces`` methods return; tests/core/test_kernel.py
# checks the two against each other).
def quadratic_drag_jacobian(t, chi, theta, q, delta, p, dx, dp):
    ac, aq = abs(chi), abs(q)
    cc, qq = chi * ac, q * aq
    dx[0, 0], dx[0, 1], dx[0, 2] = p[0] * ac, 0.0, p[2] * aq
    dx[1, 0], dx[1, 1], dx[1, 2] = p[1] * ac, 0.0, p[3] * aq
    dp[0, 0], dp[0, 1], dp[0, 2], dp[0, 3] = 0.5 * cc, 0.0, 0.5 * qq, 0.0
    dp[1, 0], dp[1, 1], dp[1, 2], dp[1, 3] = 0.0, 0.5 * cc, 0.0, 0.5 * qq
    return 0.5 * (p[0] * cc + p[2] * qq), 0.5 * (p[1] * cc + p[3] * qq)


def buoyancy_offset_jacobian(t, chi, theta, q, delta, p, dx, dp):
    ct = math.cos(theta)
    dx[0, 0], dx[0, 1], dx[0, 2] = 0.0, -p[0] * math.sin(theta), 0.0
    dx[1, 0], dx[1, 1], dx[1, 2] = 0.0, 0.0, 0.0
    dp[0, 0], dp[1, 0] = ct, 0.0
    return p[0] * ct, 0.0


def periodic_disturbance_jacobian(t, chi, theta, q, delta, p, dx, dp):
    c, s = math.cos(p[4] * t), math.sin(p[4] * t)
    for i in range(3):
        dx[0, i], dx[1, i] = 0.0, 0.0
    dp[0, 0], dp[0, 1], dp[0, 2], dp[0, 3], dp[0, 4] = c, s, 0.0, 0.0, t * (-p[0] * s + p[1] * c)
    dp[1, 0], dp[1, 1], dp[1, 2], dp[1, 3], dp[1, 4] = 0.0, 0.0, c, s, t * (-p[2] * s + p[3] * c)
    return p[0] * c + p[1] * s, p[2] * c + p[3] * s


class QuadraticDrag(Effect):
    name = 'quadratic_drag'
    parameter_names = ('Z_wabsw', 'M_wabsw', 'Z_qabsq', 'M_qabsq')
    default_parameters = (0.0, 0.0, 0.0, 0.0)
    # a small drag opposing heave and pitching (the cross terms' signs depend on the hull):
    # from zero drag the base fit's optimum is flat along the drag to first order
    starting_points = ((-0.1, 0.0, 0.0, -0.01),)
    description = 'cross-flow drag quadratic in heave speed and pitch rate'

    def forces(self, t, x, delta, p, vehicle):
        chi, q = x[:, 0], x[:, 2]
        cc, qq = chi * np.abs(chi), q * np.abs(q)
        k = x.shape[0]
        f = np.stack([0.5 * (p[0] * cc + p[2] * qq), 0.5 * (p[1] * cc + p[3] * qq)], axis=1)
        dfdx = np.zeros((k, 2, 4))
        dfdx[:, 0, 0] = p[0] * np.abs(chi)
        dfdx[:, 1, 0] = p[1] * np.abs(chi)
        dfdx[:, 0, 2] = p[2] * np.abs(q)
        dfdx[:, 1, 2] = p[3] * np.abs(q)
        dfdp = np.zeros((k, 2, 4))
        dfdp[:, 0, 0] = dfdp[:, 1, 1] = 0.5 * cc
        dfdp[:, 0, 2] = dfdp[:, 1, 3] = 0.5 * qq
        return f, dfdx, np.zeros((k, 2)), dfdp


    scalar_forces = compiled_twin = staticmethod(quadratic_drag_forces)

#: Time constants after which a first-order servo has forgotten where it started.
SETTLED_AFTER = 60.0


class ActuatorLag(Effect):
    """First-order servo.  Its time constant must be well above the RK4 step (``max_step``,
    0.05 s by default): at tau = 0.019 s (|h / tau| = 2.7, near RK4's stability edge) the
    fixed-step integration no longer represents the servo, and such a log was traced to
    an ``actuator_delay`` of 0.020 s instead (``bench_diagnose.py --power``).  Use a
    smaller ``max_step`` for faster servos."""

    name = 'actuator_lag'
    parameter_names = ('tau_servo',)
    default_parameters = (0.05,)  # tau = 0 is no lag, but not a valid state equation
    starting_points = ((0.12,), (0.3,))
    state_names = ('fin',)
    description = 'first-order elevator servo: d fin/dt = (command - fin) / tau'

    def servo(self, u, s, p):
        tau = p[0]
        if not tau > 0:
            msg = f'actuator_lag: tau_servo must be positive, got {tau:g}'
            raise ModelError(msg)
        err = u - s
        n = np.shape(s)[0]
        return err / tau, np.full(n, 1 / tau), np.full(n, -1 / tau), (-err / tau**2)[:, None]


    def settle(self, times: np.ndarray, values: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Fin angle after the held commands ``values`` at ``times`` (the last row is the
        start being settled), from rest at the first command, and its derivative (1,) with
        respect to tau_servo: exact for a zero-order hold."""
        tau = float(p[0])
        if times.size < 2 or not tau > 0:
            return float(values[-1]), np.zeros(1)
        # what happened more than SETTLED_AFTER time constants before has decayed below
        # round-off (e^-60 = 9e-27): start there at rest, not at the log's first row (a
        # late segment of a 2-minute log would replay thousands of rows at every evaluation)
        first = max(int(np.searchsorted(times, times[-1] - SETTLED_AFTER * tau)) - 1, 0)
        times, values = times[first:], values[first:]
        spans = np.diff(times)
        from . import kernel  # noqa: PLC0415 (kernel imports this module)

        s, ds = kernel.settle_first_order(np.asarray(values, dtype=float), np.exp(-spans / tau), spans, tau)
        return s, np.array([ds])

    def scalar_servo(self, u, s, p):
        if not p[0] > 0:
            msg = f'actuator_lag: tau_servo must be positive, got {p[0]:g}'
            raise ModelError(msg)
        return first_order_servo(u, s, p)

    compiled_twin = staticmethod(first_order_servo)

class ActuatorDelay(Effect):
    """The fins act on the command issued ``delay`` seconds earlier.

    With a zero-order hold the fins see, over each RK4 step [t_j, t_j + h], the held
    command averaged over the delayed step [t_j - delay, t_j + h - delay].  That is an
    exact transport delay when the delay is a whole number of steps, blends the two
    neighbouring commands in between (so the fit has a derivative to follow; the command's
    integral over every step stays exact, so only where in the step the switch falls is
    lost), and is the base model itself at delay 0.  With a linear hold the fins read the
    interpolated command at t - delay.  Before the first logged row the first command is assumed.
    """

    name = 'actuator_delay'
    parameter_names = ('delay',)
    default_parameters = (0.0,)
    starting_points = ((0.06,), (0.15,))
    description = 'the fins act on the command issued delay seconds earlier'

    def command(self, t, interval, signal, p):
        ts, vs = signal.times, signal.values
        d = float(p[0])
        if signal.hold == 'linear':
            shifted = np.clip(np.asarray(t, dtype=float) - d, ts[0], ts[-1])
            u = np.interp(shifted, ts, vs)
            i = np.clip(np.searchsorted(ts, shifted, side='left') - 1, 0, ts.size - 2)  # slope as the delay grows
            slope = (vs[i + 1] - vs[i]) / (ts[i + 1] - ts[i])
            inside = (np.asarray(t) - d > ts[0]) & (np.asarray(t) - d < ts[-1])
            return u, (-slope * inside)[:, None]
        # integral of the held command from ts[0], linear beyond both ends
        cumulative = np.concatenate([[0.0], np.cumsum(vs[:-1] * np.diff(ts))])

        def held(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            k = np.clip(np.searchsorted(ts, s, side='right') - 1, 0, ts.size - 1)
            # the derivative as the delay grows (s moving back): at a row the command held
            # before it; the one after it made d = 0 a false minimum for d > 0 (a fit started
            # there saw only the slope towards negative delays and stopped)
            before = np.clip(np.searchsorted(ts, s, side='left') - 1, 0, ts.size - 1)
            return cumulative[k] + vs[k] * (s - ts[k]), vs[before]

        a, b = interval[:, 0] - d, interval[:, 1] - d
        c_a, u_a = held(a)
        c_b, u_b = held(b)
        width = b - a
        return (c_b - c_a) / width, ((u_a - u_b) / width)[:, None]


class ElevatorBias(Effect):
    name = 'elevator_bias'
    parameter_names = ('elevator_bias',)
    default_parameters = (0.0,)
    starting_points = ((0.01,), (-0.01,))
    description = 'fin zero offset added to the commanded angle'

    def fin_offset(self, p):
        return float(p[0]), np.ones(1)


class PitchSensorBias(Effect):
    name = 'pitch_sensor_bias'
    parameter_names = ('pitch_bias',)
    default_parameters = (0.0,)
    starting_points = ((0.01,), (-0.01,))
    description = 'constant offset on the measured pitch'

    def output_offset(self, p):
        return np.array([p[0], 0.0]), np.array([[1.0], [0.0]])


class BuoyancyOffset(Effect):
    name = 'buoyancy_offset'
    parameter_names = ('delta_WB',)
    default_parameters = (0.0,)
    starting_points = ((0.001,), (-0.001,))
    description = 'weight minus buoyancy differs from the declared value (heave force at the CB)'

    def forces(self, t, x, delta, p, vehicle):
        k = x.shape[0]
        theta = x[:, 1]
        f = np.zeros((k, 2))
        f[:, 0] = p[0] * np.cos(theta)
        dfdx = np.zeros((k, 2, 4))
        dfdx[:, 0, 1] = -p[0] * np.sin(theta)
        dfdp = np.zeros((k, 2, 1))
        dfdp[:, 0, 0] = np.cos(theta)
        return f, dfdx, np.zeros((k, 2)), dfdp


    scalar_forces = compiled_twin = staticmethod(buoyancy_offset_forces)

class PeriodicDisturbance(Effect):
    """Sinusoidal heave force and pitch moment; the angular frequency is a parameter too.

    Parameters
    ----------
    omega : float
        Starting angular frequency (rad/s), usually the peak of the residual spectrum;
        it is refined with the amplitudes (``omega_wave``).
    """

    name = 'periodic_disturbance'
    parameter_names = ('Z_wave_c', 'Z_wave_s', 'M_wave_c', 'M_wave_s', 'omega_wave')
    description = 'wave-like sinusoidal heave force and pitch moment'
    scanned = 'omega_wave'

    def __init__(self, omega: float = 1.0) -> None:
        if not (omega > 0 and math.isfinite(omega)):
            msg = f'periodic_disturbance: omega must be a positive angular frequency, got {omega!r}'
            raise ModelError(msg)
        self.omega = float(omega)
        self.default_parameters = (0.0, 0.0, 0.0, 0.0, self.omega)

    def forces(self, t, x, delta, p, vehicle):
        k = x.shape[0]
        t = np.asarray(t, dtype=float)
        c, s = np.cos(p[4] * t), np.sin(p[4] * t)
        f = np.stack([p[0] * c + p[1] * s, p[2] * c + p[3] * s], axis=1)
        dfdp = np.zeros((k, 2, 5))
        dfdp[:, 0, 0] = dfdp[:, 1, 2] = c
        dfdp[:, 0, 1] = dfdp[:, 1, 3] = s
        dfdp[:, 0, 4] = t * (-p[0] * s + p[1] * c)
        dfdp[:, 1, 4] = t * (-p[2] * s + p[3] * c)
        return f, np.zeros((k, 2, 4)), np.zeros((k, 2)), dfdp

    scalar_forces = compiled_twin = staticmethod(periodic_disturbance_forces)

    def __repr__(self) -> str:
        return f'PeriodicDisturbance(omega={self.omega:g})'


#: Parameter values at which each effect, undeclared, leaves a visibly non-white residual
#: in a 30-s closed-loop PRBS log of the seed torpedo with 5e-4 rad / 5e-3 m noise
#: (the tracing tests and benchmarks/bench_diagnose.py use them as the truth).
VISIBLE_EXAMPLES: dict[str, dict[str, float]] = {
    'quadratic_drag': {'Z_wabsw': -0.5, 'M_wabsw': 0.2, 'Z_qabsq': -0.05, 'M_qabsq': -0.02},
    'actuator_lag': {'tau_servo': 0.15},
    'actuator_delay': {'delay': 0.12},
    'elevator_bias': {'elevator_bias': 0.02},
    'pitch_sensor_bias': {'pitch_bias': 0.01},
    'buoyancy_offset': {'delta_WB': 0.002},
    'periodic_disturbance': {'Z_wave_c': 0.002, 'Z_wave_s': -0.001, 'M_wave_c': 0.0005, 'M_wave_s': 0.0003, 'omega_wave': 2.0},
}

EFFECT_LIBRARY: dict[str, type[Effect]] = {
    cls.name: cls
    for cls in (QuadraticDrag, ActuatorLag, ActuatorDelay, ElevatorBias, PitchSensorBias, BuoyancyOffset, PeriodicDisturbance)
}


def make_effect(name: str, **options: Any) -> Effect:
    """An effect of the library by name (``options`` e.g. ``omega`` for periodic_disturbance)."""
    try:
        cls = EFFECT_LIBRARY[name]
    except KeyError:
        msg = f'unknown effect {name!r}; the library has {", ".join(EFFECT_LIBRARY)}'
        raise ModelError(msg) from None
    return cls(**options)
