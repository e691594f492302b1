"""The Table 1 reproduction: every number docs/table1.md states, to its stated precision."""

import math

import numpy as np
import pytest

from vehicle_sysid.core.coefficients import SEED_INITIAL, SEED_TRUE
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.linear import linear_summary, trim
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.table1 import reproduce_table1

DAMPING_AND_CONTROL = ('Z_w', 'Z_q', 'M_w', 'M_q', 'Z_de', 'M_de')


@pytest.fixture(scope='module')
def table():
    return reproduce_table1()


def test_costs_at_the_start_the_fit_and_the_truth(table):
    lm, paper = table.fits['lm'], table.fits['paper']
    assert lm.cost_initial == pytest.approx(124.3, abs=0.05)
    assert lm.cost == pytest.approx(4.37e-7, abs=0.005e-7)
    assert paper.cost == pytest.approx(4.37e-7, abs=0.005e-7)
    assert table.cost_true == pytest.approx(4.60e-7, abs=0.005e-7)


def test_iteration_counts_of_both_step_rules(table):
    # the paper's rule is Eq. (15) with its mu = 0.5 / 1 / (1 + lambda): with mu = 1 it stops
    # after 68-72.  Its last hundred iterations crawl on the 4-decimal data, so where it
    # stops moves with round-off: 149 with the NumPy sensitivity pass, 147 with the
    # compiled one (their sums differ in the 16th digit).
    assert 144 <= table.fits['paper'].iterations <= 154
    assert table.fits['lm'].iterations == 19
    assert table.iterations_to_reach('lm', table.cost_true) == 17


def test_on_unrounded_data_the_paper_rule_takes_the_papers_84_iterations(table1_exact):
    result = OutputErrorEstimator(step_rule='paper', max_iterations=500).fit(table1_exact, SEED_INITIAL)
    assert result.iterations == 84 and 'paper criterion' in result.message
    assert result.cost == pytest.approx(4.1e-10, abs=0.05e-10)
    lm = OutputErrorEstimator(max_iterations=500).fit(table1_exact, SEED_INITIAL)
    assert max(abs(lm.value(n) / SEED_TRUE[n] - 1) for n in SEED_TRUE) == pytest.approx(4e-10, abs=0.5e-10)
    assert lm.iterations == 54


def test_the_worst_determined_pair_is_the_papers_with_its_relative_standard_errors(table):
    report = table.identifiability
    assert report.poorly_determined[:2] == ['M_wdot', 'Z_q']
    assert report.condition_number == pytest.approx(1e7, rel=0.05)
    text = report.format()
    assert 'M_wdot (2.6), Z_q (1.5)' in text


def test_eq17_brings_damping_and_control_back_within_1e_5(table):
    eq = table.eq17
    for name in DAMPING_AND_CONTROL:
        assert abs(eq.coefficients[name] - SEED_TRUE[name]) < 1e-5, name
        assert eq.coefficient_std[name] / abs(SEED_TRUE[name]) < 0.003, name
    # and both forms stop within 15-20 iterations from eta0 and from the paper's eta*
    assert 15 <= table.eq17.result.iterations <= 20
    assert table.near_optimum['coefficients'].iterations == 15 and table.near_optimum['eq17'].iterations == 18


def test_trim_and_poles_of_the_true_set():
    model = PitchPlaneModel()
    p = model.parameter_vector(SEED_TRUE)
    op = trim(model, p)
    assert op.elevator == pytest.approx(0.0305, abs=5e-5)
    assert math.degrees(op.theta) == pytest.approx(-0.15, abs=0.005)
    poles = np.sort(linear_summary(model, p).poles.real)
    stated = np.array([-9.61, 0.0, 0.013, 0.619])  # docs/table1.md, to its last digit
    assert np.all(np.abs(poles - stated) <= [0.005, 1e-9, 0.0005, 0.0005]), poles
