"""The judge of the diagnosis benchmark (vehicle_sysid/testing/diagnosis_cases.py)."""

import math
from types import SimpleNamespace

import pytest
from scipy.special import chdtri

from vehicle_sysid.core.diagnosis import diagnose
from vehicle_sysid.core.effects import EFFECT_LIBRARY
from vehicle_sysid.core.evidence import minus_two_log_likelihood
from vehicle_sysid.testing import diagnosis_cases
from vehicle_sysid.testing.diagnosis_cases import (
    _diagnosis_fits,
    _score,
    _truth_minus_two_log_likelihood,
    _wave_longer_than_record,
    judge_case,
    random_case,
    rates,
    tally,
)

#: The diagnosis's Bonferroni point for a one-parameter effect at alpha 0.05.
ONE_PARAMETER_POINT = chdtri(1, 0.05 / len(EFFECT_LIBRARY))


def test_an_effect_the_other_truth_effect_explains_away_is_visible_alone_but_not_given_it():
    # case 7054 (a held-out log read in the twelfth session): 6.1 s, a 0.2-s delay and a
    # quadratic drag; the drag alone lowers -2 log L by 36, beside the delay by 4.6
    c = judge_case(random_case(7054))
    assert c.truth == ('actuator_delay', 'quadratic_drag')
    assert c.named == ('actuator_delay',)
    assert c.statistic['quadratic_drag'] > 2 * ONE_PARAMETER_POINT
    assert c.statistic_given['quadratic_drag'] < ONE_PARAMETER_POINT
    assert c.statistic_given['actuator_delay'] > 10 * ONE_PARAMETER_POINT
    assert (c.outcome, c.outcome_given) == ('missed', 'correct')
    assert tally([c])['missed'] == 1 and tally([c], given=True)['correct'] == 1
    assert rates([c], given=True)['correct_of_visible'] == 1.0


def test_on_a_one_effect_log_the_statistic_given_the_others_is_the_statistic_itself():
    c = judge_case(random_case(7019))
    assert c.truth == ('actuator_delay',)
    assert c.statistic_given == c.statistic
    assert c.outcome_given == c.outcome == 'correct'


def test_an_effect_the_truth_started_refits_miss_is_judged_by_the_diagnosis_own_fit_of_its_model(monkeypatch):
    # tuning case 95: 15 s, a pitch-sensor bias; the refits from the truth's start and from
    # the base fit's ended no better than the base fit (LR 0: "invisible"), while the
    # diagnosis's own fit of the base model with the bias lowers -2 log L by about 350
    diagnoses = []

    def kept(*args, **kwargs):
        diagnoses.append(diagnose(*args, **kwargs))
        return diagnoses[-1]

    monkeypatch.setattr(diagnosis_cases, 'diagnose', kept)
    case = random_case(95)
    c = judge_case(case)
    d = diagnoses[0]
    base = minus_two_log_likelihood(d.base, d.records)
    assert base - _truth_minus_two_log_likelihood(case, d, ('pitch_sensor_bias',)) < ONE_PARAMETER_POINT
    own = _diagnosis_fits(d)
    assert own[()] == base and base - own[('pitch_sensor_bias',)] > 10 * ONE_PARAMETER_POINT
    assert c.statistic['pitch_sensor_bias'] > 10 * ONE_PARAMETER_POINT
    assert (c.named, c.outcome) == (('pitch_sensor_bias',), 'correct')


def _said(*named: str, alternatives: dict | None = None) -> SimpleNamespace:
    return SimpleNamespace(effects=[SimpleNamespace(name=n) for n in named], alternatives=alternatives or {},
                           verdict='explained')


def test_a_wave_slower_than_the_log_named_as_a_constant_force_is_right_and_a_faster_one_is_not():
    visible = {'periodic_disturbance': True}
    assert _score(('periodic_disturbance',), visible, _said('elevator_bias'), long_wave=True) == 'correct'
    assert _score(('periodic_disturbance',), visible, _said('buoyancy_offset'), long_wave=True) == 'correct'
    assert _score(('periodic_disturbance',), visible, _said('pitch_sensor_bias'), long_wave=True) == 'wrong'
    assert _score(('periodic_disturbance',), visible, _said('elevator_bias'), long_wave=False) == 'wrong'


def test_held_out_13025_a_wave_of_period_7_s_in_a_6_5_s_log_named_an_elevator_bias_is_right():
    # read in the eighteenth session (eleventh held-out set): omega 0.896 rad/s, 6.475 s;
    # scored "wrong" before the judge knew the product's rule for waves longer than the record
    case = random_case(13025)
    assert _wave_longer_than_record(case)
    assert 2 * math.pi / dict(case.scenario.effects)['periodic_disturbance']['omega_wave'] == pytest.approx(7.01, abs=0.01)
    c = judge_case(case, workers=2)
    assert c.named == ('elevator_bias',) and c.outcome == 'correct'
    assert not _wave_longer_than_record(random_case(7019))  # a delay, no wave
