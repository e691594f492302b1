"""Randomised logs for judging :func:`~vehicle_sysid.core.diagnosis.diagnose`.

A :class:`DiagnosisCase` is drawn from one integer seed (:func:`random_case`), so a
failure can be replayed with the seed alone: a vehicle (the seed torpedo or the NPS
AUV II), a scenario of :func:`~vehicle_sysid.testing.logs.random_scenario` (length
6-120 s, five excitation kinds, 5-50 Hz, noise and truth step varied), none, one or
two undeclared effects sized from barely visible to large, and the coefficients the
user frees (all ten, or the added-mass group given at its true value), started up to
+-20 % from the truth.

:func:`judge_case` runs the diagnosis as ``vehicle-sysid diagnose`` does and scores it:

* an effect is *visible* when refitting the base model with the truth's effect added
  (started at the truth, and at the base fit's coefficients; the best of these and of
  the diagnosis's own fits of that model counts) lowers -2 log L significantly: p <
  alpha / (library size), the same Bonferroni level the diagnosis uses;
* ``correct``: every visible truth effect is named, or listed as an alternative the
  data cannot tell from a named one, and every named effect is a truth effect or has
  one among its alternatives; ``wrong``: a named effect with no truth effect in it or
  its alternatives; ``missed``: a visible effect not named (nothing wrong named);
  on clean logs ``clean`` or ``false_alarm`` (any effect named, or any verdict but
  ``adequate``: counted apart as ``unexplained_clean``);
  invisible effects are ``invisible`` whatever was said, unless something wrong
  was named; a servo lag faster than :data:`LAG_AS_DELAY` named as a delay, and a
  periodic disturbance slower than one period over the log named as a constant force
  (:data:`WAVE_AS_OFFSET`), are right; ``error``: the diagnosis raised (its message
  kept); ``unflyable``: the truth's own closed loop diverged (no log; left out of the
  rates).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from scipy.special import chdtri  # inverse chi-square survival function

from ..core.coefficients import COEFFICIENT_NAMES, INERTIA_NAMES, SEED_TRUE
from ..core.diagnosis import DEFAULT_ALPHA, Diagnosis, diagnose
from ..core.effects import EFFECT_LIBRARY, make_effect
from ..core.errors import SysidError
from ..core.estimation import OutputErrorEstimator
from ..core.evidence import minus_two_log_likelihood
from ..core.model import PitchPlaneModel
from ..core.vehicle import SEED_TORPEDO
from .logs import GeneratedLog, Scenario, make_log, random_effect, random_scenario
from .vehicles import NPS_AUV_II, NPS_AUV_II_COEFFICIENTS

__all__ = ['DiagnosisCase', 'CaseOutcome', 'random_case', 'judge_case', 'OUTCOMES']

OUTCOMES = ('correct', 'wrong', 'missed', 'invisible', 'clean', 'false_alarm', 'unexplained_clean', 'error', 'unflyable')
SIX_FREE = tuple(n for n in COEFFICIENT_NAMES if n not in INERTIA_NAMES)


@dataclass(frozen=True)
class DiagnosisCase:
    """One randomised diagnosis problem (replay: ``random_case(seed)``)."""

    seed: int
    vehicle_name: str
    scenario: Scenario
    free: tuple[str, ...]
    initial: Mapping[str, float]

    @property
    def effect_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.scenario.effects)

    def describe(self) -> str:
        s = self.scenario
        effects = ', '.join(f'{n}({", ".join(f"{k}={v:.3g}" for k, v in p.items())})' for n, p in s.effects) or 'clean'
        return (f'seed {self.seed}: {self.vehicle_name}, {s.duration:.1f} s, {s.excitation}, {1 / s.sample_period:.3g} Hz, '
                f'noise {s.pitch_noise:.2g} rad / {s.depth_noise:.2g} m, {len(self.free)} free; {effects}')


@dataclass
class CaseOutcome:
    """The diagnosis of one case and how it was judged."""

    seed: int
    outcome: str
    truth: tuple[str, ...]
    visible: dict[str, bool]
    verdict: str
    named: tuple[str, ...]
    alternatives: dict[str, list[str]]
    elapsed_s: float
    duration_s: float
    message: str = ''
    statistic: dict[str, float] = field(default_factory=dict)
    #: On two-effect logs: each effect's statistic given the other (the truth's model with
    #: both against the truth's model with the other alone), and the outcome judged with
    #: visibility by it (:func:`judge_case`); elsewhere the same as ``statistic``, ``outcome``.
    statistic_given: dict[str, float] = field(default_factory=dict)
    outcome_given: str = ''


def random_case(seed: int, *, clean_probability: float = 0.25, two_probability: float = 0.15) -> DiagnosisCase:
    """Draw the case of ``seed``: clean with ``clean_probability``, two effects with
    ``two_probability``, otherwise one."""
    rng = np.random.default_rng([seed, 7])
    nps = rng.uniform() < 0.25
    vehicle, truth = (NPS_AUV_II, dict(NPS_AUV_II_COEFFICIENTS)) if nps else (SEED_TORPEDO, dict(SEED_TRUE))
    scenario = random_scenario(rng, vehicle, truth, effect_probability=0.0, name=f'case-{seed}')
    draw = rng.uniform()
    count = 0 if draw < clean_probability else 2 if draw < clean_probability + two_probability else 1
    names = [str(n) for n in rng.choice(sorted(EFFECT_LIBRARY), size=count, replace=False)]
    effects = tuple(random_effect(rng, n, vehicle) for n in names)
    # the truth's integrator step: 2 to 20 times finer than the log's rows
    step = scenario.control_period / int(rng.integers(2, 21))
    scenario = Scenario(**{**scenario.__dict__, 'effects': effects, 'truth_step': step})
    free = tuple(COEFFICIENT_NAMES) if rng.uniform() < 0.5 else SIX_FREE
    initial = {n: v * (1 + 0.2 * rng.uniform(-1, 1)) if n in free else v for n, v in truth.items()}
    return DiagnosisCase(seed, 'NPS AUV II' if nps else 'seed torpedo', scenario, free, initial)


def judge_case(case: DiagnosisCase, alpha: float = DEFAULT_ALPHA, workers: int = 1, log: GeneratedLog | None = None) -> CaseOutcome:
    """Diagnose the case's log with the command line's defaults and score the answer
    (``unflyable``: the truth itself left its range, so there is no log to judge)."""
    if log is None:
        try:
            log = make_log(case.scenario)
        except SysidError as err:
            return CaseOutcome(case.seed, 'unflyable', case.effect_names, {}, 'none', (), {}, 0.0, case.scenario.duration, str(err))
    model = PitchPlaneModel(case.scenario.vehicle)
    t0 = time.perf_counter()
    try:
        d = diagnose(log.record, model, dict(case.initial), alpha=alpha, estimator_options={'free': list(case.free)},
                     workers=workers)
    except SysidError as err:
        return CaseOutcome(case.seed, 'error', case.effect_names, {}, 'error', (), {}, time.perf_counter() - t0,
                           case.scenario.duration, str(err))
    elapsed = time.perf_counter() - t0
    fits: dict[tuple[str, ...], float] = {}  # -2 log L of each set of truth effects, fitted once
    own = _diagnosis_fits(d)
    statistic = {name: _truth_statistic(case, d, name, fits=fits, own=own) for name in case.effect_names}
    # with two effects, each also given the other: what the diagnosis's second round can
    # see once the first is named (an effect the other one explains away is not there to find)
    given = {name: _truth_statistic(case, d, name, tuple(n for n in case.effect_names if n != name), fits, own)
             for name in case.effect_names} if len(case.effect_names) > 1 else statistic
    level = alpha / len(EFFECT_LIBRARY)  # the diagnosis's own Bonferroni level

    def visible_by(stat: Mapping[str, float]) -> dict[str, bool]:
        return {name: stat[name] > chdtri(len(EFFECT_LIBRARY[name].parameter_names), level) for name in case.effect_names}

    visible = visible_by(statistic)
    named = tuple(e.name for e in d.effects)
    lag = dict(case.scenario.effects).get('actuator_lag', {}).get('tau_servo')
    long_wave = _wave_longer_than_record(case)
    outcome = _score(case.effect_names, visible, d, lag, long_wave)
    outcome_given = (_score(case.effect_names, visible_by(given), d, lag, long_wave) if len(case.effect_names) > 1
                     else outcome)
    return CaseOutcome(case.seed, outcome, case.effect_names, visible, d.verdict, named,
                       {k: list(v) for k, v in d.alternatives.items()}, elapsed, case.scenario.duration, d.note, statistic,
                       dict(given), outcome_given)


#: A servo faster than half the product's 0.05-s RK4 step is a delay to the product (see
#: ActuatorLag): naming it ``actuator_delay`` is right.
LAG_AS_DELAY = 0.025


#: The library's constant forces: over a log shorter than its period, a periodic
#: disturbance is one of these to the product, which refuses a "wave" longer than the
#: record as a bias (issue #11: "a periodic disturbance whose period exceeds the record is
#: a bias/trend and is reported as such"); naming one of them for it is right.
WAVE_AS_OFFSET = ('elevator_bias', 'buoyancy_offset')


def _wave_longer_than_record(case: DiagnosisCase) -> bool:
    """Is the truth's periodic disturbance (if any) slower than one period over the log?"""
    wave = dict(case.scenario.effects).get('periodic_disturbance')
    return wave is not None and 2 * math.pi / abs(wave['omega_wave']) > case.scenario.duration


