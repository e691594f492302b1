"""Close the loop on measured data: residual -> missing effect -> refit -> before and after.

1. Fit the base model and analyse each output's residual (whiteness, input
   cross-correlation, spectrum; :mod:`vehicle_sysid.core.residuals`).  Without given
   weights each output is weighted by 1 / its noise variance, estimated from the third
   differences of its measurements, and raised to the base fit's residual precision
   (1 / (SS over its degrees of freedom)) where that is higher, the base then refitted
   with them: on coarsely sampled logs the trajectory's curvature inflates the third
   differences, and with a pitch weight ten times too low the likelihood-ratio
   statistics of nested fits were no longer chi-square.
2. Whiteness: Ljung-Box per output, judged against white noise projected off the fit's
   own parameter directions (:func:`~vehicle_sysid.core.residuals.fitted_white_noise_p_values`;
   white when p >= alpha/2 for both).  The base model is always screened (step 3) once;
   if nothing is significant and the residual is white the verdict is ``adequate``:
   nothing is added.  Library effects that the free coefficients can mimic
   (:func:`~vehicle_sysid.core.effect_directions.absorption`: a size too small to
   detect would move a coefficient by more than two standard errors) are named with the
   coefficients they would bias.
3. A selection round *screens* every candidate effect: short refits
   (``screen_iterations``) with the effect added, warm-started at the current fit and
   from the user's initial coefficients (the current fit has often bent its coefficients
   to mimic the effect, and there the effect's direction is flat).  A screen that failed
   or did not move (likelihood-ratio statistic below chi-square's 8 % quantile for the
   effect's parameter count, 0.01 for one; from the current fit, whatever the one from
   the user's start did) is retried from the effect's other
   ``starting_points`` with a longer screen, a start whose simulation diverges also at a
   fifth of its size, so a valley the default start does not see is not lost.  The
   *contenders* -- candidates whose screened BIC is within a margin of the best one's,
   and any screen its cap cut off while its cost still fell (not a periodic
   disturbance's) -- are then refitted to convergence, so that the
   effect chosen and the effects it is compared with are judged converged; a servo lag
   and a delay, when either is significant, are each also refitted from the other's fit.
   On records shorter than :data:`SHORT_RECORD` (fits with several valleys) the base fit,
   every candidate and each accepted effect's fit are also refitted from
   :data:`SHORT_STARTS` starts spread around them, the lowest cost kept.
4. Each candidate is judged by the likelihood-ratio statistic for Gaussian errors with
   an unknown variance per output (:mod:`vehicle_sysid.core.evidence`),
   LR ~ chi^2(k) (for a periodic disturbance, whose frequency is searched for, the
   largest of T / (2 dt) chi^2(4) tries), and by BIC.  The best is *accepted* when its
   p-value is below alpha / (number of candidates) (Bonferroni; the test alone decides)
   and its parameters are not degenerate (a "wave" longer than the record is a bias, unless
   no sane candidate comes near it: then it is named as a drift; a
   servo faster than the integrator step is a delay; a negative delay is none; a drag
   whose heave or pitch damping is significantly positive adds energy, and is none); a refit
   of the current model from the candidate's values guards against crediting the effect
   with what was only a better optimum (then the current fit is *rebased* and the round
   repeated, even when the rebased residual looks white, without using up an effect).  The
   candidates that the data cannot tell from it -- refits whose BIC is within 6 of its own
   (no "strong" evidence either way) or above it by fewer standard errors than the normal
   quantile at 1 - alpha (Vuong's statistic: the predictions differ too little for the
   gap to be evidence), significant ones or ones short of the test whose BIC still
   improves on the current model's, and a servo lag and a delay both shorter than the
   log's row interval -- are its ``alternatives``.
5. Forward selection repeats 3-4 on the augmented model while the residual is coloured,
   until nothing is significant, or ``max_effects`` are in; then backward elimination
   drops, weakest first, a chosen effect that is no longer significant given the others.
   The *verdict* is ``explained``
   only when the residual is white at the end and the final fit converged; if nothing
   was significant, or the significant effects leave it coloured, it is ``unexplained``
   (the effects found significant are still listed, but no effect is named).

The periodic disturbance is tried from the spectral peak of each output's residual
(located on a zero-padded transform) and from the frequency at which its amplitudes,
through the fitted vehicle's linearised response, would explain the most of the
residual (:func:`~vehicle_sysid.core.effect_directions.periodic_frequency`, a matched
filter on a grid at a quarter of the record's frequency resolution); the best fit is
kept, and its frequency is refined with its amplitudes.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.special import chdtri, ndtri  # inverse chi-square survival function, normal quantile (scipy.stats takes 1 s to import)

from . import kernel
from .effect_base import Effect
from .effect_directions import Absorption, absorption, periodic_scan, residual_correlation
from .effects import EFFECT_LIBRARY, make_effect
from .errors import DataError, ModelError, SimulationDiverged, SysidError
from .estimation import FitResult, OutputErrorEstimator, paper_weights
from .evidence import (
    BIC_INDISTINGUISHABLE,
    bic,
    effective_trials,
    frequency_trials,
    likelihood_ratio,
    minus_two_log_likelihood,
    output_sums,
    vuong_statistic,
)
from .model import PitchPlaneModel
from .noise import noise_weights
from .record import Record, split_record
from .residuals import ResidualAnalysis, analyse_residual, fitted_white_noise_p_values
from .step_rules import stopped_by_iteration_limit

__all__ = ['Candidate', 'Diagnosis', 'diagnose', 'diagnosis_summary', 'raised_weights', 'VERDICTS']

VERDICTS = ('adequate', 'explained', 'unexplained')
OUTPUTS = ('pitch', 'depth')
#: The default whiteness and significance level.  Measured on 740 randomised logs
#: (nineteenth session; docs/diagnosis.md, "A pool of 740 read logs, and the default
#: level"): at 0.05 an effect was named on 10 of 186 clean logs (5.4 %, over issue #11's
#: 5 %), at 0.01 on 2; 88 % of the visible effects were named right at either level (each
#: judging visibility by its own test): the effects between the two levels' thresholds
#: are no longer claimed
DEFAULT_ALPHA = 0.01
#: A screened candidate is refitted to convergence when its BIC is within
#: max(CONTENTION_FLOOR, CONTENTION_FRACTION x (current BIC - best screened BIC)) of the
#: best screened one's.  The floor is Kass and Raftery's "very strong" BIC difference.
CONTENTION_FLOOR = 10.0
CONTENTION_FRACTION = 0.5
#: A screen did not move when its likelihood-ratio statistic stays below the chi-square
#: quantile of this probability for its effect's parameter count: LR 0.01 for one
#: parameter, 0.93 for a drag's four (held-out 23534, 71.6 s: a drag at LR 923 whose
#: screen moved by 0.05, never retried under one threshold of 0.01 for every effect).
#: Under "no effect" a screen stays below it with this probability whatever the effect,
#: so clean logs rarely pay for retries.
UNMOVED_PROBABILITY = 0.08
#: Where a rival's or a retry's screen "did not move" (its likelihood-ratio statistic
#: below this) before a wave is accepted or a still-falling retry is kept, one threshold for
#: every effect: the drag's 0.93 there restarted drags beside waves on the 940 read logs
#: (14017: a drag named for a wave) and cost 29 % more time (twenty-fifth session)
RETRY_BELOW = 0.01
#: A retried screen runs this many times ``screen_iterations``.
RETRY_LENGTH = 3
#: A retry's starting point whose simulation from the current fit diverges is tried again
#: at this fraction of its size
SHRUNK_START = 0.2
#: The effect chosen, when its finishing refit stopped at ``candidate_iterations``, is
#: refitted from there with this many times as many more (a fit that did not converge is
#: no answer: "explained" needs a converged final fit).
FINISH_CHOSEN = 3
#: Rounds that may be repeated because a refit found a better optimum of the current model.
MAX_REBASES = 2
#: An estimated weight is raised to the base fit's residual precision when that is
#: more than this factor above it (below, the fits hardly change; the third-difference
#: estimate's own spread is about 10 % in variance on a 20-s log at 20 Hz).
REWEIGHT_ABOVE = 1.2
#: Times the segments are halved when the base model diverges on them.
MAX_HALVINGS = 2
#: records shorter than this (seconds, all together) have fits with several valleys: the
#: current model is refitted there from :data:`SHORT_STARTS` perturbed starts (pool case
#: 15050, 7.1 s: the pitch-bias model reached -1126.8 from one of 12 perturbed starts where
#: the diagnosis's fit stood at -1102.8, and an elevator bias was added for the difference;
#: up to 30 s it was measured worse and six times slower: docs/diagnosis.md)
SHORT_RECORD = 12.0
SHORT_STARTS = 8
#: relative spread (standard deviation) of those starts around the fit's values
START_SPREAD = 0.3
#: A servo time constant below this fraction of the integrator step is a delay in disguise
#: (RK4 no longer represents the lag: see ActuatorLag).
LAG_BELOW_STEP = 0.5
#: A quadratic drag whose heave or pitch damping (Z_w|w|, M_q|q|) lies above zero by more
#: than this many standard errors adds energy to the motion it should oppose, which no
#: hull's cross-flow drag does: its four parameters then stand for another effect (held-out
#: 21176 and 17047, M_q|q| 3.8 and 5.3 standard errors above zero, where a wave was the
#: truth) and the fit is refused as no drag.  Two one-sided standard errors refuse a true
#: drag's fit by chance 2.3 % of the time for each term, under 4.6 % for the two (on the
#: pool's 940 read logs a true drag refused in one round was named in the next on 4 of 6).
ANTI_DAMPING_SE = 2.0
#: The drag's damping terms, which must not be positive (the cross terms' signs depend on the hull).
DAMPING_TERMS = ('Z_wabsw', 'M_qabsq')
#: After an effect has left the residual white, one more round is screened, and there an
#: effect is accepted only on a converged fit whose BIC is below the current fit's by more
#: than this: Kass and Raftery's "strong" evidence, the margin by which the data tell two
#: models apart (:data:`BIC_INDISTINGUISHABLE`).  The test at alpha alone named second
#: effects that fit what a strong first effect's imperfect representation leaves, LR 29-33
#: beside first effects of LR 270-8200 on tuning case 87 and 5012, and chance at the
#: Bonferroni level on 5038; "very strong" (10) also refused true seconds 6-10 lower
#: (pool 10065, 13018, 16137: a buoyancy offset beside a wave, servo lags beside offsets)
STRONG = BIC_INDISTINGUISHABLE
#: White-noise draws through the first frequency scan, which tell how many independent
#: tries the periodic disturbance's search is worth (:func:`_scanned_frequency`)
NULL_DRAWS = 200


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
    retried: bool = False
    #: the screen from the current fit failed or did not move (whatever the one from the
    #: user's start did): retried from the effect's starting points
    stuck: bool = False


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
    alpha: float = DEFAULT_ALPHA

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
    alternatives : for each chosen effect, the candidates of its round that the data
        cannot tell from it (BIC within 6 or Vuong's statistic below the normal quantile
        at 1 - alpha, and below the model's it was added to)
    note : what went wrong or what to beware of, in words ('' when nothing)
    absorbed : library effects that the final fit's free coefficients can mimic: a size
        too small to detect would move the coefficients named by > 2 standard errors
    weights : the output weights every fit used (pitch rad^-2, depth m^-2): given, or
        1 / the noise variances estimated
    frequency_trials : the independent tries a periodic disturbance's frequency search
        counted as (its p-value is that of the largest of them): measured by the scan's
        white-noise draws, never fewer than T / (2 dt)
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
    absorbed: list[Absorption] = field(default_factory=list)
    weights: tuple[float, float] = (1.0, 1.0)
    frequency_trials: float = 1.0

    @property
    def effect(self) -> str | None:
        """The first effect chosen, when the verdict is ``explained``; None otherwise."""
        return self.effects[0].name if self.effects and self.verdict == 'explained' else None


# ---------------------------------------------------------------------------- state
@dataclass(frozen=True)
class _Context:
    """What every step of one diagnosis reads: the data, the options, the workers."""

    records: list[Record]
    base_model: PitchPlaneModel
    options: dict                 # estimator options, weights filled in
    pool: list                    # candidate library names / Effect instances
    cold_start: dict | None       # the user's initial coefficients
    alpha: float
    max_effects: int
    max_lag: int
    screen_iterations: int
    candidate_iterations: int
    executor: ProcessPoolExecutor | None

    @property
    def duration(self) -> float:
        return sum(r.duration for r in self.records)

    @property
    def weights(self) -> tuple[float, float]:
        """Per output (pitch, depth), as the fits weight them."""
        given = self.options['weights']
        return paper_weights(self.base_model) if given == 'paper' else tuple(given)

    def with_iterations(self, iterations: int) -> dict:
        return {**self.options, 'max_iterations': iterations}

    def submit(self, function: Callable, jobs: list[tuple]) -> list:
        """``function(*job)`` for every job: futures of the worker processes, or (no workers) the results."""
        if self.executor is None:
            return [function(*job) for job in jobs]
        return [self.executor.submit(function, *job) for job in jobs]

    def summary(self, fit: FitResult) -> Summary:
        return _summary(fit, self.records, self.max_lag, self.alpha)


@dataclass
class _Selection:
    """Where the forward selection stands."""

    base: FitResult
    before: Summary
    current: FitResult
    model: PitchPlaneModel
    summary: Summary
    chosen: list[Effect] = field(default_factory=list)
    alternatives: dict[str, list[str]] = field(default_factory=dict)
    evidence: list[Candidate] = field(default_factory=list)
    rounds: int = 0
    #: refits from the user's start submitted beside the base fit (round 1 only)
    early_cold: dict[str, object] = field(default_factory=dict)
    #: what the user should know, in words
    notes: list[str] = field(default_factory=list)
    #: independent tries of the periodic disturbance's frequency search (None: T / (2 dt),
    #: until the first scan has measured it)
    scan_trials: float | None = None
    #: rounds screened with an effect chosen and the residual already white (at most one)
    white_rounds: int = 0
    #: on short records, the current model's first fit, where a spread start found a lower cost
    left_valley: FitResult | None = None
    #: the current fit after each effect was added (a model backward elimination tests again)
    accepted: list[FitResult] = field(default_factory=list)

    def more(self, ctx: _Context) -> bool:
        """May another round be screened (effects left to add, rounds left)?"""
        return len(self.chosen) < min(ctx.max_effects, len(ctx.pool)) and self.rounds < ctx.max_effects + MAX_REBASES

    @property
    def after_white(self) -> bool:
        """Would the next round be screened behind an effect that left the residual white?"""
        return bool(self.chosen) and self.summary.white

    @property
    def earlier(self) -> dict[str, float]:
        """Fitted values of the effects chosen so far."""
        base_names = set(self.base.parameter_names)
        return {n: v for n, v in zip(self.current.parameter_names, self.current.values) if n not in base_names}


# ---------------------------------------------------------------------------- the algorithm
def diagnose(
    records: Record | Sequence[Record],
    model: PitchPlaneModel | None = None,
    initial: Mapping[str, float] | None = None,
    candidates: Sequence[str | Effect] | None = None,
    alpha: float = DEFAULT_ALPHA,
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
    alpha : whiteness and significance level (default :data:`DEFAULT_ALPHA`, 0.01).
    max_effects : most effects added by forward selection.
    max_lag : most lags of the whiteness test.
    estimator_options : keyword arguments of :class:`OutputErrorEstimator` (``free``,
        ``weights`` ...).  Without ``weights``, each output is weighted by the inverse of its
        noise variance estimated from the third differences of its measurements (the cost
        is then about the number of measurements when a model explains the data).
    segment : seconds, or None
        Records are fitted as consecutive segments of this length, each with its own
        estimated initial state (multiple shooting; :func:`~vehicle_sysid.core.record.split_record`).
    screen_iterations : int
        Iteration cap of every candidate's screening refits (a retried screen: 3x).
    candidate_iterations : int
        Iteration cap of the refit that finishes each contender.
    workers : int
        Candidates are refitted in this many forked processes (1: in this process).
        Forking copies this process, so effects defined in a script work; use 1 inside
        programs with threads.

    Raises
    ------
    DataError
        No records, or records too short to estimate their noise.
    ModelError
        A bad option value or an unknown candidate effect.
    SimulationDiverged
        The base model's simulation from ``initial`` diverges.
    """
    recs = _checked_records(records)
    _check_options(alpha, max_effects, screen_iterations, candidate_iterations, workers, candidates)
    # a diagnosis refits hundreds of times: the compiled simulation pays for loading it (not
    # for compiling it: a one-shot command compiles in the background for the next run);
    # forked workers copy it with this process (effects defined in a script included)
    kernel.warm(compile=False)
    executor = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context('fork')) if workers > 1 else None
    pool = list(candidates) if candidates is not None else list(EFFECT_LIBRARY)
    # the records and the estimator options are filled in once the segments are settled
    template = _Context([], model or PitchPlaneModel(), {}, pool, dict(initial) if initial is not None else None, alpha,
                        max_effects, max_lag, screen_iterations, candidate_iterations, executor)
    try:
        ctx, state = _fit_base_on_segments(template, recs, segment, estimator_options, initial)
        # the base model is screened even when its residual looks white (a likelihood-ratio
        # test sees effects that a whiteness test misses), and so is a rebased fit (it is a
        # new starting point: tuning case 123's rebased base was white, and the delay beside
        # it at LR 20 was never screened); then while the residual is coloured, and once
        # more behind an effect that left it white, there with stronger evidence asked for
        # (a second effect can hide behind a whitened residual: a delay at LR 114 beside a
        # quadratic drag in held-out 10093)
        repeat = True
        while state.more(ctx) and (repeat or not state.summary.white or (state.after_white and not state.white_rounds)):
            repeat = False
            state.rounds += 1
            strict = state.after_white
            if strict:
                state.white_rounds += 1
            screened = _screen_round(ctx, state)
            judged = _finish_contenders(ctx, state, screened)
            _cross_start_timing(ctx, state, judged)
            _candidates_from_other_starts(ctx, state, judged)
            best, significant, judged = _round_best(ctx, state, judged, strict)
            state.evidence.extend(judged)
            _note_anti_damping(ctx, state, judged)
            if best is None:
                if strict:
                    _note_short_of_strong(ctx, state, judged)
                break
            if _rebase(ctx, state, best, len(judged)):
                repeat = True
                continue
            _finish_chosen(ctx, state, best)
            _accept(ctx, state, best, significant, judged)
        _eliminate(ctx, state)
        return _verdict(ctx, state)
    finally:
        if executor is not None:
            # waited for: a pool left running is torn down at interpreter exit, which then
            # prints an OSError traceback (its wake-up pipe already closed); what is still
            # queued is cancelled, and the base model is always screened, so the refits
            # started beside it are used and little is left to run
            executor.shutdown(wait=True, cancel_futures=True)


