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
