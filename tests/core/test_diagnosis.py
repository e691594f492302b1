"""Residual tracing on logs with an effect the base model lacks.

The logs are flown on the independent truth (:mod:`vehicle_sysid.testing`: Eq. 4 and the
effects written afresh, RK4 at 0.005 s against the product's 0.05 s, its own LQR
autopilot): 30 s of PRBS on the elevator, a depth change at 1 s, noise 5e-4 rad and
5e-3 m.  Seeds 200-299 and 400-499 are used here and nowhere else (the screening
settings were tuned on the package's own logs at seed 3 and on the randomised cases
0-199 and 1000-1099; the held-out cases are 2000-2099).  Only the user-effect tests fly
the package's own model, because the truth does not know a user's effect.

The added-mass group is held at its known value (the user's strip-theory numbers, as a
user would): with all ten coefficients free, a constant force (elevator_bias,
buoyancy_offset) is absorbed by the inertia terms acting on the vehicle's weight and
buoyancy, and the diagnosis honestly says 'adequate' while naming what it would bias.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from vehicle_sysid.core.autopilot import simulate_closed_loop
from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, INERTIA_NAMES, SEED_TRUE
from vehicle_sysid.core.diagnosis import (
    CONSTANT_OFFSETS,
    Candidate,
    Summary,
    _best_significant,
    _better_refit,
    _degenerate,
    _from_other_starts,
    _note_short_of_strong,
    diagnose,
    diagnosis_summary,
)
from vehicle_sysid.core.effect_base import Effect
from vehicle_sysid.core.effects import EFFECT_LIBRARY, VISIBLE_EXAMPLES, ElevatorBias
from vehicle_sysid.core.errors import DataError, ModelError, SimulationDiverged, SysidError
from vehicle_sysid.core.evidence import likelihood_ratio
from vehicle_sysid.core.excitation import make_excitation
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.record import split_record
from vehicle_sysid.testing import Scenario, make_log

NOISE = (5e-4, 5e-3)
OPTIONS = {'weights': (1 / NOISE[0] ** 2, 1 / NOISE[1] ** 2), 'free': [n for n in COEFFICIENT_NAMES if n not in INERTIA_NAMES]}

TRUTH = VISIBLE_EXAMPLES
#: one seed per library effect (in library order), fixed before any was run
EFFECT_SEEDS = {name: 200 + k for k, name in enumerate(EFFECT_LIBRARY)}
#: How far the product's model of an effect can put its value from a truth integrated
#: finer, beyond the noise: the delay's held command is averaged over each 0.05-s RK4
#: step, which is exact only at whole steps (on the delay's log, 0.12 s = 2.4 steps, the
#: profile likelihood's minimum lies near 0.126 s, 23 units of -2 log L below 0.12 s:
#: measured in the twenty-fourth session): an eighth of the step
REPRESENTATION = {'delay': 0.05 / 8}
#: a clean log (the false-alarm rate itself is judged over six seeds below)
CLEAN_SEED = 401


def _truth_log(seed: int, effects=()):
    scenario = Scenario(duration=30.0, excitation='prbs', amplitude=0.03, unit=0.5, depth_change_at=1.0,
                        pitch_noise=NOISE[0], depth_noise=NOISE[1], effects=effects, seed=seed)
    return make_log(scenario).record


def _log_with(name: str):
    return _truth_log(EFFECT_SEEDS[name], [(name, TRUTH[name])])


def _package_log(truth: PitchPlaneModel, p: np.ndarray, autopilot, seed: int = 3):
    """A log flown on the package's own model: only for a user's effect, which the truth lacks."""
    return simulate_closed_loop(truth, p, autopilot, 30.0, excitation=make_excitation('prbs', 0.03, 0.5, 1.0, seed=seed),
                                noise_std=NOISE, seed=seed, depth_change_at=1.0).record


def _diagnosed_case(seed: int, workers: int = 2):
    """The randomised benchmark's case ``seed`` and its diagnosis, as bench_diagnose.py runs it."""
    from vehicle_sysid.testing.diagnosis_cases import random_case

    case = random_case(seed)
    return case, diagnose(make_log(case.scenario).record, PitchPlaneModel(case.scenario.vehicle), dict(case.initial),
                          estimator_options={'free': list(case.free)}, workers=workers)


def test_every_library_effect_has_a_tracing_test():
    assert set(TRUTH) == set(EFFECT_LIBRARY)


@pytest.mark.parametrize('name', sorted(TRUTH))
def test_an_undeclared_effect_is_named_first_explains_the_residual_and_is_recovered(name):
    record = _log_with(name)
    d = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS)
    assert d.verdict == 'explained', [(c.name, c.statistic, c.message) for c in d.candidates]
    assert d.effect == name
    assert d.alternatives[name] == []  # and no other candidate explains the data as well
    assert d.final.converged, d.final.message  # the chosen effect's refit was finished, not left at its screening
    assert not d.before.white  # the base model's residual shows it
    assert d.after.white  # Ljung-Box p >= 2.5 % on each output (5 % over the two)
    n_cells = record.n_measurements
    assert d.after.cost <= 1.05 * n_cells  # at the noise floor (weights are 1 / noise variance)
    assert d.before.cost >= 1.1 * d.after.cost
    for parameter, true_value in TRUTH[name].items():
        k = d.final.parameter_names.index(parameter)
        value, std = d.final.values[k], d.final.std[k]
        assert abs(value - true_value) <= 3 * std + REPRESENTATION.get(parameter, 0.0), (parameter, value, std, true_value)


class CubicFinLift(Effect):
    """Fin lift growing with the cube of the fin angle: physics the library does not have."""

    name = 'cubic_fin_lift'
    parameter_names = ('Z_de3', 'M_de3')
    default_parameters = (0.0, 0.0)

    def forces(self, t, x, delta, p, vehicle):
        k, d3 = x.shape[0], delta**3
        dfdp = np.zeros((k, 2, 2))
        dfdp[:, 0, 0] = dfdp[:, 1, 1] = d3
        return (np.stack([p[0] * d3, p[1] * d3], axis=1), np.zeros((k, 2, 4)),
                np.stack([3 * p[0] * delta**2, 3 * p[1] * delta**2], axis=1), dfdp)

    def scalar_forces(self, t, chi, theta, q, delta, p):  # optional: the fast integrator path
        return p[0] * delta**3, p[1] * delta**3


@pytest.fixture(scope='module')
def cubic_lift_log(autopilot):
    truth = PitchPlaneModel(effects=[CubicFinLift()])
    return _package_log(truth, truth.parameter_vector(Z_de3=-0.5, M_de3=-0.2), autopilot)


def test_an_effect_outside_the_library_is_unexplained_not_the_least_bad_name(cubic_lift_log):
    d = diagnose(cubic_lift_log, initial=dict(SEED_TRUE), estimator_options=OPTIONS, max_effects=1)
    assert d.verdict == 'unexplained'
    assert d.effect is None
    assert not d.after.white
    # library effects can be significant without explaining it; they are listed, not named
    assert all(c.round == 1 for c in d.candidates) and len(d.candidates) == len(EFFECT_LIBRARY)


