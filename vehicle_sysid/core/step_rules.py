"""Step rules of the output-error fit: scaled Levenberg-Marquardt and the paper's Eq. (15).

Both take ``evaluate(theta, jacobian) -> Evaluation`` (:mod:`.problem`) and return a
:class:`StepOutcome`; a trial whose simulation diverges (``SimulationDiverged``) or whose
model is refused (``ModelError``) is a rejected step, never NaN in a result.

Convergence is judged in chi-square units: with ``s^2 = cost / dof`` the residual
variance, the fit has converged when the last step lowered the cost, and the quadratic
model promised it would lower it, by less than ``chi2_tol`` (default 0.01) of ``s^2``,
and a step along the gradient promises less than ``GAP_LIMIT`` (1) of it (a heavily
damped step changes little anywhere).  When no step lowers the cost, the fit has
converged if the gradient promises less than ``chi2_tol``; a fit stopped by the
iteration cap, if the undamped Gauss-Newton step does (a crawl along a curved valley
promises much more).  ``gap_chi2`` reports the Gauss-Newton promise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import ModelError, SimulationDiverged
from .problem import Evaluation

__all__ = ['StepOutcome', 'LMSettings', 'ColumnBlocks', 'levenberg_marquardt', 'paper_rule', 'gauss_newton_gap', 'block_triangles',
           'iteration_limit_message', 'stopped_by_iteration_limit']

_ITERATION_LIMIT = 'maximum of {} iterations reached'


def iteration_limit_message(max_iterations: int) -> str:
    """Why a step rule stopped when it ran out of iterations (still descending)."""
    return _ITERATION_LIMIT.format(max_iterations)


def stopped_by_iteration_limit(message: str) -> bool:
    """A fit's message says it ran out of iterations, not that it stalled or converged."""
    head = _ITERATION_LIMIT.split('{}')[0]
    return message.startswith(head)

Evaluate = Callable[[np.ndarray, bool], Evaluation]
Progress = Callable[[int, float, float], None]
#: ``boundary(theta, gradient)``: the physical margin at theta (positive inside) and, asked, its gradient
Boundary = Callable[[np.ndarray, bool], tuple[float, 'np.ndarray | None']]
_REJECTED = (SimulationDiverged, ModelError)


@dataclass
class StepOutcome:
    """Where a step rule stopped.

    Attributes
    ----------
    theta : ndarray
        Estimated vector at the end.
    evaluation : Evaluation
        Residuals and Jacobian there.
    history : list of float
        Cost after each iteration (index 0: the start).
    iterations : int
    converged : bool
    message : str
        Why it stopped.
    gap_chi2 : float
        Decrease the undamped Gauss-Newton step still promises, in units of the residual
        variance (chi-square units); nan when not computed.
    """

    theta: np.ndarray
    evaluation: Evaluation
    history: list[float] = field(default_factory=list)
    iterations: int = 0
    converged: bool = False
    message: str = ''
    gap_chi2: float = math.nan


@dataclass(frozen=True)
class LMSettings:
    """Levenberg-Marquardt settings (see :class:`~vehicle_sysid.core.estimation.OutputErrorEstimator`)."""

    max_iterations: int = 200
    ftol: float = 1e-6
    xtol: float = 1e-10
    gtol: float = 1e-12
    chi2_tol: float | None = 0.01
    initial_damping: float = 1e-3
    geodesic: bool = False


#: directions of the column-scaled Jacobian below this relative singular value are left out of
#: the Gauss-Newton promise: the data barely determine them, and a step along them is too
#: long for the linear model to hold (5-s windows with ten coefficients free)
GAP_RCOND = 1e-8
#: a fit is not converged while a step along the gradient still promises this many
#: chi-square units: a heavily damped step's small change only says the damping is high
GAP_LIMIT = 1.0


