"""``vehicle-sysid closed-loop``: the whole system as separate processes, then offline replay.

Starts the recorder, identifier and autopilot nodes, runs the simulator on simulated time
through the seed's depth change (with an identification excitation, measurement noise
and, by default, an actuator lag the identifier's model lacks), records everything to a
rosbag2/MCAP directory, and prints the running estimate against the truth as it
converged.  Then replays the recording through the identifier (the same estimates) and
diagnoses the recording offline (the residual traced to the missing effect).  Needs the
ROS 2 environment (``. scripts/ros_env.sh`` or a sourced ROS install).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .core.coefficients import COEFFICIENT_NAMES, SEED_TRUE
from .core.errors import SysidError

__all__ = ['ClosedLoopOptions', 'run_closed_loop', 'read_estimates', 'format_estimate_table', 'format_running_table',
           'running_history', 'read_running_estimates', 'start_node', 'stop_process']


@dataclass
class ClosedLoopOptions:
    out: Path
    duration: float = 20.0
    real_time_factor: float = 2.0
    window: float = 5.0
    step: float = 2.5
    excitation: str = '3-2-1-1'
    pitch_noise: float = 0.0
    depth_noise: float = 0.0
    #: the simulator's largest RK4 step (s); the identifier integrates at 0.05 s
    truth_step: float = 0.005
    domain_id: int | None = None
    truth_effects: tuple[str, ...] = ()
    seed: int = 0
    priors_file: str = ''
    diagnose: bool = False
    replay: bool = True


def start_node(module: str, params: dict[str, object], log: Path, env: dict[str, str]) -> subprocess.Popen:
    """Start ``vehicle_sysid.nodes.<module>`` as its own process with ROS parameters; output to ``log``."""
    args = [sys.executable, '-m', f'vehicle_sysid.nodes.{module}', '--ros-args']
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ['-p', f'{key}:={text}']
    return subprocess.Popen(args, stdout=log.open('w'), stderr=subprocess.STDOUT, env=env)


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT (a clean node shutdown), then SIGKILL after ``timeout``; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _read_lines(path: Path) -> list[dict]:
    out = []
    if not path.exists():
        return out
    for line in path.read_text(encoding='utf-8').splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break  # only the last line can be torn (the node fsyncs each line)
    return out


def read_estimates(path: Path) -> list[dict]:
    """The windows' own estimates appended by the identifier (JSON lines); a torn last line is ignored."""
    return [e for e in _read_lines(Path(path)) if not e.get('running')]


def read_running_estimates(path: Path) -> list[dict]:
    """The running estimates in the same file (lines with ``"running": true``), in order."""
    return [e for e in _read_lines(Path(path)) if e.get('running')]


def format_estimate_table(estimate: dict, title: str) -> str:
    rows = [title, f'{"coefficient":<12}{"estimate":>14}{"std":>11}{"true":>12}{"error/std":>11}']
    for name in COEFFICIENT_NAMES:
        c = estimate['coefficients'][name]
        value, std = c['value'], c['std']
        if std is None:  # JSON null: the data do not determine this coefficient
            rows.append(f'{name:<12}{value:>14.7g}{"undeterm.":>11}{SEED_TRUE[name]:>12.6g}{"":>11}')
            continue
        ratio = f'{abs(value - SEED_TRUE[name]) / std:.2f}' if std > 0 else 'exact' if value == SEED_TRUE[name] else 'inf'
        rows.append(f'{name:<12}{value:>14.7g}{std:>11.2g}{SEED_TRUE[name]:>12.6g}{ratio:>11}')
    rows.append(f'window {estimate["window_start"]:.2f}-{estimate["window_end"]:.2f} s, cost {estimate["cost"]:.3g}, '
                f'{estimate["iterations"]} iterations, {estimate["samples_used"]} samples, {estimate["message"]}')
    return '\n'.join(rows)


def running_history(path: Path) -> list[dict]:
    """The running estimates of an estimates file: ``{'time', 'since', 'coefficients', ...}`` per refit."""
    return [{'time': e['window_end'], 'since': e['window_start'], **e} for e in read_running_estimates(path)]


