"""How a candidate effect's parameters move the outputs, against what the fit can already do.

At a fit, every parameter p_j has a weighted output-sensitivity column J_j (the change
of the noise-weighted pitch and depth at every measured row per unit of p_j, from the
forward sensitivity equations).  For an effect added to the model:

* :func:`residual_correlation` -- the largest |correlation| of the fit's weighted
  residual with an effect column after projecting off the columns of the free
  parameters: how much of what the fit left over the effect could explain.
* :func:`periodic_frequency` -- the angular frequency at which a periodic heave force and
  pitch moment would explain the most of the fit's residual: a matched filter through
  the vehicle's linearised response (transfer functions at the fitted trim; the
  transient each segment's start adds lies in its initial-state columns, which are
  projected off with the coefficients').  The residual's spectral peak misses a slow
  wave that segments with their own initial states flatten; this scan does not, and is
  cheap enough for a grid fine enough (a quarter of the record's resolution 2 pi / T) not to
  step over a sharp peak.
* :func:`absorption` -- each effect column regressed on the free parameters' columns
  (coefficients and initial states): J_e = sum_k beta_k J_k + rest.  An effect of size s
  changes the best fit's coefficients by beta_k s and the cost only by |rest|^2 s^2 / sigma^2
  (chi-square units, sigma^2 the fit's residual variance).  The largest size that stays
  below a detection threshold (the likelihood-ratio statistic ``undetectable``) is
  s* = sqrt(undetectable) sigma / |rest|; the effect is *absorbed* when that unseen size
  moves some coefficient by more than ``BIAS_LIMIT`` of its standard errors.  Those
  coefficients are named: if the effect is present they are biased and neither the
  residual nor the likelihood can tell (e.g. a buoyancy offset against Z_wdot and
  M_wdot, which scale the static heave force through the mass matrix).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .effect_base import Effect
from .estimation import FitResult
from .model import PitchPlaneModel
from .record import Record
from .simulation import InputSignal, simulate_with_sensitivities

__all__ = ['Absorption', 'absorption', 'FrequencyScan', 'periodic_frequency', 'periodic_scan', 'residual_correlation', 'BIAS_LIMIT']

#: An effect is absorbed when a size of it that the likelihood cannot detect moves a
#: free coefficient by more than this many of its standard errors.
BIAS_LIMIT = 2.0


@dataclass(frozen=True)
class Absorption:
    """How well the free parameters mimic one effect (see the module docstring).

    Attributes
    ----------
    effect : str
    r2 : float
        Smallest R^2 over the effect's parameter columns (the best-surviving direction).
    coefficients : tuple of str
        The free coefficients an undetectable size of the effect moves by more than
        ``BIAS_LIMIT`` standard errors, most moved first (empty: not absorbed).
    shift : tuple of float
        Their shifts in standard errors, same order.
    """

    effect: str
    r2: float
    coefficients: tuple[str, ...] = ()
    shift: tuple[float, ...] = ()

    @property
    def absorbed(self) -> bool:
        return bool(self.coefficients)


def _columns(model: PitchPlaneModel, fit: FitResult, records: Sequence[Record],
             weights: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Weighted sensitivity matrix (cells, model parameters + 4 per record) and residual (cells,)."""
    p = model.parameter_vector(dict(zip(fit.parameter_names, fit.values)))
    sqrt_w = np.sqrt(np.asarray(weights, dtype=float))
    n_p, blocks, residual = len(model.parameter_names), [], []
    for k, (rec, x0) in enumerate(zip(records, fit.initial_states)):
        history = None if rec.command_history is None else InputSignal(*rec.command_history)
        ratio = None if rec.speed is None else rec.speed / model.vehicle.speed  # as the fit simulated it
        tr = simulate_with_sensitivities(model, p, rec.time, rec.elevator, model.initial_state(x0, rec.elevator[0]),
                                         initial_state_columns=True, command_history=history, speed_ratio=ratio)
        mask = np.isfinite(rec.measurements)
        sens = tr.output_sensitivities * sqrt_w[None, :, None]
        cols = np.zeros((int(mask.sum()), n_p + 4 * len(records)))
        cols[:, :n_p] = sens[..., :n_p][mask]
        cols[:, n_p + 4 * k:n_p + 4 * k + 4] = sens[..., n_p:n_p + 4][mask]
        blocks.append(cols)
        residual.append(((rec.measurements - tr.outputs) * sqrt_w)[mask])
    return np.concatenate(blocks), np.concatenate(residual)


