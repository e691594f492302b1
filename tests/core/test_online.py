"""The running estimate: all non-overlapping windows so far in one fit, tightening as data come in."""

import dataclasses

import numpy as np
import pytest

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_TRUE
from vehicle_sysid.core.errors import SysidError
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.online import RunningEstimate, WindowFitter
from vehicle_sysid.core.record import Record
from vehicle_sysid.testing.logs import Scenario, identifier_windows, make_log

ADDED_MASS = ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot')


@pytest.fixture(scope='module')
def prbs_log():
    # the independent truth (RK4 at 0.005 s), 20 s of PRBS, realistic noise
    return make_log(Scenario(duration=20.0, excitation='prbs', amplitude=0.03, unit=0.5, pitch_noise=5e-4, depth_noise=5e-3,
                             depth_change_at=1.0, seed=11))


def test_the_running_estimate_tightens_and_stays_honest(prbs_log):
    model = PitchPlaneModel()
    # added mass known to 20 %, its prior 10 % off the truth (as from strip theory)
    priors = {n: (1.1 * SEED_TRUE[n], 0.2 * abs(SEED_TRUE[n])) for n in ADDED_MASS}
    fitter = WindowFitter(model, dict(SEED_TRUE), priors=priors)
    running = [fits.running for fits in map(fitter.fit, identifier_windows(prbs_log.record)) if fits.running is not None]
    assert len(running) == 4 and all(r.converged for r in running)  # windows ending at 5, 10, 15, 20 s
    first, last = running[0], running[-1]
    for name in ('Z_de', 'M_de', 'M_w', 'M_q'):
        k = model.index(name)
        assert last.std[k] < first.std[k]  # more data, tighter
        assert abs(last.values[k] / SEED_TRUE[name] - 1) < 0.1  # within 10 %
    z = [(last.values[model.index(n)] - SEED_TRUE[n]) / last.std[model.index(n)] for n in COEFFICIENT_NAMES]
    assert max(abs(v) for v in z) < 3.5, z
    assert len(last.initial_states) == 4  # one fit of the four windows, each with its own start


def test_overlapping_windows_are_not_counted_twice():
    running = RunningEstimate()
    base = np.arange(0, 5.001, 0.05)
    rec = lambda t0: Record(base, np.zeros(base.size), np.zeros(base.size), np.zeros(base.size), time_origin=t0)  # noqa: E731
    assert running.offer(rec(0.0)) and not running.offer(rec(2.5)) and running.offer(rec(5.0))
    assert len(running.windows) == 2 and running.since == 0.0


def test_the_horizon_forgets_old_windows():
    running = RunningEstimate(horizon=10.0)
    base = np.arange(0, 5.001, 0.05)
    for t0 in (0.0, 5.0, 10.0, 15.0):
        running.offer(Record(base, np.zeros(base.size), np.zeros(base.size), np.zeros(base.size), time_origin=t0))
    assert running.since == 10.0 and len(running.windows) == 2
    with pytest.raises(SysidError, match='horizon must be a positive number of seconds, got -1'):
        RunningEstimate(horizon=-1)


def _shifted(record, t0):
    return Record(record.time, record.elevator, record.pitch, record.depth, time_origin=t0)


@pytest.fixture(scope='module')
def changed_logs():
    """20 s of the seed torpedo, then 20 s of it with M_de 30 % weaker (a damaged fin)."""
    before = make_log(Scenario(duration=20.0, excitation='prbs', amplitude=0.03, unit=0.5, pitch_noise=5e-4, depth_noise=5e-3,
                               depth_change_at=1.0, seed=21))
    weaker = {**SEED_TRUE, 'M_de': 0.7 * SEED_TRUE['M_de']}
    after = make_log(Scenario(coefficients=weaker, duration=20.0, excitation='prbs', amplitude=0.03, unit=0.5,
                              pitch_noise=5e-4, depth_noise=5e-3, depth_change_at=1.0, seed=22))
    return before, after


def test_a_window_from_a_changed_vehicle_contradicts_the_running_estimate(changed_logs):
    before, after = changed_logs
    priors = {n: (1.1 * SEED_TRUE[n], 0.2 * abs(SEED_TRUE[n])) for n in ADDED_MASS}
    fitter = WindowFitter(PitchPlaneModel(), dict(SEED_TRUE), priors=priors)
    same = [fitter.fit(w) for w in identifier_windows(before.record, step=5.0)]
    # the same vehicle's windows agree with what came before them (the first has nothing to agree with)
    assert same[0].agreement_p is None
    assert all(f.agreement_p is not None and not f.contradicts for f in same[1:]), [f.agreement_p for f in same]
    changed = [fitter.fit(_shifted(w, 20.0 + w.time_origin)) for w in identifier_windows(after.record, step=5.0)]
    assert changed[0].contradicts, changed[0].agreement_p
    assert changed[0].agreement_statistic > 30


