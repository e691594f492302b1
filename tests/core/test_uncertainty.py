"""Intervals: linearised where the model is linear, profile likelihood where it is not."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from vehicle_sysid.core.errors import SimulationDiverged
from vehicle_sysid.core.problem import Evaluation
from vehicle_sysid.core.step_rules import LMSettings
from vehicle_sysid.core.uncertainty import (
    Interval,
    check_linearity,
    covariance,
    determination_verdict,
    profile_interval,
    relative_half_width,
    z_value,
)

RNG = np.random.default_rng(7)
X = np.linspace(0.5, 2.0, 40)
Y = 3.0 * X + 0.2 * RNG.standard_normal(X.size)


def _log_slope(theta: np.ndarray, jacobian: bool) -> Evaluation:
    """y = exp(theta) x: linear in b = exp(theta), curved in theta."""
    b = math.exp(theta[0])
    r = b * X - Y
    return Evaluation(r, (b * X)[:, None] if jacobian else None, [])


def _fitted():
    b = float(X @ Y / (X @ X))
    theta = np.array([math.log(b)])
    ev = _log_slope(theta, True)
    cov, std, _ = covariance(ev.residuals, ev.jacobian, np.zeros(X.size, dtype=int))
    return b, theta, ev, cov


def test_the_profile_interval_of_a_curved_parameter_is_the_exact_one_mapped_through():
    b, theta, ev, cov = _fitted()
    z, s2 = z_value(0.95), ev.cost / (X.size - 1)
    exact = (math.log(b - z * math.sqrt(s2 / (X @ X))), math.log(b + z * math.sqrt(s2 / (X @ X))))
    iv = profile_interval(_log_slope, theta, ev.cost, cov, 0, z, s2, np.array([-np.inf]), np.array([np.inf]),
                          LMSettings(max_iterations=20), X.size - 1)
    assert iv.method == 'profile'
    # ends within 3 % (the profile tolerance, in sqrt of the cost rise) of the exact ones
    half = (exact[1] - exact[0]) / 2
    assert abs(iv.low - exact[0]) < 0.03 * half and abs(iv.high - exact[1]) < 0.03 * half


def test_the_linearity_check_is_one_for_a_linear_model_and_far_from_it_when_curved():
    b, theta, ev, cov = _fitted()
    z, s2 = z_value(0.95), ev.cost / (X.size - 1)

    def linear(t, jacobian):
        r = t[0] * X - Y
        return Evaluation(r, X[:, None] if jacobian else None, [])

    lin_ev = linear(np.array([b]), True)
    lin_cov, _, _ = covariance(lin_ev.residuals, lin_ev.jacobian, np.zeros(X.size, dtype=int))
    assert check_linearity(linear, np.array([b]), lin_ev.cost, lin_cov, 0, z, s2) == pytest.approx(1.0, abs=1e-9)
    # with 200x the noise the log-slope's interval is wide and the curvature shows
    noisy_y = 3.0 * X + 40 * RNG.standard_normal(X.size)

    def noisy(t, jacobian):
        bb = math.exp(t[0])
        return Evaluation(bb * X - noisy_y, (bb * X)[:, None] if jacobian else None, [])

    b2 = float(X @ noisy_y / (X @ X))
    ev2 = noisy(np.array([math.log(b2)]), True)
    cov2, _, _ = covariance(ev2.residuals, ev2.jacobian, np.zeros(X.size, dtype=int))
    ratio = check_linearity(noisy, np.array([math.log(b2)]), ev2.cost, cov2, 0, z, ev2.cost / (X.size - 1))
    assert not 0.8 <= ratio <= 1.25


def test_the_verdict_sorts_coefficients_by_relative_half_width():
    ivs = [Interval(0.98, 1.02, 'linearised'), Interval(0.5, 1.5, 'profile'), Interval(-math.inf, 2, 'profile')]
    line = determination_verdict(['A', 'B', 'C'], ivs, [1.0, 1.0, 1.0])
    assert line.startswith('these data determine A to 2 %')
    assert 'weakly: B to 50 %' in line and 'not at all: C (give priors or fix them)' in line
    assert relative_half_width(ivs[2], 1.0) == math.inf


def test_a_confidence_level_outside_0_1_is_refused():
    from vehicle_sysid.core.errors import ModelError

    with pytest.raises(ModelError, match='confidence level must be between 0 and 1, got 1.5'):
        z_value(1.5)


X2 = X**2
Y2 = 3.0 * X + 0.5 * X2 + 0.2 * RNG.standard_normal(X.size)


def _best_quadratic(b: float) -> float:
    """The quadratic coefficient that fits Y2 best for a given slope b (the profile's nuisance)."""
    return float(X2 @ (Y2 - b * X) / (X2 @ X2))


def _fragile(theta: np.ndarray, jacobian: bool) -> Evaluation:
    """y = exp(theta0) x + theta1 x^2, which 'cannot be flown' beyond the optimum's slope
    unless theta1 is near its best value for that slope: a simulation that diverges from
    a poor start, not a place the data exclude."""
    b = math.exp(theta[0])
    if theta[0] > FRAGILE_BEYOND and abs(theta[1] - _best_quadratic(b)) > 0.03:
        raise SimulationDiverged('diverges from this start', 0.0, 'theta1')
    r = b * X + theta[1] * X2 - Y2
    return Evaluation(r, np.column_stack([b * X, X2]) if jacobian else None, [])


A = np.column_stack([X, X2])
FRAGILE_BEYOND = math.log(float(np.linalg.lstsq(A, Y2, rcond=None)[0][0]))


def test_a_profile_point_that_cannot_be_flown_from_its_start_does_not_end_the_interval():
    b, c = np.linalg.lstsq(A, Y2, rcond=None)[0]
    theta = np.array([math.log(b), c])
    ev = _fragile(theta, True)
    cov, _, _ = covariance(ev.residuals, ev.jacobian, np.zeros(X.size, dtype=int))
    # without the regression of theta1 on theta0 the path from the optimum moves theta0
    # alone and leaves the valley, as the straight path does in this problem's curved ones
    cov = np.diag(np.diag(cov))
    dof = X.size - 2
    z, s2 = z_value(0.95), ev.cost / dof

    def profile_rise(t0: float) -> float:
        bb = math.exp(t0)
        r = bb * X + _best_quadratic(bb) * X2 - Y2
        return float(r @ r) - ev.cost - z**2 * s2

    half = z * math.sqrt(cov[0, 0])
    exact_high = brentq(profile_rise, theta[0], theta[0] + 10 * half)
    iv = profile_interval(_fragile, theta, ev.cost, cov, 0, z, s2, np.full(2, -np.inf), np.full(2, np.inf),
                          LMSettings(max_iterations=20), dof)
    assert iv.method == 'profile'
    # the end is the likelihood's (within the profile tolerance), not the first start that diverged
    assert abs(iv.high - exact_high) < 0.03 * half, (iv.high, exact_high)


# A profile with two branches: for theta0 held away from 0, theta1 has a well at 0 (whose
# cost rises steeply with theta0) and one at 2 (shallow); the optimum sits in the first.
TWO_BRANCH_NOISE = np.random.default_rng(3).standard_normal(60)  # residuals nothing moves: s^2 about 1
STEEP, SHALLOW = 2.0, 0.5


def _two_branch(theta: np.ndarray, jacobian: bool) -> Evaluation:
    t0, t1 = theta
    g = STEEP + (SHALLOW - STEEP) * t1 / 2
    r = np.concatenate([TWO_BRANCH_NOISE, [3.0 * t1 * (t1 - 2), t0 * g, t1 / math.sqrt(2)]])
    jac = None
    if jacobian:
        jac = np.zeros((r.size, 2))
        jac[-3] = [0.0, 3.0 * (2 * t1 - 2)]
        jac[-2] = [g, t0 * (SHALLOW - STEEP) / 2]
        jac[-1] = [0.0, 1 / math.sqrt(2)]
    return Evaluation(r, jac, [])


def test_a_profile_point_above_the_level_on_one_branch_is_taken_from_the_lower_branch():
    from vehicle_sysid.core.uncertainty import _profile_point

    def branch(t0: float, low: float, high: float) -> tuple[float, float]:
        grid = np.linspace(low, high, 2001)
        costs = [float(_two_branch(np.array([t0, t1]), False).cost) for t1 in grid]
        return min(costs), float(grid[int(np.argmin(costs))])

    cost, t1 = branch(0.0, -0.5, 1.0)
    theta = np.array([0.0, t1])
    level = cost + z_value(0.95) ** 2 * cost / (TWO_BRANCH_NOISE.size + 1)
    # the last profile point's refit, at theta0 = 1, sits in the steep well ...
    warm = np.array([1.0, branch(1.0, -0.5, 1.0)[1]])
    steep, shallow = branch(1.5, -0.5, 1.0)[0], branch(1.5, 1.0, 2.5)[0]
    assert steep > level > shallow  # at theta0 = 1.5 the steep well is above the level, the shallow below
    # ... and the optimum's regression path (theta1 moving 1.5 per unit of theta0) starts in the shallow one
    cov = np.array([[1.0, 1.5], [1.5, 2.5]])
    value, refitted = _profile_point(_two_branch, theta, warm, cov, 0, 1.5, np.full(2, -np.inf), np.full(2, np.inf),
                                     LMSettings(max_iterations=50), TWO_BRANCH_NOISE.size + 1, level)
    assert value == pytest.approx(shallow, abs=1e-3) and refitted[1] > 1.0


@pytest.mark.parametrize('undetermined', [False, True])
def test_the_covariance_from_the_segments_triangles_equals_the_dense_one(undetermined):
    from vehicle_sysid.core.step_rules import ColumnBlocks

    rng = np.random.default_rng(4)
    n_blocks, rows, shared = 9, 30, 6
    jac = np.zeros((n_blocks * rows + 2, shared + 4 * n_blocks))
    jac[:, :shared] = rng.normal(size=(jac.shape[0], shared)) * np.logspace(-3, 2, shared)
    blocks = []
    for k in range(n_blocks):
        r0, c0 = k * rows, shared + 4 * k
        jac[r0:r0 + rows, c0:c0 + 4] = rng.normal(size=(rows, 4)) * np.array([1e-2, 1.0, 10.0, 100.0])
        blocks.append((r0, r0 + rows, c0, c0 + 4))
    if undetermined:
        jac[:, 2] = 3.0 * jac[:, 1]  # two coefficients only their sum determined: infinite errors
    residuals = rng.normal(size=jac.shape[0]) * np.r_[np.tile([1.0, 4.0], n_blocks * rows // 2), [1.0, 1.0]]
    output_of_cell = np.r_[np.tile([0, 1], n_blocks * rows // 2), [2, 2]]  # pitch, depth; two prior rows
    dense = covariance(residuals, jac, output_of_cell)
    blocked = covariance(residuals, jac, output_of_cell, ColumnBlocks(tuple(blocks), jac.shape[1]))
    finite = np.isfinite(dense[1])
    assert np.array_equal(finite, np.isfinite(blocked[1]))
    assert finite.sum() == jac.shape[1] - (2 if undetermined else 0)
    np.testing.assert_allclose(blocked[1][finite], dense[1][finite], rtol=1e-9)
    np.testing.assert_allclose(blocked[2], dense[2], rtol=1e-9, atol=1e-12)


def test_segments_shorter_than_their_starting_states_leave_those_states_undetermined_in_the_blocked_covariance():
    from vehicle_sysid.core.step_rules import ColumnBlocks

    rng = np.random.default_rng(5)
    shared, rows = 6, [100, 3]  # a segment of 3 rows for its 4 states: R has 13 rows for 14 columns
    n = shared + 4 * len(rows)
    jac = np.zeros((sum(rows), n))
    jac[:, :shared] = rng.normal(size=(jac.shape[0], shared))
    blocks, r0 = [], 0
    for k, length in enumerate(rows):
        c0 = shared + 4 * k
        jac[r0:r0 + length, c0:c0 + 4] = rng.normal(size=(length, 4))
        blocks.append((r0, r0 + length, c0, c0 + 4))
        r0 += length
    residuals, output_of_cell = rng.normal(size=jac.shape[0]), np.arange(jac.shape[0]) % 2
    dense = covariance(residuals, jac, output_of_cell)
    blocked = covariance(residuals, jac, output_of_cell, ColumnBlocks(tuple(blocks), n))
    assert (~np.isfinite(dense[1])).sum() > 0  # the short segments' states are not determined
    assert np.array_equal(np.isfinite(blocked[1]), np.isfinite(dense[1]))
    finite = np.isfinite(dense[1])
    np.testing.assert_allclose(blocked[1][finite], dense[1][finite], rtol=1e-9)