def _free_columns(model: PitchPlaneModel, fit: FitResult, n_records: int) -> list[int]:
    """Column indices of the fit's free model parameters and of every record's initial state."""
    n_p = len(model.parameter_names)
    return [model.index(n) for n in fit.free if n in model.parameter_names] + list(range(n_p, n_p + 4 * n_records))


def residual_correlation(model: PitchPlaneModel, fit: FitResult, records: Sequence[Record], effect: Effect,
                         weights: tuple[float, float]) -> float:
    """Largest |correlation| of ``fit``'s weighted residual with a column of ``effect``
    (a parameter of ``model``) projected off the fit's free columns."""
    jac, r = _columns(model, fit, records, weights)
    q, _ = np.linalg.qr(jac[:, _free_columns(model, fit, len(records))])
    nr, best = np.linalg.norm(r), 0.0
    for name in effect.parameter_names:
        col = jac[:, model.index(name)]
        v = col - q @ (q.T @ col)
        nv = np.linalg.norm(v)
        if nv > 0 and nr > 0:
            best = max(best, abs(float(v @ r)) / (nv * nr))
    return best


def periodic_frequency(model: PitchPlaneModel, fit: FitResult, records: Sequence[Record], weights: tuple[float, float],
                       omegas: np.ndarray) -> tuple[float, float]:
    """The angular frequency of ``omegas`` (rad/s) at which a periodic disturbance's four
    amplitudes would lower ``fit``'s weighted cost the most, to first order, and that drop.

    Raises ModelError when the fitted model has no trim to linearise about.
    """
    scan = periodic_scan(model, fit, records, weights, omegas)
    return scan.omega, scan.drop


@dataclass(frozen=True)
class FrequencyScan:
    """What :func:`periodic_scan` found.

    Attributes
    ----------
    omega : float
        The frequency (rad/s) of the largest drop.
    drop : float
        That drop of the weighted cost (-1 when no frequency could be fitted).
    null_statistics : ndarray (draws,)
        For each draw of white noise projected off the fit's free columns (empty without
        draws), the likelihood-ratio statistic of the scan's best frequency, N ln(SS / (SS
        - drop)) over its N cells: what the search finds when there is no wave, with the
        variance estimated from the residual as the likelihood ratio estimates it (which
        inflates the statistic of a short log with many free parameters).
    omegas, drops : ndarray (n,)
        The frequencies scanned (rad/s) and the drop at each (-inf where none could be fitted).
    """

    omega: float
    drop: float
    null_statistics: np.ndarray
    omegas: np.ndarray = field(default_factory=lambda: np.zeros(0))
    drops: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def peaks(self, spacing: float, count: int, fraction: float) -> list[float]:
        """The frequencies (rad/s) of the scan's largest local maxima, largest first: at
        most ``count``, each at least ``spacing`` from a larger one and with a drop of at
        least ``fraction`` of the largest; none when no frequency could be fitted."""
        if not self.drops.size or not np.isfinite(self.drops).any():
            return []
        d, found = self.drops, []
        for k in np.argsort(-d, kind='stable'):
            if len(found) == count or not d[k] >= fraction * self.drop:
                break
            local = (k == 0 or d[k] >= d[k - 1]) and (k == d.size - 1 or d[k] >= d[k + 1])
            if local and all(abs(self.omegas[k] - w) >= spacing for w in found):
                found.append(float(self.omegas[k]))
        return found