def _score(truth: tuple[str, ...], visible: Mapping[str, bool], d: Diagnosis, lag: float | None = None,
           long_wave: bool = False) -> str:
    named = [e.name for e in d.effects]
    said = {n: {n, *d.alternatives.get(n, [])} for n in named}
    for names in said.values():
        if lag is not None and lag < LAG_AS_DELAY and 'actuator_delay' in names:
            names.add('actuator_lag')
        if long_wave and names & set(WAVE_AS_OFFSET):
            names.add('periodic_disturbance')
    wrong = [n for n in named if not said[n] & set(truth)]
    if not truth:
        if named:
            return 'false_alarm'
        return 'clean' if d.verdict == 'adequate' else 'unexplained_clean'
    if wrong:
        return 'wrong'
    shown = [t for t in truth if visible[t]]
    if not shown:
        return 'invisible'
    covered = set().union(*said.values()) if said else set()
    return 'correct' if all(t in covered for t in shown) else 'missed'


def _truth_statistic(case: DiagnosisCase, d: Diagnosis, name: str, given: tuple[str, ...] = (),
                     fits: dict[tuple[str, ...], float] | None = None,
                     own: Mapping[tuple[str, ...], float] | None = None) -> float:
    """-2 log L of the base fit minus that of the base model with the truth's effect ``name``
    added, fitted from the truth's effect with the truth's coefficients and with the base fit's
    (the better of the two, or the diagnosis's own best fit of that model where lower:
    ``own``, from :func:`_diagnosis_fits`), on the diagnosis's segments.  With ``given``
    (the truth's other effects), both models carry those too, fitted the same way.  ``fits``
    keeps each set's -2 log L for the next call."""
    fits = {} if fits is None else fits
    own = {} if own is None else own

    def fitted(names: tuple[str, ...]) -> float:
        key = tuple(sorted(names))
        if key not in fits:
            # a fit from the truth's start can end in a worse valley than the diagnosis's
            # (held-out 11030: a delay alone, -2 log L 2058 above the diagnosis's delay
            # fit), which made the other effect look 300 times as visible given it
            fits[key] = min(_truth_minus_two_log_likelihood(case, d, names), own.get(key, math.inf))
        return fits[key]

    with_name = fitted((*given, name))
    if not given:
        return max(minus_two_log_likelihood(d.base, d.records) - with_name, 0.0) if math.isfinite(with_name) else float('nan')
    without = fitted(given)
    if not (math.isfinite(with_name) and math.isfinite(without)):
        return float('nan')
    return max(without - with_name, 0.0)


