import math

import numpy as np
import pytest

from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.evidence import (
    bic,
    effective_trials,
    frequency_trials,
    likelihood_ratio,
    measurement_count,
    minus_two_log_likelihood,
    scanned_p_value,
    vuong_statistic,
)
from vehicle_sysid.core.model import PitchPlaneModel


@pytest.fixture(scope='module')
def fits(table1_rounded):
    """The Table 1 record fitted with two and with six free coefficients (nested)."""
    model = PitchPlaneModel()
    small = OutputErrorEstimator(model, free=['M_q', 'M_de'], intervals='none').fit(table1_rounded, dict(SEED_TRUE))
    big = OutputErrorEstimator(model, free=['Z_w', 'Z_q', 'M_w', 'M_q', 'Z_de', 'M_de'], intervals='none').fit(table1_rounded, dict(SEED_TRUE))
    return table1_rounded, small, big


def test_minus_two_log_likelihood_is_the_sum_over_outputs_of_n_log_mean_square(fits):
    record, small, _ = fits
    expected = 0.0
    for o in (0, 1):
        ok = np.isfinite(record.measurements[:, o])
        r = small.trajectories[0].outputs[ok, o] - record.measurements[ok, o]
        expected += ok.sum() * math.log(np.mean(r * r))
    assert minus_two_log_likelihood(small, [record]) == pytest.approx(expected, rel=1e-12)


def test_bic_adds_log_n_per_free_parameter(fits):
    record, small, _ = fits
    n = measurement_count([record])
    assert n == int(np.isfinite(record.measurements).sum())
    assert bic(small, [record]) == pytest.approx(minus_two_log_likelihood(small, [record]) + len(small.free) * math.log(n))


def test_likelihood_ratio_is_the_drop_and_its_chi_square_tail(fits):
    record, *pair = fits
    # the fits minimise the paper's weighted cost, not -2 log L: order them by the latter
    worse, better = sorted(pair, key=lambda f: -minus_two_log_likelihood(f, [record]))
    drop = minus_two_log_likelihood(worse, [record]) - minus_two_log_likelihood(better, [record])
    test = likelihood_ratio(worse, better, [record], dof=4)
    assert drop > 0 and test.statistic == pytest.approx(drop) and test.dof == 4
    assert test.p_value == pytest.approx(math.exp(-drop / 2) * (1 + drop / 2), rel=1e-9)  # chi^2(4) tail
    assert likelihood_ratio(better, worse, [record], dof=4).statistic == 0.0  # a worse fit counts as no gain
    assert likelihood_ratio(better, worse, [record], dof=4).p_value == 1.0


def _prediction_fit(outputs: np.ndarray, free: int = 2):
    """A stand-in for a FitResult: what vuong_statistic reads (trajectories' outputs, free)."""
    from types import SimpleNamespace

    return SimpleNamespace(trajectories=[SimpleNamespace(outputs=outputs)], free=[f'p{k}' for k in range(free)])


def _noisy_record(truth: np.ndarray, noise: np.ndarray):
    from vehicle_sysid.core.record import Record

    t = np.arange(truth.shape[0]) * 0.1
    return Record(t, np.zeros(t.size), truth[:, 0] + noise[:, 0], truth[:, 1] + noise[:, 1])


def _vuong_draws(offset_a: float, offset_b: float, draws: int = 400, shared: float = 0.0) -> np.ndarray:
    """Vuong statistics of two fixed predictions, the truth plus offset_a (resp. offset_b)
    times two different unit-RMS shapes, on seeded draws of white noise of sigma 0.1; with
    ``shared``, both predictions also miss the same slow swing of that amplitude."""
    rng = np.random.default_rng(7)
    n = 600
    t = np.arange(n) * 0.1
    truth = np.column_stack([np.sin(0.7 * t), np.cos(0.3 * t)])
    shape_a = np.column_stack([np.sqrt(2) * np.sin(2.1 * t), np.zeros(n)])
    shape_b = np.column_stack([np.zeros(n), np.sqrt(2) * np.cos(1.3 * t)])
    missed = shared * np.column_stack([np.sin(0.2 * t), np.sin(0.15 * t)])
    z = np.empty(draws)
    for k in range(draws):
        record = _noisy_record(truth + missed, 0.1 * rng.standard_normal((n, 2)))
        z[k] = vuong_statistic(_prediction_fit(truth + offset_a * shape_a), _prediction_fit(truth + offset_b * shape_b), [record])
    return z


def test_vuong_statistic_of_two_models_equally_far_from_the_truth_is_standard_normal():
    # 400 draws: the mean's standard error is 0.05, and 5 % of draws above 1.645 has a
    # binomial standard error of 1.1 %
    z = _vuong_draws(0.05, 0.05)
    assert abs(np.mean(z)) < 0.2
    assert 0.85 < np.std(z) < 1.15
    assert 0.02 < np.mean(z > 1.645) < 0.08


def test_vuong_statistic_grows_with_how_much_closer_one_model_is():
    # the truth against a model off by 0.2 (0.5) noise sigmas in pitch over 600 rows:
    # -2 log L about 24 (134) worse, z near sqrt(24) / 2 = 2.4 (6); negative when the
    # worse one comes first
    near, far = _vuong_draws(0.0, 0.02, draws=60), _vuong_draws(0.0, 0.05, draws=60)
    assert 1.8 < np.median(near) < 3.0 and 5.0 < np.median(far) < 7.0
    assert np.mean(far > 1.645) == 1.0
    assert np.median(_vuong_draws(0.05, 0.0, draws=60)) < -5.0


