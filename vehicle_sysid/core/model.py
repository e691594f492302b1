"""The seed paper's pitch-plane model, Eq. (4a-c), with analytic Jacobians and effects.

State ``x = [chi, theta, q, xi]`` (chi = w/l in 1/s, theta rad nose-up positive,
q = dtheta/dt rad/s, xi = z/l depth over length, positive down), followed by any
states added by effects.  Input: elevator command (rad).  Outputs: pitch (rad) and
depth (m).

Eq. (4a-b) are linear in the accelerations, ``M [chidot, qdot] = C [chi, q] + D delta + h(x)``
with ``M`` depending only on the parameters, so every evaluation reduces to

    [chidot, qdot] = G [chi, q] + g delta + N (h(x) + F(x))

with ``G = M^-1 C``, ``g = M^-1 D``, ``N = M^-1`` computed once per parameter vector
(:meth:`PitchPlaneModel.at`).  ``F`` are the forces added by effects.  The two
parametrisations differ only in how ``G, g, N`` follow from the parameters:

``coefficients``
    the 10 hydrodynamic coefficients ``Z_wdot ... M_de`` (the paper's eta);
``eq17``
    the paper's Eq. (17): ``G = C'`` (C11, C13, C31, C33), ``g = D'`` (D11, D33),
    ``N = M'`` (M11, M13, M31, M33) directly.
"""

from __future__ import annotations

import functools
import math
from typing import Iterable, Mapping, Sequence

import numpy as np

from . import kernel
from .coefficients import COEFFICIENT_NAMES, EQ17_NAMES, INERTIA_NAMES, SEED_TRUE
from .effect_base import Effect
from .errors import ModelError
from .vehicle import SEED_TORPEDO, Vehicle

__all__ = ['PitchPlaneModel', 'ModelAtParameters', 'PARAMETRISATIONS', 'BASE_STATE_NAMES', 'OUTPUT_NAMES']

PARAMETRISATIONS = ('coefficients', 'eq17')
BASE_STATE_NAMES = ('chi', 'theta', 'q', 'xi')
OUTPUT_NAMES = ('pitch', 'depth')
#: A mass matrix whose determinant (relative to its diagonal product) falls below this is singular.
SINGULAR_MASS_TOLERANCE = 1e-9


