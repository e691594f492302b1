"""Benchmark: the identifier node's CPU share and window-to-estimate latency, live over DDS.

20 Hz data from the simulator (real time, no simulated clock), autopilot with a PRBS (so every window is informative),
identifier with 5-s windows refitted every second.  Latency: from the wall time a window
closes (its last sample's stamp, the simulator stamps with the wall clock) to the
estimate's arrival at a subscriber in this process.  CPU: user+system time of the
identifier process and its fitting subprocess over the run, divided by the wall time.

Run (ROS environment needed):  . scripts/ros_env.sh && python benchmarks/bench_identifier.py [--duration 40]
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import os
import signal
import statistics
import subprocess
import sys
import time


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process and its live children (seconds)."""
    tick = os.sysconf('SC_CLK_TCK')
    total = 0.0
    pids = [pid]
    try:
        for task in os.listdir(f'/proc/{pid}/task'):  # the fitting process is a child of a worker thread
            pids += [int(c) for c in open(f'/proc/{pid}/task/{task}/children').read().split()]
    except OSError:
        pass
    for p in pids:
        try:
            fields = open(f'/proc/{p}/stat').read().rsplit(')', 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except OSError:
            pass
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=40.0)
    args = parser.parse_args()
    import rclpy
    from vehicle_sysid_msgs.msg import CoefficientEstimate

    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', '57'), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update(env)
    node_cmd = lambda m, *p: [sys.executable, '-m', f'vehicle_sysid.nodes.{m}', '--ros-args', *sum((['-p', x] for x in p), [])]  # noqa: E731
    ident = subprocess.Popen(node_cmd('identifier', 'window:=5.0', 'step:=1.0'), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    ap = subprocess.Popen(node_cmd('autopilot', 'excitation:=prbs', 'excitation_amplitude:=0.03'), env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    rclpy.init()
    node = rclpy.create_node('bench')
    latencies, converged, reasons = [], 0, {}

    def on_estimate(msg: CoefficientEstimate) -> None:
        nonlocal converged
        end = msg.window_end.sec + msg.window_end.nanosec * 1e-9
        latencies.append(time.time() - end)
        converged += msg.converged
        if not msg.converged:
            key = msg.message.split(':')[0][:60]
            reasons[key] = reasons.get(key, 0) + 1

    node.create_subscription(CoefficientEstimate, 'coefficient_estimate', on_estimate, 50)
    time.sleep(3.0)
    sim = subprocess.Popen(node_cmd('simulator', f'duration:={args.duration}', 'wait_for_subscribers:=3'), env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    cpu0, wall0 = cpu_seconds(ident.pid), time.monotonic()
    while sim.poll() is None:
        rclpy.spin_once(node, timeout_sec=0.05)
    cpu1, wall1 = cpu_seconds(ident.pid), time.monotonic()
    end = time.monotonic() + 3
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    for proc in (ident, ap):
        proc.send_signal(signal.SIGINT)
        proc.wait(10)
    node.destroy_node()
    rclpy.shutdown()
    # the first windows include process start-up and the first fit from eta0
    steady = latencies[3:] or latencies
    print(f'{args.duration:g} s at 20 Hz, 5-s windows every 1 s: {len(latencies)} estimates, {converged} converged')
    if reasons:
        print('not converged: ' + '; '.join(f'{n} x {k}' for k, n in reasons.items()))
    print(f'identifier CPU (node + fitting process): {100 * (cpu1 - cpu0) / (wall1 - wall0):.1f} % of one core')
    if steady:
        q = statistics.quantiles(steady, n=20) if len(steady) >= 2 else steady * 19
        print(f'latency window close -> estimate received: median {1e3 * statistics.median(steady):.0f} ms, '
              f'95th percentile {1e3 * q[-1]:.0f} ms, max {1e3 * max(steady):.0f} ms')


if __name__ == '__main__':
    main()
