"""Parameters of a running node: read at start-up, so a change while running is refused with the reason."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize('node_name, parameter, value', [('identifier', 'window', 10.0), ('autopilot', 'excitation_amplitude', 0.1)])
def test_a_parameter_changed_while_running_is_refused_with_the_reason(nodes, node_name, parameter, value):
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    proc = nodes.start(node_name)
    rclpy.init()
    try:
        client_node = rclpy.create_node('test_parameter_client')
        setter = client_node.create_client(SetParameters, f'/{node_name}/set_parameters')
        getter = client_node.create_client(GetParameters, f'/{node_name}/get_parameters')
        assert setter.wait_for_service(timeout_sec=30) and getter.wait_for_service(timeout_sec=5), nodes.log(proc)[-2000:]
        change = Parameter(name=parameter, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
        future = setter.call_async(SetParameters.Request(parameters=[change]))
        rclpy.spin_until_future_complete(client_node, future, timeout_sec=10)
        [result] = future.result().results
        assert not result.successful
        assert result.reason == f'{parameter} is read at start-up; restart the node to change it'
        # and the node still holds its start-up value
        future = getter.call_async(GetParameters.Request(names=[parameter]))
        rclpy.spin_until_future_complete(client_node, future, timeout_sec=10)
        [held] = future.result().values
        assert held.double_value != value
        client_node.destroy_node()
    finally:
        rclpy.shutdown()
    assert proc.poll() is None  # refusing is not crashing