def _checked_records(records: Record | Sequence[Record]) -> list[Record]:
    recs = [records] if isinstance(records, Record) else list(records)
    if not recs or not all(isinstance(r, Record) for r in recs):
        got = 'none' if not recs else type(next(r for r in recs if not isinstance(r, Record))).__name__
        raise DataError(f'records: need at least one Record, got {got}')
    return recs


def _check_options(alpha: float, max_effects: int, screen_iterations: int, candidate_iterations: int, workers: int,
                   candidates: Sequence[str | Effect] | None) -> None:
    if not (isinstance(alpha, (int, float)) and 0 < alpha < 1):
        raise ModelError(f'alpha must be between 0 and 1, got {alpha!r}')
    for label, value in (('max_effects', max_effects), ('screen_iterations', screen_iterations),
                         ('candidate_iterations', candidate_iterations), ('workers', workers)):
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ModelError(f'{label} must be an integer >= 1, got {value!r}')
    for spec in candidates or ():
        if not isinstance(spec, Effect):
            make_effect(spec)  # names an unknown effect before any fitting


def _estimator_options(given: Mapping[str, object] | None, recs: Sequence[Record]) -> dict:
    options = dict(given or {})
    options.setdefault('estimate_initial_state', ('chi0', 'theta0', 'q0', 'xi0'))
    # diagnose cuts the segments itself, and ranks candidates by likelihood: no intervals needed
    options.setdefault('segments', None)
    options.setdefault('intervals', 'linearised')
    options.setdefault('input_check', False)
    if options.get('weights', 'noise') == 'noise':
        options['weights'] = noise_weights(recs)
    return options