def gauss_newton_gap(ev: Evaluation, dof: int, blocks: ColumnBlocks | None = None) -> float:
    """Cost decrease the undamped Gauss-Newton step predicts, in units of cost / dof.

    Given the Jacobian's ``blocks``, the SVD is taken of :func:`block_triangles`' short
    matrix (the same singular values, a tenth the height on a 2-minute log)."""
    r, jac = ev.residuals, ev.jacobian
    cost = float(r @ r)
    if cost == 0.0:
        return 0.0
    norms = np.linalg.norm(jac, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    scaled, rhs = jac / norms, r
    if blocks is not None:
        scaled, rhs = _block_reduced(scaled, r, blocks)
    u, sv, _ = np.linalg.svd(scaled, full_matrices=False)
    keep = sv > GAP_RCOND * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, dtype=bool)
    promised = float(np.sum((u[:, keep].T @ rhs) ** 2))
    return promised / (cost / max(dof, 1))


def _block_reduced(jac: np.ndarray, r: np.ndarray, blocks: ColumnBlocks) -> tuple[np.ndarray, np.ndarray]:
    """``(R, Q^T r)`` of :func:`block_triangles`: ``Q^T r`` holds all of r that J's columns
    can explain."""
    tri, factors, other = block_triangles(jac, blocks)
    return tri, np.concatenate([*[q.T @ r[r0:r1] for r0, r1, q in factors], r[other]])


def block_triangles(jac: np.ndarray, blocks: ColumnBlocks) -> tuple[np.ndarray, list[tuple[int, int, np.ndarray]], np.ndarray]:
    """``J = Q R`` with Q's columns orthonormal and R short, for a block-sparse ``J``.

    Each block's rows (which touch only its own and the shared columns) are replaced by the
    triangle of their QR, the rows in no block kept as they are, in that order.  R has J's
    singular values and right singular vectors: a 2-minute log's 4900 x 106 Jacobian
    becomes about 450 x 106 (its SVD 34 ms -> a few ms).

    Returns
    -------
    tri : ndarray (K, n_columns)
    factors : per block ``(row_start, row_stop, q)``, q (rows, k) its QR's orthonormal columns
    other : ndarray of int, the rows in no block (R's last rows)
    """
    shared = blocks.shared
    in_block = np.zeros(jac.shape[0], dtype=bool)
    # blocks of one shape (a log's segments mostly are) factorised in one batched call
    shapes: dict[tuple[int, int], list[int]] = {}
    for b, (r0, r1, c0, c1) in enumerate(blocks.blocks):
        in_block[r0:r1] = True
        shapes.setdefault((r1 - r0, c1 - c0), []).append(b)
    qs, tris = [None] * len(blocks.blocks), [None] * len(blocks.blocks)
    for members in shapes.values():
        columns = [np.concatenate([np.arange(*blocks.blocks[b][2:]), shared]) for b in members]
        stacked = np.stack([jac[blocks.blocks[b][0]:blocks.blocks[b][1]][:, cols] for b, cols in zip(members, columns)])
        q, tri = np.linalg.qr(stacked)
        for i, (b, cols) in enumerate(zip(members, columns)):
            reduced = np.zeros((tri.shape[1], jac.shape[1]))
            reduced[:, cols] = tri[i]
            qs[b], tris[b] = q[i], reduced
    factors = [(r0, r1, q) for (r0, r1, _, _), q in zip(blocks.blocks, qs)]
    other = np.flatnonzero(~in_block)
    return np.vstack([*tris, jac[other]]), factors, other


def steepest_descent_gap(ev: Evaluation, dof: int) -> float:
    """Decrease the quadratic model promises along the (column-scaled) gradient, in cost / dof units.

    Unlike the Gauss-Newton step, it does not run along directions the data barely
    determine, so it says whether the point is stationary where the Gauss-Newton
    promise only says how long a valley is.
    """
    r, jac = ev.residuals, ev.jacobian
    cost = float(r @ r)
    if cost == 0.0:
        return 0.0
    norms = np.linalg.norm(jac, axis=0)
    scaled = jac / np.where(norms > 0, norms, 1.0)
    g = scaled.T @ r
    jg = scaled @ g
    denominator = float(jg @ jg)
    if denominator == 0.0:
        return 0.0
    return float(g @ g) ** 2 / denominator / (cost / max(dof, 1))


