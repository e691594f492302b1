"""Standard errors and confidence intervals of a fit, and what they say about the data.

Three steps, each its own function:

1. :func:`covariance`: the Gauss-Newton sandwich from the exact sensitivities, with each
   output's residual variance estimated separately.
2. :func:`check_linearity`: for each coefficient, the profile cost is estimated at the
   two ends of its linearised interval (the other parameters start on their regression
   on it and take Gauss-Newton steps back to the valley floor).  Where the linearised
   interval is right, the rise there is ``z^2`` residual variances.
3. :func:`profile_interval`: where the check fails, the profile likelihood: the
   coefficient is held at trial values, everything else refitted, and the interval end
   is where the cost has risen by ``z^2`` residual variances (likelihood ratio).  An end
   that no value within ``PROFILE_REACH`` linearised half-widths reaches, or that the
   profile cannot be followed to (see :func:`_profile_reach`), is unbounded.

:func:`determination_verdict` turns the intervals into one line a user can act on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.special import ndtri

from .errors import ModelError, SimulationDiverged
from .problem import Evaluation
from .step_rules import ColumnBlocks, LMSettings, StepOutcome, block_triangles, levenberg_marquardt

__all__ = ['covariance', 'Interval', 'linearised_interval', 'check_linearity', 'profile_interval', 'determination_verdict',
           'relative_half_width', 'LINEARITY_BAND', 'PROFILE_REACH']

Evaluate = Callable[[np.ndarray, bool], Evaluation]

#: the linearised interval is accepted when the cost rise at both its ends is within this
#: band of z^2 (in residual variances); otherwise the profile is computed
LINEARITY_BAND = (0.8, 1.25)
#: a profile searched this many linearised half-widths out without reaching the level is unbounded
PROFILE_REACH = 30.0
#: most profile points per side (approaching a point that could not be had in shorter steps uses them too)
PROFILE_POINTS = 12
#: posterior / prior standard deviation above which a coefficient "stayed at its prior"
PRIOR_HELD = 0.8
#: how close (relative, in sqrt of the cost rise) a profile end must be to the level
PROFILE_TOLERANCE = 0.03
#: most iterations of a profile point's refit continued because it ended unsettled above the interval's level
PROFILE_ITERATIONS_MAX = 200
#: the finer tolerance of such a continued refit; it restarts nearly undamped, since restarted at
#: the usual damping the first step along the valley is so short that its cost change alone
#: stops it again
PROFILE_FINE_TOL = 0.01
PROFILE_FINE_DAMPING = 1e-10
#: shortest step (in linearised half-widths) by which a profile approaches a point it could not fly
PROFILE_MIN_STEP = 0.02
#: a profile point this many times the level (in sqrt of the cost rise) is approached in shorter
#: steps as well: the refit jumped to another branch (ten free: from 2.1 to 6249 chi-square units
#: in one step, while the profile at the truth, farther out, was 3.3)
PROFILE_CLIFF = 4.0


def covariance(r: np.ndarray, jac: np.ndarray, output_of_cell: np.ndarray,
               blocks: ColumnBlocks | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covariance, standard errors and correlations of the estimated vector.

    Each output's residual variance is estimated separately (the weights need not be the
    inverse noise variances), giving the sandwich
    ``(J^T J)^-1 J^T diag(s_o^2) J (J^T J)^-1``, which is ``s^2 (J^T J)^-1`` when they are.
    Directions whose singular value is below 1e-12 of the largest get infinite errors.
    Given the Jacobian's ``blocks`` (multiple shooting), the same from the short matrix of
    :func:`~.step_rules.block_triangles`.

    Returns
    -------
    cov : ndarray (n, n)
    std : ndarray (n,)
    corr : ndarray (n, n)
    """
    n_rows, n_free = jac.shape
    dof = max(n_rows - n_free, 1)
    var = np.ones(n_rows)  # prior rows (label 2) have unit variance by construction
    measured = int(np.isin(output_of_cell, (0, 1)).sum())
    for o in (0, 1):
        sel = output_of_cell == o
        if sel.any():
            var[sel] = float(r[sel] @ r[sel]) / (dof * sel.sum() / measured)
    # rank is judged on unit-norm columns: raw columns differ by many orders of magnitude
    norms = np.linalg.norm(jac, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    if blocks is None:
        u, s, vt = np.linalg.svd(jac / norms, full_matrices=False)
        keep = s > 1e-12 * s[0] if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
        # J^+ = D^-1 V S^-1 U^T restricted to determined directions
        pinv = ((vt[keep].T / s[keep]) @ u[:, keep].T) / norms[:, None]
        cov = (pinv * var) @ pinv.T
    else:
        cov, s, vt, keep = _blocked_sandwich(jac / norms, var, blocks)
        cov = cov / np.outer(norms, norms)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not keep.all():
        # parameters touching an undetermined direction have no finite error bar
        loose = np.any(np.abs(vt[~keep]) > 1e-8, axis=0)
        std = np.where(loose, np.inf, std)
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(std, std)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return cov, std, np.clip(corr, -1.0, 1.0)


def _blocked_sandwich(scaled: np.ndarray, var: np.ndarray, blocks: ColumnBlocks) -> tuple[np.ndarray, ...]:
    """The sandwich of :func:`covariance` in the scaled variables, from ``J = Q R``: J^+ =
    R^+ Q^T, so that J^+ diag(var) J^+T = R^+ (Q^T diag(var) Q) R^+T, Q^T diag(var) Q
    block diagonal (each block's k x k, the other rows' variances).  Returns (cov, s, vt, keep)."""
    tri, factors, other = block_triangles(scaled, blocks)
    n = scaled.shape[1]
    # segments shorter than their own columns can leave R fewer rows than columns: zero rows
    # added so that the SVD shows every direction, the undetermined ones too (they add nothing)
    tri = np.vstack([tri, np.zeros((max(n - tri.shape[0], 0), n))])
    u, s, vt = np.linalg.svd(tri, full_matrices=False)
    keep = s > 1e-12 * s[0] if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
    pinv = (vt[keep].T / s[keep]) @ u[:, keep].T  # (n, K): R^+
    cov, row = np.zeros((scaled.shape[1], scaled.shape[1])), 0
    for r0, r1, q in factors:
        k = q.shape[1]
        part = pinv[:, row:row + k]
        cov += part @ (q.T @ (var[r0:r1, None] * q)) @ part.T
        row += k
    rest = pinv[:, row:row + other.size]
    cov += (rest * var[other]) @ rest.T
    return cov, s, vt, keep


@dataclass(frozen=True)
class Interval:
    """A confidence interval of one coefficient.

    Attributes
    ----------
    low, high : float
        Ends (-inf / inf where the data do not bound it).
    method : str
        ``linearised``, ``profile``, or ``none`` (not estimated / undetermined).
    """

    low: float
    high: float
    method: str

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high


def z_value(level: float) -> float:
    """Two-sided standard-normal quantile of a confidence level (1.96 for 0.95)."""
    if not 0 < level < 1:
        msg = f'confidence level must be between 0 and 1, got {level!r}'
        raise ModelError(msg)
    return float(ndtri(0.5 + level / 2))


def linearised_interval(value: float, std: float, z: float) -> Interval:
    if not math.isfinite(std):
        return Interval(-math.inf, math.inf, 'none')
    return Interval(value - z * std, value + z * std, 'linearised')


def _path_point(theta: np.ndarray, cov: np.ndarray, j: int, delta: float) -> np.ndarray:
    """theta with coordinate j moved by ``delta`` and the others by their regression on it."""
    return theta + cov[:, j] / cov[j, j] * delta


def check_linearity(evaluate: Evaluate, theta: np.ndarray, cost: float, cov: np.ndarray, j: int, z: float, s2: float,
                    corrections: int = 2) -> float:
    """Worst ratio (profile cost rise / z^2 s^2) at the two ends of coordinate j's linearised interval.

    At each end, coordinate j is held and the others start on the linearised profile
    path (their regression on it), then take up to ``corrections`` Gauss-Newton steps
    back to the valley floor: in this problem's curved valleys the straight path itself
    rises 25x more than the profile at the same value (measured on 20-s closed-loop
    logs), so only the corrected point says whether the interval is right.  Returns the
    ratio farthest from 1 in log terms (1: the linear approximation holds), inf when a
    simulation at an end diverges.
    """
    half = z * math.sqrt(cov[j, j])
    others = np.array([k for k in range(theta.size) if k != j], dtype=int)
    worst = 1.0
    for sign in (-1.0, 1.0):
        point = _path_point(theta, cov, j, sign * half)
        try:
            rise = (evaluate(point, False).cost - cost) / s2
            for _ in range(corrections):
                if LINEARITY_BAND[0] <= rise / z**2 <= LINEARITY_BAND[1] or not others.size:
                    break
                ev = evaluate(point, True)
                trial = point.copy()
                trial[others] += np.linalg.lstsq(ev.jacobian[:, others], -ev.residuals, rcond=None)[0]
                trial_rise = (evaluate(trial, False).cost - cost) / s2
                if not trial_rise < rise:
                    break
                point, rise = trial, trial_rise
        except (SimulationDiverged, ModelError):
            return math.inf
        ratio = max(rise, 1e-12) / z**2
        if abs(math.log(ratio)) > abs(math.log(worst)):
            worst = ratio
    return worst


def profile_interval(evaluate: Evaluate, theta: np.ndarray, cost: float, cov: np.ndarray, j: int, z: float, s2: float,
                     lo: np.ndarray, hi: np.ndarray, settings: LMSettings, dof: int) -> Interval:
    """Profile-likelihood interval of coordinate j (see the module docstring)."""
    ends = [theta[j] + sign * _profile_reach(evaluate, theta, cost, cov, j, z, s2, lo, hi, settings, dof, sign)
            for sign in (-1.0, 1.0)]
    return Interval(float(ends[0]), float(ends[1]), 'profile')


def _profile_reach(evaluate: Evaluate, theta: np.ndarray, cost: float, cov: np.ndarray, j: int, z: float, s2: float,
                   lo: np.ndarray, hi: np.ndarray, settings: LMSettings, dof: int, sign: float) -> float:
    """Distance from theta[j] to where the profile rises by z^2 s^2 on one side (inf: never, or not followed).

    The profile is followed outwards, each point's refit started from the last point's.
    A point that cannot be had (its start diverges, or its refit stalls above the level;
    see :func:`_profile_point`), or that lies ``PROFILE_CLIFF`` times the level above it
    (a jump to another branch, not a continuous profile), says nothing about the data: it
    is approached again in shorter steps from the last good point.  Treating such points
    as "the data end here" made ten-free profile intervals 30x narrower than the
    Cramer-Rao bound, and they missed the truth in 31 of 57 intervals.  If even a step of
    ``PROFILE_MIN_STEP`` half-widths cannot be had, the profile is not followed further
    and that end is unbounded.  A value beyond the coefficient's bound ends the profile
    at the bound.
    """
    half = z * math.sqrt(cov[j, j])
    limit = (hi[j] - theta[j]) if sign > 0 else (theta[j] - lo[j])
    target = z  # work in sqrt(rise): nearly linear in the distance
    below, above = (0.0, 0.0), None  # (distance, sqrt rise)
    wall = math.inf  # nearest distance whose point could not be had
    delta, warm = min(half, limit), theta
    for _ in range(PROFILE_POINTS):
        rise, warm_next = _profile_point(evaluate, theta, warm, cov, j, sign * delta, lo, hi, settings, dof,
                                         cost + target**2 * s2)
        root = math.inf if rise is None else math.sqrt(max((rise - cost) / s2, 0.0))
        if root > PROFILE_CLIFF * target:
            # not flown, or a jump no continuous profile makes from the last point: the
            # refit left the valley for another branch; approach it in shorter steps
            if delta - below[0] <= PROFILE_MIN_STEP * half:
                return math.inf
            wall = min(wall, delta)
            delta = (below[0] + delta) / 2
            continue
        if abs(root - target) <= PROFILE_TOLERANCE * target:
            return delta
        if root < target:
            below, warm = (delta, root), warm_next
            if delta >= limit:
                return limit
            if delta >= wall:
                wall = math.inf  # flown from this nearer start after all
        else:
            above = (delta, root)
        if above is None:
            if delta >= PROFILE_REACH * half:
                return math.inf
            # extrapolate the square root of the rise linearly, at least doubling, but no
            # farther than a point that could not be flown (retried from this nearer start)
            slope = below[1] / below[0] if below[0] > 0 and below[1] > 0 else 0.0
            delta = min(max(2 * delta, target / slope if slope > 0 else 2 * delta), PROFILE_REACH * half, limit, wall)
        else:
            (d0, r0), (d1, r1) = below, above
            delta = d0 + (d1 - d0) * ((target - r0) / (r1 - r0) if r1 > r0 else 0.5)
    return (below[0] + above[0]) / 2 if above is not None else math.inf


def _profile_point(evaluate: Evaluate, theta: np.ndarray, warm: np.ndarray, cov: np.ndarray, j: int, delta: float,
                   lo: np.ndarray, hi: np.ndarray, settings: LMSettings, dof: int,
                   level: float) -> tuple[float | None, np.ndarray]:
    """Cost with coordinate j held at theta[j] + delta and the rest refitted; None if it cannot be had.

    The start is the last profile point's refit (``warm``), or from the optimum the
    others' regression on coordinate j; if that diverges, the optimum with only j moved.
    A refit from the last point that ends above ``level`` (the interval's cost level), or
    cannot be had, is tried once more from the optimum's regression path, and the lower
    of the two is the profile's value: a profile can have two branches, and following it
    outwards may stay on the higher one (ten free, 200 logs: 3 of the 6 bounded intervals
    that missed the truth missed it that way).  See :func:`_refit_from` for a refit that
    stops short.
    """
    value = theta[j] + delta
    path = _path_point(theta, cov, j, delta)
    if warm is theta:
        cost, full = _refit_from(evaluate, [path, theta.copy()], value, j, lo, hi, settings, dof, level)
        return (cost, full) if full is not None else (None, warm)
    cost, full = _refit_from(evaluate, [warm.copy()], value, j, lo, hi, settings, dof, level)
    if cost is None or cost > level:
        other_cost, other = _refit_from(evaluate, [path], value, j, lo, hi, settings, dof, level)
        if other_cost is not None and (cost is None or other_cost < cost):
            cost, full = other_cost, other
    return (cost, full) if full is not None else (None, warm)


def _refit_from(evaluate: Evaluate, starts: Sequence[np.ndarray], value: float, j: int, lo: np.ndarray, hi: np.ndarray,
                settings: LMSettings, dof: int, level: float) -> tuple[float | None, np.ndarray | None]:
    """(cost, refitted vector) with coordinate j held at ``value``, from the first start that
    can be flown; (None, None) when none can.

    A refit that ends above ``level`` unfinished, or with its Gauss-Newton step promising
    to take it to the level, is continued with a finer tolerance: below the level an
    unfinished refit already shows the profile is below it, above it the refit may only
    be crawling along a flat valley (ten free: stopped by a 0.05 chi-square cost change at
    4.2 units above the optimum, Gauss-Newton promising 5.1; continued, 0.17 in 50
    iterations).  If the continued refit is still unsettled, the point cannot be had.
    Accepting it once the LM says converged, Gauss-Newton's promise notwithstanding,
    bounded Table 1's two profiles on both sides, but on 200 ten-free logs the bounded
    intervals then covered 47 of 57 instead of 51.
    """
    others = np.array([k for k in range(starts[0].size) if k != j], dtype=int)
    for start in starts:
        start[j] = value
        try:
            if not others.size:
                return evaluate(start, False).cost, start
            full, out = _refit_others(evaluate, start, others, lo[others], hi[others], settings, dof)
            if _unsettled(out, level, dof):
                finer = replace(settings, max_iterations=PROFILE_ITERATIONS_MAX, chi2_tol=PROFILE_FINE_TOL,
                                initial_damping=PROFILE_FINE_DAMPING)
                full, out = _refit_others(evaluate, full, others, lo[others], hi[others], finer, dof)
                if _unsettled(out, level, dof):
                    return None, None  # above the level, but not shown to stay there
            return out.evaluation.cost, full
        except (SimulationDiverged, ModelError):
            continue
    return None, None


def _unsettled(out: StepOutcome, level: float, dof: int) -> bool:
    """A refit that ended above ``level`` but might not stay there: unfinished, or its
    Gauss-Newton step still promises to take it to the level or below."""
    cost = out.evaluation.cost
    promised = out.gap_chi2 * cost / (dof + 1)  # gap_chi2 is in the refit's cost / dof units
    return cost > level and (not out.converged or cost - promised <= level)


def _refit_others(evaluate: Evaluate, start: np.ndarray, others: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  settings: LMSettings, dof: int) -> tuple[np.ndarray, StepOutcome]:
    """Refit the coordinates ``others`` from ``start`` (the rest held): the refitted vector and the LM outcome."""

    def sub(t_sub: np.ndarray, jacobian: bool) -> Evaluation:
        full = start.copy()
        full[others] = t_sub
        ev = evaluate(full, jacobian)
        return Evaluation(ev.residuals, None if ev.jacobian is None else ev.jacobian[:, others], ev.trajectories)

    out = levenberg_marquardt(sub, start[others], sub(start[others], True), lo, hi, settings, dof + 1, 0.0)
    full = start.copy()
    full[others] = out.theta
    return full, out


def relative_half_width(interval: Interval, value: float) -> float:
    """Half the interval's width over |value| (inf when unbounded or the value is 0)."""
    width = (interval.high - interval.low) / 2
    if not math.isfinite(width) or value == 0:
        return math.inf
    return abs(width / value)


def determination_verdict(names: Sequence[str], intervals: Sequence[Interval], values: Sequence[float],
                          level: float = 0.95, prior_ratio: Mapping[str, float] | None = None) -> str:
    """One line: which coefficients the data determine, weakly determine, or do not.

    Determined: the interval's half-width is below 20 % of the value; weakly: below 100 %;
    not at all: wider, or unbounded.  A coefficient with a prior whose posterior standard
    error is more than ``PRIOR_HELD`` of the prior's is listed as held by its prior.
    """
    good, weak, none, held = [], [], [], []
    ratios = dict(prior_ratio or {})
    for n, iv, v in zip(names, intervals, values):
        if ratios.get(n, 0.0) > PRIOR_HELD:
            held.append(f'{n} ({ratios[n]:.2f})')
            continue
        rel = relative_half_width(iv, v)
        text = f'{n} to {100 * rel:.2g} %' if math.isfinite(rel) else n
        (good if rel < 0.2 else weak if rel < 1.0 else none).append(text)
    pct = f'{100 * level:g} %'
    parts = []
    if good:
        parts.append(f'these data determine {", ".join(good)} ({pct} half-widths)')
    if weak:
        parts.append(f'weakly: {", ".join(weak)}')
    if none:
        parts.append(f'not at all: {", ".join(none)} (give priors or fix them)')
    if held:
        parts.append(f'held by their priors (posterior / prior std): {", ".join(held)}')
    return '; '.join(parts) if parts else 'nothing estimated'
