"""Measurement noise levels estimated from the measurements alone."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import DataError
from .record import Record

__all__ = ['noise_weights', 'MIN_NOISE_DIFFERENCES']

#: fewest third differences of an output from which its noise level is estimated
MIN_NOISE_DIFFERENCES = 20


def noise_weights(records: Sequence[Record]) -> tuple[float, float]:
    """1 / noise variance per output (pitch rad^-2, depth m^-2), from third differences.

    The third difference of white noise of variance s^2 has variance 20 s^2, while that
    of a trajectory sampled well inside its bandwidth is nearly zero.  The estimate is
    unbiased for white noise; its relative standard deviation (of the noise's standard
    deviation) is sqrt(1.155 / N) for N differences, 5.4 % for a 20-s log at 20 Hz
    (``tests/core/test_noise.py`` checks both on logs of the independent truth).  On
    coarsely sampled logs the trajectory's own curvature adds to it (the weights come
    out low, never high: ten times too low for the pitch of a 3-2-1-1 manoeuvre at
    6.7 Hz); the estimator's standard errors use the residual variance of each output,
    not these weights, and :func:`~vehicle_sysid.core.diagnosis.diagnose` raises them to
    its base fit's residual precision.  A quantised sensor (``Record.resolution``, or values
    that sit on a grid of few levels) gets at least the uniform quantisation variance
    step^2 / 12: a slow signal that stays on one level has vanishing differences.

    Raises
    ------
    DataError
        Fewer than :data:`MIN_NOISE_DIFFERENCES` third differences of an output, or an
        output with neither noise nor curvature (pass weights instead).
    """
    weights = []
    for o, name in enumerate(('pitch', 'depth')):
        # third differences of the measured values in order (rows without one skipped)
        columns = [rec.measurements[:, o] for rec in records]
        parts = [np.diff(c[np.isfinite(c)], 3) for c in columns if np.isfinite(c).sum() > 3]
        d = np.concatenate(parts) if parts else np.zeros(0)
        if d.size < MIN_NOISE_DIFFERENCES:
            msg = (f'cannot estimate the {name} noise from {d.size} third differences '
                   f'(need {MIN_NOISE_DIFFERENCES}); pass weights')
            raise DataError(msg)
        var = float(d @ d / d.size) / 20.0
        # a quantised sensor: a slow signal stays on one level and its differences vanish
        step = max([rec.resolution[o] for rec in records] + [_detected_step(np.concatenate(columns))])
        var = max(var, step**2 / 12)
        if not var > 0:
            msg = f'cannot weight {name}: its measurements have no noise or curvature (variance {var:g}); pass weights'
            raise DataError(msg)
        weights.append(1.0 / var)
    return weights[0], weights[1]


def _detected_step(values: np.ndarray) -> float:
    """The quantisation step of ``values`` when they all sit on one grid of a few levels, else 0.

    A step counts only when the values take few distinct levels (at most a quarter of the
    samples): noisy data written with many decimals has as many levels as samples.
    """
    v = values[np.isfinite(values)]
    levels = np.unique(v)
    if v.size < MIN_NOISE_DIFFERENCES or levels.size < 2 or levels.size > v.size / 4:
        return 0.0
    step = float(np.min(np.diff(levels)))
    on_grid = np.abs((levels - levels[0]) / step - np.round((levels - levels[0]) / step)) < 1e-6
    return step if bool(on_grid.all()) else 0.0