def _stationary(ev: Evaluation, dof: int, tol: float | None) -> bool:
    return tol is not None and steepest_descent_gap(ev, dof) <= tol


def _at_working_precision(ev: Evaluation, dof: int, data_energy: float, blocks: ColumnBlocks | None = None) -> bool:
    """The Gauss-Newton step promises nothing measurable: round-off of the cost or of the data.

    On noise-free data (simulated logs) the residual variance is itself round-off, so
    chi-square units say nothing; this says the fit is exact to working precision.
    """
    cost = ev.cost
    promised = gauss_newton_gap(ev, dof, blocks) * cost / max(dof, 1)
    return promised <= 1e-10 * cost or cost <= 1e-24 * data_energy or promised <= 1e-20 * data_energy


def levenberg_marquardt(evaluate: Evaluate, theta: np.ndarray, ev: Evaluation, lo: np.ndarray, hi: np.ndarray,
                        settings: LMSettings, dof: int, data_energy: float, progress: Progress | None = None,
                        blocks: ColumnBlocks | None = None, boundary: Boundary | None = None) -> StepOutcome:
    """Scaled LM with Nielsen's damping update, steps from the augmented least-squares system.

    ``D = sqrt(max diag J^T J)`` (Marquardt/More scaling); the step solves
    ``[J; sqrt(lambda) D] d = [-r; 0]`` (no normal equations: the information matrix has
    condition numbers near 1e8, whose square would lose every digit; :class:`_AugmentedSolver`),
    or, given the Jacobian's ``blocks``, by eliminating them (:class:`_BlockSolver`).
    With ``boundary`` (the physical set's margin, :func:`_kept_inside`), a trial that
    leaves the set is first projected back into it.
    """
    s = settings
    history = [ev.cost]
    scale = np.sqrt(np.maximum(np.sum(ev.jacobian**2, axis=0), 1e-300))
    lam, nu = s.initial_damping, 2.0

    judged = ev  # ev, or on the physical set's edge its Jacobian along the edge (_along_edge)
    on_edge = ''  # said after a converged fit's reason where the edge bent its last step

    def done(iteration: int, converged: bool, message: str) -> StepOutcome:
        return StepOutcome(theta, ev, history, iteration, converged, message, gauss_newton_gap(judged, dof, blocks))

    for iteration in range(1, s.max_iterations + 1):
        r, jac, cost = ev.residuals, ev.jacobian, ev.cost
        if cost == 0.0:
            return done(iteration - 1, True, 'exact fit (cost is zero)')
        if np.max(np.abs(jac.T @ r) / scale) <= s.gtol * math.sqrt(cost):
            return done(iteration - 1, True, 'scaled gradient below gtol')
        solver = _AugmentedSolver(jac, scale, r) if blocks is None else _BlockSolver(jac, scale, r, blocks)
        while True:
            step = _damped_step(evaluate, theta, r, jac, solver, lam, scale, s.geodesic)
            trial = np.clip(theta + step, lo, hi)
            unbent = trial
            if boundary is not None:
                trial = _kept_inside(theta, trial, boundary, scale, lo, hi)
            step = trial - theta
            predicted = cost - float(np.sum((r + jac @ step) ** 2))
            small_step = np.linalg.norm(scale * step) <= s.xtol * (np.linalg.norm(scale * theta) + s.xtol)
            try:
                cost_new = evaluate(trial, False).cost
            except _REJECTED:  # divergent or singular trial: rejected
                cost_new = math.inf
            rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
            if rho > 0 and math.isfinite(cost_new):
                break
            if small_step:
                # Nothing lowers the cost.  If even the undamped Gauss-Newton step promises
                # nothing measurable, this is the optimum at working precision; otherwise it
                # is a stall (e.g. against the physical boundary; a point the edge stopped
                # is judged along it).
                if _at_working_precision(judged, dof, data_energy, blocks):
                    return done(iteration - 1, True, f'optimum reached at working precision{on_edge}')
                if _stationary(judged, dof, s.chi2_tol):
                    return done(iteration - 1, True, 'no step lowers the cost and the gradient promises '
                                                     f'less than {s.chi2_tol:g} chi-square units{on_edge}')
                return done(iteration - 1, False, 'stalled: no step of any size lowers the cost')
            lam *= nu
            nu *= 2
            if lam > 1e16:
                converged = _stationary(judged, dof, s.chi2_tol) or _at_working_precision(judged, dof, data_energy, blocks)
                return done(iteration - 1, converged, 'no step lowers the cost (damping exhausted)')
        # Nielsen's update, but leaving damping fast when the quadratic model is good: near
        # the optimum of this ill-conditioned problem a slow decrease costs tens of
        # iterations crawling along the valley.
        lam *= 0.1 if rho > 0.75 else max(1 / 3, 1 - (2 * rho - 1) ** 3)
        nu = 2.0
        theta = trial
        ev = evaluate(theta, True)
        scale = np.maximum(scale, np.sqrt(np.sum(ev.jacobian**2, axis=0)))
        # a point the edge of the physical set stopped is judged by the steps along the edge
        edge = None if trial is unbent else boundary(theta, True)[1]
        judged = ev if edge is None else _along_edge(ev, edge, scale)
        reduction = cost - cost_new
        history.append(ev.cost)
        if progress is not None:
            progress(iteration, ev.cost, lam)
        on_edge = '' if edge is None else ON_EDGE
        if s.chi2_tol is not None:
            if reduction * dof <= s.chi2_tol * ev.cost and predicted * dof <= s.chi2_tol * ev.cost:
                if steepest_descent_gap(judged, dof) <= GAP_LIMIT:
                    return done(iteration, True, f'cost change below {s.chi2_tol:g} chi-square units{on_edge}')
                if _at_working_precision(judged, dof, data_energy, blocks):
                    return done(iteration, True, f'optimum reached at working precision{on_edge}')
        elif reduction <= s.ftol * ev.cost and predicted <= s.ftol * ev.cost:
            return done(iteration, True, f'relative cost reduction below ftol{on_edge}')
        if small_step:
            if s.chi2_tol is not None and not (_stationary(judged, dof, s.chi2_tol)
                                               or _at_working_precision(judged, dof, data_energy, blocks)):
                return done(iteration, False, 'stalled: steps below xtol while the gradient still promises a decrease')
            return done(iteration, True, f'step below xtol{on_edge}')
    out = done(s.max_iterations, False, iteration_limit_message(s.max_iterations))
    if s.chi2_tol is not None and _at_working_precision(judged, dof, data_energy, blocks):
        out.converged, out.message = True, f'optimum reached at working precision{on_edge}'
    elif s.chi2_tol is not None and out.gap_chi2 <= s.chi2_tol:
        out.converged, out.message = True, f'Gauss-Newton promises less than {s.chi2_tol:g} chi-square units more'
    return out


