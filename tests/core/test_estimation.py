import math

import numpy as np
import pytest

from vehicle_sysid.core.autopilot import simulate_closed_loop
from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_TRUE
from vehicle_sysid.core.errors import DataError, ModelError, SimulationDiverged
from vehicle_sysid.core.estimation import OutputErrorEstimator, fit_percent
from vehicle_sysid.core.record import Record
from vehicle_sysid.core.table1 import cost_at


def _rel_error(result, names=COEFFICIENT_NAMES):
    return max(abs(result.value(n) / SEED_TRUE[n] - 1) for n in names)


@pytest.mark.parametrize('step_rule', ['lm', 'paper'])
def test_noise_free_table1_data_give_the_true_set_to_1e_6(table1_exact, step_rule):
    est = OutputErrorEstimator(step_rule=step_rule, max_iterations=500, paper_gtol=1e-9)
    result = est.fit(table1_exact, SEED_INITIAL)
    assert result.converged, result.message
    assert _rel_error(result) < 1e-6
    assert result.cost < 1e-18


def test_lm_on_rounded_data_beats_the_cost_at_the_true_set_within_25_iterations(table1_rounded):
    est = OutputErrorEstimator()
    result = est.fit(table1_rounded, SEED_INITIAL)
    target = cost_at(est, table1_rounded, dict(SEED_TRUE))
    assert result.converged
    assert result.cost <= target
    assert result.iterations <= 25
    assert result.cost_initial == pytest.approx(124.3, rel=0.01)  # the paper's 1.3e2


def test_paper_rule_history_is_monotone(table1_rounded):
    result = OutputErrorEstimator(step_rule='paper', max_iterations=500).fit(table1_rounded, SEED_INITIAL)
    assert result.converged and 'paper criterion' in result.message
    assert all(b <= a for a, b in zip(result.cost_history, result.cost_history[1:]))


def test_initial_states_are_estimated_when_not_known(table1_exact):
    rec = table1_exact
    unknown = Record(rec.time, rec.elevator, rec.pitch, rec.depth, name='no x0')
    est = OutputErrorEstimator(estimate_initial_state=['chi0', 'q0'])
    result = est.fit(unknown, SEED_INITIAL)
    assert result.converged
    assert _rel_error(result) < 1e-6
    np.testing.assert_allclose(result.initial_states[0], rec.initial_state, atol=1e-9)


def test_fixed_parameters_stay_at_their_values(table1_exact):
    free = [n for n in COEFFICIENT_NAMES if n not in ('Z_wdot', 'M_qdot')]
    start = {**SEED_INITIAL, 'Z_wdot': SEED_TRUE['Z_wdot'], 'M_qdot': SEED_TRUE['M_qdot']}
    result = OutputErrorEstimator(free=free).fit(table1_exact, start)
    assert result.value('Z_wdot') == SEED_TRUE['Z_wdot']
    assert result.std[0] == 0.0
    assert _rel_error(result) < 1e-6


def test_bounds_are_respected(table1_rounded):
    result = OutputErrorEstimator(bounds={'M_wdot': (-0.0005, 0.0005)}).fit(table1_rounded, SEED_INITIAL)
    assert -0.0005 <= result.value('M_wdot') <= 0.0005


def test_several_records_fitted_jointly(model, p_true, autopilot):
    runs = [simulate_closed_loop(model, p_true, autopilot, 5.0, depth_change=d, sample_every=2) for d in (3.0, -4.0)]
    result = OutputErrorEstimator().fit([r.record for r in runs], SEED_INITIAL)
    assert result.converged
    assert _rel_error(result) < 1e-6
    assert result.n_cells == sum(r.record.n_measurements for r in runs)


def test_non_convergence_is_a_result_not_an_exception(table1_rounded):
    result = OutputErrorEstimator(max_iterations=2, horizons=None).fit(table1_rounded, SEED_INITIAL)
    assert not result.converged
    assert result.message == 'maximum of 2 iterations reached'
    assert np.all(np.isfinite(result.values)) and np.all(np.isfinite(result.cost_history))


def test_divergent_initial_guess_names_the_set_and_the_time(table1_rounded):
    with pytest.raises(SimulationDiverged, match=r'initial parameter set diverges \(simulation diverged at t = .*initial set: Z_wdot='):
        OutputErrorEstimator().fit(table1_rounded, {**SEED_INITIAL, 'M_w': 0.2})