def test_a_misfit_both_models_share_does_not_count_as_noise():
    # both fits miss a slow swing of 3 noise sigmas (their residuals correlated over
    # seconds): the likelihood's own gap shrinks, as the swing inflates both fits' variances
    # (-2 log L 600 ln(1 + 0.0025 / 0.055) = 27 in place of 134), to z near sqrt(27) / 2 = 2.6;
    # the spread of the rows' differences, taken as noise, made it 0.8 (tuning case 164: a
    # BIC gap of 1858 became 2.3 standard errors)
    shared = _vuong_draws(0.0, 0.05, draws=60, shared=0.3)
    assert 2.0 < np.median(shared) < 3.2


def test_vuong_statistic_penalises_the_extra_parameters_as_bic_does():
    rng = np.random.default_rng(3)
    truth = np.zeros((300, 2))
    record = _noisy_record(truth, 0.1 * rng.standard_normal((300, 2)))
    same, other = _prediction_fit(truth, free=1), _prediction_fit(truth + 1e-3, free=4)
    assert vuong_statistic(same, other, [record]) > 0  # equal fits: fewer parameters preferred
    assert vuong_statistic(same, _prediction_fit(truth, free=4), [record]) == 0.0  # identical predictions: nothing tells them apart


def test_a_searched_frequency_has_one_independent_try_per_fourier_frequency():
    from vehicle_sysid.core.record import Record

    t = np.arange(0.0, 30.0 + 1e-9, 0.01)  # commands at 100 Hz, measurements every 0.05 s
    pitch = np.where(np.arange(t.size) % 5 == 0, 0.0, np.nan)
    record = Record(t, np.zeros(t.size), pitch, pitch.copy())
    assert frequency_trials([record]) == pytest.approx(30.0 / (2 * 0.05))  # T / (2 dt) = 300
    assert frequency_trials([record, record]) == pytest.approx(600.0)


def test_a_scanned_p_value_is_that_of_the_largest_of_its_tries():
    from scipy.special import chdtrc

    assert scanned_p_value(12.0, 4, 1.0) == pytest.approx(float(chdtrc(4, 12.0)), rel=1e-12)
    assert scanned_p_value(12.0, 4, 300.0) > scanned_p_value(12.0, 4, 30.0) > scanned_p_value(12.0, 4, 1.0)
    # Monte Carlo: the largest of 50 chi-square(4) draws falls below p = 0.05 in 5 % of trials
    rng = np.random.default_rng(12)
    largest = rng.chisquare(4, size=(20000, 50)).max(axis=1)
    p = np.array([scanned_p_value(x, 4, 50.0) for x in largest])
    assert 0.045 <= np.mean(p < 0.05) <= 0.055
    assert 0.48 <= np.mean(p < 0.5) <= 0.52



@pytest.mark.parametrize('tries', [30, 300])
def test_the_effective_trials_of_independent_maxima_are_their_number(tries):
    rng = np.random.default_rng(tries)
    largest = rng.chisquare(4, size=(2000, tries)).max(axis=1)
    assert effective_trials(largest, 4) == pytest.approx(tries, rel=0.15)


def test_a_scan_worth_more_tries_than_counted_gets_the_larger_p_value():
    # maxima of 3x as many tries as a count of 40 would say: p-values with the measured
    # count hold 5 % at 0.05; with the count, twice as many fall below it
    rng = np.random.default_rng(3)
    largest = rng.chisquare(4, size=(4000, 120)).max(axis=1)
    measured = effective_trials(largest[:2000], 4)
    fresh = largest[2000:]
    assert 0.04 <= np.mean([scanned_p_value(x, 4, measured) < 0.05 for x in fresh]) <= 0.06
    assert np.mean([scanned_p_value(x, 4, 40.0) < 0.05 for x in fresh]) > 0.1


def test_effective_trials_without_draws_are_not_a_number():
    assert math.isnan(effective_trials(np.zeros(0), 4))
    assert math.isnan(effective_trials(np.array([np.inf, np.nan]), 4))


class _Estimate:
    """What the Wald test reads of a fit: free names, values, covariance."""

    def __init__(self, values: dict, std: float):
        self.free = tuple(values)
        self._values = values
        self.covariance = np.diag([std**2] * len(values))

    def value(self, name):
        return self._values[name]


def test_noise_free_fits_of_one_vehicle_do_not_contradict_each_other():
    from vehicle_sysid.core.evidence import wald_difference

    # two exact fits (cost 1e-29, standard errors 1e-16) that differ in the 9th digit
    a = _Estimate({'M_q': -0.006, 'M_de': -0.002}, 1e-16)
    b = _Estimate({'M_q': -0.006 * (1 + 1e-9), 'M_de': -0.002 * (1 - 2e-9)}, 1e-16)
    assert wald_difference(a, b, ['M_q', 'M_de']).p_value > 0.5
    # a 30 % weaker fin is a change however exact the fits are
    c = _Estimate({'M_q': -0.006, 'M_de': -0.0014}, 1e-16)
    assert wald_difference(a, c, ['M_q', 'M_de']).p_value < 1e-12
    # and with noisy data the test is the textbook one: a 2-sigma difference in one of two
    d, e = _Estimate({'M_q': -0.006, 'M_de': -0.002}, 1e-4), _Estimate({'M_q': -0.006, 'M_de': -0.002 + 2 * 2**0.5 * 1e-4}, 1e-4)
    assert wald_difference(d, e, ['M_q', 'M_de']).statistic == pytest.approx(4.0, rel=1e-3)