def periodic_scan(model: PitchPlaneModel, fit: FitResult, records: Sequence[Record], weights: tuple[float, float],
                  omegas: np.ndarray, null_draws: int = 0, seed: int = 0) -> FrequencyScan:
    """:func:`periodic_frequency`, and for each of ``null_draws`` draws of white noise of
    unit variance (seeded by ``seed``), projected off the fit's free columns as the fit
    projects its residual, the likelihood-ratio statistic of the same scan's best
    frequency (:attr:`FrequencyScan.null_statistics`).

    Raises ModelError when the fitted model has no trim to linearise about.
    """
    from .effects import PeriodicDisturbance
    from .linear import linearise, trim

    augmented = model.with_effects([PeriodicDisturbance(1.0)])
    p = augmented.parameter_vector(dict(zip(fit.parameter_names, fit.values)))
    op = trim(augmented, p)
    a, _, c = linearise(augmented, p, op)
    x = augmented.initial_state(op.state, op.elevator)
    _, _, dfdp, _ = augmented.at(p).evaluate(np.zeros(1), x[None, :], np.array([op.elevator]))
    inputs = dfdp[0][:, [augmented.index('Z_wave_c'), augmented.index('M_wave_c')]]  # heave force, pitch moment
    jac, residual = _columns(model, fit, records, weights)
    q, _ = np.linalg.qr(jac[:, _free_columns(model, fit, len(records))])
    left = residual[:, None]
    if null_draws > 0:
        noise = np.random.default_rng(seed).standard_normal((residual.size, null_draws))
        left = np.concatenate([left, noise], axis=1)
    left = left - q @ (q.T @ left)
    times, outputs = [], []
    for rec in records:
        rows, cols = np.nonzero(np.isfinite(rec.measurements))
        times.append(rec.time[rows])
        outputs.append(cols)
    t, o = np.concatenate(times), np.concatenate(outputs)
    scale = np.sqrt(np.asarray(weights, dtype=float))[o]
    omegas = np.asarray(omegas, dtype=float)
    # a few frequencies at a time, every step batched (a 2-minute log scans ~760 of them)
    chunk = max(1, SCAN_CELLS // max(t.size, 1))
    drops = np.concatenate([_explained_drops(a, c, inputs, omegas[i:i + chunk], t, o, scale, q, left)
                            for i in range(0, omegas.size, chunk)])
    drops = np.where(np.isnan(drops), -np.inf, drops)
    null = np.zeros(0)
    if null_draws > 0 and drops.shape[0]:
        sums = np.sum(left[:, 1:] ** 2, axis=0)
        null = t.size * np.log(sums / np.maximum(sums - drops[:, 1:].max(axis=0), 1e-300 * sums))
    if not drops.size or not np.isfinite(drops[:, 0].max()):
        return FrequencyScan(float(omegas[0]), -1.0, null, omegas, drops[:, 0] if drops.size else np.zeros(0))
    k = int(np.argmax(drops[:, 0]))  # the first of equal drops, as a scan in order keeps it
    return FrequencyScan(float(omegas[k]), float(drops[k, 0]), null, omegas, drops[:, 0])


#: measured cells times frequencies handled in one batch of :func:`periodic_scan`
SCAN_CELLS = 1_000_000


def _explained_drops(a: np.ndarray, c: np.ndarray, inputs: np.ndarray, omegas: np.ndarray, t: np.ndarray,
                     o: np.ndarray, scale: np.ndarray, q: np.ndarray, left: np.ndarray) -> np.ndarray:
    """For each of ``omegas`` (n,) and each column of ``left`` (cells, m: residuals already
    projected off ``q``'s span), the part of it that the four amplitudes' output columns
    explain once projected off ``q``'s span: the squared norm of the least-squares fit,
    with lstsq's rank rule (singular values below eps * max(shape) of the largest left
    out); (n, m).

    Each amplitude's column is, on the cells of output ``o``, a combination of cos(omega t)
    and sin(omega t) by the transfer function ``h``: so the weighted cos and sin of each
    output (a basis of 4 columns) are projected once for all frequencies, as two large
    matrix products, and mapped through ``h`` afterwards (a product per frequency re-reads
    ``q`` from memory each time: 2x slower on a 2-minute log's 753 frequencies).  With
    the columns C = basis T = U S V^T, what they explain of ``left`` is U^T left =
    S^-1 V^T T^T (basis^T left): basis^T left for every frequency is one large product,
    and S, V come from the 4 x 4 R of C's QR (a product per frequency with the tall U
    took 40 % of a 2-minute log's scan)."""
    n, cells = omegas.size, t.size
    h = c @ np.linalg.solve(1j * omegas[:, None, None] * np.eye(a.shape[0]) - a, inputs)  # (n, 2 outputs, 2 inputs)
    angle = t[:, None] * omegas[None, :]
    cos, sin = np.cos(angle), np.sin(angle)
    w0, w1 = (scale * (o == 0))[:, None], (scale * (o == 1))[:, None]
    flat = np.empty((cells, n, 4))
    np.multiply(cos, w0, out=flat[:, :, 0])
    np.multiply(sin, w0, out=flat[:, :, 1])
    np.multiply(cos, w1, out=flat[:, :, 2])
    np.multiply(sin, w1, out=flat[:, :, 3])
    flat = flat.reshape(cells, 4 * n)
    flat -= q @ (q.T @ flat)
    basis = flat.reshape(cells, n, 4).transpose(1, 0, 2)  # (n, cells, 4)
    projected = (flat.T @ left).reshape(n, 4, left.shape[1])  # basis^T left
    # Re(h e^{i omega t}) = Re h cos - Im h sin, Im(h e^{i omega t}) = Im h cos + Re h sin
    hr, hi = h.real, h.imag
    to_columns = np.empty((n, 4, 4))
    for k in (0, 1):
        to_columns[:, :, 2 * k] = np.stack([hr[:, 0, k], -hi[:, 0, k], hr[:, 1, k], -hi[:, 1, k]], axis=1)
        to_columns[:, :, 2 * k + 1] = np.stack([hi[:, 0, k], hr[:, 0, k], hi[:, 1, k], hr[:, 1, k]], axis=1)
    r = np.linalg.qr(basis @ to_columns, mode='r')  # (n, 4, 4): the columns' singular values and V
    _, sv, vt = np.linalg.svd(r)
    keep = sv > np.finfo(float).eps * max(cells, 4) * sv[:, :1]
    inverse = np.where(keep, 1.0 / np.where(keep, sv, 1.0), 0.0)
    along = inverse[:, :, None] * (vt @ (to_columns.transpose(0, 2, 1) @ projected))  # U^T left, (n, 4, m)
    return np.sum(along ** 2, axis=1)


def absorption(model: PitchPlaneModel, fit: FitResult, records: Sequence[Record], effect: Effect,
               weights: tuple[float, float], undetectable: float) -> Absorption:
    """Which of ``fit``'s coefficients an undetectable size of ``effect`` would bias.

    ``model`` is the fit's model with ``effect`` added; ``undetectable`` the likelihood-ratio
    statistic below which the effect would not be found (chi-square units)."""
    jac, _ = _columns(model, fit, records, weights)
    free = _free_columns(model, fit, len(records))
    base = jac[:, free]
    # the fit's own residual variance (a servo's settled start is the fit's, not re-derived here)
    sigma = float(np.sqrt(fit.cost / max(fit.n_cells - len(fit.free), 1)))
    std = dict(zip(fit.parameter_names, fit.std))
    names = [model.parameter_names[j] if j < len(model.parameter_names) else '' for j in free]
    worst_r2, shifts = 1.0, {}
    for name in effect.parameter_names:
        col = jac[:, model.index(name)]
        total = float(col @ col)
        if total == 0:
            continue
        beta, *_ = np.linalg.lstsq(base, col, rcond=None)
        rest = col - base @ beta
        unexplained = float(rest @ rest)
        worst_r2 = min(worst_r2, 1.0 - unexplained / total)
        size = np.sqrt(undetectable) * sigma / np.sqrt(max(unexplained, 1e-300))
        for k, coefficient in enumerate(names):
            if coefficient and std.get(coefficient, 0) > 0:
                shifts[coefficient] = max(shifts.get(coefficient, 0.0), abs(beta[k]) * size / std[coefficient])
    biased = sorted((c for c, v in shifts.items() if v > BIAS_LIMIT), key=lambda c: -shifts[c])
    return Absorption(effect.name, max(worst_r2, 0.0), tuple(biased), tuple(float(shifts[c]) for c in biased))