#: A parameter's scale (root of its Jacobian column's sum of squares) at or below this is
#: a column of zeros (the scale's floor is 1e-150).
DEAD_SCALE = 1e-140


@dataclass(frozen=True)
class ColumnBlocks:
    """Where a Jacobian is block-sparse: each ``(row_start, row_stop, col_start, col_stop)``
    names columns (a segment's starting states) that are zero outside those rows; the
    other columns (the model's parameters) may touch every row.  Blocks do not overlap."""

    blocks: tuple[tuple[int, int, int, int], ...]
    n_columns: int

    @property
    def shared(self) -> np.ndarray:
        """The columns in no block."""
        local = np.zeros(self.n_columns, dtype=bool)
        for _, _, c0, c1 in self.blocks:
            local[c0:c1] = True
        return np.flatnonzero(~local)


class _AugmentedSolver:
    """The damped step of one iteration: with ``D`` the column scale, the least squares of
    ``[J; sqrt(lambda) D] d = [-r; 0]`` (the augmented matrix kept for a second right-hand
    side at the same damping, the geodesic acceleration's).  Measured against one SVD of
    ``J D^-1`` per iteration serving every damping: as fast on the Table-1 fit, twice as
    slow on tall Jacobians (a 30-s log's 6 segments: 1.0 ms against 0.58 per solve), and
    LM tries 1-2 dampings per iteration."""

    def __init__(self, jac: np.ndarray, scale: np.ndarray, r: np.ndarray) -> None:
        self.jac, self.scale, self.r = jac, scale, r
        self._aug: tuple[float, np.ndarray] | None = None

    def step(self, lam: float, r: np.ndarray | None = None) -> np.ndarray:
        """The step ``d`` for damping ``lam`` (right-hand side ``-r``; default this iteration's)."""
        r = self.r if r is None else r
        if self._aug is None or self._aug[0] != lam:
            self._aug = (lam, np.vstack([self.jac, np.diag(math.sqrt(lam) * self.scale)]))
        return np.linalg.lstsq(self._aug[1], np.concatenate([-r, np.zeros(self.scale.size)]), rcond=None)[0]


