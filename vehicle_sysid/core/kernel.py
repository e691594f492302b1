"""The RK4 of Eq. (4) and its forward sensitivities as loops numba compiles.

Five loops, written in the subset of Python that numba compiles:

- :func:`_rk4_states_loop`: the base model's states, constant fin offsets and a reshaped
  command (a delay) included;
- :func:`_rk4_sensitivities_loop`: their sensitivities, the exact derivative of the RK4
  map, from the stage states;
- :func:`_rk4_effects_loop`: the states with effects' forces and a servo (compiled for
  the library's effects; in plain Python for any effect with scalar twins);
- :func:`_propagate_loop`: the sensitivities of any model from its stage Jacobians;
- :func:`_rk4_effects_sensitivities_loop`: the sensitivities with the library's effects,
  their Jacobians worked out stage by stage (:func:`_effects_jacobians`);

and four that run the base and effects loops over all segments of a log in one call
(:func:`_states_segments_loop` and its siblings; :mod:`vehicle_sysid.core.segments`).

Compiled, a 5-s segment with its sensitivities takes about 0.1 ms instead of 1 ms
(``benchmarks/bench_kernel.py``).  Uncompiled, the two state loops run as ordinary
Python (the same code, so the same arithmetic; :func:`eq4` is the one scalar copy of
Eq. 4) and the sensitivities take :mod:`vehicle_sysid.core.simulation`'s vectorised
NumPy pass; the two agree to 1e-12 (``tests/core/test_kernel.py``).

Which is used (``VEHICLE_SYSID_KERNEL`` in the environment, or :func:`set_backend`):

``auto`` (default)
    A process takes the compiled loops once it has integrated :data:`AUTO_STEPS` RK4
    steps, if numba's cache of them is ready; otherwise it stays on NumPy and a
    detached interpreter compiles them for the next process (about 15 s, once per
    machine and version).  A small one-shot fit never loads numba (0.3 s to import, 0.3
    s to load the cache).  :func:`warm` takes them at once: the identifier's fitting
    process, batch workers and the diagnosis call it when they start (loading a ready
    cache only, never waiting for a compile); ``scripts/closed_loop.sh`` and the tests
    compile them first.
``numba``
    Compiled from the first simulation (compiling then and there if need be).
``numpy``
    Never compiled; also what happens without numba installed.

numba caches the compiled code in ``NUMBA_CACHE_DIR`` if set, else in ``__pycache__``
beside this file when that is writable, else in the user's cache directory; :func:`warm`
leaves a marker there once the loops are in it (``$XDG_CACHE_HOME/vehicle_sysid`` in the
last case).

Constants (``k``, a tuple of 15 floats): G row-major (4), g (2), N row-major (4), then m z_G, W - B,
W z_G, W x_G (N, N m) and Gamma (1/s), as :meth:`PitchPlaneModel.at` defines them.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import math
import os
import pathlib
import subprocess
import sys
import threading
import time
import types

import numpy as np

from .effects import (
    buoyancy_offset_forces,
    buoyancy_offset_jacobian,
    first_order_servo,
    first_order_settle,
    periodic_disturbance_forces,
    periodic_disturbance_jacobian,
    quadratic_drag_forces,
    quadratic_drag_jacobian,
)
from .errors import ModelError

__all__ = ['backend', 'compiled', 'set_backend', 'warm', 'base_constants', 'eq4', 'rk4_states', 'rk4_sensitivities', 'propagate',
           'effect_codes', 'rk4_effects_states', 'segments_states', 'segments_sensitivities', 'MODES', 'AUTO_STEPS',
           'FORCE_TWINS']

#: The library's force twins the compiled loop knows, numbered from 1 in this order (:func:`_force`).
FORCE_TWINS = (quadratic_drag_forces, buoyancy_offset_forces, periodic_disturbance_forces)
#: Their derivatives (:func:`_force_jacobian`), and how many parameters each has.
FORCE_JACOBIANS = (quadratic_drag_jacobian, buoyancy_offset_jacobian, periodic_disturbance_jacobian)
_FORCE_PARAMETERS = (4, 1, 5)


def eq4(c: float, th: float, q: float, u: float, fz: float, fm: float, k) -> tuple[float, float, float, float]:
    """d[chi, theta, q, xi]/dt of Eq. (4) at state (chi, theta, q), fin angle ``u`` (rad),
    with the effects' heave force ``fz`` and pitch moment ``fm`` added; constants ``k``
    (:func:`base_constants`).  The one scalar copy of Eq. (4)."""
    g0, g1, g2, g3, d0, d1, n0, n1, n2, n3, mzg, wb, wzg, wxg, gam = k  # one unpacking beats 15 lookups
    st, ct = math.sin(th), math.cos(th)
    h1 = mzg * q * q + wb * ct + fz
    h2 = -mzg * c * q - wzg * st - wxg * ct + fm
    return (g0 * c + g1 * q + d0 * u + n0 * h1 + n1 * h2, q,
            g2 * c + g3 * q + d1 * u + n2 * h1 + n3 * h2, -gam * st + c * ct)


def _rk4_states_loop(k, h_step, u_stage, x0, row_end, limits, keep):
    """States at the rows (n_rows, 4), the stage states (n_steps or 0, 4, 4) and the first
    row beyond ``limits`` (chi, theta, q) or -1.  ``u_stage`` (n_steps, 3): the fin angle
    at each step's start, middle and end; ``row_end``: the step count at each row."""
    n_steps = len(h_step)
    states = np.empty((len(row_end) + 1, 4))
    stages = _new_stage_store(n_steps if keep else 0, 4)
    c, th, q, xi = x0[0], x0[1], x0[2], x0[3]
    states[0, 0], states[0, 1], states[0, 2], states[0, 3] = c, th, q, xi
    lc, lt, lq = limits[0], limits[1], limits[2]
    row = 0
    for j in range(n_steps):
        h = h_step[j]
        hh = h / 2
        ua, um, ub = u_stage[j][0], u_stage[j][1], u_stage[j][2]
        a0, a1, a2, a3 = eq4(c, th, q, ua, 0.0, 0.0, k)
        c2, t2, q2, x2 = c + hh * a0, th + hh * a1, q + hh * a2, xi + hh * a3
        b0, b1, b2, b3 = eq4(c2, t2, q2, um, 0.0, 0.0, k)
        c3, t3, q3, x3 = c + hh * b0, th + hh * b1, q + hh * b2, xi + hh * b3
        e0, e1, e2, e3 = eq4(c3, t3, q3, um, 0.0, 0.0, k)
        c4, t4, q4, x4 = c + h * e0, th + h * e1, q + h * e2, xi + h * e3
        f0, f1, f2, f3 = eq4(c4, t4, q4, ub, 0.0, 0.0, k)
        if keep:
            _put_stages(stages, j, c, th, q, xi, c2, t2, q2, x2, c3, t3, q3, x3, c4, t4, q4, x4)
        w = h / 6
        c += w * (a0 + 2 * b0 + 2 * e0 + f0)
        th += w * (a1 + 2 * b1 + 2 * e1 + f1)
        q += w * (a2 + 2 * b2 + 2 * e2 + f2)
        xi += w * (a3 + 2 * b3 + 2 * e3 + f3)
        if j + 1 == row_end[row]:
            row += 1
            states[row, 0], states[row, 1], states[row, 2], states[row, 3] = c, th, q, xi
            # "not <=" also catches NaN; the caller names the culprit
            if not (abs(c) <= lc and abs(th) <= lt and abs(q) <= lq and abs(xi) < math.inf):
                return states, stages, row
    return states, stages, -1


def _force(code, t, c, th, q, delta, p):
    """(heave force, pitch moment) of the library effect numbered ``code`` (:data:`FORCE_TWINS`)."""
    if code == 1:
        return quadratic_drag_forces(t, c, th, q, delta, p)
    if code == 2:
        return buoyancy_offset_forces(t, c, th, q, delta, p)
    return periodic_disturbance_forces(t, c, th, q, delta, p)


