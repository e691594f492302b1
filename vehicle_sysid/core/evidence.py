"""Likelihood evidence for comparing fits of nested models on the same records.

The measurement errors are taken as Gaussian with an unknown variance per output
(pitch, depth); maximised over those variances, the log-likelihood of a fit is, up to
constants,

    -2 log L = sum_o N_o ln(SS_o / N_o),

SS_o being output o's sum of squared residuals over its N_o measurements.  Nested
models are compared by the likelihood-ratio statistic LR = -2 log L(small) - (-2 log L(big)),
which is chi-square with k degrees of freedom (k added parameters) when the small
model is true, and by BIC = -2 log L + (free parameters) ln(N).

Two fits of the same model to different data (a new window, everything before it) are
compared by the Wald statistic of their difference, d^T (C_a + C_b)^+ d, chi-square with
the rank of C_a + C_b degrees of freedom when both estimate the same values: directions
the data leave undetermined (huge variances) then count for nothing, as they should.

Two fits of models that are not nested (a servo lag and a delay, two constant offsets)
are compared by a Vuong-type statistic: the BIC-penalised log-likelihood ratio over the
standard error the measurement noise gives it; near zero when the data cannot tell which
model is closer to them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.special import chdtrc  # chi-square survival function (scipy.stats takes 1 s to import)

from .estimation import FitResult
from .record import Record

__all__ = ['minus_two_log_likelihood', 'output_sums', 'measurement_count', 'bic', 'LikelihoodRatio', 'likelihood_ratio',
           'frequency_trials', 'scanned_p_value', 'effective_trials', 'NULL_QUANTILE',
           'WaldDifference', 'wald_difference', 'BIC_INDISTINGUISHABLE', 'vuong_statistic']

#: BIC difference below which the evidence for one model over another is not "strong"
#: (Kass and Raftery 1995: 0-2 not worth more than a bare mention, 2-6 positive, 6-10
#: strong): the data cannot tell them apart.
BIC_INDISTINGUISHABLE = 6.0


def _output_residuals(result: FitResult, records: Sequence[Record]) -> list[np.ndarray]:
    """Per output (pitch, depth): the residuals at its measurements, records in order."""
    out = []
    for o in (0, 1):
        parts = []
        for rec, tr in zip(records, result.trajectories):
            meas = rec.measurements[:, o]
            ok = np.isfinite(meas)
            parts.append(tr.outputs[ok, o] - meas[ok])
        out.append(np.concatenate(parts) if parts else np.zeros(0))
    return out


def output_sums(result: FitResult, records: Sequence[Record]) -> list[tuple[float, int]]:
    """Per output (pitch, depth): sum of squared residuals and number of measurements."""
    return [(float(r @ r), r.size) for r in _output_residuals(result, records)]


def minus_two_log_likelihood(result: FitResult, records: Sequence[Record]) -> float:
    """-2 log L of ``result`` on ``records`` (constants dropped), a variance per output."""
    return sum(n * math.log(max(ss / n, 1e-300)) for ss, n in output_sums(result, records) if n)


def vuong_statistic(better: FitResult, other: FitResult, records: Sequence[Record]) -> float:
    """How many standard errors ``better``'s BIC lies below ``other``'s (two fits of
    non-nested models to ``records``): (BIC_other - BIC_better) / 2 over the standard
    error that the measurement noise gives the log-likelihood difference.

    The records' inputs are given, so what another run of the same manoeuvre would change
    is the noise alone: to first order the difference's variance is
    sum_o sigma_o^2 sum_i (r_a,i / s_a,o^2 - r_b,i / s_b,o^2)^2, r the fits' residuals,
    s^2 their variances, the noise's sigma_o^2 taken as the better fit's (about
    sum_i (y_a - y_b)^2 / sigma^2: how far apart the two fits' predictions are in noise units), white noise as the
    likelihood itself assumes.  Vuong's (1989) estimate of it from the spread of the rows'
    log-likelihood differences counts a misfit both models share as noise: with a strong
    second effect still missing, the differences of a 46-s log were correlated over
    seconds and a BIC gap of 1858 became 2.3 standard errors (tuning case 164).

    Standard normal when the two fits are equally close to the data; below the normal
    quantile at 1 - alpha the data cannot tell them apart at level alpha.  0 when the two
    fits predict the same at every row: nothing in the data tells them apart.
    """
    variance = 0.0
    for r_a, r_b in zip(_output_residuals(better, records), _output_residuals(other, records)):
        if r_a.size:
            s_a, s_b = max(r_a @ r_a / r_a.size, 1e-300), max(r_b @ r_b / r_b.size, 1e-300)
            spread = r_a - s_a / s_b * r_b  # sigma^2 (r_a / s_a - r_b / s_b)^2 with sigma^2 = s_a
            variance += float(spread @ spread) / s_a
    if not variance > 0:
        return 0.0
    return (bic(other, records) - bic(better, records)) / 2 / math.sqrt(variance)


def measurement_count(records: Sequence[Record]) -> int:
    """Number of finite pitch and depth measurements."""
    return int(sum(np.isfinite(r.measurements).sum() for r in records))


def bic(result: FitResult, records: Sequence[Record]) -> float:
    """Schwarz's criterion: -2 log L + (number of free parameters, initial states included) ln N."""
    return minus_two_log_likelihood(result, records) + len(result.free) * math.log(max(measurement_count(records), 1))


@dataclass(frozen=True)
class LikelihoodRatio:
    """The likelihood-ratio test of a bigger model against a smaller one."""

    statistic: float
    dof: int
    p_value: float


def likelihood_ratio(small: FitResult, big: FitResult, records: Sequence[Record], dof: int,
                     scanned: bool = False, trials: float | None = None) -> LikelihoodRatio:
    """LR of ``big`` (``dof`` more parameters) against ``small``; a worse big fit counts as 0.

    ``scanned``: one of the ``dof`` parameters is a frequency searched for (see
    :func:`scanned_p_value`), over ``trials`` independent tries (default
    :func:`frequency_trials`).
    """
    statistic = max(minus_two_log_likelihood(small, records) - minus_two_log_likelihood(big, records), 0.0)
    if scanned:
        tries = frequency_trials(records) if trials is None else trials
        return LikelihoodRatio(statistic, dof, scanned_p_value(statistic, dof - 1, tries))
    return LikelihoodRatio(statistic, dof, float(chdtrc(dof, statistic)))


def frequency_trials(records: Sequence[Record]) -> float:
    """Independent frequencies in the records' band: T / (2 dt) (Fourier frequencies 2 pi k / T
    from 0 to the measurements' Nyquist pi / dt), T the records' total length, dt their
    median measurement interval; at least 1."""
    total = sum(r.duration for r in records)
    intervals = [np.diff(r.time[np.isfinite(r.measurements).any(axis=1)]) for r in records]
    steps = np.concatenate([d for d in intervals if d.size]) if any(d.size for d in intervals) else np.zeros(0)
    if not steps.size or not total > 0:
        return 1.0
    return max(1.0, total / (2 * float(np.median(steps))))


def scanned_p_value(statistic: float, dof: int, trials: float) -> float:
    """p-value of the largest of ``trials`` independent chi-square(``dof``) statistics.

    A periodic disturbance's frequency is searched for: with its amplitudes it fits the
    residual's largest spectral peak, and the peak of white noise over T / (2 dt)
    frequencies is far above one chi-square(5) draw (measured on six clean 30-s logs: LR
    11-20, where chi-square(5) has mean 5).  The frequency's own degree of freedom is the
    search, so ``dof`` counts the amplitudes.
    """
    single = float(chdtrc(max(dof, 1), statistic))
    return float(-np.expm1(trials * np.log1p(-min(single, 1.0 - 1e-16))))


#: The quantile of a scan's null maxima that :func:`effective_trials` matches: in the
#: upper tail, where the tests' thresholds lie (the bulk of the maxima of a scan over
#: correlated frequencies is narrower than that of independent tries).
NULL_QUANTILE = 0.9


def effective_trials(null_statistics: np.ndarray, dof: int) -> float:
    """How many independent chi-square(``dof``) tries a scan is worth: the N for which the
    largest of N tries has the ``NULL_QUANTILE`` quantile of the statistics the scan finds
    in white noise (``null_statistics``); nan without them.

    The scan searches a frequency continuously (a grid a quarter of the resolution 2 pi / T
    apart, then the refit), over both outputs, through the fit's projection: on clean logs
    it was worth 2-40 times T / (2 dt) independent tries, median 5.3
    (``benchmarks/bench_wave_null.py``; most on short logs with many free parameters).
    """
    m = np.asarray(null_statistics, dtype=float)
    m = m[np.isfinite(m)]
    if not m.size:
        return float('nan')
    single = float(chdtrc(max(dof, 1), float(np.quantile(m, NULL_QUANTILE))))
    if not 0.0 < single < 1.0:
        return float('nan')
    return float(math.log(NULL_QUANTILE) / math.log1p(-single))


@dataclass(frozen=True)
class WaldDifference:
    """The Wald test of two estimates of the same parameters."""

    statistic: float
    dof: int
    p_value: float


#: Directions of the (correlation-scaled) summed covariance below this fraction of the
#: largest eigenvalue are left out of the Wald statistic (numerically singular).
WALD_RCOND = 1e-8
#: relative precision of a converged fit's values (its stopping rule), added to the Wald test's variances
VALUE_PRECISION = 1e-6


def wald_difference(a: FitResult, b: FitResult, names: Sequence[str]) -> WaldDifference:
    """Do fits ``a`` and ``b`` (independent data) estimate the same ``names``?

    Uses each fit's covariance of those parameters; a name not free in both is skipped.
    """
    shared = [n for n in names if n in a.free and n in b.free]
    if not shared or a.covariance is None or b.covariance is None:
        return WaldDifference(0.0, 0, 1.0)
    ia, ib = [a.free.index(n) for n in shared], [b.free.index(n) for n in shared]
    diff = np.array([a.value(n) - b.value(n) for n in shared])
    # a converged fit's values are only as exact as its stopping rule: on noise-free data
    # (cost ~1e-29) the covariances vanish and that numerical difference would be "significant"
    numerical = (VALUE_PRECISION * np.maximum(np.abs([a.value(n) for n in shared]), np.abs([b.value(n) for n in shared]))) ** 2
    summed = a.covariance[np.ix_(ia, ia)] + b.covariance[np.ix_(ib, ib)] + np.diag(numerical)
    scale = np.sqrt(np.maximum(np.diag(summed), 1e-300))
    u, s, _ = np.linalg.svd(summed / np.outer(scale, scale))
    keep = s > WALD_RCOND * s[0] if s.size and s[0] > 0 else np.zeros(s.size, dtype=bool)
    z = (u[:, keep].T @ (diff / scale)) / np.sqrt(s[keep])
    statistic, dof = float(z @ z), int(keep.sum())
    return WaldDifference(statistic, dof, float(chdtrc(dof, statistic)) if dof else 1.0)