class _BlockSolver:
    """The same damped step for a block-sparse ``J`` (:class:`ColumnBlocks`: many segments,
    each with its own starting states), in the scaled variables ``z = D d``.

    Once per iteration each block's rows are reduced to the triangle of their QR
    (:func:`block_triangles`; the least squares is the same with the triangle and the
    projected right-hand side).  Per damping, each block's own columns are eliminated with
    a QR of their triangle's top and the damping rows (all blocks of one shape in one
    batched call), and the shared columns' least squares is solved from what is left.  A
    2-minute log's fit (24 segments of 200 rows, 106 columns): 24 QRs of 200 x 14 per
    iteration, then per damping one batched QR of 24 8 x 4 matrices and a least squares
    of ~350 x 10.  One iteration with two dampings there: 2.9 ms, against 48 ms for the
    augmented least squares (benchmarks/bench_step_solvers.py) and about twice as long
    for the thirteenth session's block-by-block elimination on the full rows (measured
    once beside it); tests/core/test_step_rules.py checks that the steps agree.

    Parameters the residuals do not depend on at all (their scale at its floor) take no
    step: ``z / D`` would turn round-off into a jump to the bounds there."""

    def __init__(self, jac: np.ndarray, scale: np.ndarray, r: np.ndarray, blocks: ColumnBlocks) -> None:
        js = jac / scale
        self.scale, self.r = scale, r
        self.shared = shared = blocks.shared
        self.n_columns = jac.shape[1]
        self.dead = scale <= DEAD_SCALE
        tri, self.factors, self.other = block_triangles(js, blocks)
        self.other_part = js[self.other][:, shared]
        # per block: the triangle's top (its own columns' rows) and the rows below it, which
        # touch only the shared columns; blocks of one shape are stacked for batched calls
        groups: dict[tuple[int, int], list[int]] = {}
        bottoms, self.tops, row = [], [], 0
        for b, ((_, _, c0, c1), (_, _, q)) in enumerate(zip(blocks.blocks, self.factors)):
            k, m = q.shape[1], c1 - c0
            top = min(k, m)
            groups.setdefault((top, m), []).append(b)
            self.tops.append((row, top, k))
            bottoms.append(tri[row + top:row + k][:, shared])
            row += k
        self.bottom_part = np.vstack(bottoms) if bottoms else np.zeros((0, shared.size))
        self.groups = []
        for members in groups.values():
            own_columns = np.array([np.arange(*blocks.blocks[b][2:]) for b in members])  # (G, m)
            tops = [tri[self.tops[b][0]:self.tops[b][0] + self.tops[b][1]] for b in members]
            own = np.stack([t[:, cols] for t, cols in zip(tops, own_columns)])  # (G, top, m)
            sh = np.stack([t[:, shared] for t in tops])  # (G, top, n_shared)
            self.groups.append((np.array(members), own_columns, own, sh))
        self._projected = self._project(r)

    def _project(self, r: np.ndarray) -> np.ndarray:
        """Q^T r block by block (the rows of the triangles, in order)."""
        return np.concatenate([q.T @ r[r0:r1] for r0, r1, q in self.factors]) if self.factors else np.zeros(0)

    def step(self, lam: float, r: np.ndarray | None = None) -> np.ndarray:
        """The step ``d`` for damping ``lam`` (right-hand side ``-r``; default this iteration's)."""
        y = self._projected if r is None else self._project(r)
        r = self.r if r is None else r
        root, n_shared = math.sqrt(lam), self.shared.size
        y_top = [y[row:row + top] for row, top, _ in self.tops]
        y_bottom = [y[row + top:row + k] for row, top, k in self.tops]
        reduced_rows, reduced_rhs, back = [], [], []
        for members, own_columns, own, sh in self.groups:
            n_blocks, top, m = own.shape
            damping = np.broadcast_to(root * np.eye(m), (n_blocks, m, m))
            q, tri = np.linalg.qr(np.concatenate([own, damping], axis=1))  # (G, top + m, m), (G, m, m)
            a = np.concatenate([sh, np.zeros((n_blocks, m, n_shared))], axis=1)
            rhs = np.concatenate([-np.stack([y_top[b] for b in members]), np.zeros((n_blocks, m))], axis=1)
            qt = np.swapaxes(q, 1, 2)
            qa, q_rhs = qt @ a, (qt @ rhs[..., None])[..., 0]
            # what the blocks' own columns cannot absorb is left for the shared columns
            reduced_rows.append((a - q @ qa).reshape(-1, n_shared))
            reduced_rhs.append((rhs - (q @ q_rhs[..., None])[..., 0]).ravel())
            back.append((own_columns, tri, qa, q_rhs))
        reduced_rows += [self.bottom_part, self.other_part, root * np.eye(n_shared)]
        reduced_rhs += [-np.concatenate(y_bottom) if y_bottom else np.zeros(0), -r[self.other], np.zeros(n_shared)]
        z = np.zeros(self.n_columns)
        z[self.shared] = np.linalg.lstsq(np.vstack(reduced_rows), np.concatenate(reduced_rhs), rcond=None)[0]
        for own_columns, tri, qa, q_rhs in back:
            z[own_columns] = np.linalg.solve(tri, (q_rhs - qa @ z[self.shared])[..., None])[..., 0]
        d = z / self.scale
        d[self.dead] = 0.0
        return d


