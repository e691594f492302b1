"""A depth autopilot and closed-loop simulation, to generate identification manoeuvres.

The seed paper's Fig. 2 elevator history came from "an autopilot model" it does not
describe.  Ours is a discrete LQR state feedback (20 Hz, zero-order hold) designed on
the model linearised about trim, with Bryson weights (pitch 0.1 rad, pitch rate
0.2 rad/s, depth 1 m, elevator 0.2 rad), a depth error clipped so that large depth
changes are flown at bounded pitch, and an elevator limit.  It stabilises the
open-loop unstable seed torpedo and flies the seed's 20-ft (6.096 m) depth change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import linalg
from scipy import signal as sps

from .errors import ModelError
from .linear import Trim, linearise, trim
from .model import PitchPlaneModel
from .record import Record
from .simulation import InputSignal, simulate

__all__ = ['DepthAutopilot', 'ClosedLoopRun', 'simulate_closed_loop', 'SEED_DEPTH_CHANGE_M']

SEED_DEPTH_CHANGE_M = 20 * 0.3048  # the seed's 20-ft relative depth command


class DepthAutopilot:
    """Discrete LQR depth/pitch controller.

    Parameters
    ----------
    model : PitchPlaneModel
        Design model (usually the nominal one).
    p : ndarray
        Its parameters.
    period : float
        Control period (s).
    elevator_limit : float
        |elevator| limit (rad).
    depth_error_limit : float
        The depth error fed back is clipped to this (m).
    """

    def __init__(
        self,
        model: PitchPlaneModel,
        p: np.ndarray,
        period: float = 0.05,
        elevator_limit: float = math.radians(20.0),
        depth_error_limit: float = 3.0,
    ) -> None:
        if not (period > 0 and elevator_limit > 0 and depth_error_limit > 0):
            msg = 'autopilot: period, elevator_limit and depth_error_limit must be positive'
            raise ModelError(msg)
        self.model = model
        self.period = period
        self.elevator_limit = elevator_limit
        self.depth_error_limit = depth_error_limit
        self.trim: Trim = trim(model, p)
        a, b, _ = linearise(model, p, self.trim)
        # design on the rigid-body states only (a servo state, if any, is ignored)
        a, b = a[:4, :4], b[:4]
        length = model.vehicle.length
        q = np.diag([0.0, 1 / 0.1**2, 1 / 0.2**2, (length / 1.0) ** 2])
        r = np.array([[1 / 0.2**2]])
        ad, bd, *_ = sps.cont2discrete((a, b, np.eye(4), np.zeros((4, 1))), period)
        x = linalg.solve_discrete_are(ad, bd, q, r)
        self.gain = np.linalg.solve(r + bd.T @ x @ bd, bd.T @ x @ ad)[0]

    def command(self, x: np.ndarray, depth_setpoint: float) -> float:
        """Elevator (rad) for rigid-body state ``x`` [chi, theta, q, xi] and setpoint (m)."""
        length = self.model.vehicle.length
        depth_error = float(np.clip(x[3] * length - depth_setpoint, -self.depth_error_limit, self.depth_error_limit))
        err = np.array([x[0] - self.trim.chi, x[1] - self.trim.theta, x[2], depth_error / length])
        u = self.trim.elevator - float(self.gain @ err)
        return float(np.clip(u, -self.elevator_limit, self.elevator_limit))


@dataclass
class ClosedLoopRun:
    """A closed-loop simulation: the record a logger would keep, plus the true states."""

    record: Record
    states: np.ndarray
    true_outputs: np.ndarray


def simulate_closed_loop(
    truth: PitchPlaneModel,
    p_true: np.ndarray,
    autopilot: DepthAutopilot,
    duration: float,
    *,
    depth_change: float = SEED_DEPTH_CHANGE_M,
    depth_change_at: float = 0.0,
    excitation: Callable[[float], float] | None = None,
    noise_std: Sequence[float] = (0.0, 0.0),
    sample_every: int = 1,
    decimals: int | None = None,
    seed: int = 0,
    name: str = 'closed loop',
    truth_step: float | None = None,
) -> ClosedLoopRun:
    """Fly ``autopilot`` on ``truth`` from trim, commanding ``depth_change`` (m) at ``depth_change_at`` (s).

    Parameters
    ----------
    depth_change_at : float
        When the new depth is commanded; before, the autopilot holds the start depth (a
        log that starts in steady flight, as logs usually do).
    excitation : callable(t) -> rad, optional
        Added to the autopilot's command (identification input).
    noise_std : (pitch rad, depth m)
        White Gaussian measurement noise.
    sample_every : int
        Pitch and depth are recorded on every n-th row (others left missing); the
        elevator on every row.
    decimals : int, optional
        Round recorded measurements (the seed kept four decimals).
    truth_step : float, optional
        Largest RK4 step (s) of the truth between control updates; default the control
        period (the identifier's own integration: finer steps make a truth it did not make).
    """
    dt = autopilot.period
    step = dt if truth_step is None else float(truth_step)
    if not (0 < step <= dt):
        raise ModelError(f'truth_step must be positive and at most the control period {dt:g} s, got {truth_step!r}')
    n = int(round(duration / dt)) + 1
    times = np.arange(n) * dt
    op = trim(truth, p_true)
    x = truth.initial_state(op.state, op.elevator)
    states = np.empty((n, truth.n_states))
    elevator = np.empty(n)
    looks_back = any('command' in e.hooks() for e in truth.effects)
    for i in range(n):
        states[i] = x
        u = autopilot.command(x[:4], depth_change if times[i] >= depth_change_at else 0.0)
        if excitation is not None:
            u = float(np.clip(u + excitation(times[i]), -autopilot.elevator_limit, autopilot.elevator_limit))
        elevator[i] = u
        if i + 1 < n:
            # effects that look back (a delay) read the whole command history, held after now
            history = InputSignal(np.append(times[: i + 1], times[i + 1]), np.append(elevator[: i + 1], u)) if looks_back else None
            seg = simulate(truth, p_true, np.array([times[i], times[i + 1]]), np.array([u, u]), x, max_step=step,
                           command_history=history)
            x = seg.states[-1]
    true_outputs = truth.outputs(states, p_true)
    rng = np.random.default_rng(seed)
    measured = true_outputs + rng.normal(size=true_outputs.shape) * np.asarray(noise_std, dtype=float)
    if decimals is not None:
        measured = np.round(measured, decimals)
    keep = (np.arange(n) % sample_every) == 0
    measured[~keep] = np.nan
    record = Record(times, elevator, measured[:, 0], measured[:, 1], initial_state=states[0, :4].copy(), name=name)
    return ClosedLoopRun(record, states, true_outputs)
