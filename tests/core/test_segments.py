"""All segments of a log in one compiled call: the numbers of one call per segment, to the bit."""

import numpy as np
import pytest

from vehicle_sysid.core import kernel, problem, segments
from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.core.effects import VISIBLE_EXAMPLES, make_effect
from vehicle_sysid.core.errors import SimulationDiverged
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.problem import OutputErrorProblem, ParameterLayout, starting_states
from vehicle_sysid.core.record import split_record
from vehicle_sysid.testing.logs import Scenario, make_log

pytestmark = pytest.mark.skipif(kernel.warm() != 'numba', reason='numba is not installed')

EFFECT_SETS = [(), ('actuator_lag',), ('quadratic_drag',), ('pitch_sensor_bias',), ('elevator_bias',),
               ('buoyancy_offset', 'actuator_lag', 'periodic_disturbance')]


@pytest.fixture(scope='module')
def parts():
    """A 20-s log of the independent truth cut into 2.5-s segments (short enough that the effects do not take them off the limits)."""
    log = make_log(Scenario(duration=20.0, excitation='prbs', amplitude=0.03, unit=0.5, depth_change_at=1.0, seed=3))
    # each segment starts from the truth's state there (from rest, mid-manoeuvre, it would diverge)
    return [part.with_initial_state(log.states[np.searchsorted(log.record.time, part.time[0])])
            for part in split_record(log.record, 2.5)]


def _problem(effects, parts):
    model = PitchPlaneModel(effects=[make_effect(e) for e in effects])
    values = dict(SEED_TRUE)
    for e in effects:
        values.update(VISIBLE_EXAMPLES[e])
    p = model.parameter_vector(values)
    # every state estimated but the first segment's rates (state columns differ by segment)
    estimated = [['theta0', 'xi0'], *[['chi0', 'theta0', 'q0', 'xi0']] * (len(parts) - 1)]
    starts, estimated = starting_states(parts, estimated, model.vehicle.length)
    layout = ParameterLayout.build(model, model.parameter_names, p, starts, estimated)
    return OutputErrorProblem(model, parts, layout, (1.0, 1.0), 0.05, 'zoh'), layout.pack()


@pytest.mark.parametrize('effects', EFFECT_SETS, ids=lambda e: '+'.join(e) or 'base')
def test_one_call_for_all_segments_gives_each_segments_residuals_and_jacobian_to_the_bit(effects, parts, monkeypatch):
    batched, theta = _problem(effects, parts)
    assert segments.segment_model(batched.model, batched.model.at(batched.layout.unpack(theta)[0]), parts) is not None
    trial = batched.evaluate(theta)
    at_trial = batched.evaluate(theta, jacobian=True)  # the accepted trial: from its kept stage states
    fresh = _problem(effects, parts)[0].evaluate(theta, jacobian=True)  # simulated for the Jacobian
    monkeypatch.setattr(problem, 'segment_model', lambda *args: None)  # one simulation per segment
    single, _ = _problem(effects, parts)
    one_by_one = single.evaluate(theta, jacobian=True)
    assert batched.simulation_counter[0] == single.simulation_counter[0] == len(parts)  # the Jacobian did not simulate again
    for ev in (at_trial, fresh):
        np.testing.assert_array_equal(ev.residuals, one_by_one.residuals)
        np.testing.assert_array_equal(ev.jacobian, one_by_one.jacobian)
    np.testing.assert_array_equal(trial.residuals, one_by_one.residuals)
    for a, b in zip(trial.trajectories, one_by_one.trajectories):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.outputs, b.outputs)


def test_a_segment_that_diverges_raises_as_it_would_alone_counting_the_segments_before_it(parts, monkeypatch):
    messages, counts = [], []
    for batch in (True, False):
        if not batch:
            monkeypatch.setattr(problem, 'segment_model', lambda *args: None)
        prob, theta = _problem((), parts)
        p, x0s = prob.layout.unpack(theta)
        x0s[2][2] = 2.9  # the third segment starts pitching at 2.9 rad/s: it leaves the limits
        with pytest.raises(SimulationDiverged) as err:
            prob.evaluate(prob.layout.pack(p, x0s))
        messages.append(str(err.value))
        counts.append(prob.simulation_counter[0])
    assert messages[0] == messages[1]
    assert 'simulation diverged' in messages[0]
    assert counts == [3, 3]


def test_a_delay_or_a_measured_speed_is_simulated_segment_by_segment(parts):
    delayed = PitchPlaneModel(effects=[make_effect('actuator_delay')])
    p = delayed.parameter_vector({**SEED_TRUE, 'delay': 0.1})
    assert segments.segment_model(delayed, delayed.at(p), parts) is None
    base = PitchPlaneModel()
    with_speed = [part.__class__(**{**part.__dict__, 'speed': np.full(part.time.size, base.vehicle.speed)}) for part in parts]
    assert segments.segment_model(base, base.at(base.parameter_vector()), with_speed) is None
    assert segments.segment_model(base, base.at(base.parameter_vector()), parts) == (None,)