def _kept_inside(theta: np.ndarray, trial: np.ndarray, boundary: Boundary, scale: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``trial``, or where it leaves the physical set, that point moved back inside.

    A fit of all ten coefficients often ends on the edge of the physical set (the mass
    matrix nearly singular: the added mass bent to mimic an effect the model lacks), where
    a refit with that effect added wants the added mass back inside and the effect's own
    parameters out of zero at once; its steps leave the set and were rejected until the
    damping left no step at all (held-out 24369, 38 s: a quadratic drag stood at LR 0.4).
    The trial is projected back inside, least in the scaled norm (Newton steps on the
    margin linearised where the trial stands, aiming at half the start's margin, stopping
    past a quarter of it: the curved edge is then not hugged ever closer): the step's part
    along the edge stays, and a fit can slide along it.  Where that does not reach the set
    in :data:`INSIDE_STEPS` steps the trial is left to be rejected, as before.
    """
    value, _ = boundary(trial, False)
    if not value < 0:
        return trial  # inside (or a NaN the evaluation rejects anyway)
    margin, _ = boundary(theta, False)
    if not margin > 0:
        return trial  # the start itself is outside: nothing to keep
    goal, moved = 0.5 * margin, trial
    for _ in range(INSIDE_STEPS):
        value, slope = boundary(moved, True)
        if value >= 0.5 * goal:
            return moved
        direction, reach = _across_edge(slope, scale)
        if not reach > 0:
            break
        moved = np.clip(moved + direction * ((goal - value) / reach), lo, hi)
    return moved if boundary(moved, False)[0] > 0 else trial


#: Newton steps :func:`_kept_inside` takes to bring a trial back into the physical set
INSIDE_STEPS = 4
#: said after a converged fit's reason where the physical set's edge stopped its last step
ON_EDGE = ' (on the edge of the physical set: the mass matrix nearly singular)'


def _across_edge(slope: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, float]:
    """The step across the edge that changes the scaled norm least per unit of margin,
    ``w = slope / scale^2``, and the margin one ``w`` gains to first order, ``slope . w``
    (the projection both :func:`_kept_inside` and :func:`_along_edge` use)."""
    direction = slope / scale**2
    return direction, float(slope @ direction)


def _along_edge(ev: Evaluation, slope: np.ndarray, scale: np.ndarray) -> Evaluation:
    """``ev`` with its Jacobian restricted to steps along the physical set's edge (those
    that leave the margin's linearisation unchanged, ``slope . d = 0``): ``J P`` with the
    projection ``P = I - w slope^T / (slope . w)``, ``w = slope / scale^2`` (least change in
    the scaled norm, as :func:`_kept_inside` moves).  At an optimum on the edge the gradient
    points out of the set and never vanishes; along the edge it does, and the convergence
    tests ask that."""
    direction, reach = _across_edge(slope, scale)
    if not reach > 0:
        return ev
    jac = ev.jacobian - np.outer(ev.jacobian @ direction, slope / reach)
    return Evaluation(ev.residuals, jac, ev.trajectories)


def _damped_step(evaluate: Evaluate, theta: np.ndarray, r: np.ndarray, jac: np.ndarray,
                 solver: _AugmentedSolver | _BlockSolver, lam: float, scale: np.ndarray, geodesic: bool) -> np.ndarray:
    step = solver.step(lam)
    if geodesic:
        # Transtrum's geodesic acceleration: second-order correction along the valley,
        # from one extra simulation at a short probe along the step
        probe = 0.1
        try:
            r_probe = evaluate(theta + probe * step, False).residuals
            r_vv = (2 / probe) * ((r_probe - r) / probe - jac @ step)
            accel = solver.step(lam, r_vv)
            if 2 * np.linalg.norm(scale * accel) <= 0.75 * np.linalg.norm(scale * step):
                step = step + 0.5 * accel
        except _REJECTED:
            pass
    return step


def paper_rule(evaluate: Evaluate, theta: np.ndarray, ev: Evaluation, lo: np.ndarray, hi: np.ndarray,
               max_iterations: int, gtol: float, progress: Progress | None = None) -> StepOutcome:
    """Eq. (15): ``(2 J^T A J + lambda I) d = -mu g``, ``lambda = max|g|``, stop at ``max|g| < gtol``.

    ``mu = 0.5`` if lambda > 1 else ``1/(1 + lambda)``.  The paper always took the step;
    here a step that raises the cost or diverges is retried with ten times the damping
    (the paper reports monotone descent, which this only enforces).
    """
    history = [ev.cost]
    n = theta.size
    for iteration in range(1, max_iterations + 1):
        grad = 2 * ev.jacobian.T @ ev.residuals
        lam = float(np.max(np.abs(grad)))
        if lam < gtol:
            return StepOutcome(theta, ev, history, iteration - 1, True, f'max |d eps/d eta| below {gtol:g} (paper criterion)')
        mu = 0.5 if lam > 1 else 1 / (1 + lam)
        hess = 2 * ev.jacobian.T @ ev.jacobian
        damping = lam
        for _attempt in range(30):
            try:
                step = np.linalg.solve(hess + damping * np.eye(n), -mu * grad)
            except np.linalg.LinAlgError:
                damping *= 10
                continue
            trial = np.clip(theta + step, lo, hi)
            try:
                ev_new = evaluate(trial, True)
            except _REJECTED:
                ev_new = None
            if ev_new is not None and ev_new.cost <= ev.cost:
                break
            damping *= 10
        else:
            return StepOutcome(theta, ev, history, iteration - 1, False, 'no step lowers the cost')
        theta, ev = trial, ev_new
        history.append(ev.cost)
        if progress is not None:
            progress(iteration, ev.cost, damping)
    return StepOutcome(theta, ev, history, max_iterations, False, iteration_limit_message(max_iterations))
