import numpy as np
import pytest

from vehicle_sysid.core import estimation
from vehicle_sysid.core.autopilot import DepthAutopilot, simulate_closed_loop
from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.excitation import make_excitation
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.problem import Evaluation, Unphysical
from vehicle_sysid.core.step_rules import (
    ColumnBlocks,
    LMSettings,
    _AugmentedSolver,
    _BlockSolver,
    _kept_inside,
    gauss_newton_gap,
    levenberg_marquardt,
)

DEAD = 3  # a parameter the residuals do not depend on


def _block_sparse(n_blocks: int = 6, rows: int = 40, shared: int = 10, seed: int = 1):
    """A multiple-shooting Jacobian: shared columns on every row (scaled over six decades),
    four starting-state columns per segment on its own rows, three prior-like rows."""
    rng = np.random.default_rng(seed)
    n = n_blocks * rows + 3
    jac = np.zeros((n, shared + 4 * n_blocks))
    jac[:, :shared] = rng.normal(size=(n, shared)) * np.logspace(-4, 2, shared)
    jac[:, DEAD] = 0.0
    blocks = []
    for k in range(n_blocks):
        r0, c0 = k * rows, shared + 4 * k
        jac[r0:r0 + rows, c0:c0 + 4] = rng.normal(size=(rows, 4)) * np.array([1e-3, 1.0, 10.0, 100.0])
        blocks.append((r0, r0 + rows, c0, c0 + 4))
    scale = np.sqrt(np.maximum(np.sum(jac**2, axis=0), 1e-300))
    return jac, rng.normal(size=n), scale, ColumnBlocks(tuple(blocks), jac.shape[1])


@pytest.mark.parametrize('lam', [1e-8, 1e-3, 1.0, 1e4])
def test_both_damped_steps_solve_the_augmented_least_squares_and_leave_a_dead_parameter_alone(lam):
    jac, r, scale, blocks = _block_sparse()
    aug = np.vstack([jac, np.diag(np.sqrt(lam) * scale)])
    expected = np.linalg.lstsq(aug, np.concatenate([-r, np.zeros(jac.shape[1])]), rcond=None)[0]
    size = np.max(np.abs(scale * expected))
    for solver in (_AugmentedSolver(jac, scale, r), _BlockSolver(jac, scale, r, blocks)):
        step = solver.step(lam)
        assert abs(step[DEAD]) < 1e-9  # not a jump to the bounds (the block solver: exactly 0)
        assert np.max(np.abs(scale * (step - expected))) <= 1e-9 * size
        other = np.linspace(-1.0, 1.0, r.size)  # another right-hand side (the geodesic's)
        reference = np.linalg.lstsq(aug, np.concatenate([-other, np.zeros(jac.shape[1])]), rcond=None)[0]
        assert np.max(np.abs(scale * (solver.step(lam, other) - reference))) <= 1e-9 * np.max(np.abs(scale * reference))


@pytest.mark.parametrize('rows', [40, 8])  # 8: segments shorter than their columns
def test_the_gauss_newton_promise_is_the_same_from_the_block_triangles(rows):
    jac, r, _, blocks = _block_sparse(rows=rows)
    # a direction the data barely determine (relative singular value ~1e-11): left out by both
    jac[:, 5] = jac[:, 4] * (1 + 1e-11 * np.arange(jac.shape[0]) / jac.shape[0]) * 1e2 / np.linalg.norm(jac[:, 4])
    ev = Evaluation(r, jac, [])
    dense, blocked = gauss_newton_gap(ev, 50), gauss_newton_gap(ev, 50, blocks)
    assert blocked == pytest.approx(dense, rel=1e-9)
    jac[:, 5] = np.random.default_rng(2).normal(size=jac.shape[0])  # now determined: the promise grows
    assert gauss_newton_gap(ev, 50, blocks) == pytest.approx(gauss_newton_gap(ev, 50), rel=1e-9)
    assert gauss_newton_gap(ev, 50) > dense


def test_segments_shorter_than_their_own_columns_still_give_the_augmented_step():
    jac, r, scale, blocks = _block_sparse(rows=3)  # 3 rows, 4 starting states each
    aug = np.vstack([jac, np.diag(np.sqrt(1e-2) * scale)])
    expected = np.linalg.lstsq(aug, np.concatenate([-r, np.zeros(jac.shape[1])]), rcond=None)[0]
    step = _BlockSolver(jac, scale, r, blocks).step(1e-2)
    assert np.max(np.abs(scale * (step - expected))) <= 1e-9 * np.max(np.abs(scale * expected))


