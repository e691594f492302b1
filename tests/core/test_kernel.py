"""The compiled simulation kernel: the same numbers as the NumPy paths, and when it is used."""

import numpy as np
import pytest

from vehicle_sysid.core import kernel
from vehicle_sysid.core.coefficients import SEED_INITIAL
from vehicle_sysid.core.effects import EFFECT_LIBRARY, VISIBLE_EXAMPLES, make_effect
from vehicle_sysid.core.errors import ModelError
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.linear import trim
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.simulation import simulate, simulate_with_sensitivities

pytestmark = pytest.mark.skipif(kernel.warm() != 'numba', reason='numba is not installed')


@pytest.fixture
def backend():
    """Switch the kernel for one test; the mode before it afterwards."""
    before = kernel._mode
    yield kernel.set_backend
    kernel._mode = before


def _case(seed: int, parametrisation: str, effect: str | None):
    """A model, parameters 10 % off its defaults, irregular row times with sub-steps and a
    random elevator about the trim, from ``seed``."""
    rng = np.random.default_rng(seed)
    effects = [make_effect(effect)] if effect else []
    model = PitchPlaneModel(effects=effects, parametrisation=parametrisation)
    p = model.parameter_vector()
    base = model.n_base_parameters
    p[:base] *= 1 + 0.1 * rng.uniform(-1, 1, base)
    if effect:
        p = model.parameter_vector({**model.as_dict(p), **VISIBLE_EXAMPLES[effect]})
    # rows 0.04-0.17 s apart: some intervals take one RK4 step, some take several
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.04, 0.17, 22))])
    op = trim(model, p)
    elevator = op.elevator + 0.003 * np.sign(np.sin(times * rng.uniform(1.0, 3.0)))
    x0 = model.initial_state(op.state + rng.normal(0, [0.001, 0.003, 0.003, 0.0]), elevator[0])
    return model, p, times, elevator, x0


def _both(backend, *args, **kwargs):
    results = []
    for name in ('numba', 'numpy'):
        backend(name)
        results.append(simulate_with_sensitivities(*args, **kwargs))
    return results


@pytest.mark.parametrize('parametrisation', ['coefficients', 'eq17'])
@pytest.mark.parametrize('effect', [None, *EFFECT_LIBRARY])
@pytest.mark.parametrize('hold', ['zoh', 'linear'])
def test_compiled_outputs_and_sensitivities_equal_the_numpy_paths_to_1e_12(backend, parametrisation, effect, hold):
    # the base model, with fin offsets or a delay, takes the compiled loops; forces and a
    # servo the compiled propagation of their stage Jacobians
    for seed in (1, 2):
        model, p, times, elevator, x0 = _case(seed, parametrisation, effect)
        compiled, numpy = _both(backend, model, p, times, elevator, x0, hold=hold, initial_state_columns=True)
        assert np.max(np.abs(compiled.outputs - numpy.outputs)) <= 1e-12 * np.max(np.abs(numpy.outputs))
        scale = np.max(np.abs(numpy.output_sensitivities), axis=(0, 1))  # per column
        assert np.all(scale > 0)
        assert np.all(np.max(np.abs(compiled.output_sensitivities - numpy.output_sensitivities), axis=(0, 1)) <= 1e-12 * scale)


@pytest.mark.parametrize('parametrisation', ['coefficients', 'eq17'])
@pytest.mark.parametrize('effects', [('actuator_lag', 'actuator_delay'), ('quadratic_drag', 'actuator_delay', 'elevator_bias'),
                                     ('buoyancy_offset', 'periodic_disturbance', 'actuator_lag', 'pitch_sensor_bias')])