def _effects_rhs(t, c, th, q, s, u, k, forces, params, servo, servo_p, offset):
    """d[chi, theta, q, xi, servo]/dt with the effects' ``forces`` (their parameter rows
    ``params``) and, when ``servo``, a servo between command ``u`` and the fins.

    Compiled, ``forces`` are the library's codes (:func:`_force`) and ``servo`` a flag for
    its first-order servo; in plain Python they are the effects' scalar twins themselves
    (the helpers :func:`_call_force` and :func:`_call_servo` call them)."""
    delta = (s if servo else u) + offset
    fz, fm = 0.0, 0.0
    for i in range(len(forces)):
        dz, dm = _force(forces[i], t, c, th, q, delta, params[i])
        fz += dz
        fm += dm
    a0, a1, a2, a3 = eq4(c, th, q, delta, fz, fm, k)
    return a0, a1, a2, a3, (_servo(servo, u, s, servo_p) if servo else 0.0)


def _call_force(force, t, c, th, q, delta, p):
    return force(t, c, th, q, delta, p)


def _call_servo(servo, u, s, p):
    return servo(u, s, p)


def _servo(servo, u, s, p):
    """d fin/dt of the library's servo (compiled: ``servo`` is only a flag)."""
    return first_order_servo(u, s, p)


def _rk4_effects_loop(k, forces, params, servo, servo_p, offset, h_step, t_step, u_stage, x0, row_end, limits, keep):
    """:func:`_rk4_states_loop` with forces and a servo: states (n_rows, 5), stage states
    (n_steps or 0, 4, 5; a list of 20-tuples in plain Python), first row beyond ``limits``
    or -1.  The fifth state is the servo's fin angle (0 without a servo).  (A loop of its
    own: fed the base model, it gives the four-state loop's numbers to the bit but takes
    43 % longer in plain Python and 9 us more compiled per 5-s segment, measured, and the
    four-state loop is every base-model fit's hot path.)"""
    n_steps = len(h_step)
    states = np.zeros((len(row_end) + 1, 5))
    stages = _new_stage_store(n_steps if keep else 0, 5)
    c, th, q, xi, s = x0[0], x0[1], x0[2], x0[3], x0[4]
    states[0, 0], states[0, 1], states[0, 2], states[0, 3], states[0, 4] = c, th, q, xi, s
    row = 0
    for j in range(n_steps):
        h, t = h_step[j], t_step[j]
        hh = h / 2
        ua, um, ub = u_stage[j][0], u_stage[j][1], u_stage[j][2]
        a0, a1, a2, a3, a4 = _effects_rhs(t, c, th, q, s, ua, k, forces, params, servo, servo_p, offset)
        c2, t2, q2, x2, s2 = c + hh * a0, th + hh * a1, q + hh * a2, xi + hh * a3, s + hh * a4
        b0, b1, b2, b3, b4 = _effects_rhs(t + hh, c2, t2, q2, s2, um, k, forces, params, servo, servo_p, offset)
        c3, t3, q3, x3, s3 = c + hh * b0, th + hh * b1, q + hh * b2, xi + hh * b3, s + hh * b4
        e0, e1, e2, e3, e4 = _effects_rhs(t + hh, c3, t3, q3, s3, um, k, forces, params, servo, servo_p, offset)
        c4, t4, q4, x4, s4 = c + h * e0, th + h * e1, q + h * e2, xi + h * e3, s + h * e4
        f0, f1, f2, f3, f4 = _effects_rhs(t + h, c4, t4, q4, s4, ub, k, forces, params, servo, servo_p, offset)
        if keep:
            _put_stages(stages, j, c, th, q, xi, s, c2, t2, q2, x2, s2, c3, t3, q3, x3, s3, c4, t4, q4, x4, s4)
        w = h / 6
        c += w * (a0 + 2 * b0 + 2 * e0 + f0)
        th += w * (a1 + 2 * b1 + 2 * e1 + f1)
        q += w * (a2 + 2 * b2 + 2 * e2 + f2)
        xi += w * (a3 + 2 * b3 + 2 * e3 + f3)
        s += w * (a4 + 2 * b4 + 2 * e4 + f4)
        if j + 1 == row_end[row]:
            row += 1
            states[row, 0], states[row, 1], states[row, 2], states[row, 3], states[row, 4] = c, th, q, xi, s
            if not (abs(c) <= limits[0] and abs(th) <= limits[1] and abs(q) <= limits[2] and abs(xi) < math.inf):
                return states, stages, row
    return states, stages, -1


# Where the stage states go: a list of tuples in plain Python (the fastest there), an
# array (n_steps, 4, width) when compiled (the two pairs below).
def _new_stage_store(n_steps: int, width: int) -> list:
    return [None] * n_steps


def _put_stages(store: list, j: int, *values: float) -> None:
    store[j] = values


def _new_stage_array(n_steps, width):
    return np.empty((n_steps, 4, width))