def _fit_base_on_segments(template: _Context, recs: list[Record], segment: float | None,
                          estimator_options: Mapping[str, object] | None,
                          initial: Mapping[str, float] | None) -> tuple[_Context, _Selection]:
    """The context and the base fit, on segments of ``segment`` seconds; when the base
    model's simulation leaves its range within a segment (an open-loop unstable model
    fed the commands of a loop it does not explain), on segments half as long, twice."""
    for halving in range(MAX_HALVINGS + 1):
        parts = recs if segment is None else [part for r in recs for part in split_record(r, segment)]
        ctx = replace(template, records=parts, options=_estimator_options(estimator_options, parts))
        try:
            state = _fit_base(ctx, initial)
            if (estimator_options or {}).get('weights', 'noise') == 'noise':
                ctx = _reweighted(ctx, state)
            spread = _from_other_starts(ctx, state, ctx.base_model, state.base)
            if spread is not state.base:
                state.base = state.current = spread
                state.before = state.summary = ctx.summary(spread)
        except SimulationDiverged as err:
            if segment is None or halving == MAX_HALVINGS:
                raise
            diverged, segment = f'the base model diverged on {segment:g}-s segments ({err})', segment / 2
            continue
        if halving:
            state.notes.append(f'{diverged.split(" (")[0]}: fitted on {segment:g}-s segments')
        return ctx, state
    raise AssertionError('unreachable')


def _fit_base(ctx: _Context, initial: Mapping[str, float] | None) -> _Selection:
    """The base model's fit; with workers, the refits from the user's start run beside it
    (they do not need it; not the periodic disturbance, whose frequency comes from its residual)."""
    estimator = OutputErrorEstimator(ctx.base_model, **ctx.options)
    early: dict[str, object] = {}
    if ctx.executor is None:
        base = estimator.fit(ctx.records, initial)
    else:
        future = ctx.executor.submit(estimator.fit, ctx.records, initial)
        if ctx.cold_start is not None:
            screen = ctx.with_iterations(ctx.screen_iterations)
            for effect in _candidate_effects([s for s in ctx.pool if s != 'periodic_disturbance'], None, []):
                early[effect.name] = ctx.executor.submit(_cold_refit, effect, ctx.base_model, {}, ctx.records, screen,
                                                         [*estimator.free, *effect.parameter_names], ctx.cold_start)
        base = future.result()
    before = ctx.summary(base)
    return _Selection(base, before, base, ctx.base_model, before, early_cold=early)


def raised_weights(weights: Sequence[float], fit: FitResult, records: Sequence[Record]) -> tuple[float, float]:
    """``weights`` (pitch, depth), each raised to ``fit``'s residual precision where that
    is more than :data:`REWEIGHT_ABOVE` times higher.

    The precision is 1 / (SS / (N - the output's share of the fit's free parameters)).
    """
    sums = output_sums(fit, records)
    kept = 1.0 - len(fit.free) / max(sum(n for _, n in sums), 1)
    precision = [n * kept / ss if ss > 0 and kept > 0 else 0.0 for ss, n in sums]
    return tuple(p if p > REWEIGHT_ABOVE * w else float(w) for w, p in zip(weights, precision))


def _reweighted(ctx: _Context, state: _Selection) -> _Context:
    """The context with the weights raised by :func:`raised_weights` to the base fit's
    residual precision, and the base refitted with them (``state`` updated); unchanged
    where no weight was raised.

    Both are upper bounds of the noise variance (the third differences hold the
    trajectory's curvature, the residual what the model misses): the smaller is kept.
    """
    raised = raised_weights(ctx.options['weights'], state.base, ctx.records)
    if raised == tuple(ctx.options['weights']):
        return ctx
    ctx = replace(ctx, options={**ctx.options, 'weights': raised})
    try:
        base = _refit_within(ctx.base_model, state.base, ctx.records, ctx.options, max_iterations=ctx.candidate_iterations)
    except SysidError:
        base = state.base  # kept: the raised weights still judge every candidate alike
    before = ctx.summary(base)
    # the refits from the user's start run beside the base fit used the old weights
    for outcome in state.early_cold.values():
        if isinstance(outcome, Future):
            outcome.cancel()
    state.early_cold.clear()
    state.base = state.current = base
    state.before = state.summary = before
    return ctx


def _screen_round(ctx: _Context, state: _Selection) -> list[Candidate]:
    """Every candidate effect refitted briefly (warm and from the user's start), failed screens retried."""
    effects = _candidate_effects(ctx.pool, state.summary, state.chosen, _scanned_frequency(ctx, state))
    # what was free in the current fit stays free, and each effect's parameters join it
    kept = [n for n in state.current.free if n in state.model.parameter_names]
    frees = [[*kept, *e.parameter_names] for e in effects]
    screen = ctx.with_iterations(ctx.screen_iterations)
    warm = ctx.submit(_warm_refit, [(e, state.current, state.model, ctx.records, screen, free, ctx.weights, None)
                                    for e, free in zip(effects, frees)])
    cold: list = []
    for e, free in zip(effects, frees):
        # a refit started beside the base fit serves only while the base fit is the current one
        early = state.early_cold.pop(e.name, None) if state.current is state.base else None
        if early is None and ctx.cold_start is not None:
            early = ctx.submit(_cold_refit, [(e, state.model, state.earlier, ctx.records, screen, free, ctx.cold_start)])[0]
        cold.append(early)
    state.early_cold.clear()
    screened = []
    for effect, w, c in zip(effects, warm, cold):
        corr, warm_fit = _result(w)
        outcomes = [warm_fit] + ([] if c is None else [_result(c)])
        screened.append(_candidate_from(effect, state.rounds, corr, outcomes, state.current, ctx.records, state.scan_trials))
    screened = _best_per_effect(screened)
    return _retry_failed(ctx, state, screened, dict(zip([e.name for e in effects], frees)))


def _unmoved(effect: Effect, statistic: float) -> bool:
    """Did a refit adding ``effect`` stay where it started (LR ``statistic`` below
    :data:`UNMOVED_PROBABILITY`'s chi-square quantile for the effect's parameter count)?"""
    return statistic < chdtri(len(effect.parameter_names), 1.0 - UNMOVED_PROBABILITY)


