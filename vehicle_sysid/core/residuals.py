"""Residual analysis after a fit, as MATLAB's ``resid`` and a little more.

For one output's residual series ``e`` (measured minus simulated, on the rows where the
output was measured, assumed evenly spaced) and the input ``u`` on the same rows:

- normalised autocorrelation ``r_ee(k)``, k = 0..max_lag, with the 99 % bound
  ``2.58 / sqrt(N)`` of a white sequence;
- cross-correlation ``r_eu(k)``, k = -max_lag..max_lag, with the same bound;
- the Ljung-Box statistic ``Q = N (N + 2) sum_k r_ee(k)^2 / (N - k)`` and its p-value
  from chi^2 with max_lag degrees of freedom (small p: not white);
- the periodogram and its peak (frequency in Hz and angular rad/s; the peak located on an
  8x zero-padded transform, the periodogram itself on the record's own grid).

A fitted model's residual is not the noise itself but its projection off the fitted
parameters' sensitivity directions, e = (I - H) noise: every estimated parameter -- in
a multiple-shooting fit, four initial states per segment -- removes a direction and
colours the residual, and Ljung-Box's chi^2(max_lag) then calls white data coloured
(measured: a clean 69-s log cut into 5-s segments gave Q = 37 at 20 lags where the noise
itself gave 15).  :func:`fitted_white_noise_p_values` takes that into account: it draws
white noise, projects it as the fit does (the weighted Jacobian at the fit), and
compares the observed Q with the Q of those projected draws.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtrc  # chi-square survival function (scipy.stats takes 1 s to import)

from .errors import DataError

__all__ = ['ResidualAnalysis', 'analyse_residual', 'ljung_box', 'fitted_white_noise_p_values', 'NULL_DRAWS']

#: Projected white-noise draws behind :func:`fitted_white_noise_p_values` (p-value resolution 1/400).
NULL_DRAWS = 400


@dataclass
class ResidualAnalysis:
    """Whiteness and spectrum of one residual series (see the module docstring)."""

    lags: np.ndarray
    autocorrelation: np.ndarray
    cross_lags: np.ndarray
    cross_correlation: np.ndarray
    bound: float
    ljung_box: float
    p_value: float
    frequencies_hz: np.ndarray
    power: np.ndarray
    peak_hz: float
    rms: float

    @property
    def peak_omega(self) -> float:
        return 2 * np.pi * self.peak_hz

    def is_white(self, level: float = 0.05) -> bool:
        return self.p_value >= level


def analyse_residual(residual: np.ndarray, inputs: np.ndarray, dt: float, max_lag: int = 20) -> ResidualAnalysis:
    """Analyse an evenly sampled residual ``residual`` (N,) against ``inputs`` (N,), step ``dt`` (s)."""
    e = np.asarray(residual, dtype=float)
    u = np.asarray(inputs, dtype=float)
    if e.ndim != 1 or e.shape != u.shape:
        msg = f'residual and input must be 1-D of equal length, got {e.shape} and {u.shape}'
        raise DataError(msg)
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(u))):
        msg = 'residual and input must be finite'
        raise DataError(msg)
    n = e.size
    if not isinstance(max_lag, (int, np.integer)) or not 1 <= max_lag < n - 1:
        msg = f'max_lag must be an integer from 1 to {n - 2} for {n} samples, got {max_lag!r}'
        raise DataError(msg)
    if not dt > 0:
        msg = f'dt must be positive, got {dt!r}'
        raise DataError(msg)
    e0, u0 = e - e.mean(), u - u.mean()
    var_e = float(e0 @ e0) / n
    var_u = float(u0 @ u0) / n
    lags = np.arange(max_lag + 1)
    if var_e == 0:
        acf = np.zeros(max_lag + 1)
        acf[0] = 1.0
    else:
        acf = np.array([float(e0[: n - k] @ e0[k:]) / n / var_e for k in lags])
    cross_lags = np.arange(-max_lag, max_lag + 1)
    if var_e == 0 or var_u == 0:
        ccf = np.zeros(cross_lags.size)
    else:
        # r_eu(k) = E[e(t) u(t - k)]: positive k, input leads residual
        ccf = np.array([
            (float(e0[k:] @ u0[: n - k]) if k >= 0 else float(e0[: n + k] @ u0[-k:])) / n / np.sqrt(var_e * var_u)
            for k in cross_lags
        ])
    q = float(_q_statistic(acf[1:, None], n)[0])
    p = float(chdtrc(max_lag, q))
    freqs = np.fft.rfftfreq(n, dt)
    power = np.abs(np.fft.rfft(e0)) ** 2 / n
    # the peak from an 8x zero-padded transform: the raw grid (1 / record length) is too
    # coarse to start a sinusoid's frequency from (its phase drifts by the error x length)
    fine = np.fft.rfftfreq(8 * n, dt)
    fine_power = np.abs(np.fft.rfft(e0, 8 * n)) ** 2
    peak = float(fine[8:][np.argmax(fine_power[8:])]) if n > 2 else 0.0
    return ResidualAnalysis(lags, acf, cross_lags, ccf, 2.58 / np.sqrt(n), q, p, freqs, power, peak, float(np.sqrt(np.mean(e**2))))


def ljung_box(e: np.ndarray, max_lag: int) -> np.ndarray:
    """Ljung-Box Q of each column of ``e`` (n, B), each demeaned; shape (B,)."""
    e0 = e - e.mean(axis=0)
    n = e0.shape[0]
    var = np.einsum('ij,ij->j', e0, e0)
    var[var == 0] = 1.0
    acf = np.array([np.einsum('ij,ij->j', e0[: n - k], e0[k:]) / var for k in range(1, max_lag + 1)])
    return _q_statistic(acf, n)


def _q_statistic(acf: np.ndarray, n: int) -> np.ndarray:
    """Q = n (n + 2) sum_k r(k)^2 / (n - k) from autocorrelations at lags 1..L, shape (L, B) -> (B,)."""
    k = np.arange(1, acf.shape[0] + 1)[:, None]
    return n * (n + 2) * np.sum(acf**2 / (n - k), axis=0)


def fitted_white_noise_p_values(jacobian: np.ndarray, row_kind: np.ndarray, observed: dict[int, float],
                                lags: dict[int, int], draws: int = NULL_DRAWS, seed: int = 0) -> dict[int, float]:
    """Per output, the p-value of its residual's Ljung-Box Q under "the noise is white".

    Parameters
    ----------
    jacobian : ndarray (n_rows, n_free)
        Weighted residual Jacobian at the fit (every residual row, prior rows included).
    row_kind : ndarray (n_rows,)
        Output of each row (0 pitch, 1 depth, 2 a prior's row); the rows of one output
        in time order.
    observed : {output: Q}
        Ljung-Box statistics of the fit's residuals.
    lags : {output: max_lag}
        The lags each Q was computed with.
    draws, seed : int
        Number of projected white-noise draws and their seed (the answer is reproducible).

    Returns
    -------
    {output: p}, with p = (1 + number of draws with Q >= observed) / (1 + draws).
    """
    q_basis, _ = np.linalg.qr(jacobian)
    noise = np.random.default_rng(seed).standard_normal((jacobian.shape[0], draws))
    projected = noise - q_basis @ (q_basis.T @ noise)
    p_values = {}
    for output, q_obs in observed.items():
        rows = np.flatnonzero(row_kind == output)
        simulated = ljung_box(projected[rows], lags[output])
        p_values[output] = float((1 + np.count_nonzero(simulated >= q_obs)) / (1 + draws))
    return p_values
