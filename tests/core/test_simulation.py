import numpy as np
import pytest

from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.core.effects import VISIBLE_EXAMPLES, make_effect
from vehicle_sysid.core.errors import DataError, SimulationDiverged
from vehicle_sysid.core.linear import trim
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.simulation import simulate, simulate_with_sensitivities, with_sensitivities

TIMES = np.arange(0, 5.0001, 0.05)
ELEVATOR = 0.0305 + 0.005 * np.sin(2 * TIMES)


def _finite_difference(model, p, x0, j, hold):
    n_p = model.n_parameters
    step = 1e-6 * max(abs(p[j]) if j < n_p else 1.0, 1e-3)
    pp, pm, xp, xm = p.copy(), p.copy(), x0.copy(), x0.copy()
    if j < n_p:
        pp[j] += step
        pm[j] -= step
    else:
        xp[j - n_p] += step
        xm[j - n_p] -= step
    up = simulate(model, pp, TIMES, ELEVATOR, xp, hold=hold).outputs
    down = simulate(model, pm, TIMES, ELEVATOR, xm, hold=hold).outputs
    return (up - down) / (2 * step)


@pytest.mark.parametrize('parametrisation', ['coefficients', 'eq17'])
@pytest.mark.parametrize('hold', ['zoh', 'linear'])
def test_sensitivities_match_central_differences(parametrisation, hold):
    model = PitchPlaneModel(parametrisation=parametrisation)
    p = model.parameter_vector()
    x0 = trim(model, p).state
    tr = simulate_with_sensitivities(model, p, TIMES, ELEVATOR, x0, hold=hold, initial_state_columns=True)
    assert tr.output_sensitivities.shape == (TIMES.size, 2, model.n_parameters + 4)
    for j in range(model.n_parameters + 4):
        fd = _finite_difference(model, p, x0, j, hold)
        scale = np.max(np.abs(fd))
        assert np.max(np.abs(tr.output_sensitivities[:, :, j] - fd)) <= 1e-6 * scale, model.parameter_names[j] if j < 10 else j


@pytest.mark.parametrize('effects', [(), (('actuator_lag', {'tau_servo': 0.15}),), (('quadratic_drag', VISIBLE_EXAMPLES['quadratic_drag']),)])
def test_the_package_integrates_what_an_independently_written_eq4_integrates(model, p_true, effects):
    """Against vehicle_sysid.testing's Eq. (4), written from NOTES.md without the package's model."""
    from vehicle_sysid.testing import integrate

    package = PitchPlaneModel(effects=[make_effect(n) for n, _ in effects])
    p = package.parameter_vector({**SEED_TRUE, **{k: v for _, params in effects for k, v in params.items()}})
    x0 = trim(model, p_true).state
    truth = integrate(model.vehicle, SEED_TRUE, x0, TIMES, ELEVATOR, effects=effects, step=0.0005)
    # the same RK4 at the same fine step: the two transcriptions agree to rounding
    fine = simulate(package, p, TIMES, ELEVATOR, package.initial_state(x0, ELEVATOR[0]), max_step=0.0005)
    assert np.abs(fine.outputs - truth.outputs).max() < 1e-10
    # at the product's 0.05 s only RK4's own error is left: below 1e-5 rad and 1e-4 m over 5 s
    coarse = simulate(package, p, TIMES, ELEVATOR, package.initial_state(x0, ELEVATOR[0]))
    error = np.abs(coarse.outputs - truth.outputs).max(axis=0)
    assert error[0] < 1e-5 and error[1] < 1e-4, error


def test_simulation_with_and_without_sensitivities_agree(model, p_true):
    # two code paths: the unrolled scalar RK4 and the vectorised one with sensitivities
    x0 = trim(model, p_true).state
    a = simulate(model, p_true, TIMES, ELEVATOR, x0)
    b = simulate_with_sensitivities(model, p_true, TIMES, ELEVATOR, x0)
    np.testing.assert_array_equal(a.outputs, b.outputs)


def test_rk4_converges_at_fourth_order(model, p_true):
    x0 = trim(model, p_true).state
    times = np.array([0.0, 2.0])
    u = np.array([0.04, 0.04])
    ref = simulate(model, p_true, times, u, x0, max_step=0.001).outputs[-1]
    e1 = np.abs(simulate(model, p_true, times, u, x0, max_step=0.1).outputs[-1] - ref).max()
    e2 = np.abs(simulate(model, p_true, times, u, x0, max_step=0.05).outputs[-1] - ref).max()
    assert 12 < e1 / e2 < 20  # 2^4 = 16


def test_divergence_is_reported_with_time_and_state(model, p_true):
    times = np.arange(0, 20.0001, 0.05)
    with pytest.raises(SimulationDiverged, match=r'diverged at t = \d+\.\d+ s: (theta|chi|q) = ') as info:
        simulate(model, p_true, times, np.full(times.size, 0.3), np.zeros(4))
    assert 0 < info.value.time < 20


def test_a_state_that_overflows_inside_a_step_is_divergence_not_a_math_error(model, p_true):
    times = np.arange(0, 1.0001, 0.05)
    elevator = np.full(times.size, 1e200)  # sin(inf) inside an RK4 stage raises ValueError
    with pytest.raises(SimulationDiverged, match=r'simulation diverged between 0 s and 1 s: a state overflowed'):
        simulate(model, p_true, times, elevator, np.zeros(4))


def test_bad_inputs_are_named(model, p_true):
    with pytest.raises(DataError, match='strictly increasing'):
        simulate(model, p_true, np.array([0.0, 1.0, 1.0]), np.zeros(3), np.zeros(4))
    with pytest.raises(DataError, match='hold must be one of'):
        simulate(model, p_true, TIMES, ELEVATOR, np.zeros(4), hold='cubic')