def _retry_failed(ctx: _Context, state: _Selection, screened: list[Candidate], frees: dict[str, list[str]]) -> list[Candidate]:
    """Screens that failed, did not move (from the current fit: :attr:`Candidate.stuck`) or
    ended at an impossible value (a negative delay, an energy-adding drag), refitted from
    the effect's other starting points with a longer screen: from the current fit, and
    where that fails (a fit bent to mimic the effect can diverge with it) from the start
    at :data:`SHRUNK_START` of its size and from the user's start, for a servo lag or a
    delay always from the user's start too; the best refit of each effect stands for it,
    a possible value before an impossible one."""
    longer = ctx.with_iterations(RETRY_LENGTH * ctx.screen_iterations)
    jobs = [(cand, dict(zip(cand.effect.parameter_names, start))) for cand in screened
            if cand.effect is not None and (cand.fit is None or _unmoved(cand.effect, cand.statistic) or cand.stuck
                                            or _impossible(cand.name, cand.fit))
            for start in cand.effect.starting_points]
    warm = ctx.submit(_warm_refit, [(c.effect, state.current, state.model, ctx.records, longer, frees[c.name], ctx.weights, start)
                                    for c, start in jobs])
    warm = [_result(w)[1] for w in warm]
    # where the start made the current fit's simulation leave its range, from a start
    # nearer the fit too (held-out 23087, 101 s: a buoyancy offset of 0.0003 s^-2 absorbed
    # by the coefficients, its screen still at zero, both starts of +-0.001 diverging; from
    # +-0.0002 it reaches LR 26, the truth's value, where the pitch bias named had 21)
    shrunk_jobs = [(c, {n: SHRUNK_START * v for n, v in start.items()})
                   for (c, start), w in zip(jobs, warm) if not isinstance(w, FitResult)]
    shrunk = ctx.submit(_warm_refit, [(c.effect, state.current, state.model, ctx.records, longer, frees[c.name], ctx.weights,
                                       start) for c, start in shrunk_jobs])
    # from the user's start where the warm retry failed or gained nothing, and always for the
    # fin's timing: the current fit bent its coefficients to mimic the effect (pool case 15080,
    # 103 s: a servo lag at LR 295 from the user's start, at LR 0 from the current fit whatever
    # tau it started at; held-out 24369, 38 s, ten free: a quadratic drag whose retry from the
    # base fit ended 7800 above it, the added mass held on the physical set's edge, LR 676 in
    # 15 iterations from the user's start)
    cold_jobs = [] if ctx.cold_start is None else [
        (c, start) for (c, start), w in zip(jobs, warm)
        if c.name in TIMING_EFFECTS or not isinstance(w, FitResult)
        or _unmoved(c.effect, likelihood_ratio(state.current, w, ctx.records, 1).statistic)]
    cold = ctx.submit(_cold_refit, [(c.effect, state.model, {**state.earlier, **start}, ctx.records, longer, frees[c.name],
                                     ctx.cold_start) for c, start in cold_jobs])
    shrunk = [_result(w)[1] for w in shrunk]
    for (cand, _), outcome in [*zip(jobs, warm), *zip(shrunk_jobs, shrunk), *zip(cold_jobs, map(_result, cold))]:
        cand.retried = True
        if isinstance(outcome, FitResult) and (_better_refit(cand, outcome) or _unfinished_instead_of_still(cand, outcome)):
            _judge(cand, outcome, state.current, ctx.records, state.scan_trials)
    return screened


def _unfinished_instead_of_still(cand: Candidate, fit: FitResult) -> bool:
    """Is ``fit`` (a retry from a starting point) still falling at its cap where the
    candidate's own screen did not move?  Then it is unfinished, not failed, and is kept so
    that it is finished (:func:`_still_falling`), even at a cost above the screen's (held-out
    12055: a quadratic drag at LR 73 whose screen from no drag stood still, reached from a
    small drag in 70 iterations; after 15 still above the base fit)."""
    if cand.fit is None or cand.statistic >= RETRY_BELOW or _still_falling(cand) or _impossible(cand.name, fit):
        return False
    return _falling_at_cap(fit)


def _better_refit(cand: Candidate, fit: FitResult) -> bool:
    """Does ``fit`` stand for ``cand`` better than its own fit: possible where that is not,
    else at a lower cost?"""
    if cand.fit is None:
        return True
    impossible_now, impossible_new = _impossible(cand.name, cand.fit), _impossible(cand.name, fit)
    if impossible_now != impossible_new:
        return impossible_now
    return fit.cost < cand.cost


def _finish_contenders(ctx: _Context, state: _Selection, screened: list[Candidate]) -> list[Candidate]:
    """The candidates near the best screened one refitted to convergence from where they stopped."""
    # a refused value (a servo faster than the integrator) does not set the bar: the
    # candidates near the best acceptable one are the ones that may be chosen
    eligible = [c for c in screened if not _degenerate(c, ctx)]
    contenders = _contenders(eligible, state.summary.bic)
    finishing = {id(c) for c in contenders}
    contenders += [c for c in eligible if id(c) not in finishing and _still_falling(c)]
    finish = ctx.with_iterations(ctx.candidate_iterations)
    jobs = [(c, state.current, state.model, ctx.records, finish, state.scan_trials) for c in contenders]
    finished = {id(c): _result(f) for c, f in zip(contenders, ctx.submit(_finish_candidate, jobs))}
    return [finished.get(id(c), c) for c in screened]


#: A screen cut off by its iteration cap whose last iteration still lowered the cost by at
#: least this much (chi-square units) is finished whatever its screened BIC
STILL_FALLING = 1.0


def _still_falling(cand: Candidate) -> bool:
    """Was the candidate's screen cut off by its cap while its cost still fell?

    Its screened BIC then says where the cap stopped it, not what it can explain: on
    tuning case 157 (a quadratic drag at LR 328 in a 10.4-s log) the screen ended at LR 3.9
    still falling by 7 a step, and on held-out 10071 a pitch-sensor bias at LR 2584 beside a
    drag screened at LR 12.4, and neither was finished.  Not a searched frequency: the
    periodic disturbance's screens nearly always still fall at the cap, and finished as
    well they named a wave on a log without one (tuning case 113, in the eleventh session
    and again in the sixteenth)."""
    if cand.fit is None or (cand.effect is not None and cand.effect.scanned is not None):
        return False
    return _falling_at_cap(cand.fit)


def _falling_at_cap(fit: FitResult) -> bool:
    """Did ``fit`` stop at its iteration cap with its last iteration still lowering the cost by :data:`STILL_FALLING`?"""
    history = fit.cost_history
    return (not fit.converged and stopped_by_iteration_limit(fit.message) and len(history) >= 2
            and history[-2] - history[-1] >= STILL_FALLING)


def _finish_rivals(ctx: _Context, state: _Selection, judged: list[Candidate],
                   among: Sequence[str] | None = None) -> list[Candidate]:
    """Before a searched frequency is accepted, every other candidate at its best: an
    unconverged fit finished to convergence, and that one and one that did not move (LR
    below :data:`RETRY_BELOW`) also refitted from its effect's starting points.  With
    ``among`` (names), only those candidates, each also refitted from its starting points
    wherever its fit stopped (a screen that "converged" after one damped step can stand far
    below its effect's valley: held-out 18161's pitch-sensor bias at LR 0.5, 17 from 0.01 rad).

    A periodic disturbance is the library's most flexible effect; on a short record it
    fits much of what another effect leaves, and a 5-iteration screen of that other
    effect does not show what it explains: on held-out 10088 (6.6 s) and 5076 (6.2 s) a
    quadratic drag screened at LR 13 and 0.5 (LR 44 and 211 when fitted) and a wave was
    named; on 12055 (7.2 s) the drag started at zero did not move at all (LR 0; LR 73 from
    a small drag, in 70 iterations)."""
    finish = ctx.with_iterations(ctx.candidate_iterations)
    kept = [n for n in state.current.free if n in state.model.parameter_names]
    rivals = [c for c in judged if c.effect is not None and c.effect.scanned is None and c.fit is not None
              and not _degenerate(c, ctx) and (among is None or c.name in among)]
    unfinished = [c for c in rivals if not c.fit.converged]
    unmoved = [(c, dict(zip(c.effect.parameter_names, start))) for c in rivals
               if among is not None or c.statistic < RETRY_BELOW or not c.fit.converged for start in c.effect.starting_points]
    finished = ctx.submit(_finish_candidate, [(c, state.current, state.model, ctx.records, finish, state.scan_trials)
                                              for c in unfinished])
    restarted = ctx.submit(_warm_refit, [(c.effect, state.current, state.model, ctx.records, finish,
                                          [*kept, *c.effect.parameter_names], ctx.weights, start) for c, start in unmoved])
    better = {id(c): _result(f) for c, f in zip(unfinished, finished)}
    for (cand, _), outcome in zip(unmoved, restarted):
        fit = _result(outcome)[1]
        held = better.get(id(cand), cand)
        if isinstance(fit, FitResult) and _better_refit(held, fit):
            _judge(held, fit, state.current, ctx.records, state.scan_trials)
            better[id(cand)] = held
    return [better.get(id(c), c) for c in judged]


def _cross_start_timing(ctx: _Context, state: _Selection, judged: list[Candidate]) -> None:
    """A servo lag and a delay, when either is significant, each refitted to convergence
    from the other's fit with its own time set to the other's (kept where that lowers its cost).

    The two shape the fin's response alike, and the valley one screen finds is often the
    other's start: on held-out 6037 and 7056 (0.064- and 0.074-s servo lags) the lag's screens
    ended at tau 0.018 s, far below the delay's 0.064 s, and the delay was named alone."""
    by_name = {c.name: c for c in judged if c.name in TIMING_EFFECTS and c.fit is not None and c.effect is not None}
    if len(by_name) != 2:
        return
    threshold = ctx.alpha / max(len(judged), 1)
    if not any(c.p_value < threshold and not _degenerate(c, ctx) for c in by_name.values()):
        return
    # a second pass from each fit the first improved: the other may gain from its new time
    # (held-out 21069: the lag, started at the delay's 0.025 s, reached 0.037 s and LR 138;
    # the delay, started at the lag's old 0.025 s, stayed at LR 106; from 0.037 s: 145)
    improved = _cross_start_once(ctx, state, by_name, set(TIMING_EFFECTS))
    if improved:
        _cross_start_once(ctx, state, by_name, improved)


