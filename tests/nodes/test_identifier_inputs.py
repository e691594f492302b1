"""The identifier fed over DDS by this test: bad messages are counted, never fitted across."""

from __future__ import annotations

import math
import re
import time

import pytest

from vehicle_sysid.closed_loop import read_estimates
from vehicle_sysid.core.autopilot import simulate_closed_loop
from vehicle_sysid.core.excitation import make_excitation


@pytest.fixture
def publisher():
    import rclpy
    from vehicle_sysid_msgs.msg import ElevatorCommand, PitchDepth

    rclpy.init()
    node = rclpy.create_node('test_feeder')
    pubs = {'elevator': node.create_publisher(ElevatorCommand, 'elevator_applied', 500),
            'meas': node.create_publisher(PitchDepth, 'pitch_depth', 500)}

    def send(t: float, u: float, pitch: float, depth: float) -> None:
        from vehicle_sysid.nodes.common import to_time_msg

        e = ElevatorCommand(angle=u)
        e.header.stamp = to_time_msg(t)
        m = PitchDepth(pitch=pitch, depth=depth, pitch_rate=math.nan)
        m.header.stamp = to_time_msg(t)
        pubs['elevator'].publish(e)
        pubs['meas'].publish(m)
        time.sleep(0.002)

    def wait_for_identifier(timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while min(p.get_subscription_count() for p in pubs.values()) < 1 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)

    from diagnostic_msgs.msg import DiagnosticArray

    diagnostics: list = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diagnostics.append(m), 50)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)

    send.diagnostics, send.spin = diagnostics, spin
    yield send, wait_for_identifier
    node.destroy_node()
    rclpy.shutdown()


def test_faults_are_counted_and_no_estimate_mixes_data_across_a_gap(nodes, tmp_path, model, p_true, autopilot, publisher):
    send, wait_for_identifier = publisher
    run = simulate_closed_loop(model, p_true, autopilot, 12.0, excitation=make_excitation('3-2-1-1'))
    rec = run.record
    est_file = tmp_path / 'est.jsonl'
    ident = nodes.start('identifier', window=3.0, step=1.5, min_samples=40, max_gap=0.3, estimates_file=str(est_file))
    wait_for_identifier()
    base = 1000.0
    gap_from, gap_to = base + 6.0, base + 7.0  # one second of silence in the middle
    for k, (t, u, p, d) in enumerate(zip(rec.time, rec.elevator, rec.pitch, rec.depth)):
        stamp = base + t
        if gap_from < stamp < gap_to:
            continue
        if k == 20:
            send(stamp, u, math.nan, d)          # NaN pitch: dropped as not finite
            continue
        send(stamp, u, p, d)
        if k == 30:
            send(stamp, u, p, d)                 # the same stamps again: duplicates
        if k == 40:
            send(stamp - 0.12, u, p, d)          # stamps going backwards: out of order
    time.sleep(1.0)
    for k in range(60):                          # a bag replayed in a loop: time jumps back 12 s
        send(base + k * 0.05, float(rec.elevator[k]), float(rec.pitch[k]), float(rec.depth[k]))
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(read_estimates(est_file)) < 6:
        send.spin(0.2)
    send.spin(2.5)
    assert nodes.stop(ident) == 0
    # the same account, live, on /diagnostics
    assert send.diagnostics, 'no DiagnosticArray received'
    values = {kv.key: kv.value for kv in send.diagnostics[-1].status[0].values}
    assert values['balanced'] == 'True' and values['dropped: not finite'] == '1'
    assert int(values['received']) > 0
    log = nodes.log(ident)
    estimates = read_estimates(est_file)
    assert estimates, log[-2000:]
    for e in estimates:
        spans_gap = e['window_start'] < gap_to and e['window_end'] > gap_from
        if spans_gap:
            assert not e['converged'], e
            assert 'gap in the data' in e['message'] or 'no elevator command at the window start' in e['message'], e
    assert any(e['converged'] for e in estimates)
    account = re.search(r"samples: (\{.*\}); windows", log)
    assert account, log[-2000:]
    text = account.group(1)
    assert "'balanced': True" in text
    assert "'not finite': 1" in text
    assert "'duplicate stamp': 3" in text       # elevator, pitch and depth once each
    assert "'stamp out of order': 3" in text
    used = int(re.search(r"'used': (\d+)", text).group(1))
    assert used > 0  # the samples of converged windows (a flood makes some windows skip: counted above)
    assert "flushed: time jumped backwards" in text


def test_one_message_stamped_a_day_ahead_is_dropped_and_does_not_flood_the_estimates(nodes, tmp_path, model, p_true, autopilot,
                                                                                   publisher):
    send, wait_for_identifier = publisher
    rec = simulate_closed_loop(model, p_true, autopilot, 10.0, excitation=make_excitation('prbs', 0.03, 0.5, 1.0, seed=1)).record
    est_file = tmp_path / 'est.jsonl'
    ident = nodes.start('identifier', window=3.0, step=1.5, estimates_file=str(est_file))
    wait_for_identifier()
    base = 500.0
    for k, (t, u, p, d) in enumerate(zip(rec.time, rec.elevator, rec.pitch, rec.depth)):
        send(base + t, u, p, d)
        if k == 60:
            send(base + t + 86400.0, u, p, d)  # a clock glitch
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(read_estimates(est_file)) < 5:
        send.spin(0.2)
    send.spin(2.0)
    assert nodes.stop(ident) == 0
    estimates = read_estimates(est_file)
    log = nodes.log(ident)
    # windows ending at 3, 4.5, ... 9 s, published or skipped while a fit ran: nothing across the day
    skipped = re.search(r"windows skipped: \{'fit still running': (\d+)\}", log)
    cut = len(estimates) + (int(skipped.group(1)) if skipped else 0)
    assert 2 <= cut <= 6, (cut, log[-3000:])
    assert all(e['window_end'] < base + 11.0 for e in estimates)
    text = re.search(r"samples: (\{.*\}); windows", log).group(1)
    assert "'balanced': True" in text and "'stamp far ahead of the stream': 3" in text
    assert 'time jumped backwards' not in text
