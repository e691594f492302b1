"""Sensitivity directions of candidate effects at a fit: what the residual could still show."""

import math

import numpy as np
import pytest

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, INERTIA_NAMES, SEED_TRUE
from vehicle_sysid.core.diagnosis import diagnose
from vehicle_sysid.core.effect_directions import FrequencyScan, periodic_frequency, periodic_scan
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.noise import noise_weights
from vehicle_sysid.testing.logs import Scenario, make_log

SIX_FREE = [n for n in COEFFICIENT_NAMES if n not in INERTIA_NAMES]


@pytest.fixture(scope='module')
def slow_wave_fit():
    """A 60-s log with a 0.6-rad/s (10.5-s period) heave and pitch wave, fitted without it on 5-s segments."""
    w = 0.6
    log = make_log(Scenario(duration=60.0, excitation='prbs', amplitude=0.03, unit=0.5, depth_change_at=1.0, seed=5,
                            effects=[('periodic_disturbance', {'Z_wave_c': 0.0008, 'Z_wave_s': -0.0004, 'M_wave_c': 0.0002,
                                                               'M_wave_s': 0.0001, 'omega_wave': w})]))
    d = diagnose(log.record, initial=dict(SEED_TRUE), estimator_options={'free': SIX_FREE}, candidates=['elevator_bias'],
                 max_effects=1)
    return w, d


def test_the_matched_filter_finds_a_slow_wave_the_segments_flatten(slow_wave_fit):
    w, d = slow_wave_fit
    # the residual's spectral peaks are elsewhere: started there, the wave would be missed
    assert all(abs(r.peak_omega - w) > 0.5 for r in d.before.residuals.values())
    grid = np.arange(2 * math.pi / 60.0, 6.0, 0.5 * math.pi / 60.0)
    omega, drop = periodic_frequency(PitchPlaneModel(), d.base, d.records, noise_weights(d.records), grid)
    assert omega == pytest.approx(w, abs=2 * math.pi / 60.0 / 2)  # within half the record's resolution
    assert drop > 50  # chi-square units of the noise-weighted cost
    # the drop at the true frequency beats every frequency a resolution cell away
    far = grid[np.abs(grid - w) > 2 * math.pi / 60.0]
    _, best_far = periodic_frequency(PitchPlaneModel(), d.base, d.records, noise_weights(d.records), far)
    assert drop > 1.2 * best_far


def _drop_by_lstsq(d, omega: float) -> float:
    """The matched filter's drop at one frequency, written out as a least squares of the
    four amplitudes' projected columns (the scan's definition, frequency by frequency)."""
    from vehicle_sysid.core.effect_directions import _columns, _free_columns
    from vehicle_sysid.core.effects import PeriodicDisturbance
    from vehicle_sysid.core.linear import linearise, trim

    model, weights = PitchPlaneModel(), noise_weights(d.records)
    augmented = model.with_effects([PeriodicDisturbance(1.0)])
    p = augmented.parameter_vector(dict(zip(d.base.parameter_names, d.base.values)))
    op = trim(augmented, p)
    a, _, c = linearise(augmented, p, op)
    x = augmented.initial_state(op.state, op.elevator)
    _, _, dfdp, _ = augmented.at(p).evaluate(np.zeros(1), x[None, :], np.array([op.elevator]))
    inputs = dfdp[0][:, [augmented.index('Z_wave_c'), augmented.index('M_wave_c')]]
    jac, residual = _columns(model, d.base, d.records, weights)
    q, _ = np.linalg.qr(jac[:, _free_columns(model, d.base, len(d.records))])
    left = residual - q @ (q.T @ residual)
    cells = [np.nonzero(np.isfinite(r.measurements)) for r in d.records]
    t = np.concatenate([r.time[rows] for r, (rows, _) in zip(d.records, cells)])
    o = np.concatenate([cols for _, cols in cells])
    h = c @ np.linalg.solve(1j * omega * np.eye(a.shape[0]) - a, inputs)
    wave = np.exp(1j * omega * t)
    columns = np.stack([f(h[o, k] * wave) for k in (0, 1) for f in (np.real, np.imag)], axis=1)
    columns *= np.sqrt(np.asarray(weights))[o][:, None]
    columns -= q @ (q.T @ columns)
    coef, *_ = np.linalg.lstsq(columns, left, rcond=None)
    return float(np.sum((columns @ coef) ** 2))