def _cross_start_once(ctx: _Context, state: _Selection, by_name: dict[str, Candidate], sources: set[str]) -> set[str]:
    """One pass of :func:`_cross_start_timing`, started from the fits named in ``sources``:
    the names of the fits it improved."""
    finish = ctx.with_iterations(ctx.candidate_iterations)
    jobs, targets = [], []
    for name, other in (('actuator_lag', 'actuator_delay'), ('actuator_delay', 'actuator_lag')):
        source, target = by_name[other], by_name[name]
        if other not in sources or _degenerate(source, ctx):
            continue
        model = state.model.with_effects([target.effect])
        values = {n: v for n, v in zip(source.fit.parameter_names, source.fit.values) if n in model.parameter_names}
        start = model.parameter_vector({**values, TIMING_EFFECTS[name]: abs(source.fit.value(TIMING_EFFECTS[other]))})
        free = [n for n in target.fit.free if n in model.parameter_names]
        jobs.append((model, ctx.records, start, source.fit.initial_states, finish, free))
        targets.append(target)
    improved: set[str] = set()
    for target, outcome in zip(targets, ctx.submit(_refit_or_why, jobs)):
        fit = _result(outcome)
        if isinstance(fit, FitResult) and _better_refit(target, fit):
            _judge(target, fit, state.current, ctx.records, state.scan_trials)
            improved.add(target.name)
    return improved


def _round_best(ctx: _Context, state: _Selection, judged: list[Candidate],
                strict: bool) -> tuple[Candidate | None, list[Candidate], list[Candidate]]:
    """:func:`_best_significant` of the round, and its candidates; a searched frequency is
    the best only once every other candidate was at its best, a constant offset once all
    three offsets were (:func:`_finish_rivals`)."""
    best, significant = _best_significant(ctx, state, judged, strict)
    if best is None:
        return best, significant, judged
    if best.effect is not None and best.effect.scanned is not None:
        rivals = None  # all of them
    elif best.name in CONSTANT_OFFSETS:
        # the three offsets are told apart by the likelihood each reaches at its best, not
        # by which screen happened to find its valley (held-out 18121, 18128, 18161)
        rivals = CONSTANT_OFFSETS
    else:
        return best, significant, judged
    judged = _finish_rivals(ctx, state, judged, among=rivals)
    best, significant = _best_significant(ctx, state, judged, strict)
    return best, significant, judged


def _best_significant(ctx: _Context, state: _Selection, judged: list[Candidate],
                      strict: bool = False) -> tuple[Candidate | None, list[Candidate]]:
    """The best candidate passing the Bonferroni test with sane parameters, and all that
    pass (a refused servo lag among them: see below).  ``strict`` (the round behind an
    effect that left the residual white): only converged fits whose BIC improves on the
    current fit's by more than :data:`STRONG` pass."""
    # the likelihood-ratio test alone decides: BIC's penalty (ln N per parameter) refused
    # four-parameter effects that the test finds at p < 1e-4 in long logs (tuning cases
    # 136 and 162: quadratic_drag at LR 24-27, missed); BIC still orders and judges aliases
    passing = _passing_the_test(ctx, judged)
    if strict:
        passing = [c for c in passing if c.fit.converged and c.bic < state.summary.bic - STRONG]
    significant = [c for c in passing if not _degenerate(c, ctx)]
    drift = _unrivalled_drift(ctx, passing, significant)
    significant += drift
    if not significant:
        return None, []
    best = min(significant, key=lambda c: (c.p_value, c.bic))
    # a servo fitted too fast for the integrator is refused, but it still says that the
    # fins' timing is off: it stays among the aliases of a delay (a negative delay does not)
    return best, [c for c in passing if c.name == 'actuator_lag' or any(c is d for d in drift) or not _degenerate(c, ctx)]


def _unrivalled_drift(ctx: _Context, passing: list[Candidate], significant: list[Candidate]) -> list[Candidate]:
    """The strongest periodic disturbance slower than the record (a drift over it, refused
    as degenerate) when no sane candidate comes within the contention margin of its -2 log
    likelihood: the drift is then what the data show, and it is reported as one (held-out
    14017, 6.9 s: a 21-s "wave" at LR 580 was refused and a quadratic drag at LR 275 named);
    otherwise none (an offset or trend near it stands for it)."""
    slow = [c for c in passing if c.name == 'periodic_disturbance' and _degenerate(c, ctx)
            and c.fit.value('omega_wave') != 0.0]
    if not slow:
        return []
    drift = max(slow, key=lambda c: c.statistic)
    # each statistic is the current fit's -2 log L less the candidate's: compared on that scale
    if any(_in_contention(-c.statistic, -drift.statistic, 0.0) for c in significant):
        return []
    return [drift]


def _passing_the_test(ctx: _Context, judged: list[Candidate]) -> list[Candidate]:
    """The round's fitted candidates whose likelihood-ratio p-value is below alpha / (the round's candidates)."""
    threshold = ctx.alpha / max(len(judged), 1)
    return [c for c in judged if c.fit is not None and c.p_value < threshold]


def _note_anti_damping(ctx: _Context, state: _Selection, judged: list[Candidate]) -> None:
    """Say which drag of the round passed the test but was refused for damping with the wrong sign."""
    for c in _passing_the_test(ctx, judged):
        terms = _anti_damping(c.fit) if c.name == 'quadratic_drag' else []
        if terms:
            state.notes.append(f'{c.name} (LR {c.statistic:.3g}) refused: {", ".join(terms)} would add '
                               'energy to the motion a drag opposes - it stands for another effect')


def _note_short_of_strong(ctx: _Context, state: _Selection, judged: list[Candidate]) -> None:
    """Say which candidates of a round behind a whitening effect passed the test but not
    the :data:`STRONG` bar: they are not named, but the user should know (held-out
    14067: an elevator bias at p 3e-4 beside a servo lag, BIC 6 lower, was the truth)."""
    short = sorted((c for c in _passing_the_test(ctx, judged) if c.fit.converged and not _degenerate(c, ctx)),
                   key=lambda c: c.p_value)
    chosen = ', '.join(e.name for e in state.chosen)
    for c in short:
        state.notes.append(f'{c.name} beside {chosen} passes the test (LR {c.statistic:.3g}, p = {c.p_value:.2g}) but lowers '
                           f'BIC by {state.summary.bic - c.bic:.1f}, short of the {STRONG:g} asked for behind a white '
                           'residual: not named; more data would tell')


def _from_other_starts(ctx: _Context, state: _Selection, model: PitchPlaneModel, fit: FitResult) -> FitResult:
    """On records shorter than :data:`SHORT_RECORD`, the lowest cost of ``fit`` and of
    ``model`` refitted from :data:`SHORT_STARTS` starts spread around it (elsewhere ``fit``);
    ``fit`` is kept as ``state.left_valley`` where another start did better."""
    state.left_valley = None
    if ctx.duration >= SHORT_RECORD:
        return fit
    fits = [f for f in map(_result, ctx.submit(_refit_or_why, _spread_jobs(ctx, model, fit))) if isinstance(f, FitResult)]
    best = min([fit, *fits], key=lambda f: f.cost)
    if best is not fit:
        state.left_valley = fit
    return best


def _candidates_from_other_starts(ctx: _Context, state: _Selection, judged: list[Candidate]) -> None:
    """On records shorter than :data:`SHORT_RECORD`, every candidate refitted from
    :data:`SHORT_STARTS` starts spread around its fit, and judged by the lowest cost."""
    if ctx.duration >= SHORT_RECORD:
        return
    owners, jobs = [], []
    for cand in judged:
        if cand.fit is not None:
            model = state.model.with_effects([cand.effect])
            more = _spread_jobs(ctx, model, cand.fit)
            if state.left_valley is not None:
                # the valley the spread starts left can be the effect's way in (pool case 14046, 12 s: a
                # quadratic drag at LR 110 from the first base fit, 6.6 from the better one)
                values, free = _start_within(model, cand.fit, state.left_valley)
                more.append((model, ctx.records, model.parameter_vector(values), state.left_valley.initial_states,
                             ctx.options, free))
            owners += [cand] * len(more)
            jobs += more
    for cand, outcome in zip(owners, ctx.submit(_refit_or_why, jobs)):
        fit = _result(outcome)
        if isinstance(fit, FitResult) and fit.cost < cand.cost:
            _judge(cand, fit, state.current, ctx.records, state.scan_trials)


def _spread_jobs(ctx: _Context, model: PitchPlaneModel, fit: FitResult) -> list[tuple]:
    """:func:`_refit_or_why` jobs of ``model`` from :data:`SHORT_STARTS` starts: ``fit``'s
    values with each free one scaled by 1 + :data:`START_SPREAD` times a normal draw."""
    values, free = _start_within(model, fit)
    rng = np.random.default_rng(0)  # the same starts on every run: a diagnosis is repeatable
    jobs = []
    for _ in range(SHORT_STARTS):
        start = {**values, **{n: values[n] * (1.0 + START_SPREAD * rng.standard_normal()) for n in free}}
        jobs.append((model, ctx.records, model.parameter_vector(start), fit.initial_states, ctx.options, free))
    return jobs


