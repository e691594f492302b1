"""Monte Carlo of the estimator's intervals on logs from the independent truth.

Each :class:`CoverageCase` is a kind of log (vehicle, length, sampling, excitation,
noise, which coefficients are free); :func:`run_fit` flies one seeded log of it on the
truth (:mod:`.logs`, RK4 at 0.005 s), fits it with the product's defaults (those of
``vehicle-sysid fit``) from a start perturbed by up to +-20 %, and reports per
coefficient whether the interval holds the truth, its width against the Cramer-Rao
bound and the standardised error.  ``benchmarks/bench_coverage.py`` runs hundreds per
case; ``tests/testing/test_coverage.py`` a seeded slice.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from ..core.coefficients import COEFFICIENT_NAMES
from ..core.errors import SysidError
from ..core.estimation import OutputErrorEstimator
from ..core.model import PitchPlaneModel
from ..core.record import split_record
from .logs import Scenario, make_log
from .vehicles import NPS_AUV_II, NPS_AUV_II_COEFFICIENTS

__all__ = ['CoverageCase', 'FitOutcome', 'CASES', 'run_fit', 'fit_options', 'SIX_FREE']

SIX_FREE = ('Z_w', 'Z_q', 'M_w', 'M_q', 'Z_de', 'M_de')


@dataclass(frozen=True)
class CoverageCase:
    """A kind of log and what is estimated from it."""

    name: str
    scenario: Scenario
    free: tuple[str, ...] = SIX_FREE
    perturbation: float = 0.2
    hold: str = 'zoh'
    #: the logger keeps every n-th row only (the elevator too: undersampled input)
    log_every: int = 1


@dataclass
class FitOutcome:
    """One seeded fit of a case: per free coefficient, truth covered, width / CRB, standardised error."""

    case: str
    seed: int
    converged: bool
    message: str
    elapsed_s: float
    iterations: int
    covered: dict[str, bool] = field(default_factory=dict)
    width_over_crb: dict[str, float] = field(default_factory=dict)
    z: dict[str, float] = field(default_factory=dict)
    methods: dict[str, str] = field(default_factory=dict)
    error: str = ''


def _seed_case(name: str, free: Sequence[str], **scenario: object) -> CoverageCase:
    base = dict(duration=20.0, control_period=0.05, sample_period=0.05, excitation='doublet', amplitude=0.05, unit=1.0,
                excitation_start=2.0, excitation_repeat=8.0, depth_change=2.0, depth_change_at=1.0,
                pitch_noise=math.radians(0.05), depth_noise=0.02)
    base.update(scenario)
    return CoverageCase(name, Scenario(**base), tuple(free))


CASES: dict[str, CoverageCase] = {c.name: c for c in (
    # the case: seed torpedo, closed loop, doublets, 0.05 deg / 2 cm, 20 s at 20 Hz
    _seed_case('seed-6free-20Hz', SIX_FREE),
    _seed_case('seed-10free-30s-prbs', COEFFICIENT_NAMES, duration=30.0, excitation='prbs', amplitude=0.03, unit=0.5,
               excitation_start=1.0, excitation_repeat=None, pitch_noise=5e-4, depth_noise=5e-3),
    # measurements every 0.2 s, elevator at 20 Hz
    _seed_case('seed-6free-sparse-5Hz', SIX_FREE, duration=30.0, sample_period=0.2),
    # a second vehicle, ten times slower and open-loop stable: 40 s at 10 Hz, 2 cm depth noise
    CoverageCase('nps-auv-ii-6free-10Hz', Scenario(
        vehicle=NPS_AUV_II, coefficients=dict(NPS_AUV_II_COEFFICIENTS), duration=40.0, control_period=0.1,
        sample_period=0.1, excitation='3-2-1-1', amplitude=math.radians(5.0), unit=2.0, excitation_start=2.0,
        excitation_repeat=20.0, depth_change=2.0, depth_change_at=1.0, pitch_noise=math.radians(0.1), depth_noise=0.02)),
)}
# the elevator commanded at 20 Hz but logged, with pitch and depth, at 5 Hz (kept out of
# CASES' first four: added after their first benchmark run)
CASES['seed-6free-logged-5Hz'] = replace(_seed_case('seed-6free-logged-5Hz', SIX_FREE, duration=30.0), log_every=4)


def fit_options(case: CoverageCase) -> dict:
    """The estimator options ``vehicle-sysid fit`` uses by default, with this case's free set."""
    return dict(free=list(case.free), weights='noise', estimate_initial_state='auto', segments='auto', intervals='auto',
                hold=case.hold)