def test_a_users_own_effect_explains_what_the_library_could_not(cubic_lift_log):
    d = diagnose(cubic_lift_log, initial=dict(SEED_TRUE), estimator_options=OPTIONS, candidates=[CubicFinLift()])
    assert d.verdict == 'explained' and d.effect == 'cubic_fin_lift'
    assert d.after.white
    for name, true_value in (('Z_de3', -0.5), ('M_de3', -0.2)):
        k = d.final.parameter_names.index(name)
        assert abs(d.final.values[k] - true_value) <= 3 * d.final.std[k]


def test_clean_data_are_adequate_in_seeded_runs():
    verdicts = [diagnose(_truth_log(seed), initial=dict(SEED_TRUE), estimator_options=OPTIONS).verdict
                for seed in range(400, 406)]
    false_alarms = sum(v != 'adequate' for v in verdicts)
    # whiteness at 5 % on two outputs: about 5 % false alarms expected, so 0 or 1 in 6
    assert false_alarms <= 1, verdicts


def test_adequate_adds_nothing_and_reports_before_equal_after():
    d = diagnose(_truth_log(CLEAN_SEED), initial=dict(SEED_TRUE), estimator_options=OPTIONS)
    assert d.verdict == 'adequate' and d.effects == [] and d.effect is None
    assert d.after.cost == d.before.cost
    assert d.before.rms['pitch'] == pytest.approx(NOISE[0], rel=0.2)
    assert d.before.rms['depth'] == pytest.approx(NOISE[1], rel=0.2)


def test_noise_weights_are_estimated_when_not_given():
    record = _truth_log(CLEAN_SEED)
    d = diagnose(record, initial=dict(SEED_TRUE), estimator_options={'free': OPTIONS['free']})
    assert d.verdict == 'adequate'
    # weighted by 1 / the noise variance estimated from the data, the cost is the number of
    # measurements: chi^2 with ~1200 degrees of freedom spreads 4 %, and the weights' own
    # error is about 4 % per output (sqrt(1.155 / 600); see test_noise.py)
    assert d.before.cost == pytest.approx(record.n_measurements, rel=0.12)


def test_noise_weights_need_enough_measurements(table1_exact):
    short = split_record(table1_exact, 1.0)[0]
    with pytest.raises(SysidError, match=r'cannot estimate the pitch noise from \d+ third differences \(need 20\); pass weights'):
        diagnose(short, segment=None)


def test_summary_is_plain_numbers():
    s = diagnosis_summary(diagnose(_truth_log(CLEAN_SEED), initial=dict(SEED_TRUE), estimator_options=OPTIONS))
    assert s['verdict'] == 'adequate' and s['effect'] is None and s['effects'] == [] and s['parameters'] == {}
    assert set(s['rms_before']) == {'pitch', 'depth'} and isinstance(s['cost_before'], float)


def test_bad_arguments_are_named(table1_exact):
    with pytest.raises(ModelError, match='alpha must be between 0 and 1, got 1.5'):
        diagnose(table1_exact, alpha=1.5)
    with pytest.raises(ModelError, match='max_effects must be an integer >= 1, got 0'):
        diagnose(table1_exact, max_effects=0)
    with pytest.raises(ModelError, match='screen_iterations must be an integer >= 1, got 2.5'):
        diagnose(table1_exact, screen_iterations=2.5)
    with pytest.raises(DataError, match='records: need at least one Record, got none'):
        diagnose([])
    with pytest.raises(DataError, match='records: need at least one Record, got str'):
        diagnose([table1_exact, 'log.csv'])
    with pytest.raises(ModelError, match="unknown effect 'waves'"):
        diagnose(table1_exact, candidates=['waves'])


def test_segments_cover_every_row_once(table1_exact):
    parts = split_record(table1_exact, 1.0)
    assert len(parts) == 5
    assert sum(len(p) for p in parts) == len(table1_exact)
    np.testing.assert_array_equal(np.concatenate([p.time for p in parts]), table1_exact.time)
    # every segment knows the commands up to its end (for effects that look back)
    times, values = parts[2].command_history
    np.testing.assert_array_equal(times, table1_exact.time[: times.size])
    assert times[-1] == parts[2].time[-1]


@pytest.mark.parametrize('workers', [1, 2])
def test_a_divergent_start_is_the_same_error_in_a_worker(table1_exact, workers):
    # with two workers the base fit runs in a worker process: its error must cross intact
    with pytest.raises(SimulationDiverged, match=r'initial parameter set diverges \(simulation diverged at t = ') as info:
        diagnose(table1_exact, initial={**SEED_TRUE, 'M_w': 0.2}, estimator_options={'weights': (25.0, 1.0)}, workers=workers)
    assert info.value.time > 0 and info.value.state_name in ('chi', 'theta', 'q')


class SquaredFinOffset(Effect):
    """A fin offset of p^2: flat at its default p = 0, where no refit can start moving."""

    name = 'squared_fin_offset'
    parameter_names = ('root_offset',)
    default_parameters = (0.0,)
    starting_points = ((0.1,),)

    def fin_offset(self, p):
        return float(p[0] ** 2), np.array([2 * p[0]])


class SquaredFinOffsetWithoutStarts(SquaredFinOffset):
    starting_points = ()


def test_a_screen_that_cannot_move_is_retried_from_the_effects_starting_points():
    record = _log_with('elevator_bias')  # 0.02 rad: root_offset 0.141
    found = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS, candidates=[SquaredFinOffset()])
    assert found.verdict == 'explained' and found.effect == 'squared_fin_offset'
    assert found.candidates[0].retried
    k = found.final.parameter_names.index('root_offset')
    assert abs(found.final.values[k]) == pytest.approx(0.02 ** 0.5, rel=0.1)
    # the same effect without starting points stays where the flat start left it
    lost = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS, candidates=[SquaredFinOffsetWithoutStarts()])
    assert lost.verdict == 'unexplained' and lost.effects == []
    assert lost.candidates[0].statistic < 1.0


def test_a_servo_lag_the_current_fit_mimics_is_retried_from_the_users_start():
    # pool case 15080 (103 s, ten free): a 0.099-s servo lag at LR 295; from the base fit
    # every start of tau ends at 0.018 s with the cost above the base fit's (the coefficients
    # bent to mimic the lag), and a quadratic drag at LR 117 was named
    case, d = _diagnosed_case(15080)
    assert [e.name for e in d.effects] == ['actuator_lag'] and d.verdict == 'explained'
    lag = next(c for c in d.candidates if c.round == 1 and c.name == 'actuator_lag')
    assert lag.retried and lag.statistic > 250
    assert d.final.value('tau_servo') == pytest.approx(dict(case.scenario.effects)['actuator_lag']['tau_servo'], abs=0.01)


def test_a_buoyancy_offset_whose_screen_does_not_move_is_found_from_its_starting_points():
    # pool case 16057 (83 s, six free, the autopilot alone): a buoyancy offset at LR 106; from
    # no offset its screen converged where it started (LR 0; a small offset would move Z_de
    # by 38 standard errors, says the absorption note), and a quadratic drag was named
    case, d = _diagnosed_case(16057)
    assert [e.name for e in d.effects] == ['buoyancy_offset'] and d.verdict == 'explained'
    offset = next(c for c in d.candidates if c.round == 1 and c.name == 'buoyancy_offset')
    assert offset.retried and offset.statistic > 50
    truth = dict(case.scenario.effects)['buoyancy_offset']['delta_WB']  # 0.0011 s^-2
    assert d.final.value('delta_WB') == pytest.approx(truth, rel=0.2)


