"""The independent truth (vehicle_sysid.testing): agreement with the package's model where
they must agree, accuracy of its integrator, and the closed-loop log generator."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.core.effects import VISIBLE_EXAMPLES, make_effect
from vehicle_sysid.core.errors import DataError, ModelError
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.vehicle import SEED_TORPEDO
from vehicle_sysid.io.csv_log import read_csv_log
from vehicle_sysid.testing import (
    EXCITATION_KINDS,
    NPS_AUV_II,
    NPS_AUV_II_COEFFICIENTS,
    Scenario,
    TruthEffects,
    TruthModel,
    integrate,
    make_log,
    random_scenario,
    rhs,
    trim,
)

VEHICLES = {
    'seed': (SEED_TORPEDO, dict(SEED_TRUE)),
    'nps': (NPS_AUV_II, dict(NPS_AUV_II_COEFFICIENTS)),
}


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    x = rng.uniform([-0.3, -1.0, -1.0, -5.0], [0.3, 1.0, 1.0, 5.0], size=(n, 4))
    return x, rng.uniform(-0.35, 0.35, size=n)


# ---------------------------------------------------------------------------- (a) agreement
@pytest.mark.parametrize('which', VEHICLES)
def test_rhs_agrees_with_package_model(which):
    vehicle, coeffs = VEHICLES[which]
    model = PitchPlaneModel(vehicle)
    dyn = model.at(model.parameter_vector(coeffs))
    x, u = _random_states(np.random.default_rng(1), 200)
    for xi, ui in zip(x, u):
        mine, theirs = rhs(xi, ui, vehicle, coeffs), dyn.derivative(0.0, xi, ui)
        # relative to the row's largest component: a component may nearly cancel
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12 * np.abs(theirs).max())


@pytest.mark.parametrize('name', ['quadratic_drag', 'buoyancy_offset', 'periodic_disturbance', 'elevator_bias', 'actuator_lag'])
def test_effect_parameters_mean_what_the_package_means(name):
    """Same parameter values, same right-hand side: an estimate compares with the truth's value."""
    params = VISIBLE_EXAMPLES[name]
    options = {'omega': params['omega_wave']} if name == 'periodic_disturbance' else {}
    model = PitchPlaneModel(SEED_TORPEDO, [make_effect(name, **options)])
    dyn = model.at(model.parameter_vector({**SEED_TRUE, **params}))
    truth = TruthModel(SEED_TORPEDO, SEED_TRUE, TruthEffects.from_list([(name, params)]))
    rng = np.random.default_rng(2)
    x, u = _random_states(rng, 50)
    for xi, ui, t, fin in zip(x, u, rng.uniform(0, 30, 50), rng.uniform(-0.3, 0.3, 50)):
        full = np.append(xi, fin)
        theirs = dyn.derivative(t, full if model.n_states == 5 else xi, ui)
        mine = np.array(truth.derivative(t, full, ui))[: model.n_states]
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12 * np.abs(theirs).max())