def _diagnosis_fits(d: Diagnosis) -> dict[tuple[str, ...], float]:
    """The lowest -2 log L of the diagnosis's fits (base, final, every candidate's) on its
    segments, by the sorted names of the library effects each fit's model carries."""
    best: dict[tuple[str, ...], float] = {}
    for fit in [d.base, d.final, *(c.fit for c in d.candidates if c.fit is not None)]:
        names = set(fit.parameter_names)
        key = tuple(sorted(n for n, effect in EFFECT_LIBRARY.items() if set(effect.parameter_names) <= names))
        value = minus_two_log_likelihood(fit, d.records)
        if math.isfinite(value) and value < best.get(key, math.inf):
            best[key] = value
    return best


def _truth_minus_two_log_likelihood(case: DiagnosisCase, d: Diagnosis, names: tuple[str, ...]) -> float:
    """The lowest -2 log L of the base model with the truth's effects ``names``, fitted from
    the truth's values of them with the truth's coefficients and with the base fit's."""
    truth = dict(case.scenario.effects)
    effects = [make_effect(n, **({'omega': truth[n]['omega_wave']} if n == 'periodic_disturbance' else {})) for n in names]
    params = {k: v for n in names for k, v in truth[n].items()}
    model = PitchPlaneModel(case.scenario.vehicle, effects=effects)
    fitted = dict(zip(d.base.parameter_names, d.base.values))
    options = {'free': [*case.free, *(p for e in effects for p in e.parameter_names)], 'weights': d.weights,
               'segments': None, 'intervals': 'none', 'input_check': False, 'horizons': None,
               'estimate_initial_state': ('chi0', 'theta0', 'q0', 'xi0')}
    # from the base fit's starting states of the segments (the truth's are not the segments'),
    # with the truth's coefficients, and (where that diverges: the truth's other effect is
    # missing) with the base fit's; the better fit counts
    records = [r.with_initial_state(x0) for r, x0 in zip(d.records, d.base.initial_states)]
    best = math.inf
    for coefficients in (case.scenario.coefficients, fitted):
        try:
            fit = OutputErrorEstimator(model, **options).fit(records, model.parameter_vector({**coefficients, **params}))
        except SysidError:
            continue
        best = min(best, minus_two_log_likelihood(fit, d.records))
    return best


