"""Noise weights from third differences: unbiased, and as precise as the statistics allow.

The third difference of white noise of variance s^2 is e_t - 3 e_{t-1} + 3 e_{t-2} - e_{t-3},
of variance (1 + 9 + 9 + 1) s^2 = 20 s^2, with autocorrelations -15/20, 6/20, -1/20 at lags
1-3.  The mean of N squared third differences then has relative standard deviation
sqrt(2 (1 + 2 (15^2 + 6^2 + 1^2) / 20^2) / N) = sqrt(4.62 / N), half that on the noise's
standard deviation: sqrt(1.155 / N), 5.4 % for 400 rows.
"""

import math

import numpy as np
import pytest

from vehicle_sysid.core.errors import DataError
from vehicle_sysid.core.noise import noise_weights
from vehicle_sysid.core.record import Record
from vehicle_sysid.testing import Scenario, make_log


def _record(pitch: np.ndarray, depth: np.ndarray) -> Record:
    n = pitch.size
    return Record(np.arange(n) * 0.05, np.zeros(n), pitch, depth)


def _relative_std_precision(n_differences: int) -> float:
    return math.sqrt(1.155 / n_differences)


def test_the_variance_of_white_noise_is_recovered_without_bias_on_a_cubic_trajectory():
    # a cubic's third difference is a constant; on 200 000 rows it adds 1e-12 of the noise
    rng = np.random.default_rng(7)
    n, s_pitch, s_depth = 200_000, 3e-4, 2e-2
    t = np.arange(n) / n
    pitch = 0.1 * t**2 + s_pitch * rng.standard_normal(n)
    depth = 5 * t**3 - 2 * t + s_depth * rng.standard_normal(n)
    w_pitch, w_depth = noise_weights([_record(pitch, depth)])
    tolerance = 3 * 2 * _relative_std_precision(n - 3)  # 3 sigma on the variance: 1.4 %
    assert abs(1 / (w_pitch * s_pitch**2) - 1) <= tolerance
    assert abs(1 / (w_depth * s_depth**2) - 1) <= tolerance


def test_on_truth_logs_the_noise_std_is_within_its_statistical_precision():
    """Closed-loop logs of the independent truth, 20 s at 20 Hz, noise levels drawn per log."""
    z = []
    for seed in range(300, 312):
        rng = np.random.default_rng(seed)
        s_pitch, s_depth = 10 ** rng.uniform(-3.7, -2.7), 10 ** rng.uniform(-2.7, -1.7)
        log = make_log(Scenario(duration=20.0, excitation='doublet', pitch_noise=s_pitch, depth_noise=s_depth, seed=seed))
        w_pitch, w_depth = noise_weights([log.record])
        n = log.record.time.size - 3
        for estimate, truth in ((w_pitch**-0.5, s_pitch), (w_depth**-0.5, s_depth)):
            z.append((estimate / truth - 1) / _relative_std_precision(n))
    z = np.array(z)
    assert np.all(np.abs(z) < 3.5), z.round(2)
    assert 0.3 <= np.mean(z**2) <= 2.2, f'mean z^2 {np.mean(z**2):.2f}'  # the stated precision is the real one
    assert abs(np.mean(z)) < 3 / math.sqrt(z.size) + 0.3, f'mean z {np.mean(z):.2f}'  # no bias beyond the trajectory's own


def test_too_few_measurements_are_named_with_the_count():
    rec = _record(np.full(10, 0.1), np.full(10, 1.0))
    with pytest.raises(DataError, match=r'cannot estimate the pitch noise from 7 third differences \(need 20\); pass weights'):
        noise_weights([rec])


def test_a_constant_noiseless_output_cannot_be_weighted():
    n = 100
    rec = _record(np.full(n, 0.1), np.linspace(1, 2, n) + 1e-3 * np.random.default_rng(0).standard_normal(n))
    with pytest.raises(DataError, match='cannot weight pitch: its measurements have no noise or curvature'):
        noise_weights([rec])


def test_a_quantised_sensor_gets_at_least_the_quantisation_variance():
    # a slow dive logged to 0.1 m: the depth sits on one level for seconds, its third
    # differences are mostly zero and alone would claim centimetre precision
    n = 400
    t = np.arange(n) * 0.05
    depth = np.round((10 + 0.2 * t) / 0.1) * 0.1
    pitch = 1e-3 * np.random.default_rng(4).standard_normal(n)
    rec = Record(t, np.zeros(n), pitch, depth, resolution=(0.0, 0.1))
    _, w_depth = noise_weights([rec])
    assert 1 / w_depth == pytest.approx(0.1**2 / 12, rel=1e-9)
    # the same grid found in the data when the resolution is not given
    _, w_detected = noise_weights([Record(t, np.zeros(n), pitch, depth)])
    assert w_detected == pytest.approx(w_depth, rel=1e-6)
    # noise written with many decimals is not a grid: the third differences stand
    w_pitch, _ = noise_weights([rec])
    assert 1 / w_pitch == pytest.approx(1e-6, rel=0.25)