def test_with_a_horizon_the_running_estimate_follows_the_change_within_20_s(changed_logs):
    before, after = changed_logs
    priors = {n: (1.1 * SEED_TRUE[n], 0.2 * abs(SEED_TRUE[n])) for n in ADDED_MASS}
    model = PitchPlaneModel()
    k = model.index('M_de')
    remembering = WindowFitter(model, dict(SEED_TRUE), priors=priors)
    forgetting = WindowFitter(model, dict(SEED_TRUE), priors=priors, horizon=10.0)
    windows = [*identifier_windows(before.record, step=5.0), *(_shifted(w, 20.0 + w.time_origin) for w in identifier_windows(after.record, step=5.0))]
    last = {}
    for name, fitter in (('all', remembering), ('10 s', forgetting)):
        fits = [fitter.fit(w) for w in windows]
        last[name] = [f.running for f in fits if f.running is not None and f.running.converged][-1]
    new = 0.7 * SEED_TRUE['M_de']
    # 20 s after the change the 10-s horizon holds only the changed vehicle's data ...
    follows = last['10 s']
    assert abs(follows.values[k] - new) <= 3 * follows.std[k] and abs(follows.values[k] / new - 1) < 0.05
    # ... while the estimate of all data sits between the two vehicles, far from the new one
    stuck = last['all']
    assert SEED_TRUE['M_de'] < stuck.values[k] < new or new < stuck.values[k] < SEED_TRUE['M_de']
    assert abs(stuck.values[k] - new) > 3 * stuck.std[k]


def test_windows_of_an_unchanged_vehicle_rarely_contradict_even_with_ten_free_and_no_priors():
    # a test that ignored the running estimate's own uncertainty flagged 5 of 60 such windows
    p = []
    for seed in (30, 31, 32):
        log = make_log(Scenario(duration=30.0, excitation='prbs', amplitude=0.03, unit=0.5, pitch_noise=5e-4, depth_noise=5e-3,
                                depth_change_at=1.0, seed=seed))
        fitter = WindowFitter(PitchPlaneModel(), dict(SEED_TRUE))
        p += [f.agreement_p for f in map(fitter.fit, identifier_windows(log.record)) if f.agreement_p is not None]
    assert len(p) >= 25
    assert sum(v < 1e-3 for v in p) == 0
    assert sum(v < 0.05 for v in p) <= 4  # about 1.5 expected at the nominal 5 %


def test_on_logs_whose_servo_lags_the_running_estimate_keeps_converging():
    # the main job's situation (a 0.15-s servo lag the model lacks, PRBS, added-mass
    # priors, ten free from eta0): refitted from one start with a window's iterations, 1 of
    # these 18 refits converged (the running estimate stood still after 5 s); from the
    # starts WindowFitter._running_attempts tries, 15; with RUNNING_ITERATIONS too, 18
    model = PitchPlaneModel()
    priors = {n: (1.1 * SEED_TRUE[n], 0.2 * abs(SEED_TRUE[n])) for n in ADDED_MASS}
    tried = converged = 0
    for seed in (0, 1, 2):
        log = make_log(Scenario(duration=30.0, excitation='prbs', amplitude=0.03, unit=0.5, pitch_noise=5e-4, depth_noise=5e-3,
                                depth_change_at=1.0, effects=[('actuator_lag', {'tau_servo': 0.15})], seed=seed))
        fitter = WindowFitter(model, dict(SEED_INITIAL), priors=priors)
        for fits in map(fitter.fit, identifier_windows(log.record)):
            if fits.running is None and fits.running_message.startswith('window overlaps'):
                continue
            tried += 1
            converged += fits.running is not None and fits.running.converged
    assert tried == 18  # windows ending at 5, 10, ... 30 s
    assert converged >= 16, converged


def test_a_window_joins_from_its_own_converged_start_else_where_the_running_fit_left_off(prbs_log):
    model = PitchPlaneModel()
    fitter = WindowFitter(model, dict(SEED_TRUE))
    windows = list(identifier_windows(prbs_log.record, step=5.0))
    first = fitter.fit(windows[0])
    assert first.running.converged
    end_time, end_state = fitter._running_end
    assert end_time == pytest.approx(5.0)
    np.testing.assert_allclose(end_state, first.running.trajectories[0].states[-1, :4])
    own = fitter.fit_own(windows[1])[0]
    attempts = fitter._running_attempts(windows[1], own)
    # own converged fit first, then the running trajectory's end with this window's first
    # pitch and depth, then from rest; then the window's own coefficients
    assert own.converged and len(attempts) == 4
    np.testing.assert_array_equal(attempts[0][0], own.initial_states[0])
    continued = attempts[1][0]
    assert continued[0] == end_state[0] and continued[2] == end_state[2]
    assert continued[1] == windows[1].pitch[0] and continued[3] == windows[1].depth[0] / model.vehicle.length
    assert attempts[2][0] is None
    assert all(np.array_equal(c, fitter.running_start) for _, c in attempts[:3])
    np.testing.assert_array_equal(attempts[3][1], fitter.start)
    unconverged = dataclasses.replace(own, converged=False)
    order = fitter._running_attempts(windows[1], unconverged)
    np.testing.assert_array_equal(order[0][0], continued)
    np.testing.assert_array_equal(order[1][0], own.initial_states[0])