def _put_stage_array(store, j, *values) -> None:
    width = store.shape[2]
    for i in range(4 * width):
        store[j, i // width, i % width] = values[i]


def _stage_jacobians(k, eq17, c, th, q, u, ddelta, b):
    """df/dp into ``b`` (2, >= n_p: the chi and q rows) and the eight entries of df/dx that
    are not 0 or 1, at state (``c``, ``th``, ``q``) and fin angle ``u``; ``ddelta`` (n_p,)
    is d(fin angle)/dp.  Columns of ``b`` beyond n_p are left as they are (zero).

    df/dx has no xi column; its theta row is d(q) and its xi row [cos theta, -Gamma cos
    theta - chi sin theta, 0, 0]."""
    st, ct = math.sin(th), math.cos(th)
    mzg, wb, wzg, wxg, gam = k[10], k[11], k[12], k[13], k[14]
    # d(h)/d(chi, theta, q): the restoring and Coriolis terms of Eq. (4)
    h0t, h0q = -wb * st, 2 * mzg * q
    h1c, h1t, h1q = -mzg * q, -wzg * ct + wxg * st, -mzg * c
    fz = mzg * q * q + wb * ct
    fm = -mzg * c * q - wzg * st - wxg * ct
    n_p = ddelta.shape[0]
    if eq17:
        for i in range(n_p):
            b[0, i], b[1, i] = 0.0, 0.0
        b[0, 0], b[0, 1], b[1, 2], b[1, 3] = c, q, c, q
        b[0, 4], b[1, 5] = u, u
        b[0, 6], b[0, 7], b[1, 8], b[1, 9] = fz, fm, fz, fm
    else:
        for i in range(10, n_p):
            b[0, i], b[1, i] = 0.0, 0.0
        acc1 = k[0] * c + k[1] * q + k[4] * u + k[6] * fz + k[7] * fm
        acc2 = k[2] * c + k[3] * q + k[5] * u + k[8] * fz + k[9] * fm
        # da/dp = N (dr/dp - dM/dp a): N's columns times each coefficient's generalised
        # force (accelerations /2, Gamma chi /2, Gamma q /2, Gamma^2 delta /2); the heave
        # equation's coefficients are columns 0, 1, 4, 5, 8, the pitch equation's 2, 3, 6, 7, 9
        # (written out, as the stage's command index and the first stage's sum below: with
        # index tuples the loop took 53 us per 5-s call, 37 us so, measured in one process)
        f0, f1, f2, f3, f4 = acc1 / 2, acc2 / 2, gam * c / 2, gam * q / 2, gam * gam * u / 2
        n0, n1, n2, n3 = k[6], k[7], k[8], k[9]
        b[0, 0], b[0, 1], b[0, 4], b[0, 5], b[0, 8] = n0 * f0, n0 * f1, n0 * f2, n0 * f3, n0 * f4
        b[1, 0], b[1, 1], b[1, 4], b[1, 5], b[1, 8] = n2 * f0, n2 * f1, n2 * f2, n2 * f3, n2 * f4
        b[0, 2], b[0, 3], b[0, 6], b[0, 7], b[0, 9] = n1 * f0, n1 * f1, n1 * f2, n1 * f3, n1 * f4
        b[1, 2], b[1, 3], b[1, 6], b[1, 7], b[1, 9] = n3 * f0, n3 * f1, n3 * f2, n3 * f3, n3 * f4
    for i in range(n_p):
        b[0, i] += k[4] * ddelta[i]
        b[1, i] += k[5] * ddelta[i]
    return (k[0] + k[7] * h1c, k[6] * h0t + k[7] * h1t, k[1] + k[6] * h0q + k[7] * h1q,
            k[2] + k[9] * h1c, k[8] * h0t + k[9] * h1t, k[3] + k[8] * h0q + k[9] * h1q,
            ct, -gam * ct - c * st)


#: The RK4 stages' weights.
_STAGE_WEIGHT = (1.0, 2.0, 2.0, 1.0)


def _stage_command(stage, j, d_fin, du_stage, with_du, ddelta):
    """Which of step ``j``'s commands (start, middle, end: 0, 1, 2) its ``stage`` reads,
    with d(fin angle)/dp there written into ``ddelta``: the fin offsets' ``d_fin``, plus
    the command's own derivative ``du_stage`` when ``with_du``."""
    m = 0 if stage == 0 else (1 if stage < 3 else 2)
    for i in range(d_fin.shape[0]):
        ddelta[i] = d_fin[i] + (du_stage[j, m, i] if with_du else 0.0)
    return m


def _rk4_sensitivities_loop(k, eq17, stage_x, u_stage, fin_offset, du_stage, d_fin, h_step, row_end, s0, length):
    """d[pitch, depth] / d columns at the rows, (n_rows, 2, n_cols): the exact derivative
    of the RK4 map of :func:`_rk4_states_loop` from ``s0`` = d x0 / d columns (4, n_cols),
    whose first n_p columns are the parameters'.  ``u_stage`` (n_steps, 3): the command at
    each step's start, middle and end, to which ``fin_offset`` adds; ``du_stage``
    (n_steps, 3, n_p) its derivative, or (0, 3, n_p) when it has none beyond ``d_fin``.

    Each step's four stage Jacobians are worked out first; then each column runs the four
    stages with its S and K in registers (the columns are independent): 1.3x as fast as
    stage by stage over all columns through arrays, with the same operations in the same
    order (the same bits)."""
    n_cols, n_p = s0.shape[1], d_fin.shape[0]
    out = np.empty((len(row_end) + 1, 2, n_cols))
    s = s0.copy()
    for col in range(n_cols):
        out[0, 0, col], out[0, 1, col] = s[1, col], length * s[3, col]
    a = np.empty((4, 8))  # each stage's entries of df/dx that are not 0 or 1
    b = np.zeros((4, 2, n_cols))  # each stage's df/dp, chi and q rows; zero beyond n_p
    ddelta = np.empty(n_p)
    has_du = du_stage.shape[0] > 0
    row = 0
    for j in range(len(h_step)):
        h = h_step[j]
        hh, w6 = h / 2, h / 6
        for stage in range(4):
            m = _stage_command(stage, j, d_fin, du_stage, has_du, ddelta)
            x = stage_x[j, stage]
            a[stage, 0], a[stage, 1], a[stage, 2], a[stage, 3], a[stage, 4], a[stage, 5], a[stage, 6], a[stage, 7] = \
                _stage_jacobians(k, eq17, x[0], x[1], x[2], u_stage[j, m] + fin_offset, ddelta, b[stage])
        p00, p01, p02, p20, p21, p22, p30, p31 = a[0, 0], a[0, 1], a[0, 2], a[0, 3], a[0, 4], a[0, 5], a[0, 6], a[0, 7]
        q00, q01, q02, q20, q21, q22, q30, q31 = a[1, 0], a[1, 1], a[1, 2], a[1, 3], a[1, 4], a[1, 5], a[1, 6], a[1, 7]
        r00, r01, r02, r20, r21, r22, r30, r31 = a[2, 0], a[2, 1], a[2, 2], a[2, 3], a[2, 4], a[2, 5], a[2, 6], a[2, 7]
        v00, v01, v02, v20, v21, v22, v30, v31 = a[3, 0], a[3, 1], a[3, 2], a[3, 3], a[3, 4], a[3, 5], a[3, 6], a[3, 7]
        for col in range(n_cols):
            c0, c1, c2, c3 = s[0, col], s[1, col], s[2, col], s[3, col]
            # K1 = A1 S + B1, K2 = A2 (S + h/2 K1) + B2, K3 = A3 (S + h/2 K2) + B3, K4 = A4 (S + h K3) + B4
            k0 = p00 * c0 + p01 * c1 + p02 * c2 + b[0, 0, col]
            k2 = p20 * c0 + p21 * c1 + p22 * c2 + b[0, 1, col]
            k3 = p30 * c0 + p31 * c1
            sum0, sum1, sum2, sum3 = k0, c2, k2, k3
            t0, t1, t2 = c0 + hh * k0, c1 + hh * c2, c2 + hh * k2
            k0 = q00 * t0 + q01 * t1 + q02 * t2 + b[1, 0, col]
            k2 = q20 * t0 + q21 * t1 + q22 * t2 + b[1, 1, col]
            k3 = q30 * t0 + q31 * t1
            sum0, sum1, sum2, sum3 = sum0 + 2.0 * k0, sum1 + 2.0 * t2, sum2 + 2.0 * k2, sum3 + 2.0 * k3
            t0, t1, t2 = c0 + hh * k0, c1 + hh * t2, c2 + hh * k2
            k0 = r00 * t0 + r01 * t1 + r02 * t2 + b[2, 0, col]
            k2 = r20 * t0 + r21 * t1 + r22 * t2 + b[2, 1, col]
            k3 = r30 * t0 + r31 * t1
            sum0, sum1, sum2, sum3 = sum0 + 2.0 * k0, sum1 + 2.0 * t2, sum2 + 2.0 * k2, sum3 + 2.0 * k3
            t0, t1, t2 = c0 + h * k0, c1 + h * t2, c2 + h * k2
            k0 = v00 * t0 + v01 * t1 + v02 * t2 + b[3, 0, col]
            k2 = v20 * t0 + v21 * t1 + v22 * t2 + b[3, 1, col]
            k3 = v30 * t0 + v31 * t1
            sum0, sum1, sum2, sum3 = sum0 + 1.0 * k0, sum1 + 1.0 * t2, sum2 + 1.0 * k2, sum3 + 1.0 * k3
            s[0, col], s[1, col], s[2, col], s[3, col] = c0 + w6 * sum0, c1 + w6 * sum1, c2 + w6 * sum2, c3 + w6 * sum3
        if j + 1 == row_end[row]:
            row += 1
            for col in range(n_cols):
                out[row, 0, col], out[row, 1, col] = s[1, col], length * s[3, col]
    return out


def _propagate_loop(a, b, h_step, row_end, s0):
    """S at the rows (n_rows, n_x, n_cols) of dS/dt = A S + B through the RK4 stages, for any
    model: ``a`` (n_steps, 4, n_x, n_x) and ``b`` (n_steps, 4, n_x, n_p) its Jacobians at
    the stage states, ``s0`` (n_x, n_cols) the start (B acts on the first n_p columns).

    A's entries that are exactly zero (half of them: the kinematic rows, the xi column)
    are skipped, and each K row is summed column-vector by column-vector: 2.3x faster
    than the entry-by-entry triple loop, and the same bits (adding 0 * s changes nothing,
    and each entry's terms are added in the same order)."""
    n_x, n_cols = s0.shape[0], s0.shape[1]
    n_p = b.shape[3]
    out = np.empty((len(row_end) + 1, n_x, n_cols))
    out[0] = s0
    s = s0.copy()
    k_stage = np.zeros((n_x, n_cols))  # this stage's K = dS/dt, once the stage's S is formed
    k_sum = np.empty((n_x, n_cols))
    s_stage = np.empty((n_x, n_cols))
    row = 0
    for j in range(len(h_step)):
        h = h_step[j]
        for stage in range(4):
            # the stage's S: S, S + h/2 K1, S + h/2 K2, S + h K3
            w = 0.0 if stage == 0 else (h if stage == 3 else h / 2)
            for r in range(n_x):
                for col in range(n_cols):
                    s_stage[r, col] = s[r, col] + w * k_stage[r, col] if stage > 0 else s[r, col]
            # K = A S_stage + B, row by row
            for r in range(n_x):
                for col in range(n_p):
                    k_stage[r, col] = b[j, stage, r, col]
                for col in range(n_p, n_cols):
                    k_stage[r, col] = 0.0
                for m in range(n_x):
                    a_rm = a[j, stage, r, m]
                    if a_rm != 0.0:
                        for col in range(n_cols):
                            k_stage[r, col] += a_rm * s_stage[m, col]
            weight = _STAGE_WEIGHT[stage]
            for r in range(n_x):
                for col in range(n_cols):
                    k_sum[r, col] = k_stage[r, col] if stage == 0 else k_sum[r, col] + weight * k_stage[r, col]
        w = h / 6
        for r in range(n_x):
            for col in range(n_cols):
                s[r, col] += w * k_sum[r, col]
        if j + 1 == row_end[row]:
            row += 1
            out[row] = s
    return out


def _force_jacobian(code, t, c, th, q, delta, p, dx, dp):
    """:func:`_force` with its derivatives into ``dx`` and ``dp`` (:data:`FORCE_JACOBIANS`)."""
    if code == 1:
        return quadratic_drag_jacobian(t, c, th, q, delta, p, dx, dp)
    if code == 2:
        return buoyancy_offset_jacobian(t, c, th, q, delta, p, dx, dp)
    return periodic_disturbance_jacobian(t, c, th, q, delta, p, dx, dp)


def _effects_jacobians(k, eq17, forces, params, slots, servo, servo_p, servo_slot, offset, ddelta, t, x, u, b, dx, dp):
    """df/dx and df/dp of a model with the library's forces and servo at one point (time
    ``t``, state ``x``, command ``u``), the same terms as :meth:`ModelAtParameters.evaluate`'s
    in the same order: returns df/dx's entries that are not 0 or 1 (a00, a01, a02, a20,
    a21, a22, a30, a31 as :func:`_stage_jacobians`, then the servo column's a04, a24 and
    a44), and writes df/dp's chi, q and servo rows into ``b`` (3, >= n_p; the other rows
    are zero).  ``slots``: where each force's parameters start in p; ``ddelta`` (n_p,):
    d(command + fin offset)/dp, the command's part (a delay's) included only without a
    servo (with one the caller adds it to the servo row)."""
    g0, g1, g2, g3, d0, d1, n0, n1, n2, n3, mzg, wb, wzg, wxg, gam = k
    n_p = ddelta.shape[0]
    c, th, q = x[0], x[1], x[2]
    st, ct = math.sin(th), math.cos(th)
    delta = (x[4] if servo else u) + offset
    for i in range(n_p):
        b[0, i], b[1, i], b[2, i] = 0.0, 0.0, 0.0
    # the restoring and Coriolis terms h of Eq. (4) and d(h + F)/d(chi, theta, q)
    fz, fm = mzg * q * q + wb * ct, -mzg * c * q - wzg * st - wxg * ct
    hz0, hz1, hz2 = 0.0, -wb * st, 2 * mzg * q
    hm0, hm1, hm2 = -mzg * q, -wzg * ct + wxg * st, -mzg * c
    for f in range(len(forces)):
        ez, em = _force_jacobian(forces[f], t, c, th, q, delta, params[f], dx, dp)
        fz, fm = fz + ez, fm + em
        hz0, hz1, hz2 = hz0 + dx[0, 0], hz1 + dx[0, 1], hz2 + dx[0, 2]
        hm0, hm1, hm2 = hm0 + dx[1, 0], hm1 + dx[1, 1], hm2 + dx[1, 2]
        first = slots[f]
        for i in range(_FORCE_PARAMETERS[forces[f] - 1]):
            b[0, first + i] += n0 * dp[0, i] + n1 * dp[1, i]
            b[1, first + i] += n2 * dp[0, i] + n3 * dp[1, i]
    if eq17:
        b[0, 0], b[0, 1], b[1, 2], b[1, 3] = c, q, c, q
        b[0, 4], b[1, 5] = delta, delta
        b[0, 6], b[0, 7], b[1, 8], b[1, 9] = fz, fm, fz, fm
    else:
        # da/dp = N (dr/dp - dM/dp a), the coefficients' generalised forces (as _stage_jacobians)
        acc1 = g0 * c + g1 * q + d0 * delta + n0 * fz + n1 * fm
        acc2 = g2 * c + g3 * q + d1 * delta + n2 * fz + n3 * fm
        f0, f1, f2, f3, f4 = acc1 / 2, acc2 / 2, gam * c / 2, gam * q / 2, gam * gam * delta / 2
        b[0, 0], b[0, 1], b[0, 4], b[0, 5], b[0, 8] = n0 * f0, n0 * f1, n0 * f2, n0 * f3, n0 * f4
        b[1, 0], b[1, 1], b[1, 4], b[1, 5], b[1, 8] = n2 * f0, n2 * f1, n2 * f2, n2 * f3, n2 * f4
        b[0, 2], b[0, 3], b[0, 6], b[0, 7], b[0, 9] = n1 * f0, n1 * f1, n1 * f2, n1 * f3, n1 * f4
        b[1, 2], b[1, 3], b[1, 6], b[1, 7], b[1, 9] = n3 * f0, n3 * f1, n3 * f2, n3 * f3, n3 * f4
    for i in range(n_p):
        b[0, i] += d0 * ddelta[i]  # the library's forces do not depend on the fin angle
        b[1, i] += d1 * ddelta[i]
    a44 = 0.0
    if servo:
        tau = servo_p[0]
        a44 = -1.0 / tau
        b[2, servo_slot] += -(u - x[4]) / tau**2
    return (n0 * hz0 + n1 * hm0 + g0, n0 * hz1 + n1 * hm1, n0 * hz2 + n1 * hm2 + g1,
            n2 * hz0 + n3 * hm0 + g2, n2 * hz1 + n3 * hm1, n2 * hz2 + n3 * hm2 + g3,
            ct, -gam * ct - c * st, d0, d1, a44)


def _rk4_effects_sensitivities_loop(k, eq17, forces, params, slots, servo, servo_p, servo_slot, offset, d_fin,
                                    stage_x, t_stage, u_stage, du_stage, h_step, row_end, s0):
    """S = d states / d columns at the rows (n_rows, n_x, n_cols) of a model with the
    library's forces and servo, the exact derivative of :func:`_rk4_effects_loop`'s RK4
    map from ``s0`` (n_x, n_cols), its Jacobians worked out stage by stage
    (:func:`_effects_jacobians`) instead of stored.  ``stage_x`` (n_steps, 4, n_x) the
    stage states, ``t_stage`` (n_steps, 4) their times, ``u_stage`` (n_steps, 3) the command
    at each step's start, middle and end, ``du_stage`` its derivative (n_steps, 3, n_p) or
    (0, 3, n_p) when it has none.

    Each K row's terms are added in :func:`_propagate_loop`'s order (B first, then A's
    entries by column), so that the result is that of the stage Jacobians evaluated with
    NumPy and propagated, to the bit (tests/core/test_kernel.py; the library's forces'
    state derivatives touch different states, so the order in which they are summed does
    not show either)."""
    n_x, n_cols = s0.shape[0], s0.shape[1]
    n_p = d_fin.shape[0]
    out = np.empty((len(row_end) + 1, n_x, n_cols))
    out[0] = s0
    # S, this stage's K and the stages' weighted sum, each with a fifth row (zero without a servo)
    s, k_stage, k_sum = np.zeros((5, n_cols)), np.zeros((5, n_cols)), np.zeros((5, n_cols))
    s[:n_x] = s0
    b = np.zeros((3, n_cols))  # df/dp's chi, q and servo rows; zero beyond n_p
    dx, dp, ddelta = np.zeros((2, 3)), np.zeros((2, 5)), np.empty(n_p)
    has_du, row = du_stage.shape[0] > 0, 0
    for j in range(len(h_step)):
        h = h_step[j]
        for stage in range(4):
            m = _stage_command(stage, j, d_fin, du_stage, has_du and not servo, ddelta)
            a00, a01, a02, a20, a21, a22, a30, a31, a04, a24, a44 = _effects_jacobians(
                k, eq17, forces, params, slots, servo, servo_p, servo_slot, offset, ddelta,
                t_stage[j, stage], stage_x[j, stage], u_stage[j, m], b, dx, dp)
            if servo and has_du:  # a delayed command into the servo
                rate = 1.0 / servo_p[0]
                for i in range(n_p):
                    b[2, i] += rate * du_stage[j, m, i]
            w = 0.0 if stage == 0 else (h if stage == 3 else h / 2)
            weight = _STAGE_WEIGHT[stage]
            for col in range(n_cols):
                # the stage's S: S, S + h/2 K1, S + h/2 K2, S + h K3; then K = B + A S_stage
                if stage > 0:
                    s0c = s[0, col] + w * k_stage[0, col]
                    s1c = s[1, col] + w * k_stage[1, col]
                    s2c = s[2, col] + w * k_stage[2, col]
                    s4c = s[4, col] + w * k_stage[4, col]
                else:
                    s0c, s1c, s2c, s4c = s[0, col], s[1, col], s[2, col], s[4, col]
                k0 = b[0, col] + a00 * s0c + a01 * s1c + a02 * s2c
                k2 = b[1, col] + a20 * s0c + a21 * s1c + a22 * s2c
                k4 = 0.0
                if servo:
                    k0 += a04 * s4c
                    k2 += a24 * s4c
                    k4 = b[2, col] + a44 * s4c
                k_stage[0, col], k_stage[1, col], k_stage[2, col] = k0, s2c, k2
                k_stage[3, col], k_stage[4, col] = a30 * s0c + a31 * s1c, k4
            # the stages' weighted sum, then the step: the rows as :func:`_propagate_loop` has them
            for r in range(5):
                for col in range(n_cols):
                    k_sum[r, col] = k_stage[r, col] if stage == 0 else k_sum[r, col] + weight * k_stage[r, col]
        for r in range(5):
            for col in range(n_cols):
                s[r, col] += (h / 6) * k_sum[r, col]
        if j + 1 == row_end[row]:
            row += 1
            out[row] = s[:n_x]
    return out


# ---------------------------------------------------------------------- all segments at once
# A log's fit simulates its segments (multiple shooting) at one parameter point: the
# loops below run the loops above over every segment in one call, so that the Python
# around a simulation is paid once per evaluation, not once per segment.  Segment g's
# steps are ``first_step[g]:first_step[g + 1]`` of the concatenated step arrays, its rows
# ``first_row[g]:first_row[g + 1]`` of the results, and its ``row_end`` (the step count at
# each row after its first) is ``row_end[first_row[g] - g:first_row[g + 1] - g - 1]``.
# Each segment's numbers are those of the single-segment loop, to the bit.  (Each jitted
# function has a code object of its own: numba's cache tells functions apart by their
# code's name and place, so one code compiled with two different inner loops would share
# an entry.)

def _put_segment(states, stages, st, sx, a, b, r0, r1, keep, bad):
    """Segment rows ``r0:r1`` and steps ``a:b`` into the results; True when it went beyond
    the limits (row ``bad``), which ends the loop."""
    states[r0:r1] = st
    if keep:
        stages[a:b] = sx
    return bad >= 0


def _states_segments_loop(k, h_step, u_stage, x0s, row_end, first_step, first_row, limits, keep):
    """:func:`_rk4_states_loop` over segments: states (n_rows, 4), stage states
    (n_steps or 0, 4, 4), and (segment, its row) of the first row beyond ``limits`` or
    (-1, -1); it stops there."""
    n_seg = x0s.shape[0]
    states = np.empty((first_row[n_seg], 4))
    stages = np.empty((first_step[n_seg] if keep else 0, 4, 4))
    for g in range(n_seg):
        a, b, r0, r1 = first_step[g], first_step[g + 1], first_row[g], first_row[g + 1]
        st, sx, bad = _rk4_states_loop(k, h_step[a:b], u_stage[a:b], x0s[g], row_end[r0 - g:r1 - g - 1], limits, keep)
        if _put_segment(states, stages, st, sx, a, b, r0, r1, keep, bad):
            return states, stages, g, bad
    return states, stages, -1, -1


def _effects_segments_loop(k, forces, params, servo, servo_p, offset, h_step, t_step, u_stage, x0s, row_end, first_step,
                           first_row, limits, keep):
    """:func:`_rk4_effects_loop` over segments (``x0s`` (n_seg, 5)); as :func:`_states_segments_loop`."""
    n_seg = x0s.shape[0]
    states = np.empty((first_row[n_seg], 5))
    stages = np.empty((first_step[n_seg] if keep else 0, 4, 5))
    for g in range(n_seg):
        a, b, r0, r1 = first_step[g], first_step[g + 1], first_row[g], first_row[g + 1]
        st, sx, bad = _rk4_effects_loop(k, forces, params, servo, servo_p, offset, h_step[a:b], t_step[a:b], u_stage[a:b],
                                        x0s[g], row_end[r0 - g:r1 - g - 1], limits, keep)
        if _put_segment(states, stages, st, sx, a, b, r0, r1, keep, bad):
            return states, stages, g, bad
    return states, stages, -1, -1


def _sensitivities_segments_loop(k, eq17, stage_x, u_stage, fin_offset, du_stage, d_fin, h_step, row_end, first_step,
                                 first_row, s0s, length):
    """:func:`_rk4_sensitivities_loop` over segments (``s0s`` (n_seg, 4, n_cols)): (n_rows, 2, n_cols)."""
    n_seg = s0s.shape[0]
    out = np.empty((first_row[n_seg], 2, s0s.shape[2]))
    for g in range(n_seg):
        a, b, r0, r1 = first_step[g], first_step[g + 1], first_row[g], first_row[g + 1]
        out[r0:r1] = _rk4_sensitivities_loop(k, eq17, stage_x[a:b], u_stage[a:b], fin_offset, du_stage, d_fin, h_step[a:b],
                                             row_end[r0 - g:r1 - g - 1], s0s[g], length)
    return out


def _effects_sensitivities_segments_loop(k, eq17, forces, params, slots, servo, servo_p, servo_slot, offset, d_fin, stage_x,
                                         t_stage, u_stage, du_stage, h_step, row_end, first_step, first_row, s0s):
    """:func:`_rk4_effects_sensitivities_loop` over segments (``s0s`` (n_seg, n_x, n_cols)): (n_rows, n_x, n_cols)."""
    n_seg = s0s.shape[0]
    out = np.empty((first_row[n_seg], s0s.shape[1], s0s.shape[2]))
    for g in range(n_seg):
        a, b, r0, r1 = first_step[g], first_step[g + 1], first_row[g], first_row[g + 1]
        out[r0:r1] = _rk4_effects_sensitivities_loop(k, eq17, forces, params, slots, servo, servo_p, servo_slot, offset, d_fin,
                                                     stage_x[a:b], t_stage[a:b], u_stage[a:b], du_stage, h_step[a:b],
                                                     row_end[r0 - g:r1 - g - 1], s0s[g])
    return out


# ---------------------------------------------------------------------- backend selection
#: ``auto``: compiled when numba's cache of these loops is ready (else compiled in the
#: background for the next process); ``numba``: compiled now if need be; ``numpy``: never.
MODES = ('auto', 'numba', 'numpy')
_lock = threading.Lock()
_compiled: dict[str, object] = {}
_mode = os.environ.get('VEHICLE_SYSID_KERNEL', 'auto').strip().lower() or 'auto'
_background: list[subprocess.Popen] = []
_work = [0]  # RK4 steps integrated so far, in the mode auto before its decision


def _numba_version() -> str | None:
    try:
        return importlib.metadata.version('numba')
    except importlib.metadata.PackageNotFoundError:
        return None


@functools.lru_cache(maxsize=1)
def _ready_marker() -> pathlib.Path | None:
    """The file :func:`warm` leaves once numba has cached this source's loops (None: no numba).

    Named by this file's contents, numba's and Python's versions: an edit or an upgrade
    makes a new name, so a stale cache is never taken for a ready one.
    """
    version = _numba_version()
    if version is None:
        return None
    digest = hashlib.sha1(pathlib.Path(__file__).read_bytes() + f'{version} {sys.version}'.encode()).hexdigest()[:16]
    return _cache_directory() / f'vehicle_sysid-kernel-{digest}.ready'


def _cache_directory() -> pathlib.Path:
    """Where numba keeps this module's cache, by its own rule: ``NUMBA_CACHE_DIR`` if set,
    else ``__pycache__`` beside this file if writable, else the user's cache directory."""
    if os.environ.get('NUMBA_CACHE_DIR'):
        return pathlib.Path(os.environ['NUMBA_CACHE_DIR'])
    in_tree = pathlib.Path(__file__).parent / '__pycache__'
    try:
        in_tree.mkdir(exist_ok=True)
        if os.access(in_tree, os.W_OK):
            return in_tree
    except OSError:
        pass
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return pathlib.Path(base) / 'vehicle_sysid'


def _compile() -> tuple[object, ...] | None:
    """The compiled loops (compiled, or loaded from numba's cache) in the order states,
    sensitivities, propagation, states with effects; None without numba."""
    with _lock:
        if 'loops' not in _compiled:
            try:
                import numba  # noqa: PLC0415 (about 0.2 s: only once a simulation needs it)
            except ImportError:
                _compiled['loops'] = None
            else:
                _compiled['loops'] = _jit_loops(numba)
        return _compiled['loops']


def _jit_loops(numba) -> tuple[object, ...]:
    jit = numba.njit(cache=True, nogil=True, error_model='numpy')
    # the helpers are inlined into the loops (a call per stage costs more than its arithmetic)
    inline = numba.njit(cache=True, inline='always', error_model='numpy')
    stages = {'_new_stage_store': inline(_new_stage_array), '_put_stages': jit(_put_stage_array)}
    force = inline(_with_globals(_force, **{f.__name__: inline(f) for f in FORCE_TWINS}))
    servo = inline(_with_globals(_servo, first_order_servo=inline(first_order_servo)))
    effects_rhs = inline(_with_globals(_effects_rhs, eq4=inline(eq4), _force=force, _servo=servo))
    force_jacobian = inline(_with_globals(_force_jacobian, **{f.__name__: inline(f) for f in FORCE_JACOBIANS}))
    effects_jacobians = inline(_with_globals(_effects_jacobians, _force_jacobian=force_jacobian))
    stage_command = inline(_stage_command)
    states = jit(_with_globals(_rk4_states_loop, eq4=inline(eq4), **stages))
    # (no fastmath: fused multiply-adds would take 10 % more off, but move the results in
    # the 16th digit, and with them where the paper rule's gradient test stops)
    sensitivities = jit(_with_globals(_rk4_sensitivities_loop, _stage_jacobians=inline(_stage_jacobians),
                                      _stage_command=stage_command))
    effects_states = jit(_with_globals(_rk4_effects_loop, _effects_rhs=effects_rhs, **stages))
    effects_sensitivities = jit(_with_globals(_rk4_effects_sensitivities_loop, _effects_jacobians=effects_jacobians,
                                              _stage_command=stage_command))
    return (states, sensitivities, jit(_propagate_loop), effects_states, effects_sensitivities,
            jit(_with_globals(_states_segments_loop, _rk4_states_loop=states, _put_segment=inline(_put_segment))),
            jit(_with_globals(_sensitivities_segments_loop, _rk4_sensitivities_loop=sensitivities)),
            jit(_with_globals(_effects_segments_loop, _rk4_effects_loop=effects_states, _put_segment=inline(_put_segment))),
            jit(_with_globals(_effects_sensitivities_segments_loop, _rk4_effects_sensitivities_loop=effects_sensitivities)),
            jit(first_order_settle))


def _with_globals(function, **replacements):
    """``function`` reading ``replacements`` instead of this module's plain-Python helpers
    (numba calls only compiled functions from compiled code)."""
    namespace = {**function.__globals__, **replacements}
    return types.FunctionType(function.__code__, namespace, function.__name__, function.__defaults__)


#: In the mode ``auto``, a process takes the compiled loops once it has integrated this
#: many RK4 steps (about 1 s of the NumPy paths' work; loading the cache costs 0.6 s):
#: a small fit (Table 1: about 4600 steps, sensitivities included) never pays for loading.
AUTO_STEPS = 50_000


def _loops(work: int = 0) -> tuple[object, ...] | None:
    """The compiled loops if a simulation of ``work`` RK4 steps should use them, else None.

    In the mode ``auto`` this is decided once per process, when its simulations have
    integrated :data:`AUTO_STEPS` steps: numba's cache is ready (load it), or it is
    compiled in the background for the next process while this one stays on NumPy.
    The decision depends on the work done, not on time, so a run is reproducible.
    """
    loops = _compiled.get('loops')
    if loops is not None and (_mode == 'numba' or _mode == 'auto'):
        return loops  # the common case, without the lock (a fit asks twice per trial point)
    if _mode not in MODES:
        msg = f'VEHICLE_SYSID_KERNEL must be one of {", ".join(MODES)}, got {_mode!r}'
        raise ModelError(msg)
    if _mode == 'numpy':
        return None
    if 'loops' in _compiled or _mode == 'numba':
        return _compile()
    if 'auto' not in _compiled:
        _work[0] += work
        if _work[0] < AUTO_STEPS:
            return None
        _compiled['auto'] = _cache_ready()
    return _compile() if _compiled['auto'] else None


def _cache_ready() -> bool:
    """Whether numba's cache holds these loops; if not (numba installed), start compiling them."""
    marker = _ready_marker()
    if marker is None:
        return False
    if marker.exists():
        return True
    _compile_in_background()
    return False


def compiled(work: int = 0) -> bool:
    """Whether a simulation of ``work`` RK4 steps takes the compiled loops (counted as work)."""
    return _loops(work) is not None


#: A background compile younger than this (s) is taken to be still running.
COMPILING_FOR = 600.0


def _compile_in_background() -> None:
    """Once per process: a detached interpreter compiles the loops into numba's cache, so
    that this one (a one-shot command, say) is not held up by compiling.  Not when another
    process started one in the last :data:`COMPILING_FOR` seconds (several nodes starting
    at once would otherwise each compile)."""
    with _lock:
        if _background:
            return
        busy = _ready_marker().with_suffix('.compiling')
        try:
            if time.time() - busy.stat().st_mtime < COMPILING_FOR:
                _background.append(None)
                return
        except OSError:
            pass  # none running
        try:
            busy.parent.mkdir(parents=True, exist_ok=True)
            busy.touch()
        except OSError:
            pass
        # the interpreter imports this very copy of the package (not one its working
        # directory or PYTHONPATH would find first)
        root = str(pathlib.Path(__file__).resolve().parents[2])
        code = f'import sys; sys.path.insert(0, {root!r}); from vehicle_sysid.core import kernel; kernel.warm()'
        try:
            _background.append(subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.DEVNULL,
                                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                                start_new_session=True))
        except OSError:
            _background.append(None)  # not tried again; the NumPy paths serve


