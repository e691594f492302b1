import numpy as np
import pytest

from vehicle_sysid.core.errors import DataError
from vehicle_sysid.core.residuals import analyse_residual


def test_white_noise_passes_the_whiteness_test_in_most_seeded_runs():
    passes = sum(analyse_residual(np.random.default_rng(s).normal(size=300), np.random.default_rng(100 + s).normal(size=300), 0.05).is_white() for s in range(40))
    assert passes >= 34  # 5 % level: about 38 of 40 expected


def test_a_sinusoid_is_not_white_and_its_frequency_is_found():
    t = np.arange(600) * 0.05
    e = 0.01 * np.sin(2 * np.pi * 0.8 * t) + 0.002 * np.random.default_rng(0).normal(size=t.size)
    a = analyse_residual(e, np.zeros_like(t) + np.random.default_rng(1).normal(size=t.size), 0.05)
    assert a.p_value < 1e-6
    assert a.peak_hz == pytest.approx(0.8, abs=1 / (t.size * 0.05))
    assert a.autocorrelation[0] == 1.0


def test_cross_correlation_finds_an_input_leading_the_residual():
    rng = np.random.default_rng(2)
    u = rng.normal(size=400)
    e = np.roll(u, 3) * 0.5 + 0.1 * rng.normal(size=400)
    a = analyse_residual(e, u, 0.05, max_lag=10)
    assert a.cross_lags[np.argmax(np.abs(a.cross_correlation))] == 3
    assert np.max(np.abs(a.cross_correlation)) > a.bound


def test_bad_arguments_are_named():
    with pytest.raises(DataError, match='max_lag must be an integer from 1 to 8 for 10 samples'):
        analyse_residual(np.zeros(10), np.zeros(10), 0.1, max_lag=20)
    with pytest.raises(DataError, match='must be finite'):
        analyse_residual(np.array([0.0, np.nan, 1.0, 2.0]), np.zeros(4), 0.1, max_lag=1)
