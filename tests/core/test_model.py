import numpy as np
import pytest

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_TRUE
from vehicle_sysid.core.errors import ModelError, VehicleError
from vehicle_sysid.core.linear import linear_summary, trim
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.vehicle import SEED_TORPEDO, Vehicle, vehicle_from_mapping


def test_seed_torpedo_length_and_speed_follow_from_w_over_m():
    assert SEED_TORPEDO.length == pytest.approx(3.5711, abs=1e-4)
    assert SEED_TORPEDO.speed == pytest.approx(14.64, abs=0.01)


def test_true_set_has_unstable_pole_near_0_62(model, p_true):
    summary = linear_summary(model, p_true)
    assert summary.poles[0].real == pytest.approx(0.62, abs=0.005)
    assert not summary.stable
    assert 'unstable' in summary.verdict


def test_characteristic_polynomial_roots_are_the_eigenvalues(model, p_true):
    summary = linear_summary(model, p_true)
    np.testing.assert_allclose(np.sort_complex(np.roots(summary.characteristic)), np.sort_complex(np.linalg.eigvals(summary.a)), atol=1e-9)
    # transfer function denominators are the characteristic polynomial
    np.testing.assert_allclose(summary.pitch_tf[1], summary.characteristic, atol=1e-9)


def test_transfer_function_dc_gain_matches_state_space(model, p_true):
    s = linear_summary(model, p_true)
    z = 0.3 + 0.2j  # any point off the poles
    g_ss = (s.c @ np.linalg.solve(z * np.eye(4) - s.a, s.b))[:, 0]
    g_tf = [np.polyval(s.pitch_tf[0], z) / np.polyval(s.pitch_tf[1], z), np.polyval(s.depth_tf[0], z) / np.polyval(s.depth_tf[1], z)]
    np.testing.assert_allclose(g_tf, g_ss, rtol=1e-8)


def test_trim_is_an_equilibrium(model, p_true):
    op = trim(model, p_true)
    f = model.at(p_true).derivative(0.0, op.state, op.elevator)
    np.testing.assert_allclose(f, 0.0, atol=1e-10)


def test_eq17_map_round_trips():
    m = PitchPlaneModel()
    back = m.coefficients_from_eq17(m.eq17_from_coefficients(SEED_TRUE))
    for name in COEFFICIENT_NAMES:
        assert back[name] == pytest.approx(SEED_TRUE[name], rel=1e-10, abs=1e-14)


def test_eq17_model_has_the_same_dynamics():
    a, b = PitchPlaneModel(), PitchPlaneModel(parametrisation='eq17')
    x = np.array([0.01, -0.05, 0.02, 0.3])
    fa = a.at(a.parameter_vector()).derivative(0.0, x, 0.04)
    fb = b.at(b.parameter_vector()).derivative(0.0, x, 0.04)
    np.testing.assert_allclose(fa, fb, rtol=1e-12)


def test_singular_mass_matrix_is_a_clear_error(model):
    # m - Z_wdot/2 = 0 together with a zero off-diagonal makes M singular
    p = model.parameter_vector(Z_wdot=2 * SEED_TORPEDO.m, Z_qdot=-2 * SEED_TORPEDO.m * SEED_TORPEDO.xg)
    with pytest.raises(ModelError, match='mass matrix .* singular'):
        model.at(p)


@pytest.mark.parametrize('parametrisation', ['coefficients', 'eq17'])
def test_the_physical_margin_is_positive_exactly_where_the_mass_matrix_is_physical(parametrisation):
    model = PitchPlaneModel(SEED_TORPEDO, parametrisation=parametrisation)
    coefficients = PitchPlaneModel(SEED_TORPEDO)
    rng = np.random.default_rng(7)
    inside = outside = 0
    for _ in range(400):
        # added mass spread far enough (up to 3 times the true terms, either sign) to leave the set often
        drawn = {**SEED_TRUE, **{n: SEED_TRUE[n] * rng.uniform(-3, 3) for n in ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot')}}
        p = coefficients.parameter_vector(drawn)
        if parametrisation == 'eq17':
            p = model.parameter_vector(dict(zip(model.parameter_names, coefficients.eq17_from_coefficients(drawn))))
        margin, violation = model.physical_margin(p), model.physical_violation(p)
        assert (margin > 0) == (violation is None), (drawn, margin, violation)
        inside, outside = inside + (margin > 0), outside + (margin <= 0)
    assert inside > 50 and outside > 50  # both sides were drawn
    # at the truth: the least of m11 and the two determinants, in kg^2 (the symmetric part's)
    m = coefficients.mass_matrix(SEED_TRUE)
    symmetric = m[0, 0] * m[1, 1] - ((m[0, 1] + m[1, 0]) / 2) ** 2
    expected = min(m[0, 0], symmetric, np.linalg.det(m))
    assert coefficients.physical_margin(coefficients.parameter_vector(SEED_TRUE)) == pytest.approx(expected, rel=1e-12)


def test_unknown_parameter_is_named(model):
    with pytest.raises(ModelError, match="unknown parameter 'Z_ww'"):
        model.parameter_vector(Z_ww=1.0)


def test_unknown_parametrisation_is_named():
    with pytest.raises(ModelError, match='parametrisation must be one of'):
        PitchPlaneModel(parametrisation='fancy')


def test_dimensional_and_nondimensional_vehicles_agree():
    v = SEED_TORPEDO
    rho, length = 1025.0, v.length
    dimensional = {
        'length': length, 'speed': v.speed, 'rho': rho, 'mass': v.m * rho * length**3, 'inertia_yy': v.Iy * rho * length**5,
        'xg': v.xg * length, 'zg': v.zg * length, 'weight': v.W * rho * length**4, 'buoyancy': v.B * rho * length**4,
    }
    got = vehicle_from_mapping(dimensional)
    for key in ('m', 'Iy', 'xg', 'zg', 'W', 'B', 'Gamma', 'length'):
        assert getattr(got, key) == pytest.approx(getattr(v, key), rel=1e-12)


def test_vehicle_unknown_and_missing_keys_are_named():
    with pytest.raises(VehicleError, match='unknown vehicle key.*mas'):
        vehicle_from_mapping({'mas': 1.0, 'rho': 1025.0})
    with pytest.raises(VehicleError, match='missing vehicle key.*Gamma'):
        vehicle_from_mapping({'m': 0.01, 'Iy': 0.001, 'xg': 0, 'zg': 0, 'W': 0.04, 'B': 0.04, 'length': 3.0})
    with pytest.raises(VehicleError, match="'Iy' must be a finite number"):
        Vehicle(0.01, float('nan'), 0, 0, 0.04, 0.04, 4.1, 3.5)


def test_the_dynamics_at_a_parameter_vector_changed_in_place_are_recomputed():
    model = PitchPlaneModel()
    p = model.parameter_vector()
    first = model.at(p)
    assert model.at(p.copy()) is first  # the last one is kept
    p[model.index('M_de')] *= 2
    second = model.at(p)
    assert second is not first
    assert second.base_constants() == PitchPlaneModel().at(p).base_constants() != first.base_constants()
    assert first.p[model.index('M_de')] == pytest.approx(p[model.index('M_de')] / 2)