def set_backend(name: str) -> None:
    """Choose ``'auto'``, ``'numba'`` (compile now if need be) or ``'numpy'`` (never compiled)."""
    global _mode
    if name not in MODES:
        msg = f'kernel backend must be one of {", ".join(MODES)}, got {name!r}'
        raise ModelError(msg)
    _mode = name


def backend() -> str:
    """``'numba'`` when simulations now take the compiled loops, else ``'numpy'``."""
    return 'numba' if _loops() is not None else 'numpy'


def warm(compile: bool = True) -> str:
    """Take the compiled loops from now on (a node, a worker or a long job at its start),
    loading them and running them once so that no fit pays for it.

    With ``compile`` false only a ready cache is loaded; otherwise the loops are compiled
    in the background for the next process and this one stays on NumPy (a one-shot
    command is never held up by compiling).  Leaves the ready marker.  Returns the
    backend in use: ``'numpy'`` in the mode ``numpy``, without numba, or not ready.
    """
    if _mode == 'numpy':
        return 'numpy'
    if not compile and 'loops' not in _compiled and not _cache_ready():
        return 'numpy'
    loops = _compile()
    if loops is None:
        return 'numpy'
    k = (0.0,) * 14 + (1.0,)
    row_end = np.array([1], dtype=np.int64)
    _, stages, _ = loops[0](k, np.array([0.05]), np.zeros((1, 3)), np.zeros(4), row_end, np.ones(3), True)
    loops[1](k, False, stages, np.zeros((1, 3)), 0.0, np.zeros((0, 3, 10)), np.zeros(10), np.array([0.05]), row_end,
             np.zeros((4, 14)), 1.0)
    loops[2](np.zeros((1, 4, 5, 5)), np.zeros((1, 4, 5, 11)), np.array([0.05]), row_end, np.zeros((5, 15)))
    loops[3](k, np.array([1], dtype=np.int64), np.zeros((1, 5)), True, np.ones(1), 0.0, np.array([0.05]), np.zeros(1),
             np.zeros((1, 3)), np.zeros(5), row_end, np.ones(3), True)
    loops[4](k, False, np.array([1], dtype=np.int64), np.zeros((1, 5)), np.array([10], dtype=np.int64), True, np.ones(1), 14,
             0.0, np.zeros(15), np.zeros((1, 4, 5)), np.zeros((1, 4)), np.zeros((1, 3)), np.zeros((0, 3, 15)),
             np.array([0.05]), row_end, np.zeros((5, 19)))
    first = np.array([0, 1], dtype=np.int64)
    first_row = np.array([0, 2], dtype=np.int64)
    _, stages, _, _ = loops[5](k, np.array([0.05]), np.zeros((1, 3)), np.zeros((1, 4)), row_end, first, first_row, np.ones(3), True)
    loops[6](k, False, stages, np.zeros((1, 3)), 0.0, np.zeros((0, 3, 10)), np.zeros(10), np.array([0.05]), row_end, first,
             first_row, np.zeros((1, 4, 14)), 1.0)
    _, stages5, _, _ = loops[7](k, np.array([1], dtype=np.int64), np.zeros((1, 5)), True, np.ones(1), 0.0, np.array([0.05]),
                                np.zeros(1), np.zeros((1, 3)), np.zeros((1, 5)), row_end, first, first_row, np.ones(3), True)
    loops[8](k, False, np.array([1], dtype=np.int64), np.zeros((1, 5)), np.array([10], dtype=np.int64), True, np.ones(1), 14,
             0.0, np.zeros(15), stages5, np.zeros((1, 4)), np.zeros((1, 3)), np.zeros((0, 3, 15)), np.array([0.05]), row_end,
             first, first_row, np.zeros((1, 5, 19)))
    loops[9](np.zeros(2), np.ones(1), np.ones(1), 0.1)
    marker = _ready_marker()
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        pass  # a read-only home: processes in the mode auto compile in the background each time
    return 'numba'