def test_a_buoyancy_offset_stuck_from_the_fit_is_retried_though_the_users_start_moved_and_nearer_where_its_starts_diverge():
    # held-out 23087 (101 s, six free, read in the twenty-fourth session): a 0.0003-s^-2
    # buoyancy offset; its screen from the base fit stayed at zero (the coefficients absorb
    # it), the one from the user's start ended in another valley at LR 15, both starts of
    # +-0.001 diverge from the base fit, and a pitch-sensor bias at LR 21 was named
    case, d = _diagnosed_case(23087)
    assert [e.name for e in d.effects] == ['buoyancy_offset'] and d.verdict == 'explained'
    offset = next(c for c in d.candidates if c.round == 1 and c.name == 'buoyancy_offset')
    assert offset.stuck and offset.retried and offset.statistic > 24
    # the bias's BIC is 4.6 above, the delay's 12.5 above but only 1.3 standard errors (Vuong)
    assert d.alternatives['buoyancy_offset'] == ['pitch_sensor_bias', 'actuator_delay']
    truth = dict(case.scenario.effects)['buoyancy_offset']['delta_WB']
    assert d.final.value('delta_WB') == pytest.approx(truth, rel=0.25)


@pytest.mark.parametrize('seed, named, truth', [(23684, 'buoyancy_offset', 'pitch_sensor_bias'),
                                                 (23666, 'actuator_delay', 'actuator_lag')])
def test_a_truth_whose_bic_is_over_six_higher_but_within_the_vuong_level_is_an_alternative(seed, named, truth):
    # held-out 23684 (89 s, ten free): a pitch-sensor bias at LR 97.7 beside a buoyancy
    # offset at 104.5, BIC 6.8 apart - beyond the fixed margin of 6, yet the two predictions
    # differ so little that this is 1.2 standard errors of the BIC difference; 23666 (17 s):
    # a servo lag 6.8 above a delay, 1.9 standard errors.  Both were wrong with no alternative
    from vehicle_sysid.core.evidence import vuong_statistic

    _, d = _diagnosed_case(seed)
    assert [e.name for e in d.effects] == [named] and truth in d.alternatives[named]
    first = {c.name: c for c in d.candidates if c.round == 1}
    assert 6.0 < first[truth].bic - first[named].bic < 8.0
    assert 0.0 < vuong_statistic(first[named].fit, first[truth].fit, d.records) < 2.326  # the normal 99 % quantile


def test_a_screen_from_the_fit_that_failed_or_did_not_move_is_stuck_whatever_the_users_start_did():
    from vehicle_sysid.core.diagnosis import _candidate_from
    from vehicle_sysid.core.effects import make_effect
    from vehicle_sysid.core.estimation import OutputErrorEstimator

    ctx, state = _two_offsets_chosen()
    fit = state.current
    base = OutputErrorEstimator(PitchPlaneModel(), **ctx.options).fit(ctx.records, dict(SEED_TRUE))
    effect = make_effect('buoyancy_offset')
    moved = _candidate_from(effect, 1, 0.0, [fit, 'diverged'], base, ctx.records, None)
    assert not moved.stuck and moved.statistic > 100
    still = _candidate_from(effect, 1, 0.0, [fit, fit], fit, ctx.records, None)  # no better than the current fit
    assert still.stuck
    failed = _candidate_from(effect, 1, 0.0, ['the simulation diverges', fit], base, ctx.records, None)
    assert failed.stuck and failed.statistic > 100  # judged by the other start, retried all the same


@pytest.mark.parametrize('name, threshold', [('elevator_bias', 0.0101), ('actuator_delay', 0.0101), ('quadratic_drag', 0.931)])
def test_a_screen_did_not_move_below_the_same_chi_square_probability_whatever_its_parameter_count(name, threshold):
    from scipy.stats import chi2

    from vehicle_sysid.core.diagnosis import UNMOVED_PROBABILITY, _unmoved
    from vehicle_sysid.core.effects import make_effect

    effect = make_effect(name)
    quantile = chi2.ppf(UNMOVED_PROBABILITY, len(effect.parameter_names))
    assert quantile == pytest.approx(threshold, abs=0.001)  # LR 0.01 for one parameter, 0.93 for a drag's four
    assert _unmoved(effect, 0.99 * quantile) and not _unmoved(effect, 1.01 * quantile)


def test_held_out_23534_retries_a_four_parameter_drag_whose_screen_moved_by_a_twentieth():
    # held-out 23534 (71.6 s at 5 Hz, autopilot only, ten free, read in the twenty-fourth
    # session): a quadratic drag at LR 923 whose screen from the base fit moved by LR 0.05,
    # above the one-parameter threshold of 0.01, so it was never retried and the verdict
    # was "unexplained" with nothing named.  Since the fits slide along the physical set's
    # edge (twenty-seventh session) its screen moves by itself; either way it must be found
    case, d = _diagnosed_case(23534)
    assert [e.name for e in d.effects] == ['quadratic_drag'] and d.verdict == 'explained'
    assert likelihood_ratio(d.base, d.final, d.records, 4).statistic > 900
    # ten free at 5 Hz: the drag's four coefficients are not determined one by one
    # (Z_w|w| -0.29 +- 27 for -0.48), so each is asserted within two of its standard errors
    for name, truth in dict(case.scenario.effects)['quadratic_drag'].items():
        assert abs(d.final.value(name) - truth) < 2 * d.final.as_dict()[name]['std'], name


def test_before_a_constant_offset_is_named_the_other_offsets_are_refitted_from_their_starting_points():
    # held-out 18161 (97 s, read in the twenty-first session): a 0.063-deg pitch-sensor bias at
    # LR 19; its screen converged after one damped step at LR 0.5 (the Gauss-Newton step still
    # promised 16) and a buoyancy offset at LR 15 was named; from a 0.01-rad start it reaches LR 17
    case, d = _diagnosed_case(18161)
    assert [e.name for e in d.effects] == ['pitch_sensor_bias'] and d.verdict == 'explained'
    offsets = {c.name: c.statistic for c in d.candidates if c.round == 1 and c.name in CONSTANT_OFFSETS}
    assert offsets['pitch_sensor_bias'] > 15 > offsets['elevator_bias']
    # the buoyancy offset comes within the BIC margin: it is said to be an alternative; so is
    # a quadratic drag, 18 above in BIC by its three more parameters' penalty alone (its LR
    # is 22): 2.2 standard errors, short of the 99 % level
    assert d.alternatives['pitch_sensor_bias'] == ['buoyancy_offset', 'quadratic_drag']
    truth = dict(case.scenario.effects)['pitch_sensor_bias']['pitch_bias']  # 0.0011 rad
    assert d.final.value('pitch_bias') == pytest.approx(truth, abs=0.001)