def test_the_batched_scan_equals_a_least_squares_at_each_frequency(slow_wave_fit, monkeypatch):
    from vehicle_sysid.core import effect_directions

    _, d = slow_wave_fit
    grid = np.array([0.15, 0.6, 1.7, 3.3, 5.9])
    monkeypatch.setattr(effect_directions, 'SCAN_CELLS', 1)  # one frequency per batch: the chunking too
    for omega in grid:
        _, drop = periodic_frequency(PitchPlaneModel(), d.base, d.records, noise_weights(d.records), np.array([omega]))
        assert drop == pytest.approx(_drop_by_lstsq(d, omega), rel=1e-9)
    best, _ = periodic_frequency(PitchPlaneModel(), d.base, d.records, noise_weights(d.records), grid)
    assert best == grid[int(np.argmax([_drop_by_lstsq(d, w) for w in grid]))]


def test_the_scans_white_noise_draws_leave_its_answer_and_give_one_statistic_each(slow_wave_fit):
    _, d = slow_wave_fit
    grid = np.arange(2 * math.pi / 60.0, 6.0, 0.5 * math.pi / 60.0)
    weights = noise_weights(d.records)
    omega, drop = periodic_frequency(PitchPlaneModel(), d.base, d.records, weights, grid)
    scan = periodic_scan(PitchPlaneModel(), d.base, d.records, weights, grid, null_draws=40, seed=1)
    assert scan.omega == omega and scan.drop == pytest.approx(drop, rel=1e-9)
    assert scan.null_statistics.shape == (40,)
    # white noise through 4 amplitudes at each of ~230 frequencies: the largest statistic
    # of each draw is far above one chi-square(4) (mean 4) and far below the wave's drop
    assert 8 < float(np.median(scan.null_statistics)) < 30 < drop
    again = periodic_scan(PitchPlaneModel(), d.base, d.records, weights, grid, null_draws=40, seed=1)
    assert np.array_equal(again.null_statistics, scan.null_statistics)  # seeded: the same diagnosis each run


def test_the_scans_peaks_are_its_largest_local_maxima_a_resolution_apart():
    omegas = np.arange(0.5, 3.01, 0.25)
    #                 0.5  0.75 1.0  1.25 1.5  1.75 2.0  2.25 2.5  2.75 3.0
    drops = np.array([100, 121, 118, 105, 120, 119, 110, 40, 95, 30, 10.0])
    scan = FrequencyScan(0.75, 121.0, np.zeros(0), omegas, drops)
    # 1.0 and 1.75 are beside larger drops (not peaks); 2.5 is a peak but below 0.8 of 121
    assert scan.peaks(0.5, 3, 0.8) == [0.75, 1.5]
    assert scan.peaks(0.5, 3, 0.7) == [0.75, 1.5, 2.5]
    assert scan.peaks(0.5, 1, 0.7) == [0.75]
    assert scan.peaks(1.0, 3, 0.7) == [0.75, 2.5]  # 1.5 is within one spacing of 0.75


def test_a_scan_that_fitted_no_frequency_has_no_peaks():
    nothing = FrequencyScan(0.5, -1.0, np.zeros(0), np.array([0.5, 1.0]), np.full(2, -np.inf))
    assert nothing.peaks(0.1, 3, 0.8) == []
    assert FrequencyScan(0.5, -1.0, np.zeros(0)).peaks(0.1, 3, 0.8) == []


def test_the_scan_keeps_the_drop_of_every_frequency_it_tried(slow_wave_fit):
    w, d = slow_wave_fit
    grid = np.arange(2 * math.pi / 60.0, 6.0, 0.5 * math.pi / 60.0)
    scan = periodic_scan(PitchPlaneModel(), d.base, d.records, noise_weights(d.records), grid)
    assert np.array_equal(scan.omegas, grid) and scan.drops.shape == grid.shape
    assert scan.drops.max() == scan.drop and scan.omegas[np.argmax(scan.drops)] == scan.omega
    assert abs(scan.peaks(2 * math.pi / 60.0, 3, 0.8)[0] - w) < 0.05