def test_sensitivities_of_several_kept_trajectories_equal_one_at_a_time():
    # segments of unequal length, a servo (5 states, a started servo's d x0 / d p) and
    # initial-state columns on some only: the batched pass must pad and split exactly
    model = PitchPlaneModel(effects=[make_effect('actuator_lag'), make_effect('quadratic_drag')])
    p = model.parameter_vector({'tau_servo': 0.15, 'Z_wabsw': -0.5, 'M_qabsq': -0.02})
    x0 = model.initial_state(trim(model, p).state[:4], ELEVATOR[0])
    spans = [(TIMES, ELEVATOR), (TIMES[:37], ELEVATOR[:37] + 0.01), (TIMES[:2], ELEVATOR[:2])]
    columns = [True, False, True]
    start = np.zeros((model.n_states, model.n_parameters))
    start[4, model.index('tau_servo')] = 0.3
    starts = [None, start, None]
    kept = [simulate(model, p, t, u, x0, keep_stages=True) for t, u in spans]
    batched = with_sensitivities(model, kept, initial_state_columns=columns, initial_sensitivities=starts)
    for (t, u), col, s, tr in zip(spans, columns, starts, batched):
        one = simulate_with_sensitivities(model, p, t, u, x0, initial_state_columns=col, initial_sensitivity=s)
        np.testing.assert_array_equal(tr.outputs, one.outputs)
        np.testing.assert_allclose(tr.output_sensitivities, one.output_sensitivities, rtol=1e-12, atol=1e-14)


def test_sensitivities_need_kept_stages_at_one_parameter_vector(model, p_true):
    x0 = trim(model, p_true).state
    plain = simulate(model, p_true, TIMES, ELEVATOR, x0)
    with pytest.raises(DataError, match='kept no stage states: simulate it with keep_stages=True'):
        with_sensitivities(model, [plain])
    with pytest.raises(DataError, match='no trajectories given'):
        with_sensitivities(model, [])
    other = p_true.copy()
    other[0] *= 1.01
    kept = [simulate(model, q, TIMES, ELEVATOR, x0, keep_stages=True) for q in (p_true, other)]
    with pytest.raises(DataError, match='different parameters'):
        with_sensitivities(model, kept)


def test_a_huge_gap_between_rows_is_refused_before_any_memory_is_taken(model, p_true):
    from vehicle_sysid.core.errors import DataError
    from vehicle_sysid.core.simulation import simulate

    times = np.concatenate([np.arange(0.0, 5.0, 0.05), 1e6 + np.arange(0.0, 5.0, 0.05)])
    with pytest.raises(DataError, match=r'would take 2e\+07 RK4 steps of 0.05 s, more than 1e\+07; the longest gap between '
                                        r'rows is 999995 s \(rows 100-101 of 200\): cut the log there'):
        simulate(model, p_true, times, np.zeros(times.size), model.initial_state([0.0, 0.0, 0.0, 0.0], 0.0))


SPEED_RATIO = 1.0 + 0.03 * np.sin(2 * np.pi * TIMES / 4.0)  # open loop: a larger change would tumble the vehicle in 5 s


def test_a_measured_speed_is_integrated_as_the_independent_truth_flies_it(model, p_true):
    """Gamma(t) = U(t) / l in the package and in the truth (written separately), at the same fine step."""
    from vehicle_sysid.testing import TruthModel, ZohCommand

    x0 = trim(model, p_true).state
    u0 = model.vehicle.speed
    fine = simulate(model, p_true, TIMES, ELEVATOR, x0, max_step=0.0005, speed_ratio=SPEED_RATIO)
    truth = TruthModel(model.vehicle, SEED_TRUE, step=0.0005, speed=lambda t: u0 * float(np.interp(t, TIMES, SPEED_RATIO)))
    command = ZohCommand(TIMES, ELEVATOR)
    x = (*x0, float(ELEVATOR[0]))
    outputs = [truth.measure(x)]
    for a, b in zip(TIMES[:-1], TIMES[1:]):
        x = truth.advance(x, float(a), float(b), command)
        outputs.append(truth.measure(x))
    np.testing.assert_allclose(fine.outputs, np.array(outputs), atol=1e-9)
    still = simulate(model, p_true, TIMES, ELEVATOR, x0, max_step=0.0005)
    assert np.abs(still.outputs - fine.outputs).max() > 1e-3  # and the speed matters


@pytest.mark.parametrize('hold', ['zoh', 'linear'])
def test_sensitivities_with_a_measured_speed_match_central_differences(model, p_true, hold):
    x0 = trim(model, p_true).state
    tr = simulate_with_sensitivities(model, p_true, TIMES, ELEVATOR, x0, hold=hold, initial_state_columns=True,
                                     speed_ratio=SPEED_RATIO)
    for j in range(model.n_parameters):
        step = 1e-6 * max(abs(p_true[j]), 1e-3)
        up, down = p_true.copy(), p_true.copy()
        up[j] += step
        down[j] -= step
        fd = (simulate(model, up, TIMES, ELEVATOR, x0, hold=hold, speed_ratio=SPEED_RATIO).outputs
              - simulate(model, down, TIMES, ELEVATOR, x0, hold=hold, speed_ratio=SPEED_RATIO).outputs) / (2 * step)
        assert np.max(np.abs(tr.output_sensitivities[:, :, j] - fd)) <= 1e-6 * np.max(np.abs(fd)), model.parameter_names[j]


def test_a_speed_ratio_needs_the_coefficient_form_and_positive_values(model, p_true):
    x0 = trim(model, p_true).state
    with pytest.raises(DataError, match='speed_ratio must be positive and finite on every row'):
        simulate(model, p_true, TIMES, ELEVATOR, x0, speed_ratio=-SPEED_RATIO)
