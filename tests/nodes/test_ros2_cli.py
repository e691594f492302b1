"""The ROS 2 command line on this package, as a user runs it after a colcon build.

``ros2 pkg executables``, ``ros2 run`` of the three nodes, ``ros2 topic echo --once`` of
an estimate, ``ros2 param get/set`` of a running node and ``ros2 launch`` (its arguments
and a short closed loop), each ended with Ctrl-C: no traceback, no error at shutdown.
Needs ros2cli and launch, which have no wheels: scripts/setup_ros.sh installs them from
the offline kit (../shared/ros2cli-kit) when it is there; under scripts/test.sh with the
kit installed these tests must run.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ROS2 = Path(os.environ.get('VIRTUAL_ENV', ROOT / '.venv')) / 'bin' / 'ros2'
SHUTDOWN_NOISE = ('Traceback', 'Failed to publish log message to rosout', 'terminate called', 'Exception')


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """This package built with colcon, and the environment sourcing its install would give."""
    ros2 = ROS2 if ROS2.exists() else shutil.which('ros2')
    if ros2 is None:
        why = 'ros2cli is not installed (scripts/setup_ros.sh installs ../shared/ros2cli-kit when present)'
        if os.environ.get('VEHICLE_SYSID_REQUIRE_ROS2CLI') == '1':
            pytest.fail(why)
        pytest.skip(why)
    ws = tmp_path_factory.mktemp('ws')
    (ws / 'src').mkdir()
    (ws / 'src' / 'vehicle_sysid').symlink_to(ROOT)
    build = subprocess.run(['colcon', '--log-base', 'log', 'build', '--base-paths', 'src/vehicle_sysid', '--packages-select',
                            'vehicle_sysid', '--merge-install'], cwd=ws, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    install = ws / 'install'
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{install}:{os.environ.get('AMENT_PREFIX_PATH', '')}",
               PYTHONPATH=f"{install / 'lib' / 'python3.11' / 'site-packages'}:{os.environ.get('PYTHONPATH', '')}")
    # the installed copy's compiled simulation, as a user's first run leaves it (else every
    # node these tests start would compile it in the background on this 2-core machine)
    warm = subprocess.run([sys.executable, '-c', 'from vehicle_sysid.core import kernel; print(kernel.__file__, kernel.warm())'],
                          cwd=ws, env=env, capture_output=True, text=True, timeout=300)
    assert warm.returncode == 0 and str(install) in warm.stdout, warm.stdout + warm.stderr[-2000:]
    return str(ros2), env


@pytest.fixture
def ros2(workspace, domain):
    """Run ``ros2 ...`` in this test's domain; the daemon of the domain is stopped afterwards."""
    exe, env = workspace
    env = dict(env, ROS_DOMAIN_ID=os.environ['ROS_DOMAIN_ID'], ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    started: list[subprocess.Popen] = []

    def call(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run([exe, *args], capture_output=True, text=True, timeout=timeout, env=env)

    def start(*args: str) -> subprocess.Popen:
        proc = subprocess.Popen([exe, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                start_new_session=True)
        started.append(proc)
        return proc

    call.start = start
    yield call
    for proc in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    call('daemon', 'stop', timeout=30)


def _ctrl_c(proc: subprocess.Popen, timeout: float = 30) -> str:
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends to the whole group
    out, _ = proc.communicate(timeout=timeout)
    return out


def _left_in_group(pgid: int, grace: float = 5.0) -> list[str]:
    """Command lines of processes still in process group ``pgid`` after ``grace`` seconds."""
    deadline = time.monotonic() + grace
    while True:
        left = []
        for stat in Path('/proc').glob('[0-9]*/stat'):
            try:
                fields = stat.read_text().rsplit(')', 1)[1].split()
                if int(fields[2]) == pgid and fields[0] != 'Z':  # state, ppid, pgrp: a zombie is gone
                    left.append((stat.parent / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace'))
            except (OSError, IndexError, ValueError):
                continue  # exited while read
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.2)


def test_ros2_pkg_lists_the_executables(ros2):
    proc = ros2('pkg', 'executables', 'vehicle_sysid')
    assert proc.returncode == 0, proc.stderr
    listed = {line.split()[1] for line in proc.stdout.splitlines() if line.startswith('vehicle_sysid ')}
    assert listed >= {'simulator', 'autopilot', 'identifier', 'recorder', 'vehicle-sysid'}


def test_ros2_run_the_closed_loop_echo_an_estimate_and_read_a_parameter(ros2):
    nodes = [ros2.start('run', 'vehicle_sysid', 'simulator', '--ros-args', '-p', 'publish_clock:=true', '-p', 'real_time_factor:=2.0'),
             ros2.start('run', 'vehicle_sysid', 'autopilot', '--ros-args', '-p', 'use_sim_time:=true', '-p', 'excitation:=prbs'),
             ros2.start('run', 'vehicle_sysid', 'identifier', '--ros-args', '-p', 'use_sim_time:=true')]
    echo = ros2('topic', 'echo', '/coefficient_estimate', 'vehicle_sysid_msgs/msg/CoefficientEstimate', '--once', timeout=120)
    assert echo.returncode == 0, echo.stderr
    assert 'names:\n- Z_wdot' in echo.stdout and 'model: pitch_plane/coefficients' in echo.stdout
    # the README's line: the running estimate, latched (transient local), so a late echo gets the latest at once
    running = ros2('topic', 'echo', '/running_estimate', 'vehicle_sysid_msgs/msg/CoefficientEstimate', '--once', timeout=120)
    assert running.returncode == 0 and 'converged: true' in running.stdout, running.stdout[-1500:] + running.stderr
    for _ in range(20):  # the daemon discovers the node within a few seconds
        got = ros2('param', 'get', '/identifier', 'window')
        if got.stdout.strip() == 'Double value is: 5.0':
            break
        time.sleep(1.0)
    assert got.stdout.strip() == 'Double value is: 5.0', got.stdout + got.stderr
    refused = ros2('param', 'set', '/identifier', 'max_gap', '2.0')
    # (ros2 param prints the refusal on stderr)
    assert (refused.stdout + refused.stderr).strip() == \
        'Setting parameter failed: max_gap is read at start-up; restart the node to change it'
    changed = ros2('param', 'set', '/identifier', 'window', '3.0')
    assert changed.stdout.strip() == 'Set parameter successful', changed.stdout + changed.stderr
    assert ros2('param', 'get', '/identifier', 'window').stdout.strip() == 'Double value is: 3.0'
    rosout = ros2.start('topic', 'echo', '/rosout', 'rcl_interfaces/msg/Log')
    for _ in range(30):  # subscribed once the graph shows it
        if 'Subscription count: 1' in ros2('topic', 'info', '/rosout').stdout:
            break
        time.sleep(1.0)
    time.sleep(2.0)  # the graph shows the subscription before every publisher has matched it
    for proc in reversed(nodes):
        out = _ctrl_c(proc)
        assert proc.returncode == 0, out[-2000:]
        assert not any(noise in out for noise in SHUTDOWN_NOISE), out[-2000:]
    # the identifier's closing account reaches /rosout, not only its console: Ctrl-C asks
    # the node to stop, and the context goes down after it has logged
    log = _ctrl_c(rosout)
    closing = [block for block in log.split('---') if 'name: identifier' in block and 'samples: {' in block]
    assert len(closing) == 1, log[-3000:]


def test_ros2_launch_shows_its_arguments_and_runs_the_closed_loop(ros2, tmp_path):
    shown = ros2('launch', 'vehicle_sysid', 'closed_loop.launch.py', '--show-args')
    assert shown.returncode == 0, shown.stderr
    for name in ('excitation', 'pitch_noise', 'depth_noise', 'duration', 'seed', 'window', 'priors_file', 'truth_effects',
                 'diagnose', 'record'):
        assert f"'{name}':" in shown.stdout, shown.stdout
    bag = tmp_path / 'run'
    launch = ros2.start('launch', 'vehicle_sysid', 'closed_loop.launch.py', 'excitation:=prbs', 'pitch_noise:=0.0005',
                        'depth_noise:=0.005', 'truth_effects:=[actuator_lag=tau_servo:0.15]', f'record:={bag}')
    echo = ros2('topic', 'echo', '/coefficient_estimate', 'vehicle_sysid_msgs/msg/CoefficientEstimate', '--once', timeout=120)
    assert echo.returncode == 0, echo.stderr
    # 20 simulated seconds and more (the simulator's clock runs in real time here): the
    # running estimate (latched) then covers a window ending past 20 s.  Alone this takes
    # about 30 s; with both cores busy elsewhere the fits fall behind (measured: 100 s)
    deadline, reached = time.monotonic() + 240, 0
    while reached < 20 and time.monotonic() < deadline:
        time.sleep(2.0)
        running = ros2('topic', 'echo', '/running_estimate', 'vehicle_sysid_msgs/msg/CoefficientEstimate', '--once',
                       timeout=60)
        end = re.search(r'window_end:\n\s+sec: (\d+)', running.stdout)
        reached = int(end.group(1)) if end else 0
    assert reached >= 20, running.stdout[-1500:]
    out = _ctrl_c(launch, timeout=60)
    assert launch.returncode == 0, out[-3000:]
    assert not any(noise in out for noise in SHUTDOWN_NOISE), out[-3000:]
    assert out.count('process has finished cleanly') == 4, out[-3000:]  # simulator, autopilot, identifier, recorder
    assert _left_in_group(launch.pid) == []  # the identifier's fitting process included
    assert 'actuator_lag' in out  # the simulator says what its vehicle has
    from vehicle_sysid.io.bag import iter_messages, open_log

    assert len(iter_messages(open_log(bag), ['/pitch_depth'])) > 20
