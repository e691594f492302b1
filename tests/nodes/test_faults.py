"""Faults in the running system: a simulator killed and restarted, a bounded soak, Ctrl-C."""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import time

import numpy as np
import pytest

from vehicle_sysid.closed_loop import read_estimates


def _rss_kb(pid: int) -> int:
    """Resident memory of a process and its children (the fitting process), kB.

    A process that cannot be read fails the test: a sampler that skipped it would report
    less memory and pass a growing node."""
    import os

    pids = [pid]
    try:
        for task in os.listdir(f'/proc/{pid}/task'):
            with open(f'/proc/{pid}/task/{task}/children') as children:
                pids += [int(c) for c in children.read().split()]
    except OSError as err:
        raise AssertionError(f'cannot list the children of process {pid}: {err}') from err
    total = 0
    for p in pids:
        try:
            with open(f'/proc/{p}/status') as status:
                rss = [int(line.split()[1]) for line in status if line.startswith('VmRSS:')]
        except OSError as err:
            raise AssertionError(f'cannot read the memory of process {p} (a child of {pid}): {err}') from err
        if not rss:
            raise AssertionError(f'process {p} has no VmRSS line (a zombie?)')
        total += rss[0]
    return total


def _wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.2)
    return False


def test_simulator_killed_and_restarted_identifier_resumes(nodes, tmp_path):
    est_file = tmp_path / 'est.jsonl'
    ident = nodes.start('identifier', use_sim_time=True, window=3.0, step=1.5, estimates_file=str(est_file), silence_timeout=1.0)
    nodes.start('autopilot', use_sim_time=True, excitation='3-2-1-1')
    sim = nodes.start('simulator', publish_clock=True, real_time_factor=2.0, duration=60.0, wait_for_subscribers=5)
    assert _wait_for(lambda: len(read_estimates(est_file)) >= 2, 60), nodes.log(ident)[-2000:]
    sim.send_signal(signal.SIGKILL)
    sim.wait(10)
    before = len(read_estimates(est_file))
    time.sleep(3.0)  # silence: the identifier flushes its buffer
    assert ident.poll() is None, 'identifier died with the simulator'
    # a new simulator starts its clock at 0 again: time jumps backwards for the identifier
    nodes.start('simulator', publish_clock=True, real_time_factor=2.0, duration=12.0, wait_for_subscribers=5)
    assert _wait_for(lambda: len(read_estimates(est_file)) >= before + 2, 60), nodes.log(ident)[-3000:]
    estimates = read_estimates(est_file)
    after = estimates[before:]
    assert any(e['converged'] for e in after)
    assert ident.poll() is None
    assert nodes.stop(ident) == 0
    log = nodes.log(ident)
    assert 'buffer flushed' in log
    assert "'balanced': True" in log