def tally(outcomes: list[CaseOutcome], given: bool = False) -> dict[str, int]:
    """Count of each outcome (``given``: of each ``outcome_given``)."""
    return {o: sum(((c.outcome_given or c.outcome) if given else c.outcome) == o for c in outcomes) for o in OUTCOMES}


def rates(outcomes: list[CaseOutcome], given: bool = False) -> dict[str, float]:
    """The issue's figures: correct (or honest alias) among visible-effect logs, wrong
    among them, false alarms among clean logs.  A diagnosis that raised counts against
    the visible-effect logs (as neither correct nor wrong).  ``given``: with each effect
    of a two-effect log judged visible by its statistic given the other (``outcome_given``)."""
    counts = tally(outcomes, given)
    visible = counts['correct'] + counts['wrong'] + counts['missed'] + counts['error']
    clean = counts['clean'] + counts['false_alarm'] + counts['unexplained_clean']
    return {
        'correct_of_visible': counts['correct'] / visible if visible else math.nan,
        'wrong_of_visible': counts['wrong'] / visible if visible else math.nan,
        'false_alarm_of_clean': counts['false_alarm'] / clean if clean else math.nan,
        'not_adequate_of_clean': (counts['false_alarm'] + counts['unexplained_clean']) / clean if clean else math.nan,
    }