def test_several_effects_sensitivities_compiled_stage_by_stage_are_those_of_the_stored_stage_jacobians(
        backend, parametrisation, effects):
    from vehicle_sysid.core import simulation

    rng = np.random.default_rng(len(effects))
    model = PitchPlaneModel(effects=[make_effect(e) for e in effects], parametrisation=parametrisation)
    values = {k: v for e in effects for k, v in VISIBLE_EXAMPLES[e].items()}
    p = model.parameter_vector({**model.as_dict(model.parameter_vector()), **values})
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.04, 0.17, 22))])
    op = trim(model, p)
    elevator = op.elevator + 0.003 * np.sign(np.sin(times * 2.0))
    x0 = model.initial_state(op.state, elevator[0])
    backend('numba')
    path = simulate(model, p, times, elevator, x0, keep_stages=True)._path
    start = rng.normal(0, 0.01, (model.n_states, model.n_parameters))
    compiled = simulation._compiled_effect_sensitivities(model, [path, path], [True, False], [start, None])
    a, b = simulation._stage_jacobians(model, [path, path])  # the NumPy evaluation of every stage
    stored = simulation._propagated(model, [path, path], a, b, [True, False], [start, None])
    for c, s in zip(compiled, stored):
        assert np.array_equal(c, s)  # the same terms in the same order: the same bits
    numpy_path = _both(backend, model, p, times, elevator, x0, initial_state_columns=True)[1]
    out = model.output_state_jacobian() @ compiled[1] + model.output_offset(p)[1]  # the second path: no start, no state columns
    expected = numpy_path.output_sensitivities[..., :model.n_parameters]
    assert np.max(np.abs(out - expected)) <= 1e-12 * np.max(np.abs(expected))


def test_a_servo_settled_by_its_command_history_is_the_same_to_the_bit_either_way(backend):
    # 9 s of 20-Hz commands: the recursion a lag's every segment start runs at every evaluation
    rng = np.random.default_rng(4)
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.03, 0.07, 180))])
    values = 0.05 * np.sign(np.sin(times * 1.7)) + 0.01 * rng.normal(size=times.size)
    lag = make_effect('actuator_lag')
    settled = []
    for name in ('numba', 'numpy'):
        backend(name)
        settled.append(lag.settle(times, values, np.array([0.15])))
    (s_compiled, ds_compiled), (s_numpy, ds_numpy) = settled
    assert s_compiled == s_numpy and np.array_equal(ds_compiled, ds_numpy)
    # and its derivative is d(fin)/d(tau): a central difference agrees
    backend('numba')
    step = 1e-6
    up, down = (lag.settle(times, values, np.array([0.15 + d]))[0] for d in (step, -step))
    assert ds_compiled[0] == pytest.approx((up - down) / (2 * step), rel=1e-6)


def test_a_start_that_depends_on_the_parameters_is_carried_the_same_way(backend):
    model, p, times, elevator, x0 = _case(3, 'coefficients', None)
    start = np.random.default_rng(3).normal(0, 0.01, (4, model.n_parameters))
    compiled, numpy = _both(backend, model, p, times, elevator, x0, initial_sensitivity=start)
    scale = np.max(np.abs(numpy.output_sensitivities))
    assert np.max(np.abs(compiled.output_sensitivities - numpy.output_sensitivities)) <= 1e-12 * scale
    assert np.allclose(compiled.output_sensitivities[0], model.output_state_jacobian() @ start)


def test_the_table1_fit_is_the_same_with_either_backend_to_1e_10(backend, table1_rounded):
    fits = []
    for name in ('numba', 'numpy'):
        backend(name)
        fits.append(OutputErrorEstimator(intervals='linearised').fit(table1_rounded, SEED_INITIAL))
    assert fits[0].iterations == fits[1].iterations == 19
    assert np.max(np.abs(fits[0].values / fits[1].values - 1)) < 1e-10
    assert fits[0].std == pytest.approx(fits[1].std, rel=1e-8)


