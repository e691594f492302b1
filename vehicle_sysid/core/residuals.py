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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtrc  # chi-square survival function (scipy.stats takes 1 s to import)

from .errors import DataError

__all__ = ['ResidualAnalysis', 'analyse_residual']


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
    q = float(n * (n + 2) * np.sum(acf[1:] ** 2 / (n - lags[1:])))
    p = float(chdtrc(max_lag, q))
    freqs = np.fft.rfftfreq(n, dt)
    power = np.abs(np.fft.rfft(e0)) ** 2 / n
    # the peak from an 8x zero-padded transform: the raw grid (1 / record length) is too
    # coarse to start a sinusoid's frequency from (its phase drifts by the error x length)
    fine = np.fft.rfftfreq(8 * n, dt)
    fine_power = np.abs(np.fft.rfft(e0, 8 * n)) ** 2
    peak = float(fine[8:][np.argmax(fine_power[8:])]) if n > 2 else 0.0
    return ResidualAnalysis(lags, acf, cross_lags, ccf, 2.58 / np.sqrt(n), q, p, freqs, power, peak, float(np.sqrt(np.mean(e**2))))