class PitchPlaneModel:
    """Pitch-plane model of a torpedo-like vehicle, extensible by effects.

    Parameters
    ----------
    vehicle : Vehicle
        Known mass properties and speed; default the seed torpedo.
    effects : sequence of Effect
        Model extensions (see :mod:`vehicle_sysid.core.effect_base`).
    parametrisation : {'coefficients', 'eq17'}
        How the base dynamics are parametrised (module docstring).
    """

    def __init__(
        self,
        vehicle: Vehicle = SEED_TORPEDO,
        effects: Sequence[Effect] = (),
        parametrisation: str = 'coefficients',
    ) -> None:
        if not isinstance(vehicle, Vehicle):
            msg = f'vehicle must be a Vehicle, got {type(vehicle).__name__}'
            raise ModelError(msg)
        if parametrisation not in PARAMETRISATIONS:
            msg = f'parametrisation must be one of {", ".join(PARAMETRISATIONS)}, got {parametrisation!r}'
            raise ModelError(msg)
        self.vehicle = vehicle
        self.parametrisation = parametrisation
        self.effects: tuple[Effect, ...] = tuple(effects)
        base_names = COEFFICIENT_NAMES if parametrisation == 'coefficients' else EQ17_NAMES
        names = list(base_names)
        states = list(BASE_STATE_NAMES)
        self._effect_slices: list[slice] = []
        self._effect_hooks: list[frozenset[str]] = []
        self._servo_index: int | None = None
        for effect in self.effects:
            if not isinstance(effect, Effect):
                msg = f'effects must be Effect instances, got {type(effect).__name__}'
                raise ModelError(msg)
            if len(effect.parameter_names) != len(effect.default_parameters):
                msg = f'effect {effect.name!r}: {len(effect.parameter_names)} parameter names but {len(effect.default_parameters)} defaults'
                raise ModelError(msg)
            clash = set(effect.parameter_names) & set(names)
            if clash:
                msg = f'effect {effect.name!r} reuses parameter name(s) {", ".join(sorted(clash))}'
                raise ModelError(msg)
            hooks = effect.hooks()
            if 'servo' in hooks:
                if self._servo_index is not None:
                    msg = f'effect {effect.name!r}: only one effect may add a servo state'
                    raise ModelError(msg)
                if len(effect.state_names) != 1:
                    msg = f'effect {effect.name!r}: a servo effect must declare exactly one state name'
                    raise ModelError(msg)
                self._servo_index = len(states)
                states.extend(effect.state_names)
            if 'command' in hooks and any('command' in h for h in self._effect_hooks):
                msg = f'effect {effect.name!r}: only one effect may reshape the command'
                raise ModelError(msg)
            self._effect_slices.append(slice(len(names), len(names) + len(effect.parameter_names)))
            self._effect_hooks.append(hooks)
            names.extend(effect.parameter_names)
        self.parameter_names: tuple[str, ...] = tuple(names)
        self.state_names: tuple[str, ...] = tuple(states)
        self.output_names = OUTPUT_NAMES
        self.n_base_parameters = len(base_names)
        self._offsets_outputs = any('output_offset' in hooks for hooks in self._effect_hooks)

    # ------------------------------------------------------------------ parameters
    @property
    def n_parameters(self) -> int:
        return len(self.parameter_names)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def index(self, name: str) -> int:
        """Position of parameter ``name``; ``ModelError`` naming the known ones otherwise."""
        try:
            return self.parameter_names.index(name)
        except ValueError:
            msg = f'unknown parameter {name!r}; this model has {", ".join(self.parameter_names)}'
            raise ModelError(msg) from None

    def parameter_vector(self, values: Mapping[str, float] | None = None, **overrides: float) -> np.ndarray:
        """Full parameter vector: defaults (seed true set, effects absent), then ``values``.

        In the ``eq17`` parametrisation the defaults are the seed true set mapped by
        :meth:`eq17_from_coefficients`.
        """
        p = np.empty(self.n_parameters)
        if self.parametrisation == 'coefficients':
            p[: self.n_base_parameters] = [SEED_TRUE[n] for n in COEFFICIENT_NAMES]
        else:
            p[: self.n_base_parameters] = self.eq17_from_coefficients(SEED_TRUE)
        for effect, sl in zip(self.effects, self._effect_slices):
            p[sl] = effect.default_parameters
        for name, value in {**dict(values or {}), **overrides}.items():
            p[self.index(name)] = float(value)
        return p

    def as_dict(self, p: np.ndarray) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.parameter_names, p)}

    def with_effects(self, effects: Iterable[Effect]) -> 'PitchPlaneModel':
        """A copy of this model with ``effects`` appended."""
        return PitchPlaneModel(self.vehicle, (*self.effects, *effects), self.parametrisation)

    # ------------------------------------------------------------------ eq. 17 mapping
    def mass_matrix(self, coefficients: Mapping[str, float]) -> np.ndarray:
        """Left-hand 2x2 matrix ``M`` of Eq. (4a-b) for the given inertia coefficients."""
        v = self.vehicle
        return np.array([
            [v.m - coefficients['Z_wdot'] / 2, -(v.m * v.xg + coefficients['Z_qdot'] / 2)],
            [-(v.m * v.xg + coefficients['M_wdot'] / 2), v.Iy - coefficients['M_qdot'] / 2],
        ])

    def eq17_from_coefficients(self, coefficients: Mapping[str, float]) -> np.ndarray:
        """Map the 10 coefficients to (C11, C13, C31, C33, D11, D33, M11, M13, M31, M33)."""
        g, gd, n = _coefficient_constants(self, [float(coefficients[k]) for k in COEFFICIENT_NAMES])
        return np.array([*g, *gd, *n])

    def physical_violation(self, p: np.ndarray) -> str | None:
        """Why ``p`` cannot describe a real vehicle, or None.

        The mass matrix (rigid body plus added mass) of Eq. (4a-b) must be symmetric
        positive definite in reality; the model does not force symmetry (the paper fits
        Z_qdot and M_wdot separately), so only positive definiteness of its symmetric
        part and a positive determinant are required.
        """
        entries = self._mass_entries(p)
        if entries is None:
            return "M' is singular"
        if not _mass_margin(*entries) > 0:
            return 'mass matrix not positive definite'
        return None

    def physical_margin(self, p: np.ndarray) -> float:
        """How far ``p`` is inside the physical set: the least of ``m11``, the symmetric
        part's determinant and the determinant of the mass matrix (positive inside, kg or
        kg^2 in the model's units; -inf where ``M'`` is singular)."""
        entries = self._mass_entries(p)
        return -math.inf if entries is None else _mass_margin(*entries)

    def _mass_entries(self, p: np.ndarray) -> tuple[float, float, float, float] | None:
        """``(m11, m12, m21, m22)`` of the mass matrix at ``p`` (None: ``M'`` singular)."""
        if self.parametrisation == 'coefficients':
            # mass_matrix's entries in floats (a fit asks at every trial point; the same bits)
            v = self.vehicle
            z_wdot, z_qdot, m_wdot, m_qdot = p[:4].tolist()  # COEFFICIENT_NAMES' order
            return v.m - z_wdot / 2, -(v.m * v.xg + z_qdot / 2), -(v.m * v.xg + m_wdot / 2), v.Iy - m_qdot / 2
        n = np.array([[p[6], p[7]], [p[8], p[9]]])
        det = n[0, 0] * n[1, 1] - n[0, 1] * n[1, 0]
        if det == 0 or not np.isfinite(det):
            return None
        (m11, m12), (m21, m22) = np.linalg.inv(n).tolist()
        return m11, m12, m21, m22

    def coefficients_from_eq17(self, eq17: Sequence[float]) -> dict[str, float]:
        """Inverse of :meth:`eq17_from_coefficients`."""
        v = self.vehicle
        e = np.asarray(eq17, dtype=float)
        n = np.array([[e[6], e[7]], [e[8], e[9]]])
        mass = _inverse_2x2(n, "M'")
        damping = mass @ np.array([[e[0], e[1]], [e[2], e[3]]])
        control = mass @ np.array([e[4], e[5]])
        return {
            'Z_wdot': 2 * (v.m - mass[0, 0]),
            'Z_qdot': -2 * (mass[0, 1] + v.m * v.xg),
            'M_wdot': -2 * (mass[1, 0] + v.m * v.xg),
            'M_qdot': 2 * (v.Iy - mass[1, 1]),
            'Z_w': 2 * damping[0, 0] / v.Gamma,
            'Z_q': 2 * (damping[0, 1] / v.Gamma - v.m),
            'M_w': 2 * damping[1, 0] / v.Gamma,
            'M_q': 2 * (damping[1, 1] / v.Gamma + v.m * v.xg),
            'Z_de': 2 * control[0] / v.Gamma**2,
            'M_de': 2 * control[1] / v.Gamma**2,
        }

    # ------------------------------------------------------------------ evaluation
    def at(self, p: np.ndarray) -> 'ModelAtParameters':
        """The dynamics at parameter vector ``p`` (constants precomputed once)."""
        p = np.asarray(p, dtype=float)
        if p.shape != (self.n_parameters,):
            msg = f'parameter vector has shape {p.shape}, expected ({self.n_parameters},)'
            raise ModelError(msg)
        # the last one is kept: a fit simulates every segment, then their sensitivities, at one p
        key = p.tobytes()
        cached = self.__dict__.get('_last_at')
        if cached is not None and cached[0] == key:
            return cached[1]
        dyn = ModelAtParameters(self, p.copy())
        self._last_at = (key, dyn)
        return dyn

    def __getstate__(self) -> dict:
        # sent to worker processes without the cached evaluation
        return {k: v for k, v in self.__dict__.items() if k != '_last_at'}

    def initial_state(self, base_state: Sequence[float], first_command: float = 0.0,
                      history: tuple[np.ndarray, np.ndarray] | None = None, p: np.ndarray | None = None) -> np.ndarray:
        """Full initial state from [chi, theta, q, xi].

        A servo starts at the first command, or, given the command ``history`` (times,
        values) up to this start and the parameters ``p``, where that history has driven it
        (the servo effect's ``settle``, which also gives the derivative that
        :meth:`initial_state_with_sensitivity` returns).
        """
        return self.initial_state_with_sensitivity(base_state, first_command, history, p)[0]

    def initial_state_with_sensitivity(self, base_state: Sequence[float], first_command: float = 0.0,
                                       history: tuple[np.ndarray, np.ndarray] | None = None,
                                       p: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`initial_state` and its derivative with respect to the parameters (n_states, n_parameters)."""
        x0 = np.zeros(self.n_states)
        x0[:4] = base_state
        d_x0 = np.zeros((self.n_states, self.n_parameters))
        if self._servo_index is not None:
            x0[self._servo_index] = first_command
            servo = next(e for e, h in zip(self.effects, self._effect_hooks) if 'servo' in h)
            if history is not None and p is not None and hasattr(servo, 'settle'):
                sl = self._effect_slices[self.effects.index(servo)]
                value, derivative = servo.settle(np.asarray(history[0]), np.asarray(history[1]), p[sl])
                x0[self._servo_index] = value
                d_x0[self._servo_index, sl] = derivative
        return x0, d_x0

    def outputs(self, states: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Pitch (rad) and depth (m) for states (..., n_states); shape (..., 2)."""
        y = np.empty((*states.shape[:-1], 2))
        y[..., 0] = states[..., 1]
        np.multiply(states[..., 3], self.vehicle.length, out=y[..., 1])
        if self._offsets_outputs:
            y += self.output_offset(p)[0]
        return y

    @property
    def offsets_outputs(self) -> bool:
        """Does an effect add a constant to what is measured (a sensor bias)?"""
        return self._offsets_outputs

    def output_offset(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constant output offset (2,) and its derivative w.r.t. all parameters (2, n_p)."""
        offset = np.zeros(2)
        d_offset = np.zeros((2, self.n_parameters))
        if not self._offsets_outputs:
            return offset, d_offset
        for effect, sl, hooks in zip(self.effects, self._effect_slices, self._effect_hooks):
            if 'output_offset' in hooks:
                o, do = effect.output_offset(p[sl])
                offset += o
                d_offset[:, sl] += do
        return offset, d_offset

    def output_state_jacobian(self) -> np.ndarray:
        """d[pitch, depth]/dx, shape (2, n_states)."""
        c = np.zeros((2, self.n_states))
        c[0, 1] = 1.0
        c[1, 3] = self.vehicle.length
        return c

    def __repr__(self) -> str:
        names = ', '.join(e.name for e in self.effects) or 'none'
        return f'PitchPlaneModel(vehicle={self.vehicle.name!r}, parametrisation={self.parametrisation!r}, effects: {names})'


def _inverse_2x2(a: np.ndarray, what: str) -> np.ndarray:
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    scale = abs(a[0, 0] * a[1, 1]) + abs(a[0, 1] * a[1, 0])
    if not math.isfinite(det) or scale == 0 or abs(det) <= SINGULAR_MASS_TOLERANCE * scale:
        msg = f'the mass matrix from these {what} is singular (det = {det:.3g}): the heave and pitch accelerations cannot be solved'
        raise ModelError(msg)
    return np.array([[a[1, 1], -a[0, 1]], [-a[1, 0], a[0, 0]]]) / det


def _coefficient_constants(model: PitchPlaneModel, base: list[float]) -> tuple[tuple[float, ...], tuple[float, float],
                                                                           tuple[float, ...]]:
    """(G row-major, g, N row-major) of Eq. (4) from the 10 coefficients (COEFFICIENT_NAMES
    order): N = M^-1 with M as :meth:`PitchPlaneModel.mass_matrix` gives it, G = N D and
    g = N d with the damping D and control d of Eq. (4a-b), in float arithmetic (a
    singular M refused by :func:`_inverse_2x2`'s rule and message); the Eq. (17) values
    of :meth:`PitchPlaneModel.eq17_from_coefficients` too."""
    z_wdot, z_qdot, m_wdot, m_qdot, z_w, z_q, m_w, m_q, z_de, m_de = base
    v = model.vehicle
    m11, m12 = v.m - z_wdot / 2, -(v.m * v.xg + z_qdot / 2)
    m21, m22 = -(v.m * v.xg + m_wdot / 2), v.Iy - m_qdot / 2
    det = m11 * m22 - m12 * m21
    scale = abs(m11 * m22) + abs(m12 * m21)
    if not math.isfinite(det) or scale == 0 or abs(det) <= SINGULAR_MASS_TOLERANCE * scale:
        c = dict(zip(COEFFICIENT_NAMES, base))
        # the message names the values only when needed (formatting them costs more than the rest)
        _inverse_2x2(model.mass_matrix(c), 'coefficients (' + ', '.join(f'{k}={c[k]:.6g}' for k in INERTIA_NAMES) + ')')
    n0, n1, n2, n3 = m22 / det, -m12 / det, -m21 / det, m11 / det
    gam = v.Gamma
    d00, d01 = z_w * gam / 2, (v.m + z_q / 2) * gam
    d10, d11 = m_w * gam / 2, (-v.m * v.xg + m_q / 2) * gam
    c0, c1 = gam**2 / 2 * z_de, gam**2 / 2 * m_de
    # the products by NumPy's matmul (BLAS rounds them its own way): the same bits as
    # before this was written in floats, so that every fit's path is unchanged
    n = np.array([[n0, n1], [n2, n3]])
    g_mat, g_vec = n @ np.array([[d00, d01], [d10, d11]]), n @ np.array([c0, c1])
    return tuple(g_mat.ravel().tolist()), tuple(g_vec.tolist()), (n0, n1, n2, n3)


class ModelAtParameters:
    """The model's dynamics at one parameter vector; built by :meth:`PitchPlaneModel.at`.

    ``derivative`` returns dx/dt at one point; ``evaluate`` works on K points and also
    returns df/dx (K, n_x, n_x), df/dp (K, n_x, n_p) and df/du (K, n_x), u being the
    elevator command.
    """

    def __init__(self, model: PitchPlaneModel, p: np.ndarray) -> None:
        self.model = model
        self.p = p
        v = model.vehicle
        self._v = v
        self._gamma = v.Gamma
        base = p[: model.n_base_parameters].tolist()
        # Scalars: Python float arithmetic beats NumPy on 2x2 data (here, a fit builds this
        # at every trial point; and inside the RK4 loop).
        if model.parametrisation == 'coefficients':
            self._g, self._gd, self._n = _coefficient_constants(model, base)
        else:
            self._g, self._gd, self._n = tuple(base[0:4]), tuple(base[4:6]), tuple(base[6:10])
        self._n_x = model.n_states
        self._n_p = model.n_parameters
        self._effects = [
            (e, p[sl], sl, hooks) for e, sl, hooks in zip(model.effects, model._effect_slices, model._effect_hooks)
        ]
        self._servo = model._servo_index
        # Fin offsets are constant: sum them once.
        self._fin_offset = 0.0
        self._d_fin_offset = np.zeros(self._n_p)
        for e, pe, sl, hooks in self._effects:
            if 'fin_offset' in hooks:
                o, do = e.fin_offset(pe)
                self._fin_offset += float(o)
                self._d_fin_offset[sl] += do
        self._force_effects = [(e, pe, sl) for e, pe, sl, h in self._effects if 'forces' in h]
        self._command_effect = next(((e, pe, sl) for e, pe, sl, h in self._effects if 'command' in h), None)
        self._servo_effect = next(((e, pe, sl) for e, pe, sl, h in self._effects if 'servo' in h), None)

    @property
    def base_dynamics_with_fin_offset(self) -> float | None:
        """The constant fin offset when the state equations are the base ones apart from it.

        True when no effect adds forces or a servo state (output offsets change only what
        is measured; a reshaped command is computed before integrating): the unrolled
        base RK4 then applies, fed with command + offset.  None otherwise.
        """
        if self._force_effects or self._servo is not None:
            return None
        return self._fin_offset

    def scalar_effect_terms(self) -> tuple[list, tuple | None] | None:
        """The plain-float twins of this model's effects with their parameters, for the
        unrolled RK4: forces as [(f, p)] with f(t, chi, theta, q, delta, p) -> (heave, pitch),
        the servo as (g, p) with g(u, s, p) -> d fin/dt, or None.  None when some effect
        lacks its scalar twin.  (Bound methods and tuples, not closures: one call less per
        stage, which is measurable in the RK4 loop.)"""
        forces = []
        for e, pe, _ in self._force_effects:
            if not e.has_scalar_twin('forces'):
                return None
            forces.append((e.scalar_forces, tuple(float(a) for a in pe)))
        servo = None
        if self._servo_effect is not None:
            e, pe, _ = self._servo_effect
            if not e.has_scalar_twin('servo'):
                return None
            servo = (e.scalar_servo, tuple(float(a) for a in pe))
        return forces, servo

    @property
    def fin_offset(self) -> float:
        """Sum of the effects' constant fin offsets (rad)."""
        return self._fin_offset

    @functools.cached_property
    def kernel_constants(self) -> tuple[float, ...]:
        """The 15 constants of the loops of core/kernel.py (:func:`kernel.base_constants`)."""
        return kernel.base_constants(self)

    @functools.cached_property
    def kernel_effects(self) -> tuple[tuple[list, tuple | None] | None, tuple | None]:
        """(:meth:`scalar_effect_terms`, :func:`kernel.effect_codes`) at these parameters,
        worked out once: every segment of a log is simulated at the same point."""
        terms = self.scalar_effect_terms()
        return terms, None if terms is None else kernel.effect_codes(self)

    @property
    def force_effects(self) -> list[tuple[Effect, np.ndarray]]:
        """The effects that add forces, each with its parameters."""
        return [(e, pe) for e, pe, _ in self._force_effects]

    @property
    def effect_slots(self) -> tuple[list[int], int | None]:
        """Where each force effect's parameters start in p (:attr:`force_effects`' order),
        and the servo's (None without one)."""
        return [sl.start for _, _, sl in self._force_effects], None if self._servo_effect is None else self._servo_effect[2].start

    @property
    def servo_effect(self) -> tuple[Effect, np.ndarray] | None:
        """The effect that adds a servo state, with its parameters, or None."""
        return None if self._servo_effect is None else self._servo_effect[:2]

    @property
    def fin_offset_derivative(self) -> np.ndarray:
        """d(sum of the constant fin offsets)/dp, (n_p,)."""
        return self._d_fin_offset

    def base_constants(self) -> tuple[tuple[float, ...], tuple[float, float], tuple[float, ...]]:
        """(G row-major, g, N row-major) as floats, for the unrolled RK4 of the base model."""
        return self._g, self._gd, self._n

    def derivative(self, t: float, x: np.ndarray, u: float, signal: object = None, ratio: float | None = None) -> np.ndarray:
        """dx/dt (n_x,) at time ``t`` (s), state ``x``, fin command ``u`` (rad), speed ``ratio`` U(t) / U."""
        if ratio is None and self._n_x == 4 and self._command_effect is None and self.base_dynamics_with_fin_offset is not None:
            # the base model at one point: the kernel's scalar Eq. (4), no arrays (a trim calls this often)
            return np.array(kernel.eq4(float(x[0]), float(x[1]), float(x[2]), float(u) + self._fin_offset, 0.0, 0.0, self.kernel_constants))
        f = self.evaluate(np.array([t]), x[None, :], np.array([u]), signal, jacobians=False,
                          ratio=None if ratio is None else np.array([ratio]))[0]
        return f[0]

    @property
    def reshapes_command(self) -> bool:
        """True when an effect makes the fin command differ from the logged one (a delay)."""
        return self._command_effect is not None

    def fin_command(self, t: np.ndarray, interval: np.ndarray, signal: object) -> tuple[np.ndarray, np.ndarray]:
        """The command the fins receive at times ``t`` (K,) and its derivative (K, n_p).

        ``interval`` (K, 2) holds the start and end time of the RK4 step each point
        belongs to (a step's end stage belongs to the step it ends);
        ``signal`` is the logged command history (an InputSignal with its hold).
        """
        e, pe, sl = self._command_effect
        u, du_dpe = e.command(t, interval, signal, pe)
        du_dp = np.zeros((np.shape(t)[0], self._n_p))
        du_dp[:, sl] = du_dpe
        return np.asarray(u, dtype=float), du_dp

    def evaluate(
        self, t: np.ndarray, x: np.ndarray, u: np.ndarray, signal: object = None, jacobians: bool = True,
        du_dp: np.ndarray | None = None, ratio: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Vectorised over K points: dx/dt (K, n_x), df/dx (K, n_x, n_x), df/dp (K, n_x, n_p), df/du (K, n_x).

        ``u`` (K,) is the elevator command as the fins receive it (rad): the logged command,
        or what :meth:`fin_command` made of it when an effect reshapes it; ``du_dp``
        (K, n_p) is then its derivative with respect to the parameters.  ``ratio`` (K,) is
        a measured forward speed over the vehicle's, U(t) / U: Gamma = U / l scales the
        damping terms and the kinematics, Gamma^2 the control terms (the coefficient form;
        None: 1).
        """
        v, gamma = self._v, self._gamma
        n_pts = x.shape[0]
        chi, theta, q = x[:, 0], x[:, 1], x[:, 2]
        st, ct = np.sin(theta), np.cos(theta)
        g, gd, n = self._g, self._gd, self._n
        if ratio is not None:
            if self.model.parametrisation != 'coefficients':
                raise ModelError('a measured speed needs the coefficient parametrisation (Eq. 17\'s C\' and D\' carry the speed)')
            r = np.asarray(ratio, dtype=float)
            g = tuple(gi * r for gi in g)  # (K,) arrays: the same formulas below, point by point
            gd = tuple(gi * r * r for gi in gd)
            gamma = gamma * r
        n_x, n_p = self._n_x, self._n_p
        mzg = v.m * v.zg
        fz = mzg * q * q + (v.W - v.B) * ct
        fm = -mzg * chi * q - v.W * v.zg * st - v.W * v.xg * ct

        # fin angle: command (already reshaped by a command effect) -> servo (maybe) -> constant offsets
        if self._servo is not None:
            e, pe, sl_servo = self._servo_effect
            s = x[:, self._servo]
            servo_dot, dsd_du, dsd_ds, dsd_dpe = e.servo(u, s, pe)
            delta = s + self._fin_offset
        else:
            delta = u + self._fin_offset

        if self._force_effects:
            dF_dx = np.zeros((n_pts, 2, 4))
            dF_dd = np.zeros((n_pts, 2))
            dF_dp = np.zeros((n_pts, 2, n_p))
            for e, pe, sl in self._force_effects:
                fe, dfe_dx, dfe_dd, dfe_dp = e.forces(t, x[:, :4], delta, pe, v)
                fz = fz + fe[:, 0]
                fm = fm + fe[:, 1]
                dF_dx += dfe_dx
                dF_dd += dfe_dd
                dF_dp[:, :, sl] += dfe_dp
        a1 = g[0] * chi + g[1] * q + gd[0] * delta + n[0] * fz + n[1] * fm
        a2 = g[2] * chi + g[3] * q + gd[1] * delta + n[2] * fz + n[3] * fm
        f = np.zeros((n_pts, n_x))
        f[:, 0], f[:, 1], f[:, 2], f[:, 3] = a1, q, a2, -gamma * st + chi * ct
        if self._servo is not None:
            f[:, self._servo] = servo_dot
        if not jacobians:
            return f, None, None, None

        # df/dx: d(h + F)/dx for the base states, then through N and G
        dh = np.zeros((n_pts, 2, 4))
        dh[:, 0, 1] = -(v.W - v.B) * st
        dh[:, 0, 2] = 2 * mzg * q
        dh[:, 1, 0] = -mzg * q
        dh[:, 1, 1] = -v.W * v.zg * ct + v.W * v.xg * st
        dh[:, 1, 2] = -mzg * chi
        if self._force_effects:
            dh += dF_dx
        dfdx = np.zeros((n_pts, n_x, n_x))
        dfdx[:, 0, :4] = n[0] * dh[:, 0] + n[1] * dh[:, 1]
        dfdx[:, 2, :4] = n[2] * dh[:, 0] + n[3] * dh[:, 1]
        dfdx[:, 0, 0] += g[0]
        dfdx[:, 0, 2] += g[1]
        dfdx[:, 2, 0] += g[2]
        dfdx[:, 2, 2] += g[3]
        dfdx[:, 1, 2] = 1.0
        dfdx[:, 3, 0] = ct
        dfdx[:, 3, 1] = -gamma * ct - chi * st
        # acceleration per unit fin angle (control derivative incl. effects' dF/ddelta)
        ad1 = np.broadcast_to(gd[0], (n_pts,)).astype(float)
        ad2 = np.broadcast_to(gd[1], (n_pts,)).astype(float)
        if self._force_effects:
            ad1 = ad1 + n[0] * dF_dd[:, 0] + n[1] * dF_dd[:, 1]
            ad2 = ad2 + n[2] * dF_dd[:, 0] + n[3] * dF_dd[:, 1]
        if self._servo is not None:
            k = self._servo
            dfdx[:, 0, k] = ad1
            dfdx[:, 2, k] = ad2
            dfdx[:, k, k] = dsd_ds

        # df/dp
        dfdp = np.zeros((n_pts, n_x, n_p))
        if self.model.parametrisation == 'coefficients':
            # da/dp = N (dr/dp - dM/dp a): N's columns times the generalised force of each coefficient
            gz = np.stack([a1 / 2, a2 / 2, gamma * chi / 2, gamma * q / 2, gamma * gamma * delta / 2], axis=1)
            z_cols, m_cols = [0, 1, 4, 5, 8], [2, 3, 6, 7, 9]
            dfdp[:, 0, z_cols] = n[0] * gz
            dfdp[:, 2, z_cols] = n[2] * gz
            dfdp[:, 0, m_cols] = n[1] * gz
            dfdp[:, 2, m_cols] = n[3] * gz
        else:
            dfdp[:, 0, 0], dfdp[:, 0, 1], dfdp[:, 2, 2], dfdp[:, 2, 3] = chi, q, chi, q
            dfdp[:, 0, 4], dfdp[:, 2, 5] = delta, delta
            dfdp[:, 0, 6], dfdp[:, 0, 7], dfdp[:, 2, 8], dfdp[:, 2, 9] = fz, fm, fz, fm
        if self._force_effects:
            dfdp[:, 0] += n[0] * dF_dp[:, 0] + n[1] * dF_dp[:, 1]
            dfdp[:, 2] += n[2] * dF_dp[:, 0] + n[3] * dF_dp[:, 1]
        # parameters acting through the fin angle (offsets; a delay when no servo sits between)
        ddelta_dp = np.broadcast_to(self._d_fin_offset, (n_pts, n_p))
        if du_dp is not None and self._servo is None:
            ddelta_dp = ddelta_dp + du_dp
        if ddelta_dp.any():
            dfdp[:, 0] += ad1[:, None] * ddelta_dp
            dfdp[:, 2] += ad2[:, None] * ddelta_dp
        if self._servo is not None:
            k = self._servo
            dfdp[:, k, sl_servo] += dsd_dpe
            if du_dp is not None:
                dfdp[:, k] += dsd_du[:, None] * du_dp

        # df/du for the fin command
        dfdu = np.zeros((n_pts, n_x))
        if self._servo is not None:
            dfdu[:, self._servo] = dsd_du
        else:
            dfdu[:, 0], dfdu[:, 2] = ad1, ad2
        return f, dfdx, dfdp, dfdu


def _mass_margin(m11: float, m12: float, m21: float, m22: float) -> float:
    """The least of ``m11``, the symmetric part's determinant and the determinant (all
    positive exactly when the symmetric part is positive definite and ``det M > 0``)."""
    off_diagonal = (m12 + m21) / 2  # of the symmetric part
    values = (m11, m11 * m22 - off_diagonal * off_diagonal, m11 * m22 - m12 * m21)
    return math.nan if any(math.isnan(v) for v in values) else min(values)
