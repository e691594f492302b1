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
    out low, never high); the estimator's standard errors use the residual variance of
    each output, not these weights.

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
        if not var > 0:
            msg = f'cannot weight {name}: its measurements have no noise or curvature (variance {var:g}); pass weights'
            raise DataError(msg)
        weights.append(1.0 / var)
    return weights[0], weights[1]
