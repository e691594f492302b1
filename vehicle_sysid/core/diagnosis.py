"""Close the loop on measured data: residual -> missing effect -> refit -> before and after.

1. Fit the base model and analyse each output's residual (whiteness, input
   cross-correlation, spectrum; :mod:`vehicle_sysid.core.residuals`).  Without given
   weights each output is weighted by 1 / its noise variance, estimated from the third
   differences of its measurements.
2. If both residuals are white (Ljung-Box p >= alpha/2 each), the verdict is
   ``adequate``: nothing is added.
3. Otherwise every candidate effect is scored by the correlation of the residual with
   its sensitivity directions at the current fit (projected off the base parameters'),
   then refitted with the effect added twice: warm-started at the current fit, and from
   the user's initial coefficients (the current fit has often bent its coefficients to
   mimic the effect, and there the effect's direction is flat).  These screening refits
   are short (``screen_iterations``); the contenders -- candidates whose screened BIC is
   within a margin of the best one's -- are then refitted to convergence from where
   they stopped, so that the effect chosen and its alternatives are judged converged
   while a wrong effect is not followed along its valley.  The better refit is judged
   by the likelihood-ratio statistic for Gaussian errors with an unknown variance per
   output,

       LR = sum_o N_o ln(SS_o(base) / SS_o(with effect))  ~  chi^2(k),

   k being the effect's parameter count, and by BIC.  The best candidate is accepted
   when its p-value is below alpha / (number of candidates) (Bonferroni) and BIC drops;
   a refit of the current model from the candidate's values guards against crediting
   the effect with what was only a better optimum.
4. Forward selection repeats 3 on the augmented model until the residual is white,
   nothing is significant, or ``max_effects`` are in.  The verdict is ``explained`` only
   when the residual is white at the end; if nothing was significant, or the significant
   effects leave it coloured, it is ``unexplained`` (the effects tried and found
   significant are still listed, but no effect is named).

The periodic disturbance is tried from the spectral peak of each output's residual
(located on a zero-padded transform) and the better fit kept; its frequency is refined
with its amplitudes.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.special import chdtrc  # chi-square survival function (scipy.stats takes 1 s to import)

from .effect_base import Effect
from .effects import EFFECT_LIBRARY, make_effect
from .errors import SysidError
from .estimation import FitResult, OutputErrorEstimator
from .model import PitchPlaneModel
from .record import Record, split_record
from .noise import noise_weights
from .residuals import ResidualAnalysis, analyse_residual
from .simulation import simulate_with_sensitivities

__all__ = ['Candidate', 'Diagnosis', 'diagnose', 'diagnosis_summary', 'VERDICTS']

VERDICTS = ('adequate', 'explained', 'unexplained')
#: BIC difference below which two candidates are reported as indistinguishable
BIC_INDISTINGUISHABLE = 2.0
#: A screened candidate is refitted to convergence when its BIC is within
#: max(CONTENTION_FLOOR, CONTENTION_FRACTION x (current BIC - best screened BIC)) of the
#: best screened one's.  The floor is Kass and Raftery's "very strong" BIC difference.
#: Measured on the tests' seven logs (seed 3, 49 candidates, 5 against 60 iterations):
#: a wrong effect's BIC moved by up to 0.80 of that drop (actuator_lag on the buoyancy
#: log, 2.28 drops behind after screening), but none overtook the best screened one;
#: the nearest ended 0.40 drops behind (actuator_lag on the pitch-bias log).
CONTENTION_FLOOR = 10.0
CONTENTION_FRACTION = 0.5


@dataclass
class Candidate:
    """Evidence for one effect in one selection round."""

    name: str
    parameters: tuple[str, ...]
    residual_correlation: float
    statistic: float
    p_value: float
    cost: float
    bic: float
    round: int
    fit: FitResult | None = field(repr=False, default=None)
    effect: Effect | None = field(repr=False, default=None)
    message: str = ''


@dataclass
class Summary:
    """Error measures of one model on the data."""

    cost: float
    rms: dict[str, float]
    fit_percent: dict[str, float]
    aic: float
    bic: float
    p_value: dict[str, float]
    residuals: dict[str, ResidualAnalysis] = field(repr=False)
    alpha: float = 0.05

    @property
    def white(self) -> bool:
        """Both outputs pass Ljung-Box at alpha/2 each (Bonferroni over the two)."""
        return min(self.p_value.values()) >= self.alpha / 2


@dataclass
class Diagnosis:
    """Outcome of :func:`diagnose`.

    Attributes
    ----------
    verdict : 'adequate', 'explained' or 'unexplained'
    effects : effects found significant, in the order chosen (with 'unexplained' they
        helped but left the residual coloured)
    base, final : the base model's fit and the fit with ``effects`` added
    before, after : error measures of ``base`` and ``final``
    candidates : evidence for every candidate of every round
    model : the model with ``effects`` added
    records : the segments fitted
    alternatives : for each chosen effect, the significant candidates of its round whose
        BIC is within 2 of it: the data cannot tell them apart
    """

    verdict: str
    effects: list[Effect]
    base: FitResult
    final: FitResult
    before: Summary
    after: Summary
    candidates: list[Candidate]
    model: PitchPlaneModel = field(repr=False)
    records: list[Record] = field(repr=False, default_factory=list)
    alternatives: dict[str, list[str]] = field(default_factory=dict)
    note: str = ''

    @property
    def effect(self) -> str | None:
        """The first effect chosen, when the verdict is ``explained``; None otherwise."""
        return self.effects[0].name if self.effects and self.verdict == 'explained' else None


def _gaussian_terms(result: FitResult, records: Sequence[Record]) -> tuple[float, int]:
    """-2 log L (constants dropped) with a variance per output, and the number of cells."""
    total, cells = 0.0, 0
    for o in (0, 1):
        ss, n = 0.0, 0
        for rec, tr in zip(records, result.trajectories):
            meas = rec.measurements[:, o]
            ok = np.isfinite(meas)
            d = tr.outputs[ok, o] - meas[ok]
            ss += float(d @ d)
            n += int(ok.sum())
        if n:
            total += n * math.log(max(ss / n, 1e-300))
            cells += n
    return total, cells


def _summary(result: FitResult, records: Sequence[Record], max_lag: int, alpha: float) -> Summary:
    residuals, rms, pv = {}, {}, {}
    for o, name in enumerate(('pitch', 'depth')):
        e_parts, u_parts, dts = [], [], []
        for rec, tr in zip(records, result.trajectories):
            meas = rec.measurements[:, o]
            ok = np.isfinite(meas)
            e_parts.append(meas[ok] - tr.outputs[ok, o])
            u_parts.append(rec.elevator[ok])
            if ok.sum() > 1:
                dts.append(float(np.median(np.diff(rec.time[ok]))))
        e, u = np.concatenate(e_parts), np.concatenate(u_parts)
        lag = min(max_lag, max(1, e.size // 5))
        analysis = analyse_residual(e, u, dts[0] if dts else 1.0, lag)
        residuals[name], rms[name], pv[name] = analysis, analysis.rms, analysis.p_value
    m2ll, n = _gaussian_terms(result, records)
    k = len(result.free)
    return Summary(result.cost, rms, dict(result.fit_percent), m2ll + 2 * k, m2ll + k * math.log(max(n, 1)), pv, residuals, alpha)


def _residual_correlation(model: PitchPlaneModel, result: FitResult, records: Sequence[Record], names: Sequence[str],
                          weights: tuple[float, float]) -> float:
    """Largest |correlation| of the weighted residual with an effect parameter's sensitivity,
    after projecting out the directions the base parameters can already explain."""
    p = model.parameter_vector({**dict(zip(result.parameter_names, result.values))})
    sqrt_w = np.sqrt(weights)
    cols, res = [], []
    for rec, x0 in zip(records, result.initial_states):
        tr = simulate_with_sensitivities(model, p, rec.time, rec.elevator, model.initial_state(x0, rec.elevator[0]))
        mask = np.isfinite(rec.measurements)
        cols.append((tr.output_sensitivities * sqrt_w[None, :, None])[mask])
        res.append(((rec.measurements - tr.outputs) * sqrt_w)[mask])
    jac, r = np.concatenate(cols), np.concatenate(res)
    base_idx = [model.index(n) for n in result.free if n in model.parameter_names]
    eff_idx = [model.index(n) for n in names]
    q, _ = np.linalg.qr(jac[:, base_idx])
    best = 0.0
    for j in eff_idx:
        v = jac[:, j] - q @ (q.T @ jac[:, j])
        nv, nr = np.linalg.norm(v), np.linalg.norm(r)
        if nv > 0 and nr > 0:
            best = max(best, abs(float(v @ r)) / (nv * nr))
    return best


def diagnose(
    records: Record | Sequence[Record],
    model: PitchPlaneModel | None = None,
    initial: Mapping[str, float] | None = None,
    candidates: Sequence[str | Effect] | None = None,
    alpha: float = 0.05,
    max_effects: int = 3,
    max_lag: int = 20,
    estimator_options: Mapping[str, object] | None = None,
    segment: float | None = 5.0,
    screen_iterations: int = 5,
    candidate_iterations: int = 100,
    workers: int = 1,
) -> Diagnosis:
    """Fit, test the residual, and trace a non-white residual to library effects.

    Parameters
    ----------
    records : Record or sequence of Record
    model : PitchPlaneModel, optional
        The base model (vehicle, parametrisation, effects already known); default the seed torpedo's.
    initial : mapping name -> value, optional
        Starting coefficients (the user's best guess); candidates are also refitted from here.
    candidates : names of library effects or Effect instances; default the whole library.
    alpha : whiteness and significance level.
    max_effects : most effects added by forward selection.
    estimator_options : keyword arguments of :class:`OutputErrorEstimator` (``free``,
        ``weights`` ...).  Without ``weights``, each output is weighted by the inverse of its
        noise variance estimated from the third differences of its measurements (the cost
        is then about the number of measurements when a model explains the data).
    segment : seconds, or None
        Records are fitted as consecutive segments of this length, each with its own
        estimated initial state (multiple shooting; :func:`~vehicle_sysid.core.record.split_record`).
    screen_iterations : int
        Iteration cap (per continuation stage) of every candidate's screening refits.
        A wrong effect crawls along a valley for hundreds of iterations; the right one
        led the screening in every test log.  A candidate that is not a contender is
        judged where its screening stopped.
    candidate_iterations : int
        Iteration cap of the refit that finishes each contender (the chosen effect's
        refit converged within it in every test log; elevator_bias took 62).
    workers : int
        Candidates are refitted in this many forked processes (1: in this process).
        Forking copies this process, so effects defined in a script work; use 1 inside
        programs with threads.
    """
    recs = [records] if isinstance(records, Record) else list(records)
    if not recs or not all(isinstance(r, Record) for r in recs):
        raise SysidError(f'records: need at least one Record, got {"none" if not recs else type(recs[0]).__name__}')
    if not 0 < alpha < 1:
        raise SysidError(f'alpha must be between 0 and 1, got {alpha!r}')
    for label, value in (('max_effects', max_effects), ('screen_iterations', screen_iterations),
                         ('candidate_iterations', candidate_iterations), ('workers', workers)):
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise SysidError(f'{label} must be an integer >= 1, got {value!r}')
    for spec in candidates or ():
        if not isinstance(spec, Effect):
            make_effect(spec)  # names an unknown effect before any fitting
    if segment is not None:
        recs = [part for r in recs for part in split_record(r, segment)]
    base_model = model or PitchPlaneModel()
    options = dict(estimator_options or {})
    options.setdefault('estimate_initial_state', ('chi0', 'theta0', 'q0', 'xi0'))
    # diagnose cuts the segments itself, and ranks candidates by cost: no intervals needed
    options.setdefault('segments', None)
    options.setdefault('intervals', 'linearised')
    options.setdefault('input_check', False)
    cold_start = dict(initial) if initial is not None else None
    if 'weights' not in options:
        options['weights'] = noise_weights(recs)
    base_est = OutputErrorEstimator(base_model, **options)
    pool = list(candidates) if candidates is not None else list(EFFECT_LIBRARY)
    screen = {**options, 'max_iterations': screen_iterations}
    # forked workers copy this process (effects defined in a script included)
    executor = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context('fork')) if workers > 1 else None
    try:
        early_cold: dict[str, Future] = {}
        if executor is None:
            base = base_est.fit(recs, initial)
        else:
            # The refits from the user's start do not need the base fit: they run beside it.
            # (Not the periodic disturbance: its frequency comes from the base residual.)
            base_future = executor.submit(base_est.fit, recs, initial)
            if cold_start is not None:
                for effect in _candidate_effects([s for s in pool if s != 'periodic_disturbance'], None, set()):
                    early_cold[effect.name] = executor.submit(_cold_refit, effect, base_model, {}, recs, screen,
                                                              [*base_est.free, *effect.parameter_names], cold_start)
            base = base_future.result()
        before = _summary(base, recs, max_lag, alpha)
        if before.white:
            return Diagnosis('adequate', [], base, base, before, before, [], base_model, recs)

        chosen: list[Effect] = []
        alternatives: dict[str, list[str]] = {}
        evidence: list[Candidate] = []
        current, current_model, current_summary = base, base_model, before
        round_no, duration = 0, sum(r.duration for r in recs)
        # a rebased round (a better optimum of the current model) is repeated without using up an effect
        while len(chosen) < max_effects and round_no < max_effects + MAX_REBASES:
            round_no += 1
            effects = _candidate_effects(pool, current_summary, {e.name for e in chosen})
            # what was free in the current fit stays free, and each effect's parameters join it
            kept = [n for n in current.free if n in current_model.parameter_names]
            frees = [[*kept, *e.parameter_names] for e in effects]
            earlier = {n: v for n, v in zip(current.parameter_names, current.values) if n not in base_model.parameter_names}
            warm = _submit(executor, _warm_refit, [(e, current, current_model, recs, screen, free, base_est.weights)
                                                   for e, free in zip(effects, frees)])
            cold: list = []
            for e, free in zip(effects, frees):
                # a refit started beside the base fit serves only while the base fit is the current one
                early = early_cold.pop(e.name, None) if round_no == 1 and current is base else None
                if early is None and cold_start is not None:
                    early = _submit(executor, _cold_refit, [(e, current_model, earlier, recs, screen, free, cold_start)])[0]
                cold.append(early)
            early_cold.clear()
            round_candidates = []
            for effect, w, c in zip(effects, warm, cold):
                corr, warm_fit = _result(w)
                outcomes = [warm_fit] + ([] if c is None else [_result(c)])
                round_candidates.append(_candidate_from(effect, round_no, corr, outcomes, current, recs))
            round_candidates = _best_per_effect(round_candidates)
            contenders = _contenders(round_candidates, current_summary.bic)
            finish = [(c, current, current_model, recs, {**options, 'max_iterations': candidate_iterations}) for c in contenders]
            finished = {id(c): _result(f) for c, f in zip(contenders, _submit(executor, _finish_candidate, finish))}
            round_candidates = [finished.get(id(c), c) for c in round_candidates]
            evidence.extend(round_candidates)
            threshold = alpha / max(len(round_candidates), 1)
            ok = [c for c in round_candidates if c.fit is not None and c.p_value < threshold and c.bic < current_summary.bic
                  and not _degenerate(c, duration)]
            if not ok:
                break
            best = min(ok, key=lambda c: (c.p_value, c.bic))
            # Was it the effect, or did the refit just find a better optimum of the current model?
            # Refit the current model from the candidate's values without the effect: if that
            # explains the data as well, the current fit is replaced and the round repeated.
            rebased = _refit_without(best, current, current_model, recs, options, screen_iterations, candidate_iterations)
            if rebased is not None and rebased.cost < current.cost:
                m2ll_re, _ = _gaussian_terms(rebased, recs)
                m2ll_best, _ = _gaussian_terms(best.fit, recs)
                if chdtrc(len(best.parameters), max(m2ll_re - m2ll_best, 0.0)) >= threshold:
                    current = rebased
                    current_summary = _summary(current, recs, max_lag, alpha)
                    if round_no == 1:
                        base, before = current, current_summary
                    if current_summary.white:
                        break
                    continue
            chosen.append(best.effect)
            # candidates the data cannot tell from the chosen one (BIC within 2: "not worth
            # more than a bare mention"), e.g. a pitch sensor bias and a fin offset in level flight
            alternatives[best.name] = [c.name for c in ok if c is not best and c.bic - best.bic < BIC_INDISTINGUISHABLE]
            current, current_model = best.fit, current_model.with_effects([best.effect])
            current_summary = _summary(current, recs, max_lag, alpha)
            if current_summary.white:
                break
        if not chosen and current_summary.white:
            return Diagnosis('adequate', [], base, current, before, current_summary, evidence, current_model, recs)
        # Effects that help but leave the residual coloured do not explain it, nor does a fit
        # that stopped before converging: say so.
        verdict = 'explained' if chosen and current_summary.white and current.converged else 'unexplained'
        note = ''
        if chosen and not current.converged:
            note = f'the fit with {", ".join(e.name for e in chosen)} did not converge ({current.message})'
        return Diagnosis(verdict, chosen, base, current, before, current_summary, evidence, current_model, recs, alternatives, note)
    finally:
        if executor is not None:
            # without waiting for refits started beside the base fit (a white residual needs none)
            executor.shutdown(wait=False, cancel_futures=True)


#: rounds that may be repeated because a refit found a better optimum of the current model
MAX_REBASES = 2


def _degenerate(candidate: Candidate, duration: float) -> bool:
    """A parameter value that makes the effect another one: a 'wave' longer than the record is a bias or trend."""
    if candidate.name == 'periodic_disturbance' and candidate.fit is not None:
        omega = abs(candidate.fit.value('omega_wave'))
        return omega == 0.0 or 2 * math.pi / omega > duration
    return False


def _submit(executor: ProcessPoolExecutor | None, function, jobs: list[tuple]) -> list:
    """``function(*job)`` for every job: futures of the worker processes, or (no executor) the results."""
    if executor is None:
        return [function(*job) for job in jobs]
    return [executor.submit(function, *job) for job in jobs]


def _result(outcome):
    """The value of a future from :func:`_submit`, or the value itself."""
    return outcome.result() if isinstance(outcome, Future) else outcome


def _candidate_effects(pool: Sequence[str | Effect], summary: Summary | None, used: set[str]) -> list[Effect]:
    """The effects to try: library names made into effects, the periodic disturbance once
    per output's spectral peak (the better fit stands for the effect), chosen ones left out."""
    effects: list[Effect] = []
    for spec in pool:
        if isinstance(spec, Effect):
            effects.append(spec)
        elif spec == 'periodic_disturbance':
            effects.extend(make_effect(spec, omega=w) for w in _peak_omegas(summary))
        else:
            effects.append(make_effect(spec))
    return [e for e in effects if e.name not in used]


def _contenders(candidates: list[Candidate], current_bic: float) -> list[Candidate]:
    """Screened candidates worth refitting to convergence: BIC near the best screened one's."""
    fitted = [c for c in candidates if c.fit is not None and math.isfinite(c.bic)]
    if not fitted:
        return []
    best = min(c.bic for c in fitted)
    return [c for c in fitted if _in_contention(c.bic, best, current_bic)]


def _in_contention(value: float, best: float, reference: float) -> bool:
    """Is a screened fit's value (BIC or -2 log L) close enough to the best one's to be finished?"""
    return value <= best + max(CONTENTION_FLOOR, CONTENTION_FRACTION * (reference - best))


def _peak_omegas(summary: Summary) -> list[float]:
    """Angular frequencies (rad/s) of the residual spectra's peaks, least white output first,
    without near-duplicates (within 0.1 rad/s)."""
    order = sorted(summary.p_value, key=summary.p_value.get)
    omegas: list[float] = []
    for name in order:
        w = max(summary.residuals[name].peak_omega, 1e-3)
        if all(abs(w - v) > 0.1 for v in omegas):
            omegas.append(w)
    return omegas


def _best_per_effect(candidates: list[Candidate]) -> list[Candidate]:
    """One candidate per effect name (several starts of one effect: the lowest cost)."""
    best: dict[str, Candidate] = {}
    for c in candidates:
        held = best.get(c.name)
        if held is None or (c.fit is not None and (held.fit is None or c.cost < held.cost)):
            best[c.name] = c
    return list(best.values())


def _with_initial_states(recs: Sequence[Record], states: Sequence[np.ndarray]) -> list[Record]:
    """The records with these starting states (the estimator refines estimated ones)."""
    return [r.with_initial_state(x0) for r, x0 in zip(recs, states)]


def _refit_without(cand: Candidate, current: FitResult, current_model: PitchPlaneModel, recs: Sequence[Record],
                   options: Mapping[str, object], screen_iterations: int, candidate_iterations: int) -> FitResult | None:
    """The current model refitted from the candidate's values, without its effect.

    Screened like a candidate: finished only when, after ``screen_iterations``, its
    -2 log-likelihood is within the contention margin of the candidate's (otherwise the
    effect clearly did more than move the fit to a better optimum)."""
    values = {n: v for n, v in zip(cand.fit.parameter_names, cand.fit.values) if n in current_model.parameter_names}
    try:
        screened = _refit_from(current_model, recs, current_model.parameter_vector(values), cand.fit.initial_states, options,
                               max_iterations=screen_iterations)
        m2ll_screened, m2ll_cand, m2ll_current = (_gaussian_terms(f, recs)[0] for f in (screened, cand.fit, current))
        if screened.converged or not _in_contention(m2ll_screened, m2ll_cand, m2ll_current):
            return screened
        return _refit_from(current_model, recs, screened.values, screened.initial_states, options, max_iterations=candidate_iterations)
    except SysidError:
        return None


def _refit_from(model: PitchPlaneModel, recs: Sequence[Record], values: np.ndarray, initial_states: Sequence[np.ndarray],
                options: Mapping[str, object], **overrides: object) -> FitResult:
    """``model`` fitted over the whole records (no continuation stages) from ``values`` and
    these initial states, with ``overrides`` of the estimator ``options``."""
    return OutputErrorEstimator(model, **{**options, 'horizons': None, **overrides}).fit(_with_initial_states(recs, initial_states), values)


def _judge(cand: Candidate, fit: FitResult, current: FitResult, recs: Sequence[Record]) -> None:
    """Fill in the candidate's likelihood-ratio statistic, p-value, cost and BIC from ``fit``."""
    m2ll_before, _ = _gaussian_terms(current, recs)
    m2ll_after, n = _gaussian_terms(fit, recs)
    cand.statistic = max(m2ll_before - m2ll_after, 0.0)
    cand.p_value = float(chdtrc(len(cand.parameters), cand.statistic))
    cand.cost = fit.cost
    cand.bic = m2ll_after + len(fit.free) * math.log(max(n, 1))
    cand.fit = fit
    cand.message = fit.message


def _warm_refit(effect: Effect, current: FitResult, current_model: PitchPlaneModel, recs: Sequence[Record],
                options: Mapping[str, object], free: Sequence[str], weights: tuple[float, float]) -> tuple[float, FitResult | str]:
    """The residual's correlation with the effect's directions, and the current model with
    ``effect`` fitted from the current fit (or why that failed)."""
    model = current_model.with_effects([effect])
    try:
        corr = _residual_correlation(model, current, recs, tuple(effect.parameter_names), weights)
    except SysidError:
        corr = float('nan')
    warm = model.parameter_vector(dict(zip(current.parameter_names, current.values)))
    try:
        return corr, _refit_from(model, recs, warm, current.initial_states, options, free=list(free))
    except SysidError as err:
        return corr, str(err)


def _cold_refit(effect: Effect, current_model: PitchPlaneModel, earlier: Mapping[str, float], recs: Sequence[Record],
                options: Mapping[str, object], free: Sequence[str], cold_start: Mapping[str, float]) -> FitResult | str:
    """The current model with ``effect`` fitted from the user's start (effects of earlier
    rounds at their fitted ``earlier`` values), or why that failed."""
    model = current_model.with_effects([effect])
    cold = model.parameter_vector({**dict(cold_start), **{n: v for n, v in earlier.items() if n not in effect.parameter_names}})
    try:
        return OutputErrorEstimator(model, **{**options, 'free': list(free)}).fit(recs, cold)
    except SysidError as err:
        return str(err)


def _candidate_from(effect: Effect, round_no: int, corr: float, outcomes: Sequence[FitResult | str], current: FitResult,
                    recs: Sequence[Record]) -> Candidate:
    """A candidate judged by the better of its refits (from the current fit, from the user's start).

    Both are needed (measured on the tests' logs): the current fit has bent its
    coefficients to mimic the missing effect, and there the effect's direction can be
    flat (an undeclared delay or servo lag is found only from the user's start), while
    from the user's start an effect can fail to reach what the current fit already
    learnt (an undeclared quadratic drag is found only from the current fit).
    """
    cand = Candidate(effect.name, tuple(effect.parameter_names), corr, float('nan'), 1.0, float('nan'), float('nan'),
                     round_no, None, effect)
    fits = [o for o in outcomes if isinstance(o, FitResult)]
    if fits:
        _judge(cand, min(fits, key=lambda f: f.cost), current, recs)
    else:
        cand.message = '; '.join(o for o in outcomes if isinstance(o, str))
    return cand


def _finish_candidate(cand: Candidate, current: FitResult, current_model: PitchPlaneModel, recs: Sequence[Record],
                      options: Mapping[str, object]) -> Candidate:
    """Refit a screened candidate to convergence from where its screening stopped."""
    model = current_model.with_effects([cand.effect])
    try:
        # free as in its screening (the parameters among the fit's free names; the rest are initial states)
        free = [n for n in cand.fit.free if n in model.parameter_names]
        fit = _refit_from(model, recs, cand.fit.values, cand.fit.initial_states, options, free=free)
    except SysidError:
        return cand  # judged where the screening stopped
    if fit.cost <= cand.cost:
        _judge(cand, fit, current, recs)
    return cand


def diagnosis_summary(d: Diagnosis) -> dict:
    """The diagnosis as plain numbers and names (picklable, JSON-ready apart from NaN).

    Keys: ``verdict``, ``effect``, ``effects``, ``parameters`` (the chosen effects'
    parameters: name -> (value, standard error)), ``cost_before``, ``cost_after``,
    ``alternatives`` (chosen effect -> indistinguishable candidates),
    ``rms_before`` / ``rms_after`` and ``whiteness_p_before`` / ``whiteness_p_after``
    (per output: pitch in rad, depth in m), ``candidates`` (first round: name, statistic,
    p-value, cost).
    """
    params = {}
    for effect in d.effects:
        for name in effect.parameter_names:
            k = d.final.parameter_names.index(name)
            params[name] = (float(d.final.values[k]), float(d.final.std[k]))
    return {
        'verdict': d.verdict,
        'note': d.note,
        'effect': d.effect,
        'effects': [e.name for e in d.effects],
        'alternatives': {k: list(v) for k, v in d.alternatives.items()},
        'parameters': params,
        'cost_before': float(d.before.cost),
        'cost_after': float(d.after.cost),
        'rms_before': dict(d.before.rms),
        'rms_after': dict(d.after.rms),
        'whiteness_p_before': dict(d.before.p_value),
        'whiteness_p_after': dict(d.after.p_value),
        'candidates': [(c.name, float(c.statistic), float(c.p_value), float(c.cost)) for c in d.candidates if c.round == 1],
    }