def test_too_few_samples_for_the_parameters():
    rec = Record(np.arange(3) * 0.2, np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(DataError, match='6 measured values for 14 free parameters'):
        OutputErrorEstimator().fit(rec)


def test_estimator_arguments_are_validated_up_front():
    with pytest.raises(ModelError, match='step_rule must be one of'):
        OutputErrorEstimator(step_rule='newton')
    with pytest.raises(ModelError, match="bounds: 'Z_w' needs low < high"):
        OutputErrorEstimator(bounds={'Z_w': (1, 0)})
    with pytest.raises(ModelError, match='estimate_initial_state: unknown state'):
        OutputErrorEstimator(estimate_initial_state=['w0'])
    with pytest.raises(ModelError, match='weights must be two positive'):
        OutputErrorEstimator(weights=(1.0, -1.0))


def test_constant_elevator_is_a_specific_non_converged_result(model, p_true):
    from vehicle_sysid.core.linear import trim
    from vehicle_sysid.core.simulation import simulate

    op = trim(model, p_true)
    t = np.arange(0, 3.0001, 0.05)
    u = np.full(t.size, op.elevator)
    y = simulate(model, p_true, t, u, op.state).outputs
    rec = Record(t, u, y[:, 0], y[:, 1], initial_state=op.state)
    result = OutputErrorEstimator().fit(rec, SEED_TRUE)
    assert not result.converged
    assert 'not identifiable from these data (the elevator is constant' in result.message
    assert np.all(np.isfinite(result.values))


def test_singular_mass_matrix_as_initial_guess_is_named(table1_rounded):
    from vehicle_sysid.core.vehicle import SEED_TORPEDO as v

    bad = {**SEED_INITIAL, 'Z_wdot': 2 * v.m, 'Z_qdot': -2 * v.m * v.xg}
    with pytest.raises(ModelError, match='initial parameter set is not a physical vehicle \\(mass matrix not positive definite\\)'):
        OutputErrorEstimator().fit(table1_rounded, bad)
    with pytest.raises(ModelError, match='mass matrix .* is singular'):
        OutputErrorEstimator(physical_only=False).fit(table1_rounded, bad)


def test_a_prior_holds_a_coefficient_the_data_cannot_determine(table1_rounded):
    # Table 1's data do not determine M_wdot (relative std 2.6); a +-10 % prior holds it
    prior = {'M_wdot': (SEED_TRUE['M_wdot'], abs(0.1 * SEED_TRUE['M_wdot']))}
    result = OutputErrorEstimator(weights=(1 / 1e-4**2, 1 / 1e-4**2), priors=prior, intervals='linearised').fit(
        table1_rounded, SEED_INITIAL)
    k = result.parameter_names.index('M_wdot')
    assert abs(result.values[k] - SEED_TRUE['M_wdot']) < 3 * prior['M_wdot'][1]
    assert result.std[k] <= prior['M_wdot'][1] * 1.0001  # never looser than the prior
    assert 'held by their priors (posterior / prior std): M_wdot' in result.determination


def test_a_prior_on_a_fixed_coefficient_makes_it_free(table1_exact):
    result = OutputErrorEstimator(free=['Z_w', 'M_w', 'Z_de', 'M_de'], weights=(1.0, 1.0), priors={'M_q': (-0.0066, 0.001)},
                                  intervals='linearised').fit(table1_exact, SEED_TRUE)
    assert 'M_q' in result.free and result.std[result.parameter_names.index('M_q')] > 0


@pytest.mark.parametrize('priors, weights, message', [
    ({'Z_x': (1.0, 1.0)}, 'noise', "priors: unknown coefficient 'Z_x'"),
    ({'Z_w': (-0.03, 0.0)}, 'noise', "priors: 'Z_w' std must be a positive finite number, got 0.0"),
    ({'Z_w': (-0.03, float('nan'))}, 'noise', "priors: 'Z_w' std must be a positive finite number, got nan"),
    ({'Z_w': (float('inf'), 1.0)}, 'noise', "priors: 'Z_w' value must be finite"),
    ({'Z_w': (-0.03,)}, 'noise', r"priors: 'Z_w' needs \(value, std\)"),
    ({'Z_w': (-0.03, 0.01)}, 'paper', "priors need weights='noise'"),
])
def test_bad_priors_are_named(priors, weights, message):
    with pytest.raises(ModelError, match=message):
        OutputErrorEstimator(priors=priors, weights=weights)


def test_an_elevator_logged_too_coarsely_gets_no_intervals_and_a_warning():
    from dataclasses import replace as dc_replace

    from vehicle_sysid.testing.coverage import CASES, SIX_FREE
    from vehicle_sysid.testing.logs import make_log

    case = CASES['seed-6free-logged-5Hz']
    log = make_log(dc_replace(case.scenario, seed=4))
    r = log.record
    coarse = Record(r.time[::4], r.elevator[::4], r.pitch[::4], r.depth[::4])  # the 20-Hz elevator logged at 5 Hz
    options = dict(free=list(SIX_FREE), weights='noise', intervals='linearised')
    checked = OutputErrorEstimator(**options).fit(coarse, SEED_TRUE)
    assert any('the elevator is logged every 0.2 s' in w and 'none are given' in w for w in checked.warnings), checked.warnings
    assert checked.determination.startswith('no intervals: the elevator is logged every 0.2 s')
    for name in SIX_FREE:
        iv = checked.interval(name)
        assert iv.method == 'none' and iv.low == -math.inf and iv.high == math.inf
    # at 20 Hz nothing is said and the intervals are there
    fine = OutputErrorEstimator(**options).fit(Record(r.time, r.elevator, r.pitch, r.depth), SEED_TRUE)
    assert not any('logged every' in w for w in fine.warnings)
    assert all(fine.interval(n).method == 'linearised' for n in SIX_FREE)


def test_a_long_record_is_cut_into_segments_and_a_short_one_is_not(excited_run):
    from vehicle_sysid.core.autopilot import simulate_closed_loop
    from vehicle_sysid.core.excitation import make_excitation
    from vehicle_sysid.core.model import PitchPlaneModel

    model = PitchPlaneModel()
    p = model.parameter_vector(SEED_TRUE)
    run = simulate_closed_loop(model, p, excited_run_autopilot(model, p), 20.0, depth_change_at=1.0,
                               excitation=make_excitation('prbs', 0.03, 0.5, 1.0, seed=2))
    rec = Record(run.record.time, run.record.elevator, run.record.pitch, run.record.depth)  # no known start
    result = OutputErrorEstimator(intervals='none').fit(rec, SEED_INITIAL)
    assert result.converged and len(result.segments) == 4 and '4 segments of about 4.8 s' in result.strategy
    assert _rel_error(result) < 1e-6  # noise-free: the true set, although 20 s of an unstable vehicle
    short = OutputErrorEstimator(intervals='none').fit(rec.head(5.0), SEED_TRUE)
    assert len(short.segments) == 1


def excited_run_autopilot(model, p):
    from vehicle_sysid.core.autopilot import DepthAutopilot

    return DepthAutopilot(model, p)


def test_when_every_stage_and_the_whole_record_diverge_the_error_names_the_users_start(table1_rounded):
    far = {**SEED_INITIAL, 'M_w': 0.2, 'Z_w': 0.3}
    with pytest.raises((SimulationDiverged, ModelError), match=r'initial set: Z_wdot=-0.04, .*Z_w=0.3'):
        OutputErrorEstimator(physical_only=False).fit(table1_rounded, far)


def test_fit_percent_is_matlab_compares_formula_over_measured_cells():
    y = np.array([0.0, 1.0, 2.0, np.nan, 3.0])
    yhat = np.array([0.1, 0.9, 2.1, 7.0, 2.9])
    # 100 (1 - ||y - yhat|| / ||y - mean(y)||) on the four measured cells: 100 (1 - 0.2 / sqrt(5))
    assert fit_percent(y, yhat) == pytest.approx(100 * (1 - 0.2 / math.sqrt(5)), rel=1e-12)
    assert fit_percent(y, np.array([1.5] * 5)) == pytest.approx(0.0, abs=1e-12)  # the mean scores 0 %
    assert math.isnan(fit_percent(np.array([1.0, 1.0, 1.0]), np.array([1.0, 1.0, 1.0])))  # no spread to compare with


def test_a_logger_with_jitter_dropped_rows_and_a_rate_change_is_fitted():
    """Rows as a real logger writes them: 20 Hz with +-10 ms jitter, then 10 Hz, 10 % of rows lost (8 s open loop)."""
    from vehicle_sysid.core.coefficients import INERTIA_NAMES
    from vehicle_sysid.core.vehicle import SEED_TORPEDO
    from vehicle_sysid.testing import integrate, trim

    rng = np.random.default_rng(601)
    steps = np.concatenate([np.full(100, 0.05), np.full(30, 0.1)]) + rng.uniform(-0.01, 0.01, 130)
    times = np.concatenate([[0.0], np.cumsum(steps)])
    times = times[np.sort(rng.choice(times.size, int(0.9 * times.size), replace=False))]  # rows lost
    op = trim(SEED_TORPEDO, SEED_TRUE)
    commands = op.elevator + 0.02 * np.sign(np.sin(2.0 * times)) * (times > 1.0) * (times < 5.0)
    truth = integrate(SEED_TORPEDO, SEED_TRUE, [op.chi, op.theta, 0.0, 10.0 / SEED_TORPEDO.length], times, commands)
    noise = (2e-4, 2e-3)
    pitch = truth.outputs[:, 0] + noise[0] * rng.standard_normal(times.size)
    depth = truth.outputs[:, 1] + noise[1] * rng.standard_normal(times.size)
    record = Record(times - times[0], commands, pitch, depth, name='logger')
    six = [n for n in COEFFICIENT_NAMES if n not in INERTIA_NAMES]
    result = OutputErrorEstimator(free=six, intervals='linearised').fit(record, dict(SEED_TRUE))
    assert result.converged, result.message
    for name in six:
        k = result.parameter_names.index(name)
        assert abs(result.values[k] - SEED_TRUE[name]) <= 4 * result.std[k], (name, result.values[k], result.std[k])


def test_a_log_too_long_to_fit_at_once_is_refused_before_memory_is_taken():
    import resource

    n = 1_000_000  # 50 000 s at 20 Hz
    t = np.arange(n) * 0.05
    rng = np.random.default_rng(0)
    record = Record(t, 0.03 + 0.01 * np.sign(np.sin(t)), 1e-3 * rng.standard_normal(n), 10 + 0.01 * rng.standard_normal(n))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(DataError, match=r'this log is too long to fit at once \(\d+ measurements, \d+ free parameters .* GB '
                                        r'Jacobian, limit 0.4 GB\); fit spans of it \(--span START:END\)'):
        OutputErrorEstimator().fit(record, SEED_INITIAL)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 500_000  # kB: no Jacobian was built


def test_free_parameters_without_initial_states_are_something_to_estimate(table1_exact):
    # a known starting state and one free coefficient: a fit, not "nothing to estimate"
    result = OutputErrorEstimator(free=['M_q'], estimate_initial_state=[], intervals='none').fit(table1_exact, dict(SEED_TRUE))
    assert result.converged and result.free == ('M_q',)
    with pytest.raises(ModelError, match=r'free: nothing to estimate \(no free parameters and no initial states\)'):
        OutputErrorEstimator(free=[], estimate_initial_state=[])


def test_a_logged_speed_enters_the_model_and_removes_the_bias_a_varying_speed_causes():
    """The independent truth flies U(t) = U (1 + 0.2 sin(2 pi t / 40 s)); the fit integrates Gamma(t) = U(t) / l."""
    import dataclasses

    from vehicle_sysid.core.coefficients import INERTIA_NAMES
    from vehicle_sysid.testing import Scenario, make_log

    six = [n for n in COEFFICIENT_NAMES if n not in INERTIA_NAMES]
    log = make_log(Scenario(duration=40.0, excitation='prbs', seed=1103, depth_change_at=1.0, speed_variation=0.2))
    estimator = OutputErrorEstimator(free=six, intervals='linearised', weights=(1 / 5e-4**2, 1 / 5e-3**2))
    blind = estimator.fit(log.record, dict(SEED_TRUE))
    seeing = estimator.fit(dataclasses.replace(log.record, speed=log.speed), dict(SEED_TRUE))
    assert _rel_error(blind, six) > 0.5  # the constant-speed model: off by 60-250 % on such logs
    assert _rel_error(seeing, six) < 0.05  # issue #13's target: all six within 5 % (measured: within 2.2 % on 3 seeds)
    for name in six:
        k = seeing.parameter_names.index(name)
        assert abs(seeing.values[k] - SEED_TRUE[name]) <= 3 * seeing.std[k], name
    assert seeing.cost < 1.2 * seeing.n_cells  # at the noise floor (weights are 1 / noise variance)


def test_a_speed_that_is_not_positive_is_named():
    with pytest.raises(DataError, match=r'log: speed -1 m/s at row 2 \(t = 0.1 s\) is not a positive forward speed'):
        Record(np.array([0.0, 0.1]), np.zeros(2), np.zeros(2), np.zeros(2), name='log', speed=np.array([1.0, -1.0]))


def test_the_readmes_segment_span_and_fastest_time_constant_of_the_seed_torpedo():
    # README, "Segments": 4.85 s (the fastest unstable pole grows e^3-fold); "Coarse input": 0.1 s
    from vehicle_sysid.core.estimation import _fastest_rate, _shooting_span
    from vehicle_sysid.core.model import PitchPlaneModel

    model = PitchPlaneModel()
    p = model.parameter_vector(SEED_TRUE)
    assert round(_shooting_span(model, p), 2) == 4.85
    assert round(1 / _fastest_rate(model, p), 1) == 0.1