def test_a_delay_is_started_again_from_the_servo_lags_time_once_the_lag_gained_from_the_delays():
    # held-out 21069 (12.3 s at 40 Hz, six free): a 0.034-s delay at LR 145; both timing
    # screens ended near the 0.025-s row interval; the lag, started at the delay's time,
    # reached 0.037 s and LR 138 and was named, while the delay, started at the lag's old
    # time, stayed at LR 106; a second pass starts it at 0.037 s
    case, d = _diagnosed_case(21069)
    assert [e.name for e in d.effects] == ['actuator_delay'] and d.verdict == 'explained'
    timing = {c.name: c for c in d.candidates if c.round == 1 and c.name in ('actuator_lag', 'actuator_delay')}
    assert timing['actuator_delay'].statistic > timing['actuator_lag'].statistic > 130
    truth = dict(case.scenario.effects)['actuator_delay']['delay']  # 0.034 s
    assert d.final.value('delay') == pytest.approx(truth, abs=0.005)


def test_a_drag_whose_pitch_damping_adds_energy_is_refused_and_the_wave_it_stood_for_is_named():
    # held-out 17047 (NPS AUV II, 6.8 s, a wave of 1.96 rad/s, six free): a drag reached LR 351
    # with M_q|q| = +0.29 +- 0.055, pitch "damping" that feeds the motion, and was named
    case, d = _diagnosed_case(17047)
    assert [e.name for e in d.effects] == ['periodic_disturbance'] and d.verdict == 'explained'
    drag = next(c for c in d.candidates if c.round == 1 and c.name == 'quadratic_drag')
    assert drag.p_value < 1e-6 and drag.fit.value('M_qabsq') > 2 * drag.fit.std[drag.fit.parameter_names.index('M_qabsq')]
    assert 'quadratic_drag (LR' in d.note and 'M_qabsq = +' in d.note and 'would add energy' in d.note
    truth = dict(case.scenario.effects)['periodic_disturbance']['omega_wave']
    assert d.final.value('omega_wave') == pytest.approx(truth, rel=0.05)


def test_a_candidate_just_short_of_the_test_is_an_alternative_when_bic_cannot_tell_it_from_the_one_named():
    # held-out 19021 (8.5 s, read in the twenty-second session): an elevator bias and a pitch
    # bias, each too small to pass alone; a buoyancy offset passed at LR 10.3 (threshold 10.1)
    # and the elevator bias, at 9.7 with a BIC 0.6 higher, was not said to be its alternative
    case, d = _diagnosed_case(19021)
    assert [e.name for e in d.effects] == ['buoyancy_offset']
    round_1 = {c.name: c for c in d.candidates if c.round == 1}
    named, bias = round_1['buoyancy_offset'], round_1['elevator_bias']
    threshold = 0.01 / len(round_1)  # alpha over the round's candidates (Bonferroni)
    assert named.p_value < threshold <= bias.p_value  # the threshold lies between them
    assert bias.bic - named.bic < 6 and bias.bic < d.before.bic
    assert 'elevator_bias' in d.alternatives['buoyancy_offset']


def test_a_candidate_no_better_than_the_current_model_is_not_an_alternative():
    # held-out 19069 (6.3 s at 5 Hz, an invisible pitch bias): a quadratic drag is named at
    # LR 21.6, its BIC only 4 below the base model's (four parameters cost 4 ln N); a delay at
    # LR 2.5 comes within 6 of it, but with a BIC above the base model's it is no alias
    case, d = _diagnosed_case(19069)
    assert [e.name for e in d.effects] == ['quadratic_drag']
    round_1 = {c.name: c for c in d.candidates if c.round == 1}
    delay = round_1['actuator_delay']
    assert delay.statistic < 5 and delay.bic > d.before.bic and delay.bic - round_1['quadratic_drag'].bic < 6
    assert d.alternatives['quadratic_drag'] == []


class _Fit:
    def __init__(self, std=None, **values):
        self._values = values
        self.parameter_names = tuple(values)
        self.values = np.array(list(values.values()), dtype=float)
        self.std = np.array([(std or {}).get(n, np.inf) for n in values], dtype=float)

    def value(self, name):
        return self._values[name]


class _Ctx:
    duration = 30.0
    options = {'max_step': 0.05}


@pytest.mark.parametrize('name, values, degenerate', [
    ('periodic_disturbance', {'omega_wave': 0.15}, True),    # a 42-s "wave" in a 30-s record: a bias or a trend
    ('periodic_disturbance', {'omega_wave': 0.25}, False),   # 25 s: a wave
    ('actuator_lag', {'tau_servo': 0.02}, True),             # below half the 0.05-s RK4 step: a delay
    ('actuator_lag', {'tau_servo': 0.03}, False),
    ('actuator_delay', {'delay': 0.001}, False),
    ('actuator_delay', {'delay': -0.005}, True),             # the fins acting on a command not yet issued
    # a drag whose pitch damping M_q|q| is 2.5 standard errors above zero adds energy: no drag
    ('quadratic_drag', {'Z_wabsw': -0.5, 'M_wabsw': 0.2, 'Z_qabsq': -0.05, 'M_qabsq': 0.05,
                        'std': {'Z_wabsw': 0.1, 'M_qabsq': 0.02}}, True),
    ('quadratic_drag', {'Z_wabsw': 0.3, 'M_wabsw': 0.2, 'Z_qabsq': -0.05, 'M_qabsq': -0.02,
                        'std': {'Z_wabsw': 0.1, 'M_qabsq': 0.01}}, True),    # heave damping 3 above zero
    ('quadratic_drag', {'Z_wabsw': 0.3, 'M_wabsw': 0.2, 'Z_qabsq': -0.05, 'M_qabsq': 0.03,
                        'std': {'Z_wabsw': 0.2, 'M_qabsq': 0.02}}, False),   # 1.5 above: within chance
    ('quadratic_drag', {'Z_wabsw': -0.5, 'M_wabsw': -3.0, 'Z_qabsq': 0.4, 'M_qabsq': -0.02,
                        'std': {'Z_wabsw': 0.1, 'M_qabsq': 0.01}}, False),   # the cross terms' signs are free
    ('quadratic_drag', {'Z_wabsw': 4.0, 'M_wabsw': 0.2, 'Z_qabsq': -0.05, 'M_qabsq': 1.0}, False),  # undetermined
])
def test_degenerate_parameter_values_make_an_effect_another_one(name, values, degenerate):
    values = dict(values)
    std = values.pop('std', None)
    candidate = Candidate(name, tuple(values), 0.0, 10.0, 1e-6, 1.0, 1.0, 1, fit=_Fit(std, **values))
    assert _degenerate(candidate, _Ctx()) is degenerate


def _scored(name: str, statistic: float, p_value: float, **values) -> Candidate:
    return Candidate(name, tuple(values), 0.0, statistic, p_value, 1.0, -statistic, 1, fit=_Fit(**values))


@pytest.mark.parametrize('drag_statistic, named', [(275.0, 'periodic_disturbance'), (300.0, 'quadratic_drag')])
def test_a_wave_slower_than_the_record_is_a_drift_named_only_where_no_sane_candidate_comes_near_it(drag_statistic, named):
    # held-out 14017 (6.9 s): a 21-s "wave" at LR 580 beside a quadratic drag at 275; the
    # contention margin is half the drift's 580: a drag at 300 would stand for it
    ctx = SimpleNamespace(alpha=0.01, duration=6.9, options={'max_step': 0.05})
    state = SimpleNamespace(summary=_summary(0.0, 0.0, bic=0.0))
    drift = _scored('periodic_disturbance', 580.0, 1e-120, omega_wave=0.3)
    drag = _scored('quadratic_drag', drag_statistic, 1e-55, Z_wabsw=-0.2, M_wabsw=0.1, Z_qabsq=-0.02, M_qabsq=-0.01)
    best, significant = _best_significant(ctx, state, [drift, drag])
    assert best.name == named
    assert drag in significant and (drift in significant) is (named == 'periodic_disturbance')


