"""Closed-loop logs flown on the independent truth (:mod:`vehicle_sysid.testing.truth`).

A :class:`Scenario` says what to fly; :func:`make_log` flies it and returns the log a
vehicle would have written (a :class:`~vehicle_sysid.core.record.Record` without a known
initial state, as from a CSV file) together with the truth behind it.  The vehicle
starts in steady level flight of the truth; a discrete LQR depth autopilot, designed
here on a central-difference linearisation of the truth's Eq. (4) (no effects), feeds
back the true state at every control instant; an identification input is added to its
command, which is clipped at the elevator limit and held until the next instant.
:func:`random_scenario` draws varied scenarios, each replayable from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Mapping, Sequence

import numpy as np

from ..core.coefficients import SEED_TRUE
from ..core.errors import DataError, ModelError
from ..core.record import Record
from ..core.vehicle import SEED_TORPEDO, Vehicle
from ..io.csv_log import write_csv_log
from .truth import DEFAULT_STEP, EFFECT_PARAMETERS, TruthEffects, TruthModel, TruthTrim, ZohCommand, checked_coefficients, discrete_lqr, linearise
from .truth import trim as truth_trim

__all__ = [
    'EXCITATION_KINDS', 'DepthController', 'Scenario', 'GeneratedLog', 'excitation_signal', 'make_log', 'random_effect',
    'random_scenario', 'identifier_windows',
]

EXCITATION_KINDS = ('doublet', '3-2-1-1', 'prbs', 'steps', 'none')
#: Pulse patterns (units, sign) of the deterministic excitations.
_PATTERNS = {'doublet': ((1, 1), (1, -1)), '3-2-1-1': ((3, 1), (2, -1), (1, 1), (1, -1))}
SEED_DEPTH_CHANGE = 20 * 0.3048  # m, the seed's 20-ft depth change


# ---------------------------------------------------------------------------- autopilot
@dataclass(frozen=True)
class DepthController:
    """State-feedback depth autopilot: u = u_trim - K [chi - chi_t, theta - theta_t, q, e_z / l].

    Attributes
    ----------
    gain : ndarray (4,)
        K, per unit of [chi (1/s), theta (rad), q (rad/s), xi (1)].
    operating_point : TruthTrim
        The trim it regulates about (its elevator is the feed-forward).
    length : float
        Vehicle length (m).
    elevator_limit : float
        |command| limit (rad).
    depth_error_limit : float
        The depth error e_z (m) is clipped to this, so big depth changes fly at bounded pitch.
    """

    gain: np.ndarray
    operating_point: TruthTrim
    length: float
    elevator_limit: float = math.radians(20.0)
    depth_error_limit: float = 3.0

    @classmethod
    def design(cls, vehicle: Vehicle, coefficients: Mapping[str, float], period: float,
               operating_point: TruthTrim | None = None, elevator_limit: float = math.radians(20.0)) -> 'DepthController':
        """Discrete LQR at ``period`` (s) on the truth linearised about its effect-free trim.

        Bryson weights: pitch 0.1 rad, pitch rate 0.2 rad/s, depth 1 m, elevator 0.2 rad.
        ``operating_point`` (default the effect-free trim) is what the controller holds.
        """
        if not period > 0:
            raise DataError(f'control period must be positive, got {period!r}')
        nominal = truth_trim(vehicle, coefficients)
        a, b = linearise(vehicle, coefficients, nominal)
        q = np.diag([0.0, 1 / 0.1**2, 1 / 0.2**2, vehicle.length**2])
        gain = discrete_lqr(a, b, q, 1 / 0.2**2, period)
        return cls(gain, operating_point or nominal, vehicle.length, elevator_limit)

    def command(self, x: Sequence[float], depth_setpoint: float) -> float:
        """Elevator command (rad, unclipped) for state ``x`` [chi, theta, q, xi] and setpoint (m)."""
        op, k = self.operating_point, self.gain
        error = x[3] * self.length - depth_setpoint
        error = min(max(error, -self.depth_error_limit), self.depth_error_limit)
        feedback = k[0] * (x[0] - op.chi) + k[1] * (x[1] - op.theta) + k[2] * x[2] + k[3] * error / self.length
        return op.elevator - float(feedback)


# ---------------------------------------------------------------------------- excitation
def excitation_signal(kind: str, amplitude: float, unit: float, *, start: float = 1.0, repeat: float | None = None,
                      duration: float = 600.0, rng: np.random.Generator | None = None) -> Callable[[float], float]:
    """An identification input e(t) (rad), zero before ``start`` (s).

    Parameters
    ----------
    kind : {'doublet', '3-2-1-1', 'prbs', 'steps', 'none'}
        doublet: +A for one unit, -A for one; 3-2-1-1: +A 3 units, -A 2, +A 1, -A 1;
        prbs: +-A, redrawn every unit; steps: levels uniform in [-A, A], each held 2-5 units.
    amplitude : float
        A (rad).
    unit : float
        Pulse unit (s).
    repeat : float, optional
        Restart a doublet / 3-2-1-1 every ``repeat`` s (at least the pattern's length).
    duration : float
        Span (s) the random kinds are drawn for (they hold their last level after).
    rng : numpy Generator
        For prbs and steps.
    """
    if kind not in EXCITATION_KINDS:
        raise ModelError(f'excitation must be one of {", ".join(EXCITATION_KINDS)}, got {kind!r}')
    if not (amplitude >= 0 and unit > 0):
        raise ModelError(f'excitation needs amplitude >= 0 and unit > 0, got {amplitude!r} and {unit!r}')
    if kind == 'none' or amplitude == 0:
        return lambda t: 0.0
    if kind in _PATTERNS:
        return _pattern(_PATTERNS[kind], amplitude, unit, start, repeat)
    rng = rng if rng is not None else np.random.default_rng(0)
    n = int(duration / unit) + 2
    if kind == 'prbs':
        edges, levels = np.arange(n + 1) * unit, rng.choice([-1.0, 1.0], size=n)
    else:
        edges = np.concatenate([[0.0], np.cumsum(rng.integers(2, 6, size=n))]) * unit
        levels = rng.uniform(-1.0, 1.0, size=n)
    return _held(edges, amplitude * levels, start)


def _pattern(pattern: Sequence[tuple[int, int]], amplitude: float, unit: float, start: float,
             repeat: float | None) -> Callable[[float], float]:
    edges = np.cumsum([0] + [n for n, _ in pattern]) * unit
    if repeat is not None and not repeat >= edges[-1]:
        raise ModelError(f'excitation repeat must be at least the pattern length {edges[-1]:g} s, got {repeat!r}')
    signs = [s for _, s in pattern]

    def signal(t: float) -> float:
        k = t - start
        if k < 0 or (repeat is None and k >= edges[-1]):
            return 0.0
        if repeat is not None:
            k = math.fmod(k, repeat)
        i = int(np.searchsorted(edges, k, side='right')) - 1
        return amplitude * signs[i] if i < len(signs) else 0.0

    return signal


def _held(edges: np.ndarray, levels: np.ndarray, start: float) -> Callable[[float], float]:
    def signal(t: float) -> float:
        k = t - start
        if k < 0:
            return 0.0
        i = min(int(np.searchsorted(edges, k, side='right')) - 1, levels.size - 1)
        return float(levels[i])

    return signal


# ---------------------------------------------------------------------------- scenario
@dataclass
class Scenario:
    """What to fly (all SI; angles rad).

    Attributes
    ----------
    vehicle : Vehicle
    coefficients : mapping
        The 10 true coefficients ``Z_wdot ... M_de``.
    duration : float
        s; the log has rows at 0, T, 2T, ... up to ``duration``.
    control_period : float
        T (s): the autopilot's period and the log's row spacing.
    sample_period : float
        Pitch and depth are measured every ``sample_period`` s, a whole multiple of T
        (other rows hold NaN).
    excitation, amplitude, unit, excitation_start, excitation_repeat
        See :func:`excitation_signal` (rad, s).
    depth_change, depth_change_at : float
        The autopilot is commanded ``initial_depth + depth_change`` (m) from
        ``depth_change_at`` (s) on; it holds ``initial_depth`` before.
    initial_depth : float
        m, positive down.
    pitch_noise, depth_noise : float
        Standard deviations of the white Gaussian measurement noise (rad, m).
    effects : sequence of (name, {parameter: value})
        Truth effects, named as in :mod:`vehicle_sysid.core.effects`.
    truth_step : float
        RK4 step of the truth (s).
    seed : int
        Seeds the noise (``default_rng(seed)``) and the random excitations.
    elevator_limit : float
        |elevator| limit (rad).
    name : str
        The record's name.
    speed_variation, speed_period : float
        The forward speed U(t) = U (1 + speed_variation sin(2 pi t / speed_period)) (m/s;
        0: constant); the log's ``speed`` holds it at the rows.
    """

    vehicle: Vehicle = SEED_TORPEDO
    coefficients: Mapping[str, float] = field(default_factory=lambda: dict(SEED_TRUE))
    duration: float = 30.0
    control_period: float = 0.05
    sample_period: float = 0.05
    excitation: str = 'prbs'
    amplitude: float = 0.05
    unit: float = 0.5
    excitation_start: float = 1.0
    excitation_repeat: float | None = None
    depth_change: float = SEED_DEPTH_CHANGE
    depth_change_at: float = 0.0
    initial_depth: float = 10.0
    pitch_noise: float = 5e-4
    depth_noise: float = 5e-3
    effects: Sequence[tuple[str, Mapping[str, float]]] = ()
    truth_step: float = DEFAULT_STEP
    seed: int = 0
    elevator_limit: float = math.radians(20.0)
    name: str = 'generated'
    speed_variation: float = 0.0
    speed_period: float = 40.0

    def __post_init__(self) -> None:
        self.coefficients = checked_coefficients(self.coefficients)
        self.effects = tuple((str(n), dict(p)) for n, p in self.effects)
        TruthEffects.from_list(self.effects)  # validates names and values
        for label in ('duration', 'control_period', 'sample_period', 'truth_step', 'elevator_limit'):
            value = getattr(self, label)
            if not (isinstance(value, (int, float)) and 0 < value < math.inf):
                raise DataError(f'scenario: {label} must be a positive number, got {value!r}')
        if not (isinstance(self.speed_variation, (int, float)) and 0 <= self.speed_variation < 0.9):
            raise DataError(f'scenario: speed_variation must be from 0 to 0.9 (a fraction of U), got {self.speed_variation!r}')
        if not (isinstance(self.speed_period, (int, float)) and 0 < self.speed_period < math.inf):
            raise DataError(f'scenario: speed_period must be a positive number of seconds, got {self.speed_period!r}')
        for label in ('pitch_noise', 'depth_noise'):
            if not getattr(self, label) >= 0:
                raise DataError(f'scenario: {label} must be >= 0, got {getattr(self, label)!r}')
        if self.duration < self.control_period:
            raise DataError(f'scenario: duration {self.duration!r} s is shorter than one control period')
        ratio = self.sample_period / self.control_period
        if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
            raise DataError(f'scenario: sample_period {self.sample_period!r} s is not a whole multiple of control_period {self.control_period!r} s')
        excitation_signal(self.excitation, self.amplitude, self.unit, repeat=self.excitation_repeat)  # validates

    @property
    def sample_every(self) -> int:
        """Measured rows are every n-th control row."""
        return int(round(self.sample_period / self.control_period))

    @property
    def times(self) -> np.ndarray:
        """Row times (s), shape (N,)."""
        n = int(math.floor(self.duration / self.control_period + 1e-9))
        return np.arange(n + 1) * self.control_period

    def truth_effects(self) -> TruthEffects:
        return TruthEffects.from_list(self.effects)

    def speed(self, t: float) -> float:
        """Forward speed (m/s) at time ``t`` (s)."""
        return self.vehicle.speed * (1.0 + self.speed_variation * math.sin(2 * math.pi * t / self.speed_period))


@dataclass
class GeneratedLog:
    """A flown scenario: the log and the truth behind it.

    Attributes
    ----------
    scenario : Scenario
    record : Record
        time, elevator (every row), pitch and depth (NaN where not measured); no
        initial state, as a CSV log.
    initial_state : ndarray (4,)
        True [chi0 (1/s), theta0 (rad), q0 (rad/s), xi0 (1)] at the first row.
    coefficients : dict
        True coefficients.
    effect_parameters : dict
        ``{effect: {parameter: value}}`` of the truth's effects.
    states : ndarray (N, 4)
        True states at the rows.
    fin : ndarray (N,)
        True fin deflection (rad) at the rows (after delay, servo and bias).
    true_outputs : ndarray (N, 2)
        Noise-free measured pitch (rad, sensor bias included) and depth (m) at every row.
    operating_point : TruthTrim
        The truth's trim the log starts in.
    speed : ndarray (N,)
        True forward speed (m/s) at the rows (the record does not carry it: give it with
        ``dataclasses.replace(log.record, speed=log.speed)`` to fit with the speed).
    """

    scenario: Scenario
    record: Record
    initial_state: np.ndarray
    coefficients: dict[str, float]
    effect_parameters: dict[str, dict[str, float]]
    states: np.ndarray = field(repr=False)
    fin: np.ndarray = field(repr=False)
    true_outputs: np.ndarray = field(repr=False)
    operating_point: TruthTrim | None = None
    speed: np.ndarray | None = field(default=None, repr=False)

    def to_csv(self, path: str | Path, decimals: int | None = None) -> None:
        """Write the record as the package's CSV log (time, elevator, pitch, depth; empty = not measured)."""
        write_csv_log(path, self.record, decimals)


# ---------------------------------------------------------------------------- flying
def make_log(scenario: Scenario) -> GeneratedLog:
    """Fly ``scenario`` on the truth; deterministic for a given scenario (its seed included).

    Raises
    ------
    SimulationDiverged
        When the closed loop leaves the model's range.
    ModelError
        When the truth has no steady level flight to start from.
    """
    s = scenario
    effects = s.truth_effects()
    truth = TruthModel(s.vehicle, s.coefficients, effects, s.truth_step, speed=s.speed if s.speed_variation else None)
    start = truth.trim()
    controller = DepthController.design(s.vehicle, s.coefficients, s.control_period, start, s.elevator_limit)
    excite = excitation_signal(s.excitation, s.amplitude, s.unit, start=s.excitation_start, repeat=s.excitation_repeat,
                               duration=s.duration, rng=np.random.default_rng([s.seed, 1]))
    times = s.times
    states, elevator, fin = _fly(truth, controller, excite, times, start, s)
    true_outputs = np.array([truth.measure(x) for x in states])
    rng = np.random.default_rng(s.seed)
    measured = true_outputs + rng.standard_normal(true_outputs.shape) * np.array([s.pitch_noise, s.depth_noise])
    measured[np.arange(times.size) % s.sample_every != 0] = np.nan
    record = Record(times, elevator, measured[:, 0], measured[:, 1], initial_state=None, name=s.name)
    return GeneratedLog(s, record, states[0, :4].copy(), dict(s.coefficients), effects.parameters(),
                        states[:, :4], fin, true_outputs, start, np.array([s.speed(t) for t in times]))


def identifier_windows(record: Record, length: float = 5.0, step: float = 2.5) -> Iterator[Record]:
    """``record`` cut as the identifier node's windows are: ``length`` s ending every
    ``step`` s, each with its own time origin (its rows' times from 0)."""
    for end in np.arange(length, record.time[-1] + 1e-9, step):
        keep = (record.time >= end - length - 1e-9) & (record.time <= end + 1e-9)
        t0 = float(record.time[keep][0])
        yield Record(record.time[keep] - t0, record.elevator[keep], record.pitch[keep], record.depth[keep], time_origin=t0)


def _fly(truth: TruthModel, controller: DepthController, excite: Callable[[float], float], times: np.ndarray,
         start: TruthTrim, s: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States (N, 5), elevator commands (N,) and fin angles (N,) at the rows."""
    x = (start.chi, start.theta, 0.0, s.initial_depth / s.vehicle.length, start.elevator)
    # steady flight before the log: what a delayed fin still receives during the first `delay` s
    command = ZohCommand([float(times[0]) - 1e6], [start.elevator])
    delay = truth.effects.delay
    states, elevator, fin = [], [], []
    limit = s.elevator_limit
    for i, t in enumerate(times.tolist()):
        setpoint = s.initial_depth + (s.depth_change if t >= s.depth_change_at else 0.0)
        u = controller.command(x, setpoint) + excite(t)
        u = min(max(u, -limit), limit)
        command.append(t, u)
        states.append(x)
        elevator.append(u)
        fin.append(truth.fin_angle(x, command.at(t - delay)))
        if i + 1 < times.size:
            x = truth.advance(x, t, float(times[i + 1]), command)
    return np.array(states), np.array(elevator), np.array(fin)


# ---------------------------------------------------------------------------- random
_CONTROL_RATES = (10.0, 12.5, 20.0, 25.0, 40.0, 50.0)  # Hz, periods exact in decimal


def random_scenario(rng: np.random.Generator, vehicle: Vehicle = SEED_TORPEDO,
                    coefficients: Mapping[str, float] | None = None, *, duration_range: tuple[float, float] = (6.0, 120.0),
                    effect_probability: float = 0.5, effect_names: Sequence[str] = tuple(EFFECT_PARAMETERS),
                    name: str = 'random') -> Scenario:
    """Draw a scenario.

    Duration log-uniform in ``duration_range`` (s); excitation kind uniform over
    :data:`EXCITATION_KINDS`, amplitude 0.02-0.08 rad, unit 0.3-1.5 s (a doublet or
    3-2-1-1 repeats in logs over 20 s); control rate from 10, 12.5, 20, 25, 40 or 50 Hz;
    measurement rate 5 Hz up to the control rate (a whole divisor of it); noise
    log-uniform 0.0002-0.002 rad (pitch) and 0.002-0.03 m (depth); a depth change of
    1-8 m either way early in the log; with probability ``effect_probability`` one
    effect of ``effect_names`` sized from barely visible to large (:func:`random_effect`).
    The scenario's own ``seed`` is drawn too, so ``make_log(scenario)`` replays it.
    """
    coefficients = dict(SEED_TRUE if coefficients is None else coefficients)
    lo, hi = duration_range
    if not 0 < lo <= hi:
        raise DataError(f'duration_range must be 0 < low <= high, got {duration_range!r}')
    rate = float(rng.choice(_CONTROL_RATES))
    period = 1.0 / rate
    duration = round(_log_uniform(rng, lo, hi) / period) * period
    duration = max(duration, period)
    every = int(rng.integers(1, int(rate // 5) + 1))
    kind = str(rng.choice(EXCITATION_KINDS))
    unit = float(rng.uniform(0.3, 1.5))
    start = float(min(rng.uniform(0.5, 2.0), duration / 3))
    repeat = None
    if kind in _PATTERNS and duration > 20:
        repeat = sum(n for n, _ in _PATTERNS[kind]) * unit * float(rng.uniform(2.0, 4.0))
    effects: tuple = ()
    if effect_names and rng.uniform() < effect_probability:
        effects = (random_effect(rng, str(rng.choice(list(effect_names))), vehicle),)
    return Scenario(
        vehicle=vehicle, coefficients=coefficients, duration=duration, control_period=period,
        sample_period=every * period, excitation=kind, amplitude=float(rng.uniform(0.02, 0.08)), unit=unit,
        excitation_start=start, excitation_repeat=repeat,
        depth_change=float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 8.0)),
        depth_change_at=float(rng.uniform(0.0, 0.25 * duration)),
        pitch_noise=_log_uniform(rng, 2e-4, 2e-3), depth_noise=_log_uniform(rng, 2e-3, 3e-2),
        effects=effects, seed=int(rng.integers(0, 2**31 - 1)), name=name,
    )


def random_effect(rng: np.random.Generator, name: str, vehicle: Vehicle = SEED_TORPEDO) -> tuple[str, dict[str, float]]:
    """One effect with a size from barely visible to large (ranges in the code, SI)."""
    sign = float(rng.choice([-1.0, 1.0]))
    w = vehicle.W
    if name == 'quadratic_drag':
        k = _log_uniform(rng, 0.1, 4.0)
        return name, {'Z_wabsw': -0.5 * k, 'M_wabsw': 0.2 * k, 'Z_qabsq': -0.05 * k, 'M_qabsq': -0.02 * k}
    if name == 'actuator_lag':
        return name, {'tau_servo': _log_uniform(rng, 0.03, 0.3)}
    if name == 'actuator_delay':
        return name, {'delay': _log_uniform(rng, 0.01, 0.25)}
    if name == 'elevator_bias':
        return name, {'elevator_bias': sign * _log_uniform(rng, 0.002, 0.04)}
    if name == 'pitch_sensor_bias':
        return name, {'pitch_bias': sign * _log_uniform(rng, 0.001, 0.03)}
    if name == 'buoyancy_offset':
        return name, {'delta_WB': sign * w * _log_uniform(rng, 0.002, 0.06)}
    if name == 'periodic_disturbance':
        z, phase_z, phase_m = w * _log_uniform(rng, 0.005, 0.06), rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi)
        m = 0.25 * z
        return name, {'Z_wave_c': z * math.cos(phase_z), 'Z_wave_s': z * math.sin(phase_z), 'M_wave_c': m * math.cos(phase_m),
                      'M_wave_s': m * math.sin(phase_m), 'omega_wave': float(rng.uniform(0.3, 3.0))}
    raise ModelError(f'effect: unknown effect {name!r}; known: {", ".join(EFFECT_PARAMETERS)}')


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
