import numpy as np
import pytest

from vehicle_sysid.core.effect_base import Effect
from vehicle_sysid.core.effects import EFFECT_LIBRARY, VISIBLE_EXAMPLES, make_effect
from vehicle_sysid.core.errors import ModelError
from vehicle_sysid.core.linear import trim
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.simulation import simulate, simulate_with_sensitivities

TIMES = np.arange(0, 4.0001, 0.05)
ELEVATOR = 0.0305 + 0.01 * np.sin(3 * TIMES)

# magnitudes at which each effect visibly changes the response over 4 s: the library's
# examples, the two constant forces at the smaller values these tests were written with
VALUES = {**VISIBLE_EXAMPLES, 'elevator_bias': {'elevator_bias': 0.004}, 'buoyancy_offset': {'delta_WB': 0.0004}}


def _model_with(name):
    effect = make_effect(name, **({'omega': 2.0} if name == 'periodic_disturbance' else {}))
    model = PitchPlaneModel(effects=[effect])
    return model, model.parameter_vector(VALUES[name])


def test_every_library_effect_has_test_values():
    assert set(VALUES) == set(EFFECT_LIBRARY)


@pytest.mark.parametrize('name', sorted(EFFECT_LIBRARY))
def test_effect_sensitivities_match_central_differences(name):
    model, p = _model_with(name)
    x0 = model.initial_state(trim(PitchPlaneModel(), PitchPlaneModel().parameter_vector()).state, ELEVATOR[0])
    tr = simulate_with_sensitivities(model, p, TIMES, ELEVATOR, x0)
    for j in range(model.n_parameters):
        h = 1e-6 * max(abs(p[j]), 1e-3)
        up, down = p.copy(), p.copy()
        up[j] += h
        down[j] -= h
        fd = (simulate(model, up, TIMES, ELEVATOR, x0).outputs - simulate(model, down, TIMES, ELEVATOR, x0).outputs) / (2 * h)
        scale = max(np.max(np.abs(fd)), 1e-12)
        assert np.max(np.abs(tr.output_sensitivities[:, :, j] - fd)) <= 1e-5 * scale, model.parameter_names[j]


@pytest.mark.parametrize('name', sorted(EFFECT_LIBRARY))
def test_effect_changes_the_response(name):
    model, p = _model_with(name)
    base = PitchPlaneModel()
    x_base = trim(base, base.parameter_vector()).state
    y_effect = simulate(model, p, TIMES, ELEVATOR, model.initial_state(x_base, ELEVATOR[0])).outputs
    y_base = simulate(base, base.parameter_vector(), TIMES, ELEVATOR, x_base).outputs
    assert np.max(np.abs(y_effect[:, 0] - y_base[:, 0])) > 1e-3  # > 0.06 degree of pitch somewhere


def test_a_user_effect_is_one_small_class():
    class ConstantMoment(Effect):
        name = 'constant_moment'
        parameter_names = ('M_0',)
        default_parameters = (0.0,)

        def forces(self, t, x, delta, p, vehicle):
            k = x.shape[0]
            dfdp = np.zeros((k, 2, 1))
            dfdp[:, 1, 0] = 1.0
            return np.tile([0.0, p[0]], (k, 1)), np.zeros((k, 2, 4)), np.zeros((k, 2)), dfdp

    model = PitchPlaneModel(effects=[ConstantMoment()])
    assert model.parameter_names[-1] == 'M_0'
    p = model.parameter_vector(M_0=1e-4)
    tr = simulate_with_sensitivities(model, p, TIMES, ELEVATOR, trim(PitchPlaneModel(), PitchPlaneModel().parameter_vector()).state)
    assert np.max(np.abs(tr.output_sensitivities[:, 0, -1])) > 0


def test_unknown_effect_and_clashing_names_are_errors():
    with pytest.raises(ModelError, match="unknown effect 'waves'; the library has quadratic_drag"):
        make_effect('waves')
    with pytest.raises(ModelError, match='reuses parameter name'):
        PitchPlaneModel(effects=[make_effect('elevator_bias'), make_effect('elevator_bias')])


def test_actuator_delay_of_zero_is_the_base_model_exactly():
    delayed = PitchPlaneModel(effects=[make_effect('actuator_delay')])
    base = PitchPlaneModel()
    x0 = trim(base, base.parameter_vector()).state
    y_delay = simulate(delayed, delayed.parameter_vector(delay=0.0), TIMES, ELEVATOR, x0).outputs
    y_base = simulate(base, base.parameter_vector(), TIMES, ELEVATOR, x0).outputs
    np.testing.assert_allclose(y_delay, y_base, rtol=0, atol=1e-14)