def test_a_wave_whose_period_exceeds_the_record_is_reported_as_a_drift():
    # held-out 14017: ten free, 6.9 s, a wave of 11-s period (fitted: 21 s) at LR 580; a drag was named
    case, d = _diagnosed_case(14017)
    assert [e.name for e in d.effects] == ['periodic_disturbance'] and d.verdict == 'explained'
    assert 'longer than the record (6.9 s): a slow drift over the record' in d.note


def test_on_a_short_record_the_current_model_is_refitted_from_spread_starts():
    # pool case 15050 (7.1 s, a pitch bias): the pitch-bias fit stood at -2 log L -1102.8,
    # and an elevator bias at LR 29 was added for what one of 12 spread starts reaches alone
    case, d = _diagnosed_case(15050)
    assert [e.name for e in d.effects] == ['pitch_sensor_bias'] and d.verdict == 'explained'
    assert abs(d.final.value('pitch_bias') - dict(case.scenario.effects)['pitch_sensor_bias']['pitch_bias']) < 0.005


def test_on_a_record_of_twelve_seconds_or_more_the_fit_is_kept_without_other_starts():
    def refused(*args):
        raise AssertionError('no refit expected')

    ctx = SimpleNamespace(duration=12.0, submit=refused)
    state = SimpleNamespace(left_valley=object())
    fit = object()
    assert _from_other_starts(ctx, state, PitchPlaneModel(), fit) is fit and state.left_valley is None


def test_a_rebased_fit_is_screened_again_even_when_its_residual_looks_white(monkeypatch):
    import vehicle_sysid.core.diagnosis as diagnosis

    record = _log_with('elevator_bias')
    screens, rebases = [], []
    screen_round, summary = diagnosis._screen_round, diagnosis._Context.summary

    def counting_screen(ctx, state):
        screens.append(state.rounds)
        return screen_round(ctx, state)

    def rebase_once(ctx, state, best, n):
        if rebases:
            return False
        # a rebased fit whose residual the whiteness test calls white
        rebases.append(best.name)
        white = summary(ctx, state.current)
        state.summary = Summary(white.cost, white.rms, white.fit_percent, white.aic, white.bic, {'pitch': 1.0, 'depth': 1.0},
                                white.residuals, white.alpha)
        return True

    monkeypatch.setattr(diagnosis, '_screen_round', counting_screen)
    monkeypatch.setattr(diagnosis, '_rebase', rebase_once)
    found = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS, candidates=['elevator_bias'])
    assert rebases == ['elevator_bias'] and screens == [1, 2]
    assert found.effect == 'elevator_bias'


class _CostFit(_Fit):
    def __init__(self, cost, **values):
        super().__init__(**values)
        self.cost = cost


def test_a_retried_screen_prefers_a_possible_delay_to_a_cheaper_negative_one():
    def delay_candidate(delay, cost):
        return Candidate('actuator_delay', ('delay',), 0.0, 10.0, 1e-6, cost, 1.0, 1, fit=_CostFit(cost, delay=delay))

    negative, positive = delay_candidate(-0.02, 100.0), delay_candidate(0.08, 120.0)
    assert _better_refit(negative, positive.fit)          # possible, though 20 dearer
    assert not _better_refit(positive, negative.fit)      # impossible, though 20 cheaper
    assert _better_refit(positive, _CostFit(110.0, delay=0.1))   # both possible: the cheaper
    assert not _better_refit(positive, _CostFit(130.0, delay=0.1))


def test_an_effect_the_free_added_mass_absorbs_is_named_with_the_coefficients_it_would_bias():
    record = _truth_log(CLEAN_SEED)
    ten = diagnose(record, initial=dict(SEED_TRUE), estimator_options={'weights': OPTIONS['weights']},
                   candidates=['buoyancy_offset'])
    assert ten.verdict == 'adequate'
    [absorbed] = ten.absorbed
    assert absorbed.effect == 'buoyancy_offset' and set(absorbed.coefficients) & {'Z_wdot', 'M_wdot'}
    assert min(absorbed.shift) > 2.0
    assert 'absorbed effects' in ten.note and 'buoyancy_offset -> ' in ten.note
    # with the added mass held, the trim terms carry it instead, and no held coefficient is named
    six = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS, candidates=['buoyancy_offset'])
    assert six.verdict == 'adequate'
    assert all(not set(a.coefficients) & set(INERTIA_NAMES) for a in six.absorbed)


# ------------------------------------------------------------------ the decision rules themselves
def _summary(p_pitch: float, p_depth: float, alpha: float = 0.05, bic: float = 0.0) -> Summary:
    return Summary(1.0, {}, {}, 0.0, bic, {'pitch': p_pitch, 'depth': p_depth}, {}, alpha)


@pytest.mark.parametrize('alpha', [0.05, 0.01])
def test_whiteness_is_judged_at_alpha_over_two_per_output(alpha):
    # Bonferroni over the two outputs: each passes at alpha / 2, so the pair at alpha
    assert _summary(0.6 * alpha, 0.9, alpha).white
    assert not _summary(0.4 * alpha, 0.9, alpha).white
    assert not _summary(0.9, 0.4 * alpha, alpha).white


def _candidate(name: str, p_value: float, bic: float) -> Candidate:
    return Candidate(name, ('x',), 0.0, 10.0, p_value, 1.0, bic, 1, fit=_Fit(x=0.0))


def test_a_candidate_must_pass_alpha_over_the_number_of_candidates():
    ctx = SimpleNamespace(alpha=0.05, duration=30.0, options={'max_step': 0.05})
    state = SimpleNamespace(summary=_summary(0.0, 0.0, bic=100.0))
    seven = [_candidate(f'e{k}', 0.5, 90.0) for k in range(6)]
    # 0.01 < 0.05 but not < 0.05 / 7: chance among seven tries
    best, significant = _best_significant(ctx, state, seven + [_candidate('lucky', 0.01, 50.0)])
    assert best is None and significant == []
    best, significant = _best_significant(ctx, state, seven + [_candidate('real', 0.005, 50.0)])
    assert best.name == 'real' and [c.name for c in significant] == ['real']


def test_the_likelihood_ratio_test_decides_even_where_bic_would_refuse():
    # BIC's ln N per parameter refused four-parameter effects found at p < 1e-4 in long logs
    ctx = SimpleNamespace(alpha=0.05, duration=30.0, options={'max_step': 0.05})
    state = SimpleNamespace(summary=_summary(0.0, 0.0, bic=100.0))
    best, _ = _best_significant(ctx, state, [_candidate(f'e{k}', 0.5, 90.0) for k in range(6)] + [_candidate('costly', 1e-6, 120.0)])
    assert best is not None and best.name == 'costly'



def _fitted(name: str, p_value: float, bic: float, converged: bool) -> Candidate:
    cand = _candidate(name, p_value, bic)
    cand.fit.converged = converged
    return cand