def _rebase(ctx: _Context, state: _Selection, best: Candidate, n_candidates: int) -> bool:
    """Was it the effect, or did the refit only find a better optimum of the current model?

    The current model is refitted from the candidate's values without the effect; if that
    explains the data as well (the effect's LR against it not significant), it replaces the
    current fit and the round is repeated (it does not use up an effect)."""
    rebased = _refit_without(best, state.current, state.model, ctx.records, ctx.options, ctx.screen_iterations,
                             ctx.candidate_iterations)
    if rebased is None or not rebased.cost < state.current.cost:
        return False
    scanned = best.effect is not None and best.effect.scanned is not None
    test = likelihood_ratio(rebased, best.fit, ctx.records, len(best.parameters), scanned, state.scan_trials)
    if test.p_value < ctx.alpha / max(n_candidates, 1):
        return False
    state.current, state.summary = rebased, ctx.summary(rebased)
    if not state.chosen:
        state.base, state.before = state.current, state.summary
    return True


def _finish_chosen(ctx: _Context, state: _Selection, best: Candidate) -> None:
    """The chosen effect's fit, stopped by its iteration cap, continued (:func:`_continued`)."""
    if best.fit is None:
        return
    fit = _continued(ctx, state.model.with_effects([best.effect]), best.fit)
    if fit is not best.fit:
        _judge(best, fit, state.current, ctx.records, state.scan_trials)


def _continued(ctx: _Context, model: PitchPlaneModel, fit: FitResult) -> FitResult:
    """``fit`` of ``model``, where its iteration cap stopped it, continued with
    :data:`FINISH_CHOSEN` times as many iterations (the continuation where it lowers the cost)."""
    # only a fit cut off by its cap: a stalled one would not move further
    if fit.converged or not stopped_by_iteration_limit(fit.message):
        return fit
    try:
        longer = _refit_within(model, fit, ctx.records, ctx.options, max_iterations=FINISH_CHOSEN * ctx.candidate_iterations)
    except SysidError:
        return fit
    return longer if longer.cost <= fit.cost else fit


def _accept(ctx: _Context, state: _Selection, best: Candidate, significant: list[Candidate],
            judged: list[Candidate]) -> None:
    """Add ``best`` to the model, with the candidates the data cannot tell from it as its alternatives."""
    state.chosen.append(best.effect)
    if best.name == 'periodic_disturbance' and _degenerate(best, ctx):  # a drift (_unrivalled_drift)
        state.notes.append(f'{best.name}: a period of {2 * math.pi / abs(best.fit.value("omega_wave")):.3g} s, longer than'
                           f' the record ({ctx.duration:.3g} s): a slow drift over the record, not a wave it can resolve')
    state.alternatives[best.name] = _aliases(ctx, state, best, significant, judged)
    state.model = state.model.with_effects([best.effect])
    state.current = _from_other_starts(ctx, state, state.model, best.fit)
    state.summary = ctx.summary(state.current)
    state.accepted.append(state.current)


def _aliases(ctx: _Context, state: _Selection, best: Candidate, significant: list[Candidate],
             judged: list[Candidate]) -> list[str]:
    """The candidates of ``best``'s round that the data cannot tell from it, best BIC first:
    significant ones :func:`_indistinguishable` from it (or a lag and a delay both below
    the row interval), and ones short of the test as near whose BIC is still below the
    current model's.

    The test's threshold falling between two such candidates is chance, not evidence
    (held-out 19021, 8.5 s: a buoyancy offset at LR 10.3 named, an elevator bias at 9.7
    under the threshold of 10.1 and its BIC 0.6 higher, was the truth; 19175: a delay at
    15.8 named, the true servo lag at 10.0)."""
    names: list[str] = []
    for c in sorted((c for c in judged if c.fit is not None and math.isfinite(c.bic)), key=lambda c: c.bic):
        if c.name == best.name or c.name in names:
            continue
        near = _indistinguishable(ctx, best, c) and not _degenerate(c, ctx)
        if any(c is s for s in significant):
            alias = near or _below_resolution(ctx, best, c)
        else:
            alias = near and c.bic < state.summary.bic
        if alias:
            names.append(c.name)
    return names


def _indistinguishable(ctx: _Context, best: Candidate, other: Candidate) -> bool:
    """Can the data not tell ``other`` from ``best``: a BIC within :data:`BIC_INDISTINGUISHABLE`,
    or one whose Vuong statistic (how many standard errors ``best``'s BIC is the lower) is
    short of the normal quantile at 1 - alpha, the level every effect is claimed at?

    A fixed BIC margin ignores how much the two models' predictions differ: held-out 23684
    (89 s): a pitch-sensor bias (the truth) 6.8 above a buoyancy offset, 1.2 standard errors;
    23666 (17 s): a servo lag (the truth) 6.8 above a delay, 1.9 standard errors."""
    if other.bic - best.bic < BIC_INDISTINGUISHABLE:
        return True
    return vuong_statistic(best.fit, other.fit, ctx.records) < ndtri(1 - ctx.alpha)


def _eliminate(ctx: _Context, state: _Selection) -> None:
    """Backward elimination once two or more effects were chosen: an effect chosen early
    can stand in for one found later (a delay taken for part of a quadratic drag), and
    is dropped, weakest first, while the model without it (refitted, or fitted in a
    round before: :func:`_likeliest_known`) is no worse by the likelihood-ratio test at
    alpha / (library size)."""
    threshold = ctx.alpha / max(len(ctx.pool), 1)
    untested: set[str] = set()
    while len(state.chosen) >= 2:
        models = [ctx.base_model.with_effects([x for x in state.chosen if x is not e]) for e in state.chosen]
        jobs = [(m, ctx.records, state.current, ctx.options, ctx.candidate_iterations, state.base) for m in models]
        tests = []
        for e, m, outcome in zip(state.chosen, models, ctx.submit(_refit_reduced, jobs)):
            fit = _likeliest_known(m, _result(outcome), state, ctx.records)
            if isinstance(fit, FitResult):
                test = likelihood_ratio(fit, state.current, ctx.records, len(e.parameter_names), e.scanned is not None,
                                        state.scan_trials)
                tests.append((test.p_value, e, m, fit))
            elif e.name not in untested:
                untested.add(e.name)
                why = fit.split('; initial set')[0]  # the start's values are in the fit's own message
                state.notes.append(f'{e.name} kept untested: the fit without it failed ({why})')
        if not tests:
            return
        p_value, weakest, model, fit = max(tests, key=lambda t: t[0])
        if p_value < threshold:
            return
        # the fit left is the one reported: not one its cap cut short (held-out 23534, 72 s at
        # 5 Hz: the drag's fit from the user's start still falling after 100 iterations)
        fit = _continued(ctx, model, fit)
        state.chosen.remove(weakest)
        state.alternatives.pop(weakest.name, None)
        state.current, state.model, state.summary = fit, model, ctx.summary(fit)
        kept = ', '.join(e.name for e in state.chosen)
        state.notes.append(f'{weakest.name} dropped: not significant once {kept} was added (p = {p_value:.2g})')


def _likeliest_known(model: PitchPlaneModel, refit: FitResult | str, state: _Selection,
                     recs: Sequence[Record]) -> FitResult | str:
    """``refit`` of ``model``, or an earlier fit of that model (the current one when an
    effect was added, a candidate's of a round) where it is likelier, or where ``refit``
    failed (``refit``'s reason when there is none): the test is against the best the
    selection found (pool case 133: the fit without a second effect diverged from the fit
    with it, while the round before had fitted that model)."""
    names = tuple(model.parameter_names)
    known = [f for f in [*state.accepted, *(c.fit for c in state.evidence)]
             if f is not None and tuple(f.parameter_names) == names]
    if isinstance(refit, FitResult):
        known.append(refit)
    return min(known, key=lambda f: minus_two_log_likelihood(f, recs)) if known else refit


def _refit_reduced(model: PitchPlaneModel, recs: Sequence[Record], current: FitResult, options: Mapping[str, object],
                   iterations: int, base: FitResult) -> FitResult | str:
    """``model`` (the current one less an effect) refitted from the current fit, or, where
    that diverges (coefficients bent to the dropped effect: held-out 15050's pitch leaves its
    range without the elevator bias), from the base fit's coefficients and initial states
    with the current values of the effects kept; or why both failed."""
    try:
        return _refit_within(model, current, recs, options, max_iterations=iterations)
    except SysidError as err:
        first = str(err)
    values, free = _start_within(model, current, base)
    try:
        return _refit_from(model, recs, model.parameter_vector(values), base.initial_states, options, free=free,
                           max_iterations=iterations)
    except SysidError:
        return first