def base_constants(dyn: object) -> tuple[float, ...]:
    """The 15 constants ``k`` of the loops for a :class:`ModelAtParameters` (module docstring)."""
    (g0, g1, g2, g3), (d0, d1), (n0, n1, n2, n3) = dyn.base_constants()
    v = dyn.model.vehicle
    return (g0, g1, g2, g3, d0, d1, n0, n1, n2, n3, float(v.m * v.zg), float(v.W - v.B), float(v.W * v.zg),
            float(v.W * v.xg), float(v.Gamma))


def rk4_states(k: tuple, h_step: np.ndarray, u_stage: np.ndarray, x0: np.ndarray, row_end: np.ndarray,
               limits: tuple[float, float, float], keep: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """RK4 of Eq. (4) over the grid: states at the rows (n_rows, 4), stage states
    (n_steps, 4, 4) when ``keep``, and the first row beyond ``limits`` (or -1).

    Parameters
    ----------
    k : tuple of 15 floats
        :func:`base_constants`.
    h_step : ndarray (n_steps,)
        Step sizes (s).
    u_stage : ndarray (n_steps, 3)
        Fin angle (rad) at each step's start, middle and end.
    x0 : ndarray (4,)
    row_end : ndarray (n_rows - 1,) of int
        Number of steps taken when each row after the first is reached.
    limits : (chi, theta, q) bounds
    """
    loops = _loops(len(h_step))
    if loops is not None:
        return loops[0](k, h_step, u_stage, x0, row_end, np.asarray(limits, dtype=float), keep)
    # plain Python: lists and tuples index faster than arrays element by element
    states, stages, bad = _rk4_states_loop(k, h_step.tolist(), u_stage.tolist(), x0.tolist(),
                                           row_end.tolist(), tuple(limits), keep)
    stage_x = np.array(stages, dtype=float).reshape(-1, 4, 4) if keep and bad < 0 else np.empty((0, 4, 4))
    return states, stage_x, bad


def rk4_sensitivities(k: tuple, eq17: bool, stage_x: np.ndarray, u_stage: np.ndarray, fin_offset: float,
                      du_stage: np.ndarray | None, d_fin: np.ndarray, h_step: np.ndarray, row_end: np.ndarray,
                      s0: np.ndarray, length: float) -> np.ndarray | None:
    """Compiled output sensitivities at the rows (n_rows, 2, n_cols), or None when not
    compiled (the caller then takes its NumPy pass).

    Parameters
    ----------
    k : tuple of 15 floats
    eq17 : bool
        The Eq. (17) parametrisation (else the coefficients).
    stage_x : ndarray (n_steps, 4, 4)
        The stage states :func:`rk4_states` kept.
    u_stage : ndarray (n_steps, 3)
        The command (rad) at each step's start, middle and end, without ``fin_offset``.
    du_stage : ndarray (n_steps, 3, n_p) or None
        Its derivative with respect to the parameters (a delay's).
    d_fin : ndarray (n_p,)
        d fin_offset / dp.
    s0 : ndarray (4, n_cols)
        d x0 / d columns; the first n_p columns are the parameters'.
    length : float
        Vehicle length (m): depth = xi * length.
    """
    loops = _loops()
    if loops is None:
        return None
    n_p = d_fin.shape[0]
    du = _no_command_derivative(n_p) if du_stage is None else np.ascontiguousarray(du_stage, dtype=float)
    return loops[1](k, bool(eq17), stage_x, u_stage, float(fin_offset), du, d_fin, h_step, row_end, s0, float(length))


def settle_first_order(values: np.ndarray, decay: np.ndarray, spans: np.ndarray, tau: float) -> tuple[float, float]:
    """:func:`~vehicle_sysid.core.effects.first_order_settle` compiled, or as Python over
    lists (a servo's start is settled for every segment at every evaluation: a 2-minute
    log's diagnosis settles some 9000 times, up to 60 tau of rows each).

    Parameters
    ----------
    values : ndarray (n + 1,)
        Held commands (rad).
    decay, spans : ndarray (n,)
        exp(-span / tau) and the intervals (s).
    tau : float
        Servo time constant (s).
    """
    loops = _loops()
    if loops is not None:
        return loops[9](values, decay, spans, float(tau))
    return first_order_settle(values.tolist(), decay.tolist(), spans.tolist(), tau)


@functools.lru_cache(maxsize=64)
def _no_command_derivative(n_p: int) -> np.ndarray:
    """The (0, 3, n_p) stand-in for a command with no derivative of its own (read only)."""
    return np.zeros((0, 3, n_p))


def propagate(a: np.ndarray, b: np.ndarray, h_step: np.ndarray, row_end: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
    """Compiled sensitivities of any model from its stage Jacobians, at the rows
    (n_rows, n_x, n_cols); None when not compiled (the caller then composes the step maps
    with NumPy).

    Parameters
    ----------
    a : ndarray (n_steps, 4, n_x, n_x)
        df/dx at the four RK4 stages of every step.
    b : ndarray (n_steps, 4, n_x, n_p)
        df/dp there.
    h_step : ndarray (n_steps,)
    row_end : ndarray (n_rows - 1,) of int
    s0 : ndarray (n_x, n_cols)
        d x0 / d columns; the first n_p columns are the parameters'.
    """
    loops = _loops()
    if loops is None:
        return None
    return loops[2](np.ascontiguousarray(a), np.ascontiguousarray(b), h_step, row_end, np.ascontiguousarray(s0))


def rk4_effects_sensitivities(k: tuple, eq17: bool, effects: tuple, slots: np.ndarray, servo_slot: int, offset: float,
                              d_fin: np.ndarray, stage_x: np.ndarray, t_stage: np.ndarray, u_stage: np.ndarray,
                              du_stage: np.ndarray | None, h_step: np.ndarray, row_end: np.ndarray,
                              s0: np.ndarray) -> np.ndarray | None:
    """Compiled state sensitivities at the rows (n_rows, n_x, n_cols) of a model with the
    library's forces and servo (what :func:`effect_codes` gave as ``effects``), or None
    when not compiled (the caller then takes its NumPy pass).

    Parameters
    ----------
    slots : ndarray (n_forces,) of int
        Where each force effect's parameters start in p.
    servo_slot : int
        Where the servo's time constant is in p (any value without a servo).
    stage_x : ndarray (n_steps, 4, n_x)
        The stage states :func:`rk4_effects_states` kept.
    t_stage : ndarray (n_steps, 4)
        Their times (s).
    u_stage : ndarray (n_steps, 3)
        The command (rad) at each step's start, middle and end, without ``offset``.
    du_stage : ndarray (n_steps, 3, n_p) or None
        Its derivative (a delay's).
    s0 : ndarray (n_x, n_cols)
        d x0 / d columns; the first n_p columns are the parameters'.
    """
    loops = _loops()
    if loops is None:
        return None
    codes, params, servo, servo_p = effects
    n_p = d_fin.shape[0]
    du = np.zeros((0, 3, n_p)) if du_stage is None else np.ascontiguousarray(du_stage, dtype=float)
    return loops[4](k, bool(eq17), codes, params, np.asarray(slots, dtype=np.int64), servo, servo_p, int(servo_slot),
                    float(offset), d_fin, stage_x, np.ascontiguousarray(t_stage), u_stage, du, h_step, row_end,
                    np.ascontiguousarray(s0))


def effect_codes(dyn: object) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray] | None:
    """What the compiled loop needs of a model's effects at its parameters: force codes
    (n_forces,), their parameter rows (n_forces, 5), whether a servo sits between command
    and fins, and its parameters; None when an effect is not one it knows."""
    codes, rows = [], []
    for effect, p in dyn.force_effects:
        twin = getattr(effect, 'compiled_twin', None)
        if twin not in FORCE_TWINS or len(p) > 5:
            return None
        codes.append(FORCE_TWINS.index(twin) + 1)
        rows.append(np.pad(np.asarray(p, dtype=float), (0, 5 - len(p))))
    servo_p = np.ones(1)
    if dyn.servo_effect is not None:
        effect, p = dyn.servo_effect
        if getattr(effect, 'compiled_twin', None) is not first_order_servo:
            return None
        effect.scalar_servo(0.0, 0.0, p)  # the parameter check (a ModelError), as the Python loop makes it
        servo_p = np.asarray(p, dtype=float)
    params = np.array(rows) if rows else np.zeros((0, 5))
    return np.array(codes, dtype=np.int64), params, dyn.servo_effect is not None, servo_p


def rk4_effects_states(k: tuple, terms: tuple, effects: tuple | None, offset: float, h_step: np.ndarray,
                       t_step: np.ndarray, u_stage: np.ndarray, x0: np.ndarray, row_end: np.ndarray,
                       limits: tuple[float, float, float], keep: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """RK4 of a model with forces and a servo that have scalar twins: states at the rows
    (n_rows, n_x), stage states (n_steps, 4, n_x) when ``keep``, first row beyond ``limits``
    (or -1).  Compiled when ``effects`` (what :func:`effect_codes` gave) is not None and
    the loops are in use; otherwise the same loop in plain Python over ``terms`` (what
    :meth:`ModelAtParameters.scalar_effect_terms` gave).  ``t_step`` (n_steps,): the
    steps' start times."""
    n_x = x0.size
    loops = _loops(len(h_step)) if effects is not None else None
    if loops is not None:
        codes, params, servo, servo_p = effects
        start = np.zeros(5)
        start[:n_x] = x0
        states, stages, bad = loops[3](k, codes, params, servo, servo_p, float(offset), h_step, t_step, u_stage, start,
                                       row_end, np.asarray(limits, dtype=float), keep)
    else:
        forces, servo_term = terms
        servo, servo_p = servo_term if servo_term is not None else (None, ())
        start = [*x0.tolist(), 0.0][:5]
        states, stage_list, bad = _python_effects_loop(k, tuple(f for f, _ in forces), [p for _, p in forces], servo, servo_p,
                                                       offset, h_step.tolist(), t_step.tolist(), u_stage.tolist(), start,
                                                       row_end.tolist(), tuple(limits), keep)
        stages = np.array(stage_list, dtype=float).reshape(-1, 4, 5) if keep and bad < 0 else np.empty((0, 4, 5))
    if n_x == 4:
        return states[:, :4].copy(), np.ascontiguousarray(stages[:, :, :4]), bad
    return states, stages, bad


def segments_states(k: tuple, effects: tuple | None, offset: float, h_step: np.ndarray, t_step: np.ndarray,
                    u_stage: np.ndarray, x0s: np.ndarray, row_end: np.ndarray, first_step: np.ndarray, first_row: np.ndarray,
                    limits: tuple[float, float, float], keep: bool) -> tuple[np.ndarray, np.ndarray, int, int] | None:
    """The states of several segments in one compiled call, or None when not compiled.

    Parameters as :func:`rk4_states` (``effects`` None: the base model, ``u_stage``
    including the fin offset) or :func:`rk4_effects_states` (``effects`` what
    :func:`effect_codes` gave; ``offset`` the fin offset), concatenated over the segments
    as the comment above :func:`_states_segments_loop` says; ``x0s`` (n_seg, 4) or
    (n_seg, 5) with effects.  Returns states (n_rows, 4 or 5), stage states (n_steps, 4,
    4 or 5) when ``keep``, and (segment, row within it) of the first row beyond
    ``limits``, or (-1, -1).
    """
    loops = _loops(len(h_step))
    if loops is None:
        return None
    lim = np.asarray(limits, dtype=float)
    if effects is None:
        return loops[5](k, h_step, u_stage, x0s, row_end, first_step, first_row, lim, keep)
    codes, params, servo, servo_p = effects
    return loops[7](k, codes, params, servo, servo_p, float(offset), h_step, t_step, u_stage, x0s, row_end, first_step,
                    first_row, lim, keep)


def segments_sensitivities(k: tuple, eq17: bool, effects: tuple | None, slots: np.ndarray, servo_slot: int, offset: float,
                           d_fin: np.ndarray, stage_x: np.ndarray, t_stage: np.ndarray, u_stage: np.ndarray, h_step: np.ndarray,
                           row_end: np.ndarray, first_step: np.ndarray, first_row: np.ndarray, s0s: np.ndarray,
                           length: float) -> np.ndarray | None:
    """The sensitivities of several segments in one compiled call (no reshaped command), or
    None when not compiled: output sensitivities (n_rows, 2, n_cols) of the base model
    (``effects`` None; ``u_stage`` without the fin offset, which is ``offset``), state
    sensitivities (n_rows, n_x, n_cols) with effects.  Parameters as
    :func:`rk4_sensitivities` and :func:`rk4_effects_sensitivities`, concatenated over the
    segments; ``s0s`` (n_seg, n_x, n_cols).
    """
    loops = _loops()
    if loops is None:
        return None
    du = np.zeros((0, 3, d_fin.shape[0]))
    if effects is None:
        return loops[6](k, bool(eq17), stage_x, u_stage, float(offset), du, d_fin, h_step, row_end, first_step, first_row, s0s,
                        float(length))
    codes, params, servo, servo_p = effects
    return loops[8](k, bool(eq17), codes, params, np.asarray(slots, dtype=np.int64), servo, servo_p, int(servo_slot), float(offset),
                    d_fin, stage_x, t_stage, u_stage, du, h_step, row_end, first_step, first_row, s0s)


#: The effects loop in plain Python: the effects' twins are called as they are.
_python_effects_loop = _with_globals(_rk4_effects_loop, _effects_rhs=_with_globals(_effects_rhs, _force=_call_force,
                                                                                     _servo=_call_servo))
