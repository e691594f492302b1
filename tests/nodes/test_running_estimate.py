"""The running estimate over DDS: it tightens as windows come in, and a late echo gets the latest at once."""

from __future__ import annotations

import re
import subprocess
import sys
import time

from vehicle_sysid.closed_loop import read_estimates, running_history


def test_a_late_echo_receives_the_latest_running_estimate_and_it_tightened(nodes, tmp_path):
    estimates = tmp_path / 'estimates.jsonl'
    nodes.start('identifier', use_sim_time=True, window=5.0, step=2.5, init="'true'", estimates_file=str(estimates))
    nodes.start('autopilot', use_sim_time=True, excitation='prbs')
    # pitch_depth: autopilot, identifier; elevator_applied: identifier; /clock: autopilot, identifier
    sim = nodes.start('simulator', publish_clock=True, real_time_factor=1.0, duration=20.4, pitch_noise=5e-4, depth_noise=5e-3,
                      seed=3, wait_for_subscribers=5)
    sim.wait(120)
    deadline = time.monotonic() + 60
    while len(running_history(estimates)) < 2 and time.monotonic() < deadline:
        time.sleep(0.5)
    history = running_history(estimates)
    assert len(history) >= 2, [e['message'] for e in read_estimates(estimates)]
    # every refit starts at the first window: it is all the data so far
    assert all(h['since'] == 0.0 for h in history)
    first, last = history[0]['coefficients'], history[-1]['coefficients']
    for name in ('Z_de', 'M_de', 'M_w', 'M_q'):
        assert last[name]['std'] < first[name]['std'], (name, first[name], last[name])
    # the simulator has finished: only transient-local durability can deliver a message now
    t0 = time.monotonic()
    echo = subprocess.run([sys.executable, '-m', 'vehicle_sysid.cli', 'echo', '/running_estimate', '--count', '1', '--wait', '20',
                           '--timeout', '30'], capture_output=True, text=True, timeout=90)
    assert echo.returncode == 0, echo.stderr
    assert re.search(r'^converged: true$', echo.stdout, re.M), echo.stdout
    assert re.search(r'^window_start:\n  sec: 0\n  nanosec: 0$', echo.stdout, re.M), echo.stdout
    assert time.monotonic() - t0 < 60


def test_a_vehicle_that_changes_mid_run_is_flagged_by_the_windows_after_the_change(nodes, tmp_path):
    from vehicle_sysid.core.coefficients import SEED_TRUE

    priors = tmp_path / 'priors.yaml'
    priors.write_text(''.join(f'{n}: {{value: {1.1 * SEED_TRUE[n]!r}, std: {0.2 * abs(SEED_TRUE[n])!r}}}\n'
                              for n in ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot')))
    estimates = tmp_path / 'estimates.jsonl'
    nodes.start('identifier', use_sim_time=True, window=5.0, step=5.0, init="'true'", priors_file=str(priors),
                estimates_file=str(estimates))
    nodes.start('autopilot', use_sim_time=True, excitation='prbs')
    # a damaged fin at 15 s: M_de 30 % weaker
    sim = nodes.start('simulator', publish_clock=True, real_time_factor=2.0, duration=30.4, pitch_noise=5e-4, depth_noise=5e-3,
                      seed=4, wait_for_subscribers=5, change_at=15.0, change=f'M_de:{0.7 * SEED_TRUE["M_de"]!r}')
    sim.wait(120)
    deadline = time.monotonic() + 60
    while len(read_estimates(estimates)) < 6 and time.monotonic() < deadline:
        time.sleep(0.5)
    windows = read_estimates(estimates)
    assert 'truth changed at 15.00 s: M_de = ' in nodes.log(sim)
    tested = [w for w in windows if w.get('agreement_p') is not None]
    before = [w for w in tested if w['window_end'] <= 15.0 + 1e-6]
    after = [w for w in tested if w['window_start'] >= 15.0 - 1e-6]
    assert before and after, [(w['window_start'], w.get('agreement_p')) for w in windows]
    assert all(w['agreement_p'] >= 1e-3 and 'contradicts' not in w['message'] for w in before), before
    assert after[0]['agreement_p'] < 1e-3
    assert 'contradicts the running estimate so far' in after[0]['message']
    assert 'the vehicle may have changed' in nodes.log(next(p for p, _ in nodes.procs))


def test_a_change_of_an_unknown_coefficient_is_refused_by_name(nodes):
    sim = nodes.start('simulator', change_at=5.0, change='M_fin:-0.001')
    assert sim.wait(60) != 0
    assert "change: 'M_fin' is not a parameter of the truth" in nodes.log(sim)