def _verdict(ctx: _Context, state: _Selection) -> Diagnosis:
    """Adequate, explained or unexplained, with what to beware of."""
    notes = list(state.notes)
    if not state.chosen and state.summary.white:
        verdict = 'adequate'
    else:
        # effects that help but leave the residual coloured do not explain it, nor does a
        # fit that stopped before converging
        verdict = 'explained' if state.chosen and state.summary.white and state.current.converged else 'unexplained'
    if state.chosen and not state.current.converged:
        notes.append(f'the fit with {", ".join(e.name for e in state.chosen)} did not converge ({state.current.message})')
    absorbed = _absorbed(ctx, state)
    if absorbed and verdict != 'unexplained':
        # the two that would bias most (all of them are in Diagnosis.absorbed)
        worst = sorted(absorbed, key=lambda a: -max(a.shift))[:2]
        listed = '; '.join(f'{a.effect} -> ' + ', '.join(f'{c} {v:.0f}' for c, v in list(zip(a.coefficients, a.shift))[:3])
                           for a in worst) + (f' (and {len(absorbed) - 2} more)' if len(absorbed) > 2 else '')
        notes.append(f'absorbed effects (a size too small to detect would move these by the standard errors given): {listed}'
                     ' - hold them at known values, or give priors, to test for it')
    return Diagnosis(verdict, state.chosen, state.base, state.current, state.before, state.summary, state.evidence,
                     state.model, ctx.records, state.alternatives, '; '.join(notes), absorbed, ctx.weights,
                     state.scan_trials or frequency_trials(ctx.records))


def _absorbed(ctx: _Context, state: _Selection) -> list[Absorption]:
    """Library effects not in the model that the final fit's free parameters can mimic."""
    found = []
    for effect in _candidate_effects(ctx.pool, state.summary, state.model.effects):
        if effect.name in {a.effect for a in found}:
            continue
        # the size that would not be found: the LR at the Bonferroni level of a round
        undetectable = float(chdtri(len(effect.parameter_names), ctx.alpha / max(len(ctx.pool), 1)))
        try:
            a = absorption(state.model.with_effects([effect]), state.current, ctx.records, effect, ctx.weights, undetectable)
        except SysidError:
            continue
        if a.absorbed:
            found.append(a)
    return found


# ---------------------------------------------------------------------------- steps' helpers
#: The library's constant offsets: a fin zero, a pitch-sensor zero and a weight-buoyancy
#: difference each shift the trim, and with the coefficients free one fit can find
#: another's valley first
CONSTANT_OFFSETS = ('elevator_bias', 'pitch_sensor_bias', 'buoyancy_offset')

#: Effects that shape the fin's response in time: below the log's row interval the
#: product represents both only approximately (the delay as an average over each RK4
#: step, the servo by RK4), so the likelihood difference between them there is the models'.
TIMING_EFFECTS = {'actuator_lag': 'tau_servo', 'actuator_delay': 'delay'}


def _below_resolution(ctx: _Context, chosen: Candidate, other: Candidate) -> bool:
    """Are ``chosen`` and ``other`` a servo lag and a delay both fitted shorter than the log's row interval?"""
    if {chosen.name, other.name} != set(TIMING_EFFECTS) or chosen.fit is None or other.fit is None:
        return False
    interval = max(float(np.median(np.diff(r.time))) for r in ctx.records if r.time.size > 1)
    return all(abs(c.fit.value(TIMING_EFFECTS[c.name])) < interval for c in (chosen, other))


def _degenerate(candidate: Candidate, ctx: _Context) -> bool:
    """A parameter value that makes the effect another one, or none: a 'wave' longer than
    the record is a bias or trend; a servo much faster than the integrator step is a delay;
    a negative delay has the fins act on a command not yet issued."""
    fit = candidate.fit
    if fit is None:
        return False
    if candidate.name == 'periodic_disturbance':
        omega = abs(fit.value('omega_wave'))
        return omega == 0.0 or 2 * math.pi / omega > ctx.duration
    if candidate.name == 'actuator_lag':
        return fit.value('tau_servo') < LAG_BELOW_STEP * float(ctx.options.get('max_step', 0.05))
    return _impossible(candidate.name, fit)


def _impossible(name: str, fit: FitResult) -> bool:
    """A value no vehicle has: a negative delay (the fins acting on a command not yet
    issued; tuning cases 87 and 186, one more round after a whitening effect: -0.038 and
    -0.005 s at LR 33 and 14 beside the right effect, where the truth had no delay), or a
    drag that damps with the wrong sign (:data:`ANTI_DAMPING_SE`)."""
    if name == 'actuator_delay':
        return fit.value('delay') < 0.0
    if name == 'quadratic_drag':
        return bool(_anti_damping(fit))
    return False


def _anti_damping(fit: FitResult) -> list[str]:
    """The drag's damping terms fitted above zero by more than :data:`ANTI_DAMPING_SE` standard errors."""
    out = []
    # a user's own effect may take the library's name with other parameters: nothing to check
    for term in (t for t in DAMPING_TERMS if t in fit.parameter_names):
        i = fit.parameter_names.index(term)
        value, std = float(fit.values[i]), float(fit.std[i])
        if math.isfinite(std) and value > ANTI_DAMPING_SE * std:
            out.append(f'{term} = {value:+.3g} +- {std:.2g}')
    return out


def _result(outcome):
    """The value of a future from :meth:`_Context.submit`, or the value itself."""
    return outcome.result() if isinstance(outcome, Future) else outcome


def _candidate_effects(pool: Sequence[str | Effect], summary: Summary | None, chosen: Sequence[Effect],
                       scanned: Sequence[float] = ()) -> list[Effect]:
    """The effects to try: library names made into effects, the periodic disturbance once
    per output's spectral peak and per ``scanned`` frequency (the best fit stands for the
    effect), chosen ones left out, and so is an effect with a chosen one's parameter (it
    is that effect again, and the model refuses two of a name)."""
    effects: list[Effect] = []
    for spec in pool:
        if isinstance(spec, Effect):
            effects.append(spec)
        elif spec == 'periodic_disturbance':
            starts = _peak_omegas(summary)
            starts += [w for w in scanned if all(abs(w - v) > 0.05 * v for v in starts)]
            effects.extend(make_effect(spec, omega=w) for w in starts)
        else:
            effects.append(make_effect(spec))
    used = {e.name for e in chosen}
    taken = {n for e in chosen for n in e.parameter_names}
    return [e for e in effects if e.name not in used and not taken & set(e.parameter_names)]


#: The periodic disturbance is refitted from this many of the frequency scan's largest
#: peaks, one frequency resolution 2 pi / T apart, each dropping the cost by at least
#: :data:`SCAN_PEAK_FRACTION` of the largest: the scan is linearised about the current fit,
#: and on a short log with the coefficients free it can be flat over a band, its best
#: frequency not the wave's (pool case 87, 7.9 s: the wave refitted from it ended at 2.9
#: rad/s at LR 43 and a drag was named; from another peak it reaches 0.52 rad/s, the
#: truth's 0.46, at LR 164; 16011: 2.32 for 1.75 rad/s, and a drag filled what it left);
#: the refits' likelihood decides between the peaks
SCAN_PEAKS = 3
SCAN_PEAK_FRACTION = 0.8


def _scanned_frequency(ctx: _Context, state: _Selection) -> list[float]:
    """The periodic disturbance's best frequencies by the matched filter
    (:func:`~vehicle_sysid.core.effect_directions.periodic_scan`) on a grid from one
    period per record to the measurements' Nyquist rate (at most 10 rad/s), spaced at a
    quarter of the record's frequency resolution 2 pi / T: its :data:`SCAN_PEAKS` largest
    peaks; none when it is not a candidate."""
    if 'periodic_disturbance' not in ctx.pool or any(e.name == 'periodic_disturbance' for e in state.chosen):
        return []
    spacing = min(float(np.median(np.diff(r.time[np.isfinite(r.measurements).any(axis=1)]))) for r in ctx.records)
    low, high = 2 * math.pi / ctx.duration, min(math.pi / spacing, 10.0)
    if not high > low:
        return []
    grid = np.arange(low, high, 0.5 * math.pi / ctx.duration)
    draws = NULL_DRAWS if state.scan_trials is None else 0
    # each output weighted by its residual's precision, as the likelihood ratio weights it
    # (a drop is then in the statistic's units, so the draws say what statistic to expect)
    precision = tuple(n / ss if ss > 0 else w for (ss, n), w in zip(output_sums(state.current, ctx.records), ctx.weights))
    try:
        scan = periodic_scan(state.model, state.current, ctx.records, precision, grid, draws)
    except SysidError:
        return []
    if draws:
        state.scan_trials = _measured_trials(scan.null_statistics, ctx.records, (high - low) * ctx.duration / (2 * math.pi))
    return scan.peaks(2 * math.pi / ctx.duration, SCAN_PEAKS, SCAN_PEAK_FRACTION) or [scan.omega]


def _measured_trials(null_statistics: np.ndarray, records: Sequence[Record], grid_trials: float) -> float:
    """The periodic disturbance's independent tries over the whole band (T / (2 dt) of
    them by count), scaled by how many the scan's white-noise draws show its grid's
    ``grid_trials`` to be worth; never fewer than the count."""
    measured = effective_trials(null_statistics, 4)  # the four amplitudes of each frequency
    factor = measured / grid_trials if math.isfinite(measured) and grid_trials > 0 else 1.0
    return max(factor, 1.0) * frequency_trials(records)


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


