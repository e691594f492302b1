"""Autopilot node: depth/pitch LQR (core.autopilot) publishing elevator commands.

On every pitch/depth measurement it estimates the heave speed from the depth rate
(chi = (zdot/l + Gamma sin theta) / cos theta, Eq. 4c solved for chi), takes the pitch
rate from the message (or differences pitch), and publishes the command, with an
optional identification excitation superimposed.  The depth setpoint is the first
measured depth plus ``depth_change`` until a ``depth_setpoint`` message (std_msgs/Float64,
m, positive down) arrives.
"""

from __future__ import annotations

import math

from rclpy.node import Node
from std_msgs.msg import Float64
from vehicle_sysid_msgs.msg import ElevatorCommand, PitchDepth

from ..core.autopilot import SEED_DEPTH_CHANGE_M, DepthAutopilot
from ..core.excitation import EXCITATIONS, make_excitation
from .common import declare, from_time_msg, load_model, non_negative, one_of, positive, reject_runtime_changes, run_node


class AutopilotNode(Node):
    def __init__(self) -> None:
        super().__init__('autopilot')
        self.depth_change = declare(self, 'depth_change', SEED_DEPTH_CHANGE_M, 'relative depth command (m, positive down)')
        kind = declare(self, 'excitation', 'none', 'identification input: ' + ', '.join(EXCITATIONS), one_of(*EXCITATIONS))
        amplitude = declare(self, 'excitation_amplitude', 0.05, 'excitation amplitude (rad)', non_negative)
        unit = declare(self, 'excitation_unit', 0.5, 'excitation pulse unit (s)', positive)
        start = declare(self, 'excitation_start', 1.0, 'excitation start after the first measurement (s)', non_negative)
        limit = declare(self, 'elevator_limit', math.radians(20.0), '|elevator| limit (rad)', positive)
        vehicle_file = declare(self, 'vehicle_file', '', 'vehicle YAML ("" = seed torpedo)')
        coefficients = declare(self, 'design_coefficients', 'true', "design model: 'true', 'seed' or a YAML file")
        meas_topic = declare(self, 'measurement_topic', 'pitch_depth', 'PitchDepth input')
        elevator_topic = declare(self, 'elevator_topic', 'elevator', 'ElevatorCommand output')
        setpoint_topic = declare(self, 'setpoint_topic', 'depth_setpoint', 'absolute depth setpoint input (Float64, m)')
        reject_runtime_changes(self)
        model, p = load_model(vehicle_file, coefficients)
        self.model = model
        self.autopilot = DepthAutopilot(model, p, elevator_limit=limit)
        self.excitation = make_excitation(kind, amplitude, unit, start)
        self.setpoint: float | None = None
        self.t_first: float | None = None
        self.previous: tuple[float, float, float] | None = None
        self.pub = self.create_publisher(ElevatorCommand, elevator_topic, 10)
        self.create_subscription(PitchDepth, meas_topic, self.on_measurement, 10)
        self.create_subscription(Float64, setpoint_topic, self.on_setpoint, 10)

    def on_setpoint(self, msg: Float64) -> None:
        if math.isfinite(msg.data):
            self.setpoint = float(msg.data)

    def on_measurement(self, msg: PitchDepth) -> None:
        t = from_time_msg(msg.header.stamp)
        theta, depth = float(msg.pitch), float(msg.depth)
        if not (math.isfinite(theta) and math.isfinite(depth) and math.isfinite(t)):
            self.get_logger().warn('ignored a measurement with NaN pitch, depth or stamp')
            return
        if self.t_first is None:
            self.t_first = t
            if self.setpoint is None:
                self.setpoint = depth + self.depth_change
        v = self.model.vehicle
        chi, q = 0.0, (float(msg.pitch_rate) if math.isfinite(msg.pitch_rate) else 0.0)
        if self.previous is not None and t > self.previous[0]:
            t_prev, theta_prev, depth_prev = self.previous
            zdot = (depth - depth_prev) / (t - t_prev)
            chi = (zdot / v.length + v.Gamma * math.sin(theta)) / max(math.cos(theta), 0.1)
            if not math.isfinite(msg.pitch_rate):
                q = (theta - theta_prev) / (t - t_prev)
        elif self.previous is None:
            chi = self.autopilot.trim.chi
        self.previous = (t, theta, depth)
        u = self.autopilot.command([chi, theta, q, depth / v.length], self.setpoint)
        u = max(-self.autopilot.elevator_limit, min(self.autopilot.elevator_limit, u + self.excitation(t - self.t_first)))
        out = ElevatorCommand(angle=u)
        out.header.stamp = msg.header.stamp
        self.pub.publish(out)


def main(args: list[str] | None = None) -> int:
    return run_node(AutopilotNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
