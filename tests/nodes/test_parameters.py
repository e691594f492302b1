"""Parameters of a running node: most are read at start-up (a change is refused with the
reason); the identifier's window and step may change while running."""

from __future__ import annotations

import time

import pytest

from vehicle_sysid.closed_loop import read_estimates


def _set(node_name: str, parameter: str, value: float, get_back: bool = True):
    """Set a double parameter over the node's services; (result, value now held)."""
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    rclpy.init()
    try:
        client_node = rclpy.create_node('test_parameter_client')
        setter = client_node.create_client(SetParameters, f'/{node_name}/set_parameters')
        getter = client_node.create_client(GetParameters, f'/{node_name}/get_parameters')
        assert setter.wait_for_service(timeout_sec=30) and getter.wait_for_service(timeout_sec=5)
        change = Parameter(name=parameter, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
        [result] = _answer(client_node, setter, SetParameters.Request(parameters=[change])).results
        [held] = _answer(client_node, getter, GetParameters.Request(names=[parameter])).values
        client_node.destroy_node()
        return result, held.double_value
    finally:
        rclpy.shutdown()


def _answer(client_node, client, request):
    """The service's response to ``request``, waited for up to 30 s (on a loaded machine a
    10-s wait once ended before the node answered, in CI)."""
    import rclpy

    future = client.call_async(request)
    rclpy.spin_until_future_complete(client_node, future, timeout_sec=30)
    assert future.done(), f'{client.srv_name} did not answer in 30 s'
    return future.result()


@pytest.mark.parametrize('node_name, parameter, value', [('identifier', 'max_gap', 2.0), ('autopilot', 'excitation_amplitude', 0.1)])
def test_a_parameter_read_at_start_up_is_refused_with_the_reason(nodes, node_name, parameter, value):
    proc = nodes.start(node_name)
    result, held = _set(node_name, parameter, value)
    assert not result.successful
    assert result.reason == f'{parameter} is read at start-up; restart the node to change it'
    assert held != value  # the node still holds its start-up value
    assert proc.poll() is None  # refusing is not crashing


def test_the_identifiers_window_changes_while_running(nodes, tmp_path):
    estimates = tmp_path / 'est.jsonl'
    ident = nodes.start('identifier', use_sim_time=True, window=5.0, step=2.5, estimates_file=str(estimates))
    nodes.start('autopilot', use_sim_time=True, excitation='prbs')
    nodes.start('simulator', publish_clock=True, real_time_factor=2.0, wait_for_subscribers=5)
    deadline = time.monotonic() + 60
    while not read_estimates(estimates) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert read_estimates(estimates), nodes.log(ident)[-2000:]
    refused, _ = _set('identifier', 'step', 8.0)  # longer than the 5-s window
    assert not refused.successful and refused.reason == 'step = 8.0 would make the step (8 s) longer than the window (5 s)'
    result, held = _set('identifier', 'window', 3.0)
    assert result.successful and held == 3.0
    before = len(read_estimates(estimates))
    deadline = time.monotonic() + 60
    while len(read_estimates(estimates)) < before + 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    later = read_estimates(estimates)[before:]
    assert later and all(e['window_end'] - e['window_start'] == pytest.approx(3.0, abs=0.06) for e in later), later
    assert 'window now 3 s, step 2.5 s: buffered samples flushed' in nodes.log(ident)
    assert nodes.stop(ident) == 0
    assert "'balanced': True" in nodes.log(ident) and 'flushed: window resized' in nodes.log(ident)