def test_behind_an_effect_that_left_the_residual_white_only_strong_converged_evidence_is_accepted():
    ctx = SimpleNamespace(alpha=0.05, duration=30.0, options={'max_step': 0.05})
    state = SimpleNamespace(summary=_summary(0.9, 0.9, bic=100.0))
    # all three pass the test at 0.05 / 3; behind a whitening effect BIC must also fall by > 6
    strong, weak, unfinished = _fitted('strong', 1e-5, 92.0, True), _fitted('weak', 1e-9, 95.0, True), _fitted('unfinished', 1e-12, 40.0, False)
    best, significant = _best_significant(ctx, state, [strong, weak, unfinished], strict=True)
    assert best is strong and significant == [strong]
    best, _ = _best_significant(ctx, state, [weak, unfinished], strict=True)
    assert best is None
    # in an ordinary round the smallest p-value wins
    best, _ = _best_significant(ctx, state, [strong, weak, unfinished])
    assert best is unfinished


def test_behind_a_white_residual_a_significant_candidate_short_of_strong_evidence_is_said_in_the_note():
    ctx = SimpleNamespace(alpha=0.05, duration=30.0, options={'max_step': 0.05})
    state = SimpleNamespace(summary=_summary(0.9, 0.9, bic=100.0), chosen=[SimpleNamespace(name='actuator_lag')], notes=[])
    # both pass the test at 0.05 / 3 and miss the bar of 6; the unconverged one is not said
    weak, weaker, unfinished = (_fitted('elevator_bias', 3e-4, 94.0, True), _fitted('pitch_sensor_bias', 1e-3, 97.0, True),
                                _fitted('buoyancy_offset', 1e-6, 99.0, False))
    cleared = _fitted('quadratic_drag', 0.5, 99.5, True)  # fails the test: not said
    _note_short_of_strong(ctx, state, [weak, weaker, unfinished, cleared])
    assert len(state.notes) == 2
    assert state.notes[0].startswith('elevator_bias beside actuator_lag passes the test (LR ')
    assert 'p = 0.0003) but lowers BIC by 6.0, short of the 6 asked for behind a white residual: not named' in state.notes[0]
    assert state.notes[1].startswith('pitch_sensor_bias beside actuator_lag') and 'lowers BIC by 3.0' in state.notes[1]


def test_held_out_14067_names_the_elevator_bias_beside_its_servo_lag_once_its_stuck_screen_is_retried():
    # read in the eighteenth session (twelfth held-out set): 113.5 s, six free, a 0.038-s
    # servo lag and a 0.025-rad elevator bias; the lag whitens the residual; the bias's
    # screen from the lag's fit did not move, the one from the user's start reached p 3e-4
    # with BIC 6 lower, short of the bar (until the twenty-fourth session: not named);
    # retried from its starting points it is strong evidence
    case, d = _diagnosed_case(14067)
    assert [e.name for e in d.effects] == ['actuator_lag', 'elevator_bias'] and d.verdict == 'explained'
    bias = next(c for c in d.candidates if c.round == 2 and c.name == 'elevator_bias')
    assert bias.stuck and bias.retried
    truth = dict(case.scenario.effects)['elevator_bias']['elevator_bias']
    assert d.final.value('elevator_bias') == pytest.approx(truth, rel=0.3)


def test_a_second_effect_hidden_behind_one_that_whitened_the_residual_is_found():
    # held-out 10093 (read in the seventeenth session): 23 s, autopilot only, six free; a
    # quadratic drag whitens the residual and a 0.073-s delay beside it lowers -2 log L by 114
    case, d = _diagnosed_case(10093)
    assert [e.name for e in d.effects] == ['quadratic_drag', 'actuator_delay']
    assert d.verdict == 'explained'
    assert abs(d.final.value('delay') - 0.073) < 0.015
    behind = [c for c in d.candidates if c.round == 2 and c.name == 'actuator_delay']
    assert behind and behind[0].statistic > 50


def _case_12055():
    # held-out 12055 (read in the seventeenth session): 7.2 s, 3-2-1-1, six free, a quadratic
    # drag at LR 73; started at zero drag its screen does not move (LR 0), and a periodic
    # disturbance at LR 27 was named; from a small drag it converges to LR 73 in 70 iterations
    from vehicle_sysid.testing.diagnosis_cases import make_log, random_case

    case = random_case(12055)
    return case, make_log(case.scenario).record


def _named_the_drag_of_12055(d, case):
    assert [e.name for e in d.effects] == ['quadratic_drag'] and d.verdict == 'explained'
    drag = next(c for c in d.candidates if c.round == 1 and c.name == 'quadratic_drag')
    assert drag.statistic > 50 and drag.fit.converged
    assert abs(d.final.value('Z_wabsw') - dict(case.scenario.effects)['quadratic_drag']['Z_wabsw']) < 0.1  # -0.22


def test_a_screen_that_did_not_move_is_finished_from_a_starting_point_still_falling_at_its_cap():
    # the drag's retry from a small drag ends 15 iterations later above the base fit but
    # still falling: unfinished, not failed, so it is finished (nineteenth session)
    case, record = _case_12055()
    d = diagnose(record, PitchPlaneModel(case.scenario.vehicle), dict(case.initial),
                 estimator_options={'free': list(case.free)}, workers=2)
    _named_the_drag_of_12055(d, case)


def test_before_a_wave_is_accepted_a_drag_whose_screen_did_not_move_is_fitted_from_a_small_drag(monkeypatch):
    # without the rule above (and at alpha 0.05, where the wave is significant) it is the
    # finishing of every rival before a wave is accepted that finds the drag
    import vehicle_sysid.core.diagnosis as diagnosis

    monkeypatch.setattr(diagnosis, '_unfinished_instead_of_still', lambda cand, fit: False)
    case, record = _case_12055()
    d = diagnose(record, PitchPlaneModel(case.scenario.vehicle), dict(case.initial),
                 estimator_options={'free': list(case.free)}, workers=2, alpha=0.05)
    _named_the_drag_of_12055(d, case)


@pytest.mark.parametrize('name, converged, costs, finished', [
    ('quadratic_drag', False, [130.0, 120.0, 113.0], True),       # cut off by the cap, still falling by 7
    ('quadratic_drag', False, [130.0, 120.0, 119.5], False),      # nearly flat at the cap: its BIC stands
    ('quadratic_drag', True, [130.0, 120.0, 113.0], False),       # converged: nothing left to finish
    ('periodic_disturbance', False, [130.0, 120.0, 113.0], False),  # a searched frequency's screens always fall
])
def test_a_screen_cut_off_while_still_falling_is_finished_whatever_its_bic(name, converged, costs, finished):
    from vehicle_sysid.core.diagnosis import _still_falling
    from vehicle_sysid.core.step_rules import iteration_limit_message

    fit = _Fit(x=0.0)
    fit.converged, fit.cost_history = converged, costs
    fit.message = 'cost change below 0.01 chi-square units' if converged else iteration_limit_message(5)
    cand = Candidate(name, ('x',), 0.0, 10.0, 0.5, costs[-1], 90.0, 1, fit=fit, effect=EFFECT_LIBRARY[name]())
    assert _still_falling(cand) is finished


