"""The running system: simulator, autopilot, identifier and recorder as separate processes."""

from __future__ import annotations

import math
import re
import time

import pytest

from vehicle_sysid.cli import main
from vehicle_sysid.closed_loop import ClosedLoopOptions, read_estimates, run_closed_loop, running_history
from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_TRUE


def _within_errors(estimate: dict) -> list[str]:
    """Coefficients further from the truth than 3 standard errors (plus a 1e-8 relative floor),
    or without a finite standard error (a converged estimate must have one)."""
    bad = []
    for name in COEFFICIENT_NAMES:
        c = estimate['coefficients'][name]
        if c['std'] is None or not math.isfinite(c['std']):
            bad.append(f"{name}: no finite standard error ({c['std']})")
            continue
        tol = 3 * c['std'] + 1e-8 * abs(SEED_TRUE[name])
        if not abs(c['value'] - SEED_TRUE[name]) <= tol:
            bad.append(f"{name}: {c['value']} vs {SEED_TRUE[name]} (std {c['std']})")
    return bad


def test_noise_free_closed_loop_at_the_identifiers_own_step_identifies_the_truth_and_the_bag_replay_agrees(tmp_path, domain):
    # the plumbing, exactly: the truth integrated as the identifier integrates (one 0.05-s step
    # per sample), so every window must give the truth back to round-off
    live, replay = run_closed_loop(ClosedLoopOptions(tmp_path / 'run', duration=12.0, real_time_factor=2.0, step=2.5, domain_id=domain,
                                                     truth_step=0.05))
    assert len(live) >= 3, (tmp_path / 'run' / 'identifier.log').read_text()[-2000:]
    converged = [e for e in live if e['converged']]
    assert len(converged) == len(live)
    for estimate in converged:
        assert not _within_errors(estimate), _within_errors(estimate)
    # the recorded bag, replayed offline, gives the same windows and the same estimates
    assert [(e['window_start'], e['window_end']) for e in replay] == [(e['window_start'], e['window_end']) for e in live]
    for a, b in zip(live, replay):
        for name in COEFFICIENT_NAMES:
            assert b['coefficients'][name]['value'] == pytest.approx(a['coefficients'][name]['value'], rel=1e-8)


def test_the_main_job_finds_the_servo_lag_and_the_noise_floor_as_the_readme_says(tmp_path, domain, capsys):
    # README, "Quick start": `vehicle-sysid closed-loop` with its defaults (30 s of PRBS with
    # noise, a 0.15-s servo lag the identifier's model lacks), the recording diagnosed
    assert main(['closed-loop', '--out', str(tmp_path / 'run'), '--domain-id', str(domain)]) == 0
    text = capsys.readouterr().out
    assert 'verdict: explained (effects: actuator_lag)' in text, text[-3000:]
    tau, tau_std = map(float, re.search(r'tau_servo = ([-\d.e+]+) \+- ([-\d.e+]+)', text).groups())
    assert abs(tau - 0.15) <= 3 * tau_std and tau_std < 0.005  # "tau 0.150 +- 0.002 s"
    before, after = map(float, re.search(r'cost \(Eq\. 8\)\s+([-\d.e+]+)\s+([-\d.e+]+)', text).groups())
    # "falling to the noise floor (about 1120; from 14 700 and from 26 466)": 1200 weighted
    # cells less the fitted numbers, give or take sqrt(2 x 1200) = 49 each way, 5 sigma here
    assert 950 < after < 1300 and before > 10 * after
    table = text[text.index('coefficients before and after adding the effect'):].splitlines()[2:12]
    base_err = [float(line.split()[3]) for line in table]
    final_err = [float(line.split()[5]) for line in table]
    assert len(table) == 10 and max(final_err) <= 3 and max(base_err) >= 10  # "within about one standard error (from up to 100)"


def _z_scores(estimate: dict, names: tuple[str, ...]) -> list[float]:
    return [(estimate['coefficients'][n]['value'] - SEED_TRUE[n]) / estimate['coefficients'][n]['std'] for n in names]