def test_soak_ten_simulated_minutes_memory_and_fit_time_do_not_grow(nodes, tmp_path):
    est_file = tmp_path / 'est.jsonl'
    ident = nodes.start('identifier', use_sim_time=True, window=5.0, step=5.0, estimates_file=str(est_file))
    nodes.start('autopilot', use_sim_time=True, excitation='prbs', excitation_amplitude=0.03)
    sim = nodes.start('simulator', publish_clock=True, real_time_factor=20.0, duration=600.0, wait_for_subscribers=5,
                      pitch_noise=0.0005, depth_noise=0.005)
    samples = []
    start = time.monotonic()
    while sim.poll() is None and time.monotonic() - start < 110:
        if read_estimates(est_file):  # from the first fit on: every process of the node is up and warm
            samples.append(_rss_kb(ident.pid))
        time.sleep(2.0)
    assert sim.poll() is not None, 'the soak did not finish within 110 s'
    # a closed loop at 20x real time on an overloaded machine can diverge (the autopilot's
    # replies come late): say so, rather than count too few memory samples
    assert sim.poll() == 0, f'the simulator failed: {nodes.log(sim)[-1500:]}'
    assert len(samples) >= 6, f'{len(samples)} memory samples in {time.monotonic() - start:.0f} s'
    time.sleep(3.0)
    assert ident.poll() is None
    assert nodes.stop(ident) == 0
    third = max(len(samples) // 3, 1)
    early, late = statistics.mean(samples[:third]), statistics.mean(samples[-third:])
    # bound: resident memory may settle but not grow by more than 30 MB over the run
    assert late - early < 30_000, (early, late)
    fits = [e['fit_seconds'] for e in read_estimates(est_file) if e.get('fit_seconds') is not None]
    # how many windows get fitted depends on the machine's load (the rest are skipped and
    # counted); a dozen is enough to compare the first and last thirds
    assert len(fits) >= 12
    third = len(fits) // 3
    assert statistics.median(fits[-third:]) <= 2 * statistics.median(fits[:third]) + 0.05
    assert "'balanced': True" in nodes.log(ident)
    (tmp_path / 'soak.txt').write_text(f'rss early {early:.0f} kB late {late:.0f} kB; fits {len(fits)}, median first third '
                                      f'{statistics.median(fits[:third]):.3f} s, last third {statistics.median(fits[-third:]):.3f} s\n')
    print((tmp_path / 'soak.txt').read_text())


@pytest.mark.parametrize('module', ['identifier', 'simulator', 'autopilot', 'recorder'])
def test_ctrl_c_ends_a_node_cleanly_without_a_traceback(module, domain, tmp_path):
    args = [sys.executable, '-m', f'vehicle_sysid.nodes.{module}']
    if module == 'recorder':
        args += ['--ros-args', '-p', f'output:={tmp_path / "bag"}']
    # a session of its own: Ctrl-C in a terminal reaches the whole process group (the fitting process too)
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    time.sleep(4.0)
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    text = out.decode(errors='replace')
    assert proc.returncode == 0, text[-2000:]
    assert 'Traceback' not in text and 'Exception' not in text, text[-2000:]


def test_kill_9_of_the_recorder_leaves_all_but_the_last_half_second_readable(nodes, tmp_path):
    from vehicle_sysid.io.bag import iter_messages, open_log, read_bag_record

    bag = tmp_path / 'bag'
    recorder = nodes.start('recorder', output=str(bag), topics=['/pitch_depth', '/elevator_applied'])
    nodes.start('autopilot', excitation='prbs')
    nodes.start('simulator', rate_hz=50.0, wait_for_subscribers=3)
    assert _wait_for(lambda: 'recording /pitch_depth' in nodes.log(recorder), 30), nodes.log(recorder)[-2000:]
    # from the first flushed chunk on, not from the subscription: the simulator starts once all
    # its subscribers are there, which on a slow machine is a second or two later (CI: 82 and
    # 114 messages in the 4 s after the recorder's "recording" line)
    assert _wait_for(lambda: _readable(bag) >= 10, 30), nodes.log(recorder)[-2000:]
    before = _readable(bag)
    time.sleep(4.0)
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(10)
    contents = open_log(bag)  # no metadata.yaml: the directory's .mcap, cut short
    received = len(iter_messages(contents, ['/pitch_depth']))
    # 50 Hz for 4 s more; the last flush period (0.5 s) may be lost
    assert received >= before + 50 * (4.0 - 1.0), (before, received)
    assert any('cut short' in note for note in contents.notes), contents.notes
    record = read_bag_record(bag)
    assert np.isfinite(record.pitch).sum() == received


def _readable(bag) -> int:
    """/pitch_depth messages readable now from a recording in progress (0 before its first chunk)."""
    from vehicle_sysid.io.bag import iter_messages, open_log
    from vehicle_sysid.io.errors import ReaderError

    try:
        return len(iter_messages(open_log(bag), ['/pitch_depth']))
    except ReaderError:
        return 0


def test_the_fitting_process_ends_when_the_identifier_is_killed(nodes):
    ident = nodes.start('identifier')
    children = []
    deadline = time.monotonic() + 30
    while not children and time.monotonic() < deadline:  # the pool's process starts with the node
        children = _children(ident.pid)
        time.sleep(0.2)
    assert children, nodes.log(ident)[-2000:]
    ident.send_signal(signal.SIGKILL)
    ident.wait(10)
    deadline = time.monotonic() + 5
    while any(_alive(pid) for pid in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in children), f'left running after kill -9 of the node: {children}'


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f'/proc/{pid}/task'):
        with open(f'/proc/{pid}/task/{task}/children') as handle:
            out += [int(c) for c in handle.read().split()]
    return [c for c in out if 'spawn_main' in open(f'/proc/{c}/cmdline').read()]


def _alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as handle:
            return handle.read().split()[2] != 'Z'
    except OSError:
        return False