def format_running_table(history: list[dict], truth: dict[str, float]) -> str:
    """Each coefficient's running estimate at the first, middle and last refit, against the truth."""
    picks = [history[0], history[len(history) // 2], history[-1]] if len(history) >= 3 else history
    head = ''.join(f'{"t = " + format(h["time"], ".0f") + " s":>26}' for h in picks)
    rows = [f'{"coefficient":<12}{"true":>11}{head}', f'{"":<23}' + f'{"estimate +- std (err/std)":>26}' * len(picks)]
    for name in COEFFICIENT_NAMES:
        cells = []
        for h in picks:
            c = h['coefficients'][name]
            std = c['std']
            if std is None or not std > 0:
                cells.append(f'{c["value"]:>12.4g} {"undeterm.":>13}')
                continue
            cells.append(f'{c["value"]:>11.4g} +-{std:<8.2g}({abs(c["value"] - truth[name]) / std:.1f})')
        rows.append(f'{name:<12}{truth[name]:>11.4g}' + ''.join(f'{cell:>26}' for cell in cells))
    return '\n'.join(rows)


def run_closed_loop(options: ClosedLoopOptions) -> tuple[list[dict], list[dict]]:
    """Run live then (``options.replay``) replay; returns (live estimates, replay estimates or [])."""
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / 'closed_loop_bag'
    if bag.exists():
        raise SysidError(f'{bag} already exists; choose another --out')
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if options.domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(options.domain_id)
    live_file, replay_file = out / 'live_estimates.jsonl', out / 'replay_estimates.jsonl'
    for f in (live_file, replay_file):
        f.unlink(missing_ok=True)
    sim_time = {'use_sim_time': True}
    identify = {'window': options.window, 'step': options.step, **({'priors_file': options.priors_file} if options.priors_file else {})}
    procs = [
        start_node('recorder', {'output': str(bag), 'topics': '[/pitch_depth,/elevator,/elevator_applied,/coefficient_estimate]'},
                   out / 'recorder.log', env),
        start_node('identifier', {**sim_time, **identify, 'estimates_file': str(live_file), 'diagnose': options.diagnose},
                   out / 'identifier.log', env),
        start_node('autopilot', {**sim_time, 'excitation': options.excitation}, out / 'autopilot.log', env),
    ]
    try:
        sim = start_node('simulator', {'publish_clock': True, 'real_time_factor': options.real_time_factor, 'duration': options.duration,
                                  # pitch_depth: autopilot, identifier, recorder; elevator_applied: identifier,
                                  # recorder; /clock: autopilot, identifier
                                  'wait_for_subscribers': 7,
                                  'pitch_noise': options.pitch_noise, 'depth_noise': options.depth_noise, 'seed': options.seed,
                                  'truth_step': options.truth_step,
                                  **({'truth_effects': '[' + ','.join(f"'{e}'" for e in options.truth_effects) + ']'}
                                     if options.truth_effects else {})},
                    out / 'simulator.log', env)
        budget = 60.0 + options.duration / options.real_time_factor * 3
        try:
            sim.wait(budget)
        except subprocess.TimeoutExpired:
            sim.kill()
            raise SysidError(f'the simulator did not finish within {budget:.0f} s (see {out / "simulator.log"})') from None
        if sim.returncode != 0:
            raise SysidError(f'the simulator failed (exit {sim.returncode}; see {out / "simulator.log"})')
        # let the last window's fit finish and reach the file
        expected = int((options.duration - options.window) / options.step) + 1
        deadline = time.monotonic() + 30.0
        while len(read_estimates(live_file)) < expected and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        for proc in reversed(procs):
            stop_process(proc)
    if not options.replay:
        return read_estimates(live_file), []
    replay = start_node('identifier', {'bag': str(bag), **identify, 'estimates_file': str(replay_file)},
                   out / 'replay.log', env)
    try:
        replay.wait(120.0 + options.duration * 2)
    except subprocess.TimeoutExpired:
        replay.kill()
        raise SysidError(f'the replay did not finish (see {out / "replay.log"})') from None
    return read_estimates(live_file), read_estimates(replay_file)