def test_with_a_finer_truth_and_noise_every_window_is_within_its_standard_errors(tmp_path, domain):
    # The data the identifier has never made: the truth integrated at 0.005 s (ten times finer
    # than its model), 30 s of PRBS with noise, the added mass given as priors 10 % off the
    # truth with 20 % standard deviations (the README's main job without its servo lag).
    priors = tmp_path / 'priors.yaml'
    priors.write_text(''.join(f'{n}: {{value: {1.1 * SEED_TRUE[n]!r}, std: {0.2 * abs(SEED_TRUE[n])!r}}}\n'
                              for n in ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot')))
    options = ClosedLoopOptions(tmp_path / 'run', duration=30.0, real_time_factor=2.0, step=2.5, excitation='prbs', pitch_noise=5e-4,
                                depth_noise=5e-3, seed=11, truth_step=0.005, priors_file=str(priors), domain_id=domain, replay=False)
    live, _ = run_closed_loop(options)
    windows = [e for e in live if e['converged']]
    assert len(windows) >= 8 and len(windows) == len(live), [e['message'] for e in live]
    z = [_z_scores(e, COEFFICIENT_NAMES) for e in windows]
    # Honest standard errors make each z standard normal: |z| > 4 has probability 6e-5, so
    # over these ~100 numbers a false failure 0.6 % of the time.
    assert max(abs(v) for row in z for v in row) <= 4.0, z
    # The mean square is 1 only where the data, not the priors, set the error: the priors'
    # error is a fixed 0.5 of their standard deviation, not a draw, so the added mass and
    # the Z coefficients tied to it come out at z^2 0.1-0.4 (offline, 19 windows).  M_w, M_q,
    # M_de: 1.37 on this seed, max |z| 2.7 (seed 1: 0.6; 1.0-1.6 offline); standard errors
    # three times too large give about 0.1, half as large 3-4; the windows overlap, so this
    # is fewer than 30 independent numbers.
    moment = [row[COEFFICIENT_NAMES.index(n)] for row in z for n in ('M_w', 'M_q', 'M_de')]
    mean_square = sum(v * v for v in moment) / len(moment)
    assert 0.2 <= mean_square <= 3.0, (mean_square, z)
    # the running estimate of all 30 s too
    last = running_history(tmp_path / 'run' / 'live_estimates.jsonl')[-1]
    assert max(abs(v) for v in _z_scores(last, COEFFICIENT_NAMES)) <= 4.0, last


def test_standard_messages_imu_fluid_pressure_float64(nodes, tmp_path):
    exact, arrival = tmp_path / 'imu_pressure.jsonl', tmp_path / 'float64.jsonl'
    # Imu pitch (FLU/ENU quaternion) and FluidPressure depth, with the stamped elevator
    nodes.start('identifier', use_sim_time=True, elevator_topic='elevator_applied',
                pitch_topic='imu', pitch_type='sensor_msgs/msg/Imu', depth_topic='pressure', depth_type='sensor_msgs/msg/FluidPressure',
                window=5.0, step=2.5, estimates_file=str(exact))
    # a bare Float64 elevator, stamped on arrival with the simulated clock
    nodes.start('identifier', use_sim_time=True, elevator_topic='elevator_f64', elevator_type='std_msgs/msg/Float64',
                window=5.0, step=2.5, estimates_file=str(arrival))
    nodes.start('autopilot', use_sim_time=True, excitation='3-2-1-1')
    # subscriptions: pitch_depth 2, imu 1, pressure 1, elevator_applied 1, elevator_f64 1, /clock 3
    # the truth integrated as the identifier integrates, so that the conversions are checked exactly
    sim = nodes.start('simulator', publish_clock=True, real_time_factor=2.0, duration=12.6, imu_topic='imu', pressure_topic='pressure',
                      applied_float64_topic='elevator_f64', wait_for_subscribers=9, truth_step=0.05)
    sim.wait(90)
    deadline = time.monotonic() + 30
    while min(len(read_estimates(exact)), len(read_estimates(arrival))) < 3 and time.monotonic() < deadline:
        time.sleep(0.2)
    for path in (exact, arrival):
        assert len(read_estimates(path)) >= 3, path
    good = [e for e in read_estimates(exact) if e['converged']]
    assert good
    # the conversions are exact: the truth comes back as in the closed loop
    assert not _within_errors(good[-1]), _within_errors(good[-1])
    # Arrival stamps can be a step late under load, so that path is only roughly right --
    # or, when the late stamps leave a 5-s 3-2-1-1 window nearly undetermined, says so:
    # each coefficient within 50 % or within its own 3 standard errors.  (A loaded run
    # gave Z_w 9.4x the truth with a standard error of 6.5x it, cost 6e-10.)  Under load no
    # window of its own may converge (three CI runs: the first two stopped at 100 iterations,
    # the later ones hold no excitation), but the running estimate of all windows does: the
    # last converged of either is judged.
    rough = [e for e in read_estimates(arrival) if e['converged']] + [h for h in running_history(arrival) if h['converged']]
    assert rough, [e['message'] for e in read_estimates(arrival)]
    for name in ('Z_w', 'M_w', 'Z_de', 'M_de'):
        c = rough[-1]['coefficients'][name]
        assert c['std'] is not None and math.isfinite(c['std']), (name, c)
        assert abs(c['value'] - SEED_TRUE[name]) <= max(0.5 * abs(SEED_TRUE[name]), 3 * c['std']), (name, c)


def test_identifier_rejects_a_bad_parameter_with_one_line(nodes):
    proc = nodes.start('identifier', window=-1.0)
    assert proc.wait(30) == 2
    lines = [line for line in nodes.log(proc).splitlines() if line.startswith('ERROR')]
    assert lines == ['ERROR: parameter window = -1.0 must be a positive number']


def test_a_truth_step_longer_than_the_sample_period_is_refused_by_name(nodes):
    proc = nodes.start('simulator', rate_hz=20.0, truth_step=0.1)
    assert proc.wait(30) == 2
    lines = [line for line in nodes.log(proc).splitlines() if line.startswith('ERROR')]
    assert lines == ['ERROR: parameter truth_step = 0.1 must be at most the sample period 1/rate_hz = 0.05 s']


def test_wrong_parameter_type_is_one_line(nodes):
    proc = nodes.start('autopilot', excitation_amplitude='loud')
    assert proc.wait(30) == 2
    assert 'ERROR: parameter excitation_amplitude: expected a float' in nodes.log(proc)


def test_echo_prints_messages_like_ros2_topic_echo(nodes):
    import subprocess
    import sys

    nodes.start('simulator', rate_hz=20.0)
    proc = subprocess.run([sys.executable, '-m', 'vehicle_sysid.cli', 'echo', '/pitch_depth', '--count', '2', '--wait', '20'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    blocks = [b for b in proc.stdout.split('---\n') if b.strip()]
    assert len(blocks) == 2
    assert 'header:\n  stamp:\n    sec:' in blocks[0] and '\npitch: ' in blocks[0] and '\ndepth: ' in blocks[0]
    proc = subprocess.run([sys.executable, '-m', 'vehicle_sysid.cli', 'echo', '/nothing_here', '--wait', '1'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and proc.stderr.strip() == 'ERROR: topic /nothing_here did not appear within 1 s'


def test_an_estimates_file_that_cannot_be_opened_is_one_line_before_anything_starts(nodes, tmp_path):
    proc = nodes.start('identifier', estimates_file=str(tmp_path / 'missing' / 'est.jsonl'))
    assert proc.wait(30) == 2
    lines = [line for line in nodes.log(proc).splitlines() if line.startswith('ERROR')]
    assert len(lines) == 1 and lines[0].startswith('ERROR: parameter estimates_file = ') and \
        lines[0].endswith('cannot open it for appending (No such file or directory)'), lines
    assert 'Traceback' not in nodes.log(proc)


def test_a_replay_onto_a_full_disk_says_so_and_fails(nodes, tmp_path, table1_rounded):
    from tests.io.test_bag import _vehicle_messages
    from vehicle_sysid.io.bag import write_bag

    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded), storage='mcap')
    proc = nodes.start('identifier', bag=str(bag), window=2.0, step=1.0, estimates_file='/dev/full')
    assert proc.wait(120) == 1
    log = nodes.log(proc)
    assert 'estimates_file: cannot write (No space left on device): estimates are published but not kept' in log
    assert re.search(r'estimates_file: \d+ estimates published but not written', log), log[-2000:]
    assert 'Traceback' not in log