def test_actuator_delay_of_whole_intervals_is_the_command_shifted_by_rows():
    delayed = PitchPlaneModel(effects=[make_effect('actuator_delay')])
    base = PitchPlaneModel()
    x0 = trim(base, base.parameter_vector()).state
    shifted = np.concatenate([np.full(3, ELEVATOR[0]), ELEVATOR[:-3]])  # 3 rows of 0.05 s
    y_delay = simulate(delayed, delayed.parameter_vector(delay=0.15), TIMES, ELEVATOR, x0).outputs
    y_base = simulate(base, base.parameter_vector(), TIMES, shifted, x0).outputs
    np.testing.assert_allclose(y_delay, y_base, rtol=0, atol=1e-12)


@pytest.mark.parametrize('delay, bound', [(0.05, 1e-5), (0.171, 3e-4)])
def test_a_delay_off_the_rows_is_close_to_the_independent_truths_exact_transport_delay(delay, bound):
    # 0.1-s rows, two 0.05-s RK4 steps each, 3 s of +-0.02-rad square wave (pitch to -0.3
    # rad): a delay of whole steps is exact (measured 3.9e-7 rad: the RK4 error), one that
    # switches inside a step is off by where in the step the switch falls (measured 1.7e-4
    # rad).  Averaged over the row interval instead of the step, the same delays were off by
    # 7.4e-4 and 5.8e-4 rad.
    from vehicle_sysid.core.coefficients import SEED_TRUE
    from vehicle_sysid.core.vehicle import SEED_TORPEDO
    from vehicle_sysid.testing import integrate

    base = PitchPlaneModel()
    op = trim(base, base.parameter_vector())
    ts = np.round(np.arange(0.0, 3.0001, 0.1), 10)
    u = op.elevator + 0.02 * np.sign(np.sin(2 * np.pi * (ts + 0.05)))
    truth = integrate(SEED_TORPEDO, SEED_TRUE, op.state, ts, u, effects=[('actuator_delay', {'delay': delay})], step=0.0005)
    model = PitchPlaneModel(effects=[make_effect('actuator_delay')])
    y = simulate(model, model.parameter_vector(delay=delay), ts, u, op.state).outputs
    assert np.max(np.abs(y[:, 0] - truth.outputs[:, 0])) <= bound
    assert np.ptp(truth.outputs[:, 0]) > 0.2  # a response the delay shapes


@pytest.mark.parametrize('name', ['quadratic_drag', 'actuator_lag', 'buoyancy_offset', 'periodic_disturbance'])
def test_scalar_twins_integrate_like_the_vectorised_hooks(name):
    model, p = _model_with(name)
    effect = model.effects[0]
    # the same effect without its scalar twins takes the vectorised path
    plain = type('Plain', (type(effect),), {'scalar_forces': Effect.scalar_forces, 'scalar_servo': Effect.scalar_servo})
    plain_effect = plain(**({'omega': 2.0} if name == 'periodic_disturbance' else {}))
    assert effect.has_scalar_twin('forces') or effect.has_scalar_twin('servo')
    assert not (plain_effect.has_scalar_twin('forces') or plain_effect.has_scalar_twin('servo'))
    slow = PitchPlaneModel(effects=[plain_effect])
    x0 = model.initial_state(trim(PitchPlaneModel(), PitchPlaneModel().parameter_vector()).state, ELEVATOR[0])
    fast_run = simulate_with_sensitivities(model, p, TIMES, ELEVATOR, x0)
    slow_run = simulate_with_sensitivities(slow, p, TIMES, ELEVATOR, x0)
    np.testing.assert_allclose(fast_run.states, slow_run.states, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fast_run.output_sensitivities, slow_run.output_sensitivities, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('hold', ['zoh', 'linear'])
def test_a_delay_of_zero_has_the_slope_towards_positive_delays(hold):
    # d = 0 is the default start: a derivative taken on the side of negative delays made it
    # a false minimum, and an undeclared delay was never found from there
    from vehicle_sysid.core.simulation import InputSignal

    ts = np.arange(0.0, 1.0 + 1e-9, 0.1)
    signal = InputSignal(ts, np.where(ts >= 0.45, 0.1, 0.0) + 0.02 * ts, hold)
    t = ts[:-1]  # each interval's first RK4 stage: on the row itself
    interval = np.stack([ts[:-1], ts[1:]], axis=1)
    delay = make_effect('actuator_delay')
    u0, du = delay.command(t, interval, signal, np.array([0.0]))
    h = 1e-6
    u1, _ = delay.command(t, interval, signal, np.array([h]))
    np.testing.assert_allclose(du[:, 0], (u1 - u0) / h, rtol=1e-5, atol=1e-9)
    assert np.any(np.abs(du[:, 0]) > 0.1)  # the step at 0.5 s does move it
