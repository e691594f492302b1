"""Every estimate published is on disk, even after kill -9 of the identifier."""

from __future__ import annotations

import json
import signal
import time


def test_estimates_file_survives_kill_9_complete_up_to_the_last_published(nodes, tmp_path):
    import rclpy
    from vehicle_sysid_msgs.msg import CoefficientEstimate

    est_file = tmp_path / 'est.jsonl'
    ident = nodes.start('identifier', use_sim_time=True, window=3.0, step=1.0, estimates_file=str(est_file))
    nodes.start('autopilot', use_sim_time=True, excitation='3-2-1-1')
    rclpy.init()
    node = rclpy.create_node('listener')
    received = []
    node.create_subscription(CoefficientEstimate, 'coefficient_estimate',
                             lambda m: received.append((round(m.window_start.sec + m.window_start.nanosec * 1e-9, 3), m.converged)), 50)
    try:
        sim = nodes.start('simulator', publish_clock=True, real_time_factor=2.0, duration=30.0, wait_for_subscribers=5)
        deadline = time.monotonic() + 90
        while len(received) < 4 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        ident.send_signal(signal.SIGKILL)
        ident.wait(10)
        end = time.monotonic() + 1.0  # anything still in flight from before the kill
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        nodes.stop(sim)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert len(received) >= 4
    lines = est_file.read_text().splitlines()
    on_disk = [json.loads(line) for line in lines]  # every line parses: nothing torn
    kept = {(round(e['window_start'], 3), e['converged']) for e in on_disk}
    assert set(received) <= kept, (received, kept)
