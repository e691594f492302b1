"""The judge of the diagnosis benchmark (vehicle_sysid/testing/diagnosis_cases.py)."""

from scipy.special import chdtri

from vehicle_sysid.core.diagnosis import diagnose
from vehicle_sysid.core.effects import EFFECT_LIBRARY
from vehicle_sysid.core.evidence import minus_two_log_likelihood
from vehicle_sysid.testing import diagnosis_cases
from vehicle_sysid.testing.diagnosis_cases import (
    _diagnosis_fits,
    _truth_minus_two_log_likelihood,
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