def test_truth_does_not_import_the_package_model():
    code = ('import sys, vehicle_sysid.testing; '
            'bad = [m for m in ("model", "simulation", "effects", "autopilot") if "vehicle_sysid.core." + m in sys.modules]; '
            'print(",".join(bad))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ''


# ---------------------------------------------------------------------------- (b) integrator
def _doublet(tr, amplitude, period=0.05, duration=10.0):
    times = np.arange(int(round(duration / period)) + 1) * period
    cmd = np.full(times.size, tr.elevator)
    cmd[(times >= 1.0) & (times < 1.5)] += amplitude
    cmd[(times >= 1.5) & (times < 2.0)] -= amplitude
    return times, cmd


@pytest.mark.parametrize('which, amplitude', [('seed', 0.001), ('nps', 0.03)])
def test_rk4_agrees_with_solve_ivp(which, amplitude):
    """10 s open loop from trim (the seed torpedo is unstable: a small doublet keeps it in range)."""
    vehicle, coeffs = VEHICLES[which]
    tr = trim(vehicle, coeffs)
    times, cmd = _doublet(tr, amplitude)
    x0 = np.array([tr.chi, tr.theta, 0.0, 0.0])
    mine = integrate(vehicle, coeffs, x0, times, cmd).states
    ref, x = [x0], x0
    for k in range(times.size - 1):  # one solve per held command: no discontinuity inside
        sol = solve_ivp(lambda t, y: rhs(y, cmd[k], vehicle, coeffs), (times[k], times[k + 1]), x,
                        method='DOP853', rtol=1e-10, atol=1e-14)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    assert np.ptp(ref[:, 1]) > 1e-3  # the doublet did move the vehicle
    # measured 1.4e-11 rad / 4e-11 m (seed), 5e-15 (nps); stated tolerance 1e-9 rad and 1e-8 m
    assert np.abs(mine[:, 1] - ref[:, 1]).max() < 1e-9
    assert np.abs(mine[:, 3] - ref[:, 3]).max() * vehicle.length < 1e-8
    np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------- (c) autopilot
@pytest.mark.parametrize('which', VEHICLES)
def test_autopilot_keeps_both_vehicles_bounded(which):
    vehicle, coeffs = VEHICLES[which]
    for kind in EXCITATION_KINDS:
        log = make_log(Scenario(vehicle=vehicle, coefficients=coeffs, duration=120.0, excitation=kind, amplitude=0.05,
                                unit=0.8, excitation_repeat=20.0 if kind in ('doublet', '3-2-1-1') else None,
                                depth_change=6.0, depth_change_at=5.0, pitch_noise=0.0, depth_noise=0.0))
        theta, depth = log.states[:, 1], log.true_outputs[:, 1]
        assert np.abs(theta).max() < math.radians(30), kind
        assert np.abs(log.states[:, 2]).max() < 1.0, kind
        assert np.abs(depth - 10.0).max() < 10.0, kind
        # settles near the commanded 16 m
        assert abs(depth[-200:].mean() - 16.0) < 1.0, kind


# ---------------------------------------------------------------------------- (d) trim
@pytest.mark.parametrize('which', VEHICLES)
@pytest.mark.parametrize('effects', [(), (('buoyancy_offset', {'delta_WB': 0.002}), ('elevator_bias', {'elevator_bias': 0.02}),
                                          ('quadratic_drag', VISIBLE_EXAMPLES['quadratic_drag']))])
def test_trim_is_a_fixed_point(which, effects):
    vehicle, coeffs = VEHICLES[which]
    truth = TruthModel(vehicle, coeffs, TruthEffects.from_list(effects))
    tr = truth.trim()
    f = truth.derivative(0.0, (tr.chi, tr.theta, 0.0, 0.3, tr.elevator), tr.elevator)
    assert max(abs(v) for v in f) < 1e-12


def test_seed_trim_matches_the_notes():
    tr = trim(SEED_TORPEDO, SEED_TRUE)
    assert tr.chi == pytest.approx(-0.01075, abs=5e-6)
    assert tr.theta == pytest.approx(-0.00262, abs=5e-6)
    assert tr.elevator == pytest.approx(0.0305, abs=5e-5)


# ---------------------------------------------------------------------------- (e) logs
SHORT = dict(duration=6.0, control_period=0.02, sample_period=0.1, excitation='doublet', unit=0.5)


def test_make_log_is_deterministic_and_seeded():
    a, b = make_log(Scenario(**SHORT, seed=3)), make_log(Scenario(**SHORT, seed=3))
    for field in ('time', 'elevator', 'pitch', 'depth'):
        np.testing.assert_array_equal(getattr(a.record, field), getattr(b.record, field))
    c = make_log(Scenario(**SHORT, seed=4))
    np.testing.assert_array_equal(a.true_outputs, c.true_outputs)  # same flight (doublet, no random input)
    measured = np.isfinite(a.record.pitch)
    assert not np.any(a.record.pitch[measured] == c.record.pitch[measured])  # different noise


def test_sample_period_gives_the_expected_nan_pattern(tmp_path):
    log = make_log(Scenario(**SHORT))
    rec = log.record
    assert rec.initial_state is None
    assert rec.time.size == 301 and rec.time[-1] == pytest.approx(6.0)
    expected = np.arange(rec.time.size) % 5 == 0
    np.testing.assert_array_equal(np.isfinite(rec.pitch), expected)
    np.testing.assert_array_equal(np.isfinite(rec.depth), expected)
    assert np.all(np.isfinite(rec.elevator))
    np.testing.assert_allclose(log.initial_state, [log.operating_point.chi, log.operating_point.theta, 0.0, 10.0 / SEED_TORPEDO.length])
    path = tmp_path / 'log.csv'
    log.to_csv(path)
    back = read_csv_log(path)
    for field in ('time', 'elevator', 'pitch', 'depth'):
        np.testing.assert_array_equal(getattr(back, field), getattr(rec, field))


def test_random_scenarios_replay_and_stay_in_range():
    rng = np.random.default_rng(11)
    for _ in range(4):
        scenario = random_scenario(rng, duration_range=(6.0, 15.0), effect_probability=1.0)
        assert 6.0 - scenario.control_period <= scenario.duration <= 15.0 + scenario.control_period
        assert 5.0 - 1e-9 <= 1 / scenario.sample_period <= 1 / scenario.control_period + 1e-9
        first, again = make_log(scenario), make_log(dataclasses.replace(scenario))
        np.testing.assert_array_equal(first.record.pitch, again.record.pitch)
        assert set(first.effect_parameters) == {scenario.effects[0][0]}


def test_bad_arguments_are_named():
    with pytest.raises(DataError, match='sample_period'):
        Scenario(control_period=0.05, sample_period=0.12)
    with pytest.raises(ModelError, match='unknown effect'):
        Scenario(effects=[('wobble', {})])
    with pytest.raises(ModelError, match='tau_servo'):
        TruthEffects.from_list([('actuator_lag', {})])
    with pytest.raises(ModelError, match='excitation'):
        Scenario(excitation='sine')


# ---------------------------------------------------------------------------- (f) effects
def _quiet(**changes) -> Scenario:
    base = dict(duration=10.0, excitation='3-2-1-1', unit=0.4, depth_change=2.0, pitch_noise=0.0, depth_noise=0.0)
    return Scenario(**{**base, **changes})


def test_pitch_sensor_bias_shifts_measured_pitch_exactly():
    plain = make_log(_quiet())
    biased = make_log(_quiet(effects=[('pitch_sensor_bias', {'pitch_bias': 0.01})]))
    np.testing.assert_array_equal(biased.states, plain.states)
    np.testing.assert_allclose(biased.record.pitch - plain.record.pitch, 0.01, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(biased.record.depth, plain.record.depth)


def test_elevator_bias_is_absorbed_by_the_trim_command():
    """Steady flight: the fin angle is unchanged, so the command is lower by exactly the bias."""
    steady = dict(excitation='none', depth_change=0.0)
    plain = make_log(_quiet(**steady))
    biased = make_log(_quiet(**steady, effects=[('elevator_bias', {'elevator_bias': 0.02})]))
    np.testing.assert_allclose(biased.record.elevator, plain.record.elevator - 0.02, atol=1e-12)
    np.testing.assert_allclose(biased.fin, plain.fin, atol=1e-12)
    np.testing.assert_allclose(biased.states, plain.states, atol=1e-12)


def _open_loop(effects, x0_change=(0.0, 0.0, 0.0, 0.0), duration=2.0, step_at=None, vehicle=SEED_TORPEDO, coeffs=SEED_TRUE):
    tr = trim(vehicle, coeffs)
    times = np.arange(int(round(duration / 0.05)) + 1) * 0.05
    cmd = np.full(times.size, tr.elevator)
    if step_at is not None:
        cmd[times >= step_at] += 0.05
    x0 = np.array([tr.chi, tr.theta, 0.0, 0.0]) + x0_change
    return integrate(vehicle, coeffs, x0, times, cmd, effects=effects)


@pytest.mark.parametrize('which', VEHICLES)
def test_buoyancy_offset_makes_a_heavier_vehicle_sink(which):
    """At first: over 2 s the seed torpedo rises instead (the heave speed's Munk moment pitches it nose-up)."""
    vehicle, coeffs = VEHICLES[which]
    plain = _open_loop((), duration=0.5, vehicle=vehicle, coeffs=coeffs)
    heavy = _open_loop([('buoyancy_offset', {'delta_WB': 0.002})], duration=0.5, vehicle=vehicle, coeffs=coeffs)
    assert np.all(heavy.states[1:, 0] > plain.states[1:, 0])
    assert heavy.outputs[-1, 1] > plain.outputs[-1, 1] + 5e-3


def test_quadratic_drag_slows_a_heave_disturbance():
    kick = (0.05, 0.0, 0.0, 0.0)
    plain = _open_loop((), kick, duration=0.5)
    drag = _open_loop([('quadratic_drag', {'Z_wabsw': -0.5})], kick, duration=0.5)
    assert drag.states[-1, 0] < plain.states[-1, 0]
    assert drag.outputs[-1, 1] < plain.outputs[-1, 1]


@pytest.mark.parametrize('which', VEHICLES)
def test_periodic_disturbance_pushes_down_when_its_cosine_term_is_positive(which):
    vehicle, coeffs = VEHICLES[which]
    plain = _open_loop((), duration=0.5, vehicle=vehicle, coeffs=coeffs)
    wave = _open_loop([('periodic_disturbance', {'Z_wave_c': 0.002, 'omega_wave': 1.0})], duration=0.5, vehicle=vehicle, coeffs=coeffs)
    assert wave.outputs[-1, 1] > plain.outputs[-1, 1] + 5e-3
    sine = _open_loop([('periodic_disturbance', {'Z_wave_s': 0.002, 'omega_wave': 1.0})], duration=0.5, vehicle=vehicle, coeffs=coeffs)
    assert plain.outputs[-1, 1] < sine.outputs[-1, 1] < wave.outputs[-1, 1]  # sin starts at 0


def test_actuator_lag_is_a_first_order_servo():
    tau = 0.15
    run = _open_loop([('actuator_lag', {'tau_servo': tau})], duration=3.0, step_at=1.0)
    plain = _open_loop((), duration=3.0, step_at=1.0)
    tr = trim(SEED_TORPEDO, SEED_TRUE)
    i = int(round((1.0 + tau) / 0.05))
    assert run.fin[i] - tr.elevator == pytest.approx(0.05 * (1 - math.exp(-1)), abs=1e-9)
    assert abs(run.outputs[i, 0] - plain.outputs[0, 0]) < abs(plain.outputs[i, 0] - plain.outputs[0, 0])


@pytest.mark.parametrize('delay', [0.05, 0.0123])
def test_actuator_delay_equals_the_command_shifted_in_time(delay):
    """Any delay, not only whole steps: the truth equals the undelayed truth fed the shifted command."""
    tr = trim(SEED_TORPEDO, SEED_TRUE)
    times, cmd = _doublet(tr, 0.001, duration=4.0)
    x0 = [tr.chi, tr.theta, 0.0, 0.0]
    out = 0.003 + np.arange(400) * 0.01  # not on a switch instant, where the held value is ambiguous by round-off
    delayed = integrate(SEED_TORPEDO, SEED_TRUE, x0, times, cmd, out, effects=[('actuator_delay', {'delay': delay})])
    shifted = integrate(SEED_TORPEDO, SEED_TRUE, x0, np.r_[0.0, times + delay], np.r_[cmd[0], cmd], out)
    np.testing.assert_allclose(delayed.states, shifted.states, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(delayed.fin, shifted.fin, atol=0)
    plain = integrate(SEED_TORPEDO, SEED_TRUE, x0, times, cmd, out)
    assert np.abs(delayed.states[:, 1] - plain.states[:, 1]).max() > 1e-6