def test_the_shared_columns_are_those_in_no_block():
    _, _, _, blocks = _block_sparse(n_blocks=2, shared=10)
    assert blocks.shared.tolist() == list(range(10))


def test_a_segmented_fit_ends_where_it_does_without_the_block_elimination(monkeypatch):
    model = PitchPlaneModel()
    p = model.parameter_vector()
    run = simulate_closed_loop(model, p, DepthAutopilot(model, p), 48.0, excitation=make_excitation('prbs', 0.05, 0.5, 1.0, seed=2),
                               noise_std=(5e-4, 5e-3), seed=2, truth_step=0.005)
    start = {n: v * 1.1 for n, v in SEED_TRUE.items()}
    estimator = OutputErrorEstimator(model, segments=4.0, intervals='none')
    blocked = estimator.fit(run.record, start)
    assert len(blocked.initial_states) >= estimation.BLOCKS_FROM  # the blocks were used
    monkeypatch.setattr(estimation, 'BLOCKS_FROM', 10**6)
    plain = estimator.fit(run.record, start)
    assert blocked.converged and plain.converged
    assert np.max(np.abs(blocked.values / plain.values - 1)) < 1e-6
    assert blocked.cost == pytest.approx(plain.cost, rel=1e-9)


def _disc_problem(target: np.ndarray):
    """Residuals ``theta - target`` (two rows) on the unit disc: a trial outside raises
    :class:`Unphysical`, as a mass matrix no vehicle has does; ``boundary`` is the
    disc's margin ``1 - |theta|^2`` and its gradient."""
    def evaluate(theta, jacobian=False):
        if 1.0 - theta @ theta < 0:
            raise Unphysical('outside the disc')
        return Evaluation(theta - target, np.eye(2) if jacobian else None, [])

    def boundary(theta, gradient):
        return 1.0 - float(theta @ theta), (-2.0 * theta if gradient else None)
    return evaluate, boundary


def test_a_fit_whose_optimum_lies_outside_the_physical_set_slides_along_its_edge():
    # the unconstrained optimum (2, 1) is outside; the constrained one is (2, 1) / sqrt(5)
    target = np.array([2.0, 1.0])
    evaluate, boundary = _disc_problem(target)
    start = np.array([0.0, 0.999])  # on the edge, far from the constrained optimum
    settings = LMSettings(max_iterations=200, chi2_tol=0.01, initial_damping=1e-3)
    infinite = np.full(2, np.inf)
    args = (evaluate, start, evaluate(start, True), -infinite, infinite, settings, 100, 10.0)
    bent = levenberg_marquardt(*args, boundary=boundary)
    walled = levenberg_marquardt(*args)
    optimum = target / np.linalg.norm(target)
    assert np.linalg.norm(bent.theta - optimum) < 0.02
    assert 1.0 - bent.theta @ bent.theta >= 0  # never left the set
    # judged by the steps along the edge, where the gradient vanishes: converged, and said so
    assert bent.converged and 'on the edge of the physical set' in bent.message, bent.message
    assert bent.iterations < 100
    # without the edge's direction every step that helps leaves the set: it stops far away
    assert np.linalg.norm(walled.theta - optimum) > 0.3
    assert bent.evaluation.cost < walled.evaluation.cost - 0.5


def test_a_trial_inside_the_physical_set_is_kept_and_one_outside_is_projected_back():
    _, boundary = _disc_problem(np.zeros(2))
    theta, scale, lo, hi = np.array([0.0, 0.5]), np.ones(2), np.full(2, -np.inf), np.full(2, np.inf)
    trial = np.array([0.2, 0.6])
    assert np.array_equal(_kept_inside(theta, trial, boundary, scale, lo, hi), trial)
    # outside: moved along the normal (radially, for a disc) to between a quarter of the
    # start's margin and all of it
    moved = _kept_inside(theta, np.array([0.0, 1.5]), boundary, scale, lo, hi)
    assert moved[0] == pytest.approx(0.0, abs=1e-12)
    assert 0.25 * boundary(theta, False)[0] <= boundary(moved, False)[0] <= boundary(theta, False)[0]
    # a start already outside is not the rule's to mend
    far = np.array([0.0, 2.0])
    assert np.array_equal(_kept_inside(np.array([0.0, 1.2]), far, boundary, scale, lo, hi), far)