def _timing(name: str, value: float) -> Candidate:
    parameter = {'actuator_lag': 'tau_servo', 'actuator_delay': 'delay'}[name]
    return Candidate(name, (parameter,), 0.0, 50.0, 1e-10, 1.0, 0.0, 1, fit=_Fit(**{parameter: value}))


@pytest.mark.parametrize('row_interval, alias', [(0.1, True), (0.02, False)])
def test_a_lag_and_a_delay_shorter_than_the_rows_interval_are_aliases(row_interval, alias):
    from vehicle_sysid.core.diagnosis import _below_resolution

    ctx = SimpleNamespace(records=[SimpleNamespace(time=np.arange(0.0, 10.0, row_interval))])
    lag, delay = _timing('actuator_lag', 0.034), _timing('actuator_delay', 0.036)
    assert _below_resolution(ctx, lag, delay) is alias
    assert _below_resolution(ctx, delay, lag) is alias
    assert not _below_resolution(ctx, lag, _candidate('elevator_bias', 1e-10, 0.0))


def test_an_effect_a_later_one_makes_superfluous_is_dropped_by_backward_elimination():
    from vehicle_sysid.core.diagnosis import _eliminate

    # chosen in this order by a forward selection: the buoyancy offset first, then the bias the truth has
    ctx, state = _two_offsets_chosen()
    fit = state.current
    _eliminate(ctx, state)
    assert [e.name for e in state.chosen] == ['elevator_bias']
    assert [e.name for e in state.model.effects] == ['elevator_bias'] and 'delta_WB' not in state.current.parameter_names
    assert list(state.alternatives) == ['elevator_bias']
    assert state.notes[-1].startswith('buoyancy_offset dropped: not significant once elevator_bias was added (p = ')
    # without the elevator bias the truth's bias-bent coefficients leave the pitch range, from
    # the fit and from the base alike: said, not passed over in silence
    assert state.notes[0].startswith('elevator_bias kept untested: the fit without it failed (the simulation from the '
                                     'initial parameter set diverges (simulation diverged at t = ')
    assert state.current.cost <= fit.cost * 1.01  # nothing lost by dropping it


def _two_offsets_chosen():
    from vehicle_sysid.core.diagnosis import _Context, _estimator_options, _Selection
    from vehicle_sysid.core.effects import make_effect
    from vehicle_sysid.core.estimation import OutputErrorEstimator

    records = split_record(_log_with('elevator_bias'), 5.0)
    options = _estimator_options({**OPTIONS, 'intervals': 'none'}, records)
    model = PitchPlaneModel(effects=[make_effect('buoyancy_offset'), make_effect('elevator_bias')])
    fit = OutputErrorEstimator(model, **{**options, 'free': [*OPTIONS['free'], 'delta_WB', 'elevator_bias']}).fit(
        records, dict(SEED_TRUE))
    ctx = _Context(records, PitchPlaneModel(), options, list(EFFECT_LIBRARY), dict(SEED_TRUE), 0.05, 3, 20, 5, 100, None)
    summary = ctx.summary(fit)
    return ctx, _Selection(fit, summary, fit, model, summary, chosen=list(model.effects),
                           alternatives={'buoyancy_offset': [], 'elevator_bias': []})


def _diverges(*args, **kwargs):
    raise DataError('the simulation from the initial parameter set diverges (theta beyond its range); initial set: Z_w=-0.03')


def test_backward_elimination_refits_from_the_base_fit_where_the_current_one_diverges(monkeypatch):
    import vehicle_sysid.core.diagnosis as diagnosis

    monkeypatch.setattr(diagnosis, '_refit_within', _diverges)
    ctx, state = _two_offsets_chosen()
    diagnosis._eliminate(ctx, state)
    assert [e.name for e in state.chosen] == ['elevator_bias']
    assert state.notes[-1].startswith('buoyancy_offset dropped: not significant once elevator_bias was added')


def test_an_effect_whose_refit_without_it_fails_from_every_start_is_said_to_be_kept_untested(monkeypatch):
    import vehicle_sysid.core.diagnosis as diagnosis

    monkeypatch.setattr(diagnosis, '_refit_within', _diverges)
    monkeypatch.setattr(diagnosis, '_refit_from', _diverges)
    ctx, state = _two_offsets_chosen()
    diagnosis._eliminate(ctx, state)
    assert [e.name for e in state.chosen] == ['buoyancy_offset', 'elevator_bias']
    assert state.notes == [f'{name} kept untested: the fit without it failed (the simulation from the initial parameter set '
                           'diverges (theta beyond its range))' for name in ('buoyancy_offset', 'elevator_bias')]


def test_backward_elimination_tests_against_a_fit_of_the_smaller_model_from_a_round_before(monkeypatch):
    import vehicle_sysid.core.diagnosis as diagnosis
    from vehicle_sysid.core.effects import make_effect
    from vehicle_sysid.core.estimation import OutputErrorEstimator

    ctx, state = _two_offsets_chosen()
    # the first round's elevator-bias candidate: the model without the buoyancy offset, fitted
    alone = PitchPlaneModel(effects=[make_effect('elevator_bias')])
    fit = OutputErrorEstimator(alone, **{**ctx.options, 'free': [*OPTIONS['free'], 'elevator_bias']}).fit(
        ctx.records, dict(SEED_TRUE))
    state.evidence.append(Candidate('elevator_bias', ('elevator_bias',), 0.0, 0.0, 1.0, fit.cost, 0.0, 1, fit))
    monkeypatch.setattr(diagnosis, '_refit_within', _diverges)
    monkeypatch.setattr(diagnosis, '_refit_from', _diverges)
    diagnosis._eliminate(ctx, state)
    assert [e.name for e in state.chosen] == ['elevator_bias'] and state.current is fit
    assert state.notes[0].startswith('elevator_bias kept untested: the fit without it failed')  # no fit of that model known
    assert state.notes[1].startswith('buoyancy_offset dropped: not significant once elevator_bias was added (p = ')


class FinOffsetCopy(ElevatorBias):
    """The library's elevator bias under another name: data cannot tell the two apart."""

    name = 'fin_offset_copy'


def test_effects_the_data_cannot_tell_apart_are_each_others_alternatives():
    record = _log_with('elevator_bias')
    d = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS,
                 candidates=['elevator_bias', FinOffsetCopy(), 'pitch_sensor_bias'])
    assert d.verdict == 'explained' and d.effect in ('elevator_bias', 'fin_offset_copy')
    twin = ({'elevator_bias', 'fin_offset_copy'} - {d.effect}).pop()
    assert d.alternatives[d.effect] == [twin]



def test_an_effect_with_a_chosen_ones_parameter_is_not_a_candidate_again():
    from vehicle_sysid.core.diagnosis import _candidate_effects

    chosen = [ElevatorBias()]
    names = [e.name for e in _candidate_effects(['elevator_bias', FinOffsetCopy(), 'pitch_sensor_bias'], None, chosen)]
    assert names == ['pitch_sensor_bias']
    assert [e.name for e in _candidate_effects([FinOffsetCopy(), 'pitch_sensor_bias'], None, [])] == ['fin_offset_copy',
                                                                                                   'pitch_sensor_bias']