def run_fit(case: CoverageCase, seed: int) -> FitOutcome:
    """Fly seed ``seed`` of ``case`` on the truth, fit it, and judge the intervals against the truth."""
    scenario = replace(case.scenario, seed=seed, name=f'{case.name} seed {seed}')
    log = make_log(scenario)
    if case.log_every > 1:
        log = _decimated(log, case.log_every)
    model = PitchPlaneModel(scenario.vehicle)
    truth = dict(log.coefficients)
    rng = np.random.default_rng([seed, 2])
    start = {n: v * (1 + case.perturbation * rng.uniform(-1, 1)) if n in case.free else v for n, v in truth.items()}
    estimator = OutputErrorEstimator(model, **fit_options(case))
    t0 = time.perf_counter()
    try:
        result = estimator.fit(log.record, start)
    except SysidError as err:
        return FitOutcome(case.name, seed, False, '', time.perf_counter() - t0, 0, error=str(err))
    elapsed = time.perf_counter() - t0
    crb = _cramer_rao(estimator, result, log, scenario)
    outcome = FitOutcome(case.name, seed, result.converged, result.message, elapsed, result.iterations)
    for name in case.free:
        iv, k = result.interval(name), model.index(name)
        outcome.covered[name] = bool(iv.contains(truth[name]))
        outcome.methods[name] = iv.method
        outcome.z[name] = float((result.values[k] - truth[name]) / result.std[k]) if result.std[k] > 0 else math.inf
        width = iv.high - iv.low
        outcome.width_over_crb[name] = float(width / (2 * 1.959964 * crb[name])) if crb.get(name, 0) > 0 else math.nan
    return outcome


def _decimated(log, every: int):
    """The log as a logger keeping every n-th row would have written it (the truth behind kept whole)."""
    r = log.record
    keep = slice(None, None, every)
    record = replace(r, time=r.time[keep], elevator=r.elevator[keep], pitch=r.pitch[keep], depth=r.depth[keep])
    return replace(log, record=record, states=log.states[keep], true_outputs=log.true_outputs[keep], fin=log.fin[keep])


def _cramer_rao(estimator: OutputErrorEstimator, result, log, scenario: Scenario) -> dict[str, float]:
    """Standard deviations the Cramer-Rao bound gives at the truth, for the fit's own parametrisation.

    The Fisher information of the same problem (the same segments, the same estimated
    initial states) at the true coefficients and true starting states, with the true
    noise variances as weights.
    """
    model = estimator.model
    parts = [log.record] if result.segment_span is None else split_record(log.record, result.segment_span)
    rows = [int(np.searchsorted(log.record.time, part.time[0] - 1e-9)) for part in parts]
    true_states = [log.states[i].copy() for i in rows]
    weights = (1 / scenario.pitch_noise**2, 1 / scenario.depth_noise**2)
    problem = estimator._problem(parts, model.parameter_vector(log.coefficients), true_states, weights)
    try:
        jac = problem.evaluate(problem.layout.pack(), True).jacobian
    except SysidError:
        return {}
    cov = np.linalg.pinv(jac.T @ jac)
    return {n: float(math.sqrt(max(cov[j, j], 0.0))) for j, n in enumerate(problem.layout.names[: problem.layout.n_model])}

