import pytest

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_PAPER_OPTIMUM, SEED_TRUE
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.identifiability import analyse_identifiability, fit_eq17


def test_table1_case_cannot_pin_down_m_wdot_and_z_q(table1_rounded):
    result = OutputErrorEstimator().fit(table1_rounded, SEED_INITIAL)
    report = analyse_identifiability(result)
    # the paper names Z_q and M_wdot; they are the two worst determined here too
    assert set(report.poorly_determined[:2]) == {'M_wdot', 'Z_q'}
    assert report.condition_number > 1e6
    assert report.weak_directions, 'an ill-conditioned fit must show weak directions'


def test_eq17_determines_what_the_coefficient_form_cannot(table1_rounded):
    # the paper's remedy: with M' fixed, C' and D' are determined; the ten coefficients are not
    from vehicle_sysid.core.uncertainty import relative_half_width

    coefficient_fit = OutputErrorEstimator().fit(table1_rounded, SEED_PAPER_OPTIMUM)
    eq17 = fit_eq17(table1_rounded, inertia=SEED_TRUE, initial=SEED_PAPER_OPTIMUM)
    assert coefficient_fit.converged and eq17.result.converged
    widths = [relative_half_width(eq17.result.interval(n), eq17.result.value(n)) for n in eq17.result.free
              if n in eq17.result.parameter_names]
    assert widths and max(widths) < 0.05, widths
    assert coefficient_fit.determination.count(',') >= 5 and 'not at all' in coefficient_fit.determination


def test_without_continuation_the_coefficient_form_fits_as_well_with_coefficients_far_from_the_truth(table1_rounded):
    # the paper's identifiability problem: the ten coefficients reach the noise floor too
    # (sliding along the physical set's edge, they no longer stall against it), but in a
    # valley of equal cost, M_wdot off by a factor of several and nothing determined;
    # Eq. 17 with the inertia given lands on the truth
    coefficient_fit = OutputErrorEstimator(horizons=None, segments=None).fit(table1_rounded, SEED_INITIAL)
    eq17 = fit_eq17(table1_rounded, inertia=SEED_TRUE, initial=SEED_INITIAL, horizons=None)
    assert eq17.result.cost < 1e-6 and coefficient_fit.cost < 1e-6
    assert abs(coefficient_fit.value('M_wdot') / SEED_TRUE['M_wdot'] - 1) > 1
    assert coefficient_fit.determination.startswith('not at all: ')
    for name in COEFFICIENT_NAMES:
        assert abs(eq17.coefficients[name] / SEED_TRUE[name] - 1) < 2e-3, name


def test_eq17_recovers_damping_and_control(table1_rounded):
    eq17 = fit_eq17(table1_rounded, inertia=SEED_TRUE, initial=SEED_INITIAL)
    assert eq17.result.converged
    for name in ('Z_w', 'Z_q', 'M_w', 'M_q', 'Z_de', 'M_de'):
        assert abs(eq17.coefficients[name] - SEED_TRUE[name]) <= 4 * eq17.coefficient_std[name] + 1e-9
    for name in ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot'):
        assert eq17.coefficients[name] == SEED_TRUE[name] or abs(eq17.coefficients[name] / SEED_TRUE[name] - 1) < 1e-12
    assert set(eq17.coefficients) == set(COEFFICIENT_NAMES)


def test_the_weak_direction_is_named_in_one_line_without_initial_states(table1_rounded):
    from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_TRUE
    from vehicle_sysid.core.estimation import OutputErrorEstimator
    from vehicle_sysid.core.identifiability import weak_direction_text
    from vehicle_sysid.core.model import PitchPlaneModel

    fit = OutputErrorEstimator(PitchPlaneModel(), estimate_initial_state=('chi0', 'theta0', 'q0', 'xi0'),
                               intervals='none').fit(table1_rounded, dict(SEED_TRUE))
    text = weak_direction_text(fit, COEFFICIENT_NAMES)
    assert text.startswith('weak directions (the data do not size them): ')
    assert 'chi0' not in text and 'theta0' not in text
    assert any(n in text for n in ('Z_wdot', 'M_qdot', 'Z_qdot', 'M_wdot'))  # the added mass, as the paper found
    assert weak_direction_text(fit, ('not_a_parameter',)) == ''


def test_a_direction_is_weak_when_the_residual_sigma_exceeds_half_its_singular_value():
    """sigma^2 = cost / (cells - free): 2 / (4 - 2) = 1; singular values 10 and 1.9 (scaled by |values| = 1)."""
    from types import SimpleNamespace

    import numpy as np

    fake = SimpleNamespace(residual_jacobian=np.array([[10.0, 0.0], [0.0, 1.9], [0.0, 0.0], [0.0, 0.0]]), free=('M_q', 'M_de'),
                           parameter_names=('M_q', 'M_de'), values=np.array([1.0, -1.0]), std=np.array([0.1, 0.6]), cost=2.0, n_cells=4)
    report = analyse_identifiability(fake)
    # 1 > 0.5 x 1.9: the second direction is weak; with sigma^2 = 2 / (4 + 2) it would not be
    assert [[name for name, _ in d] for d in report.weak_directions] == [['M_de']]
    assert report.poorly_determined == ['M_de']  # relative std 0.6 > 0.5
    assert report.condition_number == pytest.approx(10 / 1.9)