def test_the_refit_without_an_effect_starts_from_the_candidates_coefficients():
    """_rebase's question: would the current model, started where the candidate ended, do as well?"""
    from vehicle_sysid.core.diagnosis import _refit_without
    from vehicle_sysid.core.effects import make_effect
    from vehicle_sysid.core.estimation import OutputErrorEstimator
    from vehicle_sysid.core.record import split_record

    records = split_record(_truth_log(CLEAN_SEED), 5.0)
    base_model = PitchPlaneModel()
    options = {'weights': OPTIONS['weights'], 'free': OPTIONS['free'], 'intervals': 'none', 'segments': None}
    current = OutputErrorEstimator(base_model, **options).fit(records, dict(SEED_TRUE))
    with_bias = PitchPlaneModel(effects=[make_effect('elevator_bias')])
    fit = OutputErrorEstimator(with_bias, **{**options, 'free': [*OPTIONS['free'], 'elevator_bias']}).fit(records, dict(SEED_TRUE))
    candidate = Candidate('elevator_bias', ('elevator_bias',), 0.0, 1.0, 0.5, fit.cost, 0.0, 1, fit=fit, effect=with_bias.effects[0])
    refit = _refit_without(candidate, current, base_model, records, options, 5, 100)
    assert refit is not None and refit.parameter_names == base_model.parameter_names
    # clean data: without the (useless) bias the base model gets back to its own minimum
    assert refit.cost == pytest.approx(current.cost, rel=0.01)


def test_one_worker_runs_in_this_process_and_two_start_a_pool(monkeypatch, table1_exact):
    import vehicle_sysid.core.diagnosis as diagnosis_module

    started = []

    class Refused:
        def __init__(self, workers, **kwargs):
            started.append(workers)
            raise RuntimeError('a pool was started')

    monkeypatch.setattr(diagnosis_module, 'ProcessPoolExecutor', Refused)
    with pytest.raises(SimulationDiverged):  # (a divergent start: the quickest full path through diagnose)
        diagnose(table1_exact, initial={**SEED_TRUE, 'M_w': 0.2}, estimator_options={'weights': (25.0, 1.0)}, workers=1)
    assert started == []
    with pytest.raises(RuntimeError, match='a pool was started'):
        diagnose(table1_exact, initial={**SEED_TRUE, 'M_w': 0.2}, estimator_options={'weights': (25.0, 1.0)}, workers=2)
    assert started == [2]


def test_segments_across_a_gap_hold_each_row_once_and_skip_the_empty_spans():
    t = np.concatenate([np.arange(0, 10, 0.05), 1e4 + np.arange(0, 10, 0.05)])  # 10 s, a gap of ~3 h, 10 s
    from vehicle_sysid.core.record import Record

    record = Record(t, np.zeros(t.size), np.zeros(t.size), np.zeros(t.size))
    parts = split_record(record, 5.0)
    np.testing.assert_array_equal(np.concatenate([p.time for p in parts]), t)  # every row once, in order
    assert all(len(p) >= 2 for p in parts) and len(parts) <= 6  # no segment per empty 5 s of the gap
    assert not any(p.time[0] < 10 < 1e4 <= p.time[-1] for p in parts)  # none straddles the gap


def test_on_a_coarsely_sampled_log_an_estimated_weight_is_raised_to_the_base_residual_precision():
    # 5-Hz rows of a 3-2-1-1 manoeuvre: the pitch trajectory's curvature inflates its third
    # differences several-fold, which left nested fits' likelihood-ratio statistics far
    # from chi-square (tuning case 186: LR > 10.8 on 10 % of noise draws, not 0.1 %)
    scenario = Scenario(duration=30.0, sample_period=0.2, excitation='3-2-1-1', amplitude=0.08, unit=0.6,
                        depth_change_at=8.0, pitch_noise=3e-4, depth_noise=1e-2, seed=5)
    record = make_log(scenario).record
    from vehicle_sysid.core.noise import noise_weights

    third_differences = noise_weights(split_record(record, 5.0))
    d = diagnose(record, initial=dict(SEED_TRUE), estimator_options={'free': OPTIONS['free']}, max_effects=1)
    true_weights = (1 / scenario.pitch_noise ** 2, 1 / scenario.depth_noise ** 2)
    assert third_differences[0] < 0.5 * true_weights[0]  # the curvature's share
    for used, true in zip(d.weights, true_weights):
        assert 0.8 < used / true < 1.25  # the base residual's precision (150 rows an output, 6 + 24 free)
    assert d.verdict == 'adequate', d.note


def test_given_weights_are_never_changed():
    record = _truth_log(CLEAN_SEED)
    d = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS, max_effects=1)
    assert d.weights == OPTIONS['weights']


def test_the_chosen_effects_fit_stopped_by_its_iteration_cap_is_finished_before_the_verdict():
    # a 5-iteration cap on the contenders' refits stops the bias's fit short (measured:
    # "maximum of 5 iterations reached", verdict unexplained); continued, it converges
    d = diagnose(_log_with('pitch_sensor_bias'), initial=dict(SEED_TRUE), estimator_options=OPTIONS, screen_iterations=1,
                 candidate_iterations=5)
    assert d.effect == 'pitch_sensor_bias'
    assert d.final.converged, d.final.message
    assert d.verdict == 'explained', d.note


def test_a_servo_lag_whose_own_screen_ends_in_the_delays_valley_is_refitted_from_the_delays_fit():
    # held-out case 7056 (read after it was run): a 0.074-s servo lag on 10-Hz rows, 14 s of
    # steps; the lag's screens ended at tau 0.018 s and the delay (0.064 s) was named alone
    case, d = _diagnosed_case(7056, workers=1)
    assert case.effect_names == ('actuator_lag',)
    assert d.effect == 'actuator_lag', [(c.name, c.statistic) for c in d.candidates]
    k = d.final.parameter_names.index('tau_servo')
    true_tau = dict(case.scenario.effects)['actuator_lag']['tau_servo']
    assert abs(d.final.values[k] - true_tau) <= 3 * d.final.std[k], (d.final.values[k], d.final.std[k], true_tau)


@pytest.mark.parametrize('seed', [20033])
def test_a_wave_fitted_to_clean_noise_is_judged_by_the_tries_its_search_is_worth(seed):
    # a clean log of the randomised benchmark (32.8 s, six free) on which the periodic
    # disturbance's best fit would pass the library's alpha / 7 had its frequency search
    # counted T / (2 dt) tries (benchmarks/bench_wave_null.py): measured by the scan's
    # white-noise draws, it does not.  (20037, 11.3 s, ten free, was the second such log
    # until its base fit could slide along the physical set's edge: its wave fell to LR
    # 8.6, which no count of tries lets pass.)
    from vehicle_sysid.core.evidence import frequency_trials, scanned_p_value
    from vehicle_sysid.testing.diagnosis_cases import random_case

    case = random_case(seed, clean_probability=1.0)
    d = diagnose(make_log(case.scenario).record, PitchPlaneModel(case.scenario.vehicle), dict(case.initial),
                 candidates=['periodic_disturbance'], estimator_options={'free': list(case.free)}, max_effects=1)
    wave = min((c for c in d.candidates if c.round == 1 and c.fit is not None), key=lambda c: c.p_value)
    level = 0.05 / len(EFFECT_LIBRARY)
    assert scanned_p_value(wave.statistic, 4, frequency_trials(d.records)) < level < wave.p_value
    assert d.frequency_trials > 2 * frequency_trials(d.records)
