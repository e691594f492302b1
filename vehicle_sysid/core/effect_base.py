"""The plug-in contract for model extensions ("effects").

An effect adds physics to :class:`~vehicle_sysid.core.model.PitchPlaneModel` without the
estimator knowing about it: it owns a few named parameters, and the model asks it, at
every evaluation, for its contribution and the derivatives of that contribution. The
model applies the chain rule, so sensitivities stay exact.

Hooks, each optional (the base class contributes nothing):

``command``       elevator command as the fins receive it (e.g. a transport delay);
                  evaluated once per simulation, not inside the integrator
``servo``         an extra state between command and fin (e.g. a first-order servo)
``fin_offset``    constant added to the fin angle (e.g. a fin zero offset)
``forces``        nondimensional heave force and pitch moment added to the right-hand
                  side of Eq. (4a-b) (same units as the paper's r.h.s.: s^-2)
``output_offset`` constant added to the measured outputs (pitch rad, depth m)

All derivatives are with respect to the effect's own parameters, in the order of
``parameter_names``.  Hooks are vectorised over K evaluation points (float64 arrays).
``scalar_forces`` / ``scalar_servo`` are optional plain-float twins (values only) that
let the integrator's state pass run without NumPy; a servo effect may also offer
``settle(times, values, p) -> (state, d state / d p)``, the servo's state after a
command history, used where a log segment starts mid-manoeuvre.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ['Effect']


class Effect:
    """Base class of an effect; subclass and override the hooks you need.

    Class attributes
    ----------------
    name : str
        Identifier used in reports (``quadratic_drag``).
    parameter_names : tuple of str
        Names of the effect's parameters; must not clash with other parameters.
    default_parameters : tuple of float
        Values at which the effect is absent (used as initial guess when tracing).
    state_names : tuple of str
        Extra states the effect adds (at most one effect may define ``servo``).
    description : str
        One line saying what physics the effect stands for.
    starting_points : tuple of tuples of float
        Further starts of the effect's parameters for a diagnosis whose refit from
        ``default_parameters`` failed or did not move (e.g. other time constants of a
        servo: a valley in tau that the default start does not see).
    scanned : str or None
        A parameter the diagnosis searches over a range (a frequency): the likelihood
        ratio is then the largest of many and its p-value is corrected for the search
        (:func:`~vehicle_sysid.core.evidence.scanned_p_value`).
    """

    name: str = 'effect'
    parameter_names: tuple[str, ...] = ()
    default_parameters: tuple[float, ...] = ()
    state_names: tuple[str, ...] = ()
    description: str = ''
    starting_points: tuple[tuple[float, ...], ...] = ()
    scanned: str | None = None

    # Which hooks are overridden is decided once, so the model skips the rest.
    def hooks(self) -> frozenset[str]:
        base = Effect
        names = ('command', 'servo', 'fin_offset', 'forces', 'output_offset')
        return frozenset(n for n in names if getattr(type(self), n) is not getattr(base, n))

    def command(self, t: np.ndarray, interval: np.ndarray, signal: Any, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Command the fins receive at times ``t`` (K,): values (K,) and derivatives w.r.t. ``p`` (K, k).

        ``interval`` (K, 2) is the [start, end] time of the RK4 step each point lies in
        (a step's end stage belongs to the step it ends; with a zero-order hold the logged
        command is one value over each log interval, which the steps subdivide);
        ``signal`` is the logged command history
        (:class:`~vehicle_sysid.core.simulation.InputSignal`: ``times``, ``values``, ``hold``).
        Called once per simulation, before integrating.
        """
        raise NotImplementedError

    def servo(self, u: np.ndarray, s: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Servo state ``s`` (K,) driven by command ``u`` (K,); the fin angle is ``s`` itself.

        Returns ``(sdot, dsdot_du, dsdot_ds, dsdot_dp)`` of shapes (K,), (K,), (K,), (K, k).
        """
        raise NotImplementedError

    def fin_offset(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Constant offset (rad) added to the fin angle, and its derivative (k,)."""
        raise NotImplementedError

    def forces(
        self, t: np.ndarray, x: np.ndarray, delta: np.ndarray, p: np.ndarray, vehicle: Any,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Extra r.h.s. of Eq. (4a-b) at K points.

        Parameters
        ----------
        t : ndarray (K,)
        x : ndarray (K, 4)
            Rigid-body state [chi, theta, q, xi].
        delta : ndarray (K,)
            Fin angle (rad).

        Returns
        -------
        F : (K, 2), dF_dx : (K, 2, 4), dF_ddelta : (K, 2), dF_dp : (K, 2, k)
        """
        raise NotImplementedError

    # Optional plain-float twins of ``forces`` and ``servo``.  The integrator's state pass
    # evaluates the right-hand side four times a step at one point, where NumPy's call
    # overhead dominates; when every effect of a model has its twin, that pass runs on
    # Python floats (~10x faster).  Sensitivities always use the vectorised hooks.
    def scalar_forces(self, t: float, chi: float, theta: float, q: float, delta: float, p: tuple[float, ...]) -> tuple[float, float]:
        """``forces`` at one point without derivatives: (heave, pitch) in s^-2."""
        raise NotImplementedError

    def scalar_servo(self, u: float, s: float, p: tuple[float, ...]) -> float:
        """``servo`` at one point without derivatives: d fin / dt (rad/s)."""
        raise NotImplementedError

    def has_scalar_twin(self, hook: str) -> bool:
        """Whether ``scalar_<hook>`` is implemented by this effect's class."""
        name = f'scalar_{hook}'
        return getattr(type(self), name) is not getattr(Effect, name)

    def output_offset(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Offset added to [pitch (rad), depth (m)] and its derivative (2, k)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f'{type(self).__name__}()'
