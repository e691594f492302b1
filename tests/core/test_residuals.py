import numpy as np
import pytest

from vehicle_sysid.core.errors import DataError
from vehicle_sysid.core.residuals import analyse_residual, fitted_white_noise_p_values, ljung_box


def test_white_noise_passes_the_whiteness_test_in_most_seeded_runs():
    passes = sum(analyse_residual(np.random.default_rng(s).normal(size=300), np.random.default_rng(100 + s).normal(size=300), 0.05).is_white()
                 for s in range(40))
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


def test_ljung_box_of_columns_matches_the_single_series_statistic():
    rng = np.random.default_rng(3)
    e = rng.normal(size=(250, 3))
    q = ljung_box(e, 12)
    for j in range(3):
        assert q[j] == pytest.approx(analyse_residual(e[:, j], rng.normal(size=250), 0.05, 12).ljung_box, rel=1e-12)


def _segment_jacobian(n: int, segments: int) -> np.ndarray:
    """Columns like a multiple-shooting fit's: four smooth local responses per segment."""
    t = np.linspace(0.0, 1.0, n // segments)
    cols = []
    for k in range(segments):
        for shape in (np.ones_like(t), t, np.exp(-3 * t), np.sin(4 * t)):
            col = np.zeros(n)
            col[k * t.size:(k + 1) * t.size] = shape
            cols.append(col)
    return np.array(cols).T


def test_projected_white_noise_keeps_the_stated_false_alarm_rate_where_ljung_box_does_not():
    # white noise fitted by 4 local columns per 20-row segment: the raw test rejects far
    # too often; the projected null holds the 5 % level (60 seeded trials, 2.2 % - 8.8 %
    # is the binomial 90 % band around 3 of 60)
    n, lags = 400, 20
    jac = _segment_jacobian(n, 20)
    q_basis, _ = np.linalg.qr(jac)
    raw = projected = 0
    for seed in range(60):
        noise = np.random.default_rng(seed).normal(size=n)
        e = noise - q_basis @ (q_basis.T @ noise)
        q = float(ljung_box(e[:, None], lags)[0])
        raw += analyse_residual(e, np.zeros(n) + 1.0, 0.05, lags).p_value < 0.05
        p = fitted_white_noise_p_values(jac, np.zeros(n, dtype=int), {0: q}, {0: lags}, draws=200, seed=1000 + seed)[0]
        projected += p < 0.05
    assert raw >= 20
    assert projected <= 6


def test_projected_white_noise_still_sees_coloured_noise():
    n, lags = 400, 20
    jac = _segment_jacobian(n, 20)
    q_basis, _ = np.linalg.qr(jac)
    rng = np.random.default_rng(7)
    ar = np.zeros(n)
    for i in range(1, n):
        ar[i] = 0.6 * ar[i - 1] + rng.normal()
    e = ar - q_basis @ (q_basis.T @ ar)
    p = fitted_white_noise_p_values(jac, np.zeros(n, dtype=int), {0: float(ljung_box(e[:, None], lags)[0])}, {0: lags})[0]
    assert p == pytest.approx(1 / 401)  # no draw reaches it


def test_ljung_box_is_the_textbook_statistic_and_its_chi_square_tail():
    from scipy.stats import chi2

    e = np.random.default_rng(11).normal(size=80) + 0.3 * np.sin(np.arange(80))
    n, max_lag = e.size, 6
    e0 = e - e.mean()
    r = [float(e0[: n - k] @ e0[k:] / (e0 @ e0)) for k in range(1, max_lag + 1)]
    q = n * (n + 2) * sum(rk**2 / (n - k) for k, rk in enumerate(r, 1))  # Ljung & Box (1978)
    a = analyse_residual(e, np.zeros(n), 0.05, max_lag)
    assert a.ljung_box == pytest.approx(q, rel=1e-12)
    assert a.p_value == pytest.approx(chi2.sf(q, max_lag), rel=1e-10)  # max_lag degrees of freedom
    assert a.bound == pytest.approx(2.58 / np.sqrt(n))