def _peak_omegas(summary: Summary | None) -> list[float]:
    """Angular frequencies (rad/s) of the residual spectra's peaks, least white output first,
    without near-duplicates (within 0.1 rad/s); none before a residual exists."""
    if summary is None:
        return []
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
        m2ll_screened, m2ll_cand, m2ll_current = (minus_two_log_likelihood(f, recs) for f in (screened, cand.fit, current))
        if screened.converged or not _in_contention(m2ll_screened, m2ll_cand, m2ll_current):
            return screened
        return _refit_from(current_model, recs, screened.values, screened.initial_states, options, max_iterations=candidate_iterations)
    except SysidError:
        return None


def _refit_or_why(model: PitchPlaneModel, recs: Sequence[Record], values: np.ndarray, initial_states: Sequence[np.ndarray],
                  options: Mapping[str, object], free: Sequence[str]) -> FitResult | str:
    """:func:`_refit_from` with ``free``, or why it failed (for the worker processes)."""
    try:
        return _refit_from(model, recs, values, initial_states, options, free=list(free))
    except SysidError as err:
        return str(err)


def _refit_from(model: PitchPlaneModel, recs: Sequence[Record], values: np.ndarray, initial_states: Sequence[np.ndarray],
                options: Mapping[str, object], **overrides: object) -> FitResult:
    """``model`` fitted over the whole records (no continuation stages) from ``values`` and
    these initial states, with ``overrides`` of the estimator ``options``."""
    started = [r.with_initial_state(x0) for r, x0 in zip(recs, initial_states)]
    return OutputErrorEstimator(model, **{**options, 'horizons': None, **overrides}).fit(started, values)


def _refit_within(model: PitchPlaneModel, fit: FitResult, recs: Sequence[Record], options: Mapping[str, object],
                  **overrides: object) -> FitResult:
    """``model`` refitted from ``fit``: its values and initial states, free as in it (the
    free parameters ``model`` has; the rest of ``fit.free`` are initial states)."""
    values, free = _start_within(model, fit)
    return _refit_from(model, recs, model.parameter_vector(values), fit.initial_states, options, free=free, **overrides)


def _start_within(model: PitchPlaneModel, fit: FitResult,
                  other: FitResult | None = None) -> tuple[dict[str, float], list[str]]:
    """``fit``'s values of ``model``'s parameters (``other``'s where it has them), and which
    of them were free in ``fit``."""
    values = {n: v for n, v in zip(fit.parameter_names, fit.values) if n in model.parameter_names}
    if other is not None:
        values.update((n, v) for n, v in zip(other.parameter_names, other.values) if n in values)
    return values, [n for n in fit.free if n in model.parameter_names]


def _judge(cand: Candidate, fit: FitResult, current: FitResult, recs: Sequence[Record], trials: float | None) -> None:
    """Fill in the candidate's likelihood-ratio statistic, p-value, cost and BIC from ``fit``
    (a searched frequency counted as ``trials`` tries; None: T / (2 dt))."""
    scanned = cand.effect is not None and cand.effect.scanned is not None
    test = likelihood_ratio(current, fit, recs, len(cand.parameters), scanned, trials)
    cand.statistic, cand.p_value = test.statistic, test.p_value
    cand.cost, cand.bic, cand.fit, cand.message = fit.cost, bic(fit, recs), fit, fit.message


def _warm_refit(effect: Effect, current: FitResult, current_model: PitchPlaneModel, recs: Sequence[Record],
                options: Mapping[str, object], free: Sequence[str], weights: tuple[float, float],
                effect_start: Mapping[str, float] | None) -> tuple[float, FitResult | str]:
    """The residual's correlation with the effect's directions, and the current model with
    ``effect`` fitted from the current fit (effect parameters at ``effect_start``, default
    their defaults), or why that failed."""
    model = current_model.with_effects([effect])
    try:
        corr = residual_correlation(model, current, recs, effect, weights)
    except SysidError:
        corr = float('nan')
    warm = model.parameter_vector({**dict(zip(current.parameter_names, current.values)), **(effect_start or {})})
    try:
        return corr, _refit_from(model, recs, warm, current.initial_states, options, free=list(free))
    except SysidError as err:
        return corr, str(err)


def _cold_refit(effect: Effect, current_model: PitchPlaneModel, earlier: Mapping[str, float], recs: Sequence[Record],
                options: Mapping[str, object], free: Sequence[str], cold_start: Mapping[str, float]) -> FitResult | str:
    """The current model with ``effect`` fitted from the user's start, with ``earlier``
    values of other parameters (effects of earlier rounds as fitted, or the effect's own
    starting point), or why that failed."""
    model = current_model.with_effects([effect])
    cold = model.parameter_vector({**dict(cold_start), **earlier})
    try:
        return OutputErrorEstimator(model, **{**options, 'free': list(free)}).fit(recs, cold)
    except SysidError as err:
        return str(err)


def _candidate_from(effect: Effect, round_no: int, corr: float, outcomes: Sequence[FitResult | str], current: FitResult,
                    recs: Sequence[Record], trials: float | None) -> Candidate:
    """A candidate judged by the better of its refits (from the current fit, from the user's start).

    Both are needed: the current fit has bent its coefficients to mimic the missing
    effect, and there the effect's direction can be flat (an undeclared delay or servo
    lag is found only from the user's start), while from the user's start an effect can
    fail to reach what the current fit already learnt (an undeclared quadratic drag is
    found only from the current fit).
    """
    cand = Candidate(effect.name, tuple(effect.parameter_names), corr, float('nan'), 1.0, float('nan'), float('nan'),
                     round_no, None, effect)
    fits = [o for o in outcomes if isinstance(o, FitResult)]
    if fits:
        _judge(cand, min(fits, key=lambda f: f.cost), current, recs, trials)
    else:
        cand.message = '; '.join(o for o in outcomes if isinstance(o, str))
    warm = outcomes[0]
    cand.stuck = not isinstance(warm, FitResult) or _unmoved(effect, likelihood_ratio(current, warm, recs, 1).statistic)
    return cand


def _finish_candidate(cand: Candidate, current: FitResult, current_model: PitchPlaneModel, recs: Sequence[Record],
                      options: Mapping[str, object], trials: float | None) -> Candidate:
    """Refit a screened candidate to convergence from where its screening stopped."""
    try:
        fit = _refit_within(current_model.with_effects([cand.effect]), cand.fit, recs, options)
    except SysidError:
        return cand  # judged where the screening stopped
    if fit.cost <= cand.cost:
        _judge(cand, fit, current, recs, trials)
    return cand


def _summary(result: FitResult, records: Sequence[Record], max_lag: int, alpha: float) -> Summary:
    """Error measures of ``result``; whiteness judged against white noise projected as the fit projects it."""
    residuals, rms, q, lags = {}, {}, {}, {}
    for o, name in enumerate(OUTPUTS):
        e_parts, u_parts, dts = [], [], []
        for rec, tr in zip(records, result.trajectories):
            meas = rec.measurements[:, o]
            ok = np.isfinite(meas)
            e_parts.append(meas[ok] - tr.outputs[ok, o])
            u_parts.append(rec.elevator[ok])
            if ok.sum() > 1:
                dts.append(float(np.median(np.diff(rec.time[ok]))))
        e, u = np.concatenate(e_parts), np.concatenate(u_parts)
        lags[o] = min(max_lag, max(1, e.size // 5))
        analysis = analyse_residual(e, u, dts[0] if dts else 1.0, lags[o])
        residuals[name], rms[name], q[o] = analysis, analysis.rms, analysis.ljung_box
    if result.residual_jacobian is not None and result.row_kind is not None:
        projected = fitted_white_noise_p_values(result.residual_jacobian, result.row_kind, q, lags)
        p_value = {name: projected[o] for o, name in enumerate(OUTPUTS)}
    else:
        p_value = {name: residuals[name].p_value for name in OUTPUTS}
    aic = minus_two_log_likelihood(result, records) + 2 * len(result.free)
    return Summary(result.cost, rms, dict(result.fit_percent), aic, bic(result, records), p_value, residuals, alpha)


def diagnosis_summary(d: Diagnosis) -> dict:
    """The diagnosis as plain numbers and names (picklable, JSON-ready apart from NaN).

    Keys: ``verdict``, ``note``, ``effect``, ``effects``, ``parameters`` (the chosen
    effects' parameters: name -> (value, standard error)), ``cost_before``,
    ``cost_after``, ``alternatives`` (chosen effect -> indistinguishable candidates),
    ``absorbed`` (effect -> coefficients it would bias), ``rms_before`` / ``rms_after``
    and ``whiteness_p_before`` / ``whiteness_p_after`` (per output: pitch in rad, depth
    in m), ``candidates`` (first round: name, statistic, p-value, cost),
    ``frequency_trials`` (the tries a periodic disturbance's search counted as).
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
        'absorbed': {a.effect: list(a.coefficients) for a in d.absorbed},
        'parameters': params,
        'cost_before': float(d.before.cost),
        'cost_after': float(d.after.cost),
        'rms_before': dict(d.before.rms),
        'rms_after': dict(d.after.rms),
        'whiteness_p_before': dict(d.before.p_value),
        'whiteness_p_after': dict(d.after.p_value),
        'candidates': [(c.name, float(c.statistic), float(c.p_value), float(c.cost)) for c in d.candidates if c.round == 1],
        'frequency_trials': float(d.frequency_trials),
    }