def test_divergence_is_named_the_same_way_compiled(backend, model, p_true):
    backend('numba')
    times = np.arange(0, 20.0001, 0.05)
    with pytest.raises(Exception, match=r'diverged at t = \d+\.\d+ s: (theta|chi|q) = '):
        simulate(model, p_true, times, np.full(times.size, 0.3), np.zeros(4))
    times = np.arange(0, 1.0001, 0.05)
    with pytest.raises(Exception, match=r'simulation diverged between 0 s and 1 s: a state overflowed'):
        simulate(model, p_true, times, np.full(times.size, 1e200), np.zeros(4))


def test_an_unknown_backend_is_named(backend, model, p_true):
    with pytest.raises(ModelError, match="kernel backend must be one of auto, numba, numpy, got 'fast'"):
        backend('fast')
    kernel._mode = 'fast'  # as VEHICLE_SYSID_KERNEL=fast would leave it
    with pytest.raises(ModelError, match="VEHICLE_SYSID_KERNEL must be one of auto, numba, numpy, got 'fast'"):
        simulate(model, p_true, np.arange(0, 1.0001, 0.05), np.zeros(21), np.zeros(4))


@pytest.fixture
def fresh_auto(monkeypatch, tmp_path):
    """The mode auto in a process that has not decided yet, with its ready marker in tmp_path;
    background compiles are counted, not started."""
    started = []
    marker = tmp_path / 'kernel.ready'
    monkeypatch.setattr(kernel, '_mode', 'auto')
    monkeypatch.setattr(kernel, '_compiled', {})
    monkeypatch.setattr(kernel, '_work', [0])
    monkeypatch.setattr(kernel, '_ready_marker', lambda: marker)
    monkeypatch.setattr(kernel, '_compile_in_background', lambda: started.append(1))
    return marker, started


def test_auto_takes_the_compiled_loops_after_enough_work_when_the_cache_is_ready(fresh_auto):
    marker, started = fresh_auto
    marker.touch()
    assert not kernel.compiled(kernel.AUTO_STEPS - 1)  # a small fit never loads numba
    assert kernel.compiled(1)
    assert kernel.compiled(0) and not started


def test_auto_compiles_in_the_background_and_stays_on_numpy_when_the_cache_is_not_ready(fresh_auto):
    marker, started = fresh_auto
    assert not kernel.compiled(kernel.AUTO_STEPS)
    assert started == [1]
    marker.touch()  # the background compile finished: this process has decided already
    assert not kernel.compiled(kernel.AUTO_STEPS) and started == [1]


def test_warm_without_compiling_loads_only_a_ready_cache(fresh_auto):
    marker, started = fresh_auto
    assert kernel.warm(compile=False) == 'numpy' and started == [1]
    marker.touch()
    assert kernel.warm(compile=False) == 'numba'


def test_without_numba_the_numpy_paths_are_chosen(monkeypatch, fresh_auto, model, p_true):
    import builtins

    real_import = builtins.__import__

    def no_numba(name, *args, **kwargs):
        if name == 'numba':
            raise ImportError('No module named numba')
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, '__import__', no_numba)
    monkeypatch.setattr(kernel, '_ready_marker', lambda: None)  # what no numba distribution gives
    assert kernel.warm() == 'numpy'
    kernel._mode = 'numba'
    assert kernel.backend() == 'numpy'
    tr = simulate_with_sensitivities(model, p_true, np.arange(0, 2.0001, 0.05), np.full(41, 0.03), np.zeros(4))
    assert tr.output_sensitivities.shape == (41, 2, 10)


def test_a_background_compile_is_started_once_while_another_is_young(monkeypatch, tmp_path):
    started = []
    monkeypatch.setattr(kernel, '_ready_marker', lambda: tmp_path / 'kernel.ready')
    monkeypatch.setattr(kernel.subprocess, 'Popen', lambda command, **kwargs: started.append(command) or object())
    for _ in range(2):  # two processes, one after the other
        monkeypatch.setattr(kernel, '_background', [])
        kernel._compile_in_background()
    assert len(started) == 1 and (tmp_path / 'kernel.compiling').exists()
    assert "sys.path.insert(0, " in started[0][-1] and 'kernel.warm()' in started[0][-1]
