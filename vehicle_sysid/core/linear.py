"""Trim, linearisation and the linear summary of an identified model.

The summary has the form the seed's Appendix (Eqs. A22-A23) uses: transfer functions
from elevator to pitch and to depth, the characteristic polynomial (leading
coefficient 1) with its roots, and a stability verdict.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, signal

from .errors import ModelError
from .model import PitchPlaneModel

__all__ = ['Trim', 'trim', 'linearise', 'LinearSummary', 'linear_summary']


@dataclass(frozen=True)
class Trim:
    """Steady straight, constant-depth flight: chidot = qdot = xidot = 0, q = 0.

    Attributes
    ----------
    chi : float (1/s); theta : float (rad); elevator : float (rad)
    """

    chi: float
    theta: float
    elevator: float

    @property
    def state(self) -> np.ndarray:
        return np.array([self.chi, self.theta, 0.0, 0.0])


def trim(model: PitchPlaneModel, p: np.ndarray) -> Trim:
    """Solve for the steady state (servo states, if any, equal the command)."""
    dyn = model.at(p)
    from .simulation import InputSignal

    def residual(z: np.ndarray) -> np.ndarray:
        x = model.initial_state([z[0], z[1], 0.0, 0.0], z[2])
        # a steady command: effects that look back in time see the same value
        steady = InputSignal(np.array([-1e3, 1e3]), np.array([z[2], z[2]]))
        f = dyn.derivative(0.0, x, float(z[2]), steady)
        return f[[0, 2, 3]]

    guess = np.zeros(3)
    if model.effects:
        # start from the trim without effects: |w|-type terms are not smooth at zero
        base = PitchPlaneModel(model.vehicle, (), model.parametrisation)
        base_trim = trim(base, p[: model.n_base_parameters])
        guess = np.array([base_trim.chi, base_trim.theta, base_trim.elevator])
    sol, info, ok, text = optimize.fsolve(residual, guess, full_output=True, xtol=1e-13)
    # judge by the residual itself: fsolve reports 'no progress' at a solution already exact
    if not np.all(np.isfinite(sol)) or np.max(np.abs(residual(sol))) > 1e-10:
        msg = f'no trim found for this parameter set ({text.strip()})'
        raise ModelError(msg)
    return Trim(float(sol[0]), float(sol[1]), float(sol[2]))


def linearise(model: PitchPlaneModel, p: np.ndarray, operating_point: Trim | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State-space (A, B, C) about ``operating_point`` (default: the trim).

    Input: elevator command (rad).  Outputs: pitch (rad), depth (m).  States as the model's.
    """
    op = operating_point or trim(model, p)
    x = model.initial_state(op.state, op.elevator)
    _, a, _, b = model.at(p).evaluate(np.zeros(1), x[None, :], np.array([op.elevator]))
    return a[0], b[0][:, None], model.output_state_jacobian()


@dataclass
class LinearSummary:
    """Linear summary about trim.

    Attributes
    ----------
    trim : Trim
    a, b, c : ndarray
        State-space matrices.
    pitch_tf, depth_tf : (numerator, denominator)
        Polynomial coefficients in s, highest power first; denominator monic.
        Pitch in rad/rad, depth in m/rad.
    characteristic : ndarray
        det(sI - A), monic, highest power first.
    poles : ndarray (complex)
    stable : bool
        All poles strictly in the left half plane.
    verdict : str
    """

    trim: Trim
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    pitch_tf: tuple[np.ndarray, np.ndarray]
    depth_tf: tuple[np.ndarray, np.ndarray]
    characteristic: np.ndarray
    poles: np.ndarray
    stable: bool
    verdict: str

    def format(self) -> str:
        def poly(c: np.ndarray) -> str:
            deg = len(c) - 1
            terms = []
            for k, v in enumerate(c):
                pw = deg - k
                if abs(v) < 1e-12:
                    continue
                s = f'{v:+.5g}' + ('' if pw == 0 else ' s' if pw == 1 else f' s^{pw}')
                terms.append(s)
            return ' '.join(terms) or '0'

        lines = [
            f'trim: chi = {self.trim.chi:.5g} 1/s, theta = {self.trim.theta:.5g} rad, elevator = {self.trim.elevator:.5g} rad',
            f'pitch/elevator (rad/rad): ({poly(self.pitch_tf[0])}) / ({poly(self.pitch_tf[1])})',
            f'depth/elevator (m/rad):   ({poly(self.depth_tf[0])}) / ({poly(self.depth_tf[1])})',
            f'characteristic polynomial P(s) = {poly(self.characteristic)}',
            'roots: ' + ', '.join(_format_root(z) for z in self.poles),
            f'verdict: {self.verdict}',
        ]
        return '\n'.join(lines)


def _format_root(z: complex) -> str:
    if abs(z.imag) < 1e-9:
        return f'{z.real:.5g}'
    return f'{z.real:.5g}{z.imag:+.5g}j'


def linear_summary(model: PitchPlaneModel, p: np.ndarray) -> LinearSummary:
    """Linearise about trim and summarise as transfer functions and poles."""
    op = trim(model, p)
    a, b, c = linearise(model, p, op)
    num, den = signal.ss2tf(a, b, c, np.zeros((2, 1)))
    # strip numerically-zero leading numerator terms so the printed form is clean
    num = np.where(np.abs(num) < 1e-12 * max(np.max(np.abs(num)), 1.0), 0.0, num)
    poles = np.linalg.eigvals(a)
    poles = poles[np.argsort(-poles.real)]
    tol = 1e-9
    unstable = poles[poles.real > tol]
    marginal = poles[np.abs(poles.real) <= tol]
    if unstable.size:
        verdict = 'unstable: pole(s) at ' + ', '.join(_format_root(z) for z in unstable) + ' 1/s'
    elif marginal.size:
        verdict = 'marginally stable: pole(s) on the imaginary axis at ' + ', '.join(_format_root(z) for z in marginal)
    else:
        verdict = 'stable: all poles in the left half plane'
    if marginal.size and unstable.size:
        verdict += ' (and a pole at 0: depth integrates the flight-path angle)'
    return LinearSummary(op, a, b, c, (num[0], den), (num[1], den), np.poly(a), poles, not (unstable.size or marginal.size), verdict)
