"""Simulator node: integrates the pitch-plane model driven by the latest elevator command.

The truth is integrated with RK4 steps of at most ``truth_step`` (default 0.005 s, ten
times finer than the identifier's model), so that the identifier never fits data made by
its own integrator; ``truth_step`` = 1/rate_hz gives the identifier's integration exactly.

Publishes, every 1/rate_hz seconds of simulated time:
- ``pitch_depth`` (vehicle_sysid_msgs/PitchDepth): pitch (rad, nose-up +), depth (m, down +),
  pitch rate, with optional Gaussian noise;
- ``elevator_applied`` (vehicle_sysid_msgs/ElevatorCommand): the fin angle actually held
  over the next step (the latest command, limited), stamped at the step start;
- optionally ``imu_topic`` (sensor_msgs/Imu, FLU/ENU orientation), ``pressure_topic``
  (sensor_msgs/FluidPressure, Pa) and ``applied_float64_topic`` (std_msgs/Float64, rad),
  for the standard-message path;
- with ``publish_clock``, ``/clock``: simulated time advancing ``real_time_factor`` times
  faster than the wall clock (run the other nodes with use_sim_time).
"""

from __future__ import annotations

import math
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, Imu
from std_msgs.msg import Float64
from vehicle_sysid_msgs.msg import ElevatorCommand, PitchDepth

from ..core.effects import make_effect
from ..core.errors import SysidError
from ..core.linear import trim
from ..core.simulation import simulate
from ..io import conversions
from .common import ParameterError, declare, from_time_msg, load_model, non_negative, positive, reject_runtime_changes, run_node, to_time_msg

#: the truth's default RK4 step (s): ten steps per 20-Hz sample, ten times finer than the identifier's model
DEFAULT_TRUTH_STEP = 0.005


class SimulatorNode(Node):
    def __init__(self) -> None:
        super().__init__('simulator')
        self.rate = declare(self, 'rate_hz', 20.0, 'measurement rate (Hz); the command is held over each sample period', positive)
        self.truth_step = declare(self, 'truth_step', DEFAULT_TRUTH_STEP, 'largest RK4 step of the truth (s), at most 1/rate_hz; '
                                  'finer than the identifier\'s 0.05 s by default, so that its model is not the truth to the bit',
                                  positive)
        self.rtf = declare(self, 'real_time_factor', 1.0, 'simulated seconds per wall second', positive)
        self.publish_clock = declare(self, 'publish_clock', False, 'publish /clock (simulated time)')
        self.duration = declare(self, 'duration', 0.0, 'stop after this many simulated seconds (0: run forever)', non_negative)
        vehicle_file = declare(self, 'vehicle_file', '', 'vehicle YAML ("" = seed torpedo)')
        coefficients = declare(self, 'coefficients', 'true', "truth coefficients: 'true', 'seed' or a YAML file")
        self.noise = (declare(self, 'pitch_noise', 0.0, 'pitch noise 1-sigma (rad)', non_negative),
                      declare(self, 'depth_noise', 0.0, 'depth noise 1-sigma (m)', non_negative))
        self.limit = declare(self, 'elevator_limit', math.radians(20.0), '|elevator| limit (rad)', positive)
        seed = declare(self, 'seed', 0, 'noise seed')
        effects = declare(self, 'truth_effects', [''], 'effects the truth has and the identifier may lack, NAME=P1:V1,P2:V2')
        self.depth0 = declare(self, 'initial_depth', 0.0, 'initial depth (m)')
        self.change_at = declare(self, 'change_at', 0.0, 'simulated seconds after the start at which `change` is applied (0: never)',
                                 non_negative)
        change = declare(self, 'change', '', "coefficients changed at change_at, 'NAME:VALUE,...' (e.g. a damaged fin: 'M_de:-0.0015')")
        self.lockstep = declare(self, 'lockstep', False,
                                'wait for the command answering each measurement before integrating (deterministic closed loop)')
        self.wait_subscribers = declare(self, 'wait_for_subscribers', 0, 'hold simulated time at 0 until the outputs (and /clock) '
                                        'have this many subscriptions in all (max 30 s)', non_negative)
        self.lockstep_timeout = declare(self, 'lockstep_timeout', 1.0, 'longest wall wait for that command (s)', positive)
        topics = {k: declare(self, f'{k}_topic', d, f'{k} topic') for k, d in
                  (('elevator', 'elevator'), ('measurement', 'pitch_depth'), ('applied', 'elevator_applied'),
                   ('imu', ''), ('pressure', ''), ('applied_float64', ''))}
        reject_runtime_changes(self)
        if self.truth_step > 1.0 / self.rate + 1e-12:
            raise ParameterError(f'parameter truth_step = {self.truth_step!r} must be at most the sample period 1/rate_hz = {1.0 / self.rate:g} s')
        truth_effects, values = _parse_effects(effects)
        self.model, self.p = load_model(vehicle_file, coefficients, truth_effects)
        for name, value in values.items():
            self.p[self.model.index(name)] = value
        self.change = _parse_change(change, self.model.parameter_names)
        if self.change and not self.change_at > 0:
            raise ParameterError('change: give change_at > 0 (simulated seconds) for it to happen')
        op = trim(load_model(vehicle_file, coefficients)[0], self.p[: self.model.n_base_parameters])
        self.u = op.elevator
        self.x = self.model.initial_state([op.chi, op.theta, 0.0, self.depth0 / self.model.vehicle.length], op.elevator)
        self.rng = np.random.default_rng(int(seed))
        self.dt = 1.0 / self.rate
        self.k = 0
        self.t0 = 0.0 if self.publish_clock else self.get_clock().now().nanoseconds * 1e-9
        self.finished = False
        self.waiting_since: float | None = None  # wall time we started waiting for a lockstep command
        self.command_stamp = -math.inf
        self.late_commands = 0
        self.started_waiting = time.monotonic()
        self.create_subscription(ElevatorCommand, topics['elevator'], self.on_command, 10)
        self.pub_meas = self.create_publisher(PitchDepth, topics['measurement'], 50)
        self.pub_applied = self.create_publisher(ElevatorCommand, topics['applied'], 50)
        self.pub_imu = self.create_publisher(Imu, topics['imu'], 50) if topics['imu'] else None
        self.pub_pressure = self.create_publisher(FluidPressure, topics['pressure'], 50) if topics['pressure'] else None
        self.pub_applied_f64 = self.create_publisher(Float64, topics['applied_float64'], 50) if topics['applied_float64'] else None
        self.pub_clock = self.create_publisher(Clock, '/clock', 10) if self.publish_clock else None
        # the wall timer paces simulated time; simulated time itself advances by exact dt steps
        self.timer = self.create_timer(self.dt / self.rtf, self.tick, clock=rclpy.clock.Clock())
        self.get_logger().info(f'simulating {self.model} at {self.rate:g} Hz (RK4 steps of at most {self.truth_step:g} s), '
                               f'real-time factor {self.rtf:g}')

    def subscriptions_to_outputs(self) -> int:
        # /clock counts too: a node on simulated time stamps header-less messages with it
        pubs = (self.pub_meas, self.pub_applied, self.pub_imu, self.pub_pressure, self.pub_applied_f64, self.pub_clock)
        return sum(p.get_subscription_count() for p in pubs if p is not None)

    def on_command(self, msg: ElevatorCommand) -> None:
        if math.isfinite(msg.angle):
            self.u = float(msg.angle)
            self.command_stamp = from_time_msg(msg.header.stamp)
        else:
            self.get_logger().warn('ignored a non-finite elevator command')

    def tick(self) -> None:
        if self.finished:
            return
        if self.k == 0 and self.subscriptions_to_outputs() < self.wait_subscribers:
            if time.monotonic() - self.started_waiting < 30.0:
                if self.pub_clock is not None:
                    self.pub_clock.publish(Clock(clock=to_time_msg(self.t0)))
                return
            self.get_logger().warning(f'only {self.subscriptions_to_outputs()} of {self.wait_subscribers} subscriptions after 30 s; starting anyway')
            self.wait_subscribers = 0
        if self.k == 0 and self.pub_clock is None and self.waiting_since is None:
            self.t0 = self.get_clock().now().nanoseconds * 1e-9  # stamps follow the node clock from the first sample on
        t = self.t0 + self.k * self.dt
        if self.waiting_since is not None:
            # lockstep: the measurement at t is out; integrate once its command is in
            if self.command_stamp < t - 1e-9:
                if time.monotonic() - self.waiting_since < self.lockstep_timeout:
                    return
                self.late_commands += 1
                self.get_logger().warn(f'no command for the measurement at {t:.3f} s within {self.lockstep_timeout:g} s; holding the last one')
            self.waiting_since = None
            self.advance(t)
            return
        self.publish_measurement(t)
        if self.lockstep:
            self.waiting_since = time.monotonic()
            return
        self.advance(t)

    def publish_measurement(self, t: float) -> None:
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=to_time_msg(t)))
        stamp = to_time_msg(t)
        y = self.model.outputs(self.x[None, :], self.p)[0]
        noisy = y + self.rng.normal(size=2) * np.asarray(self.noise)
        q = float(self.x[2])
        meas = PitchDepth(pitch=float(noisy[0]), depth=float(noisy[1]), pitch_rate=q)
        meas.header.stamp = stamp
        meas.header.frame_id = 'base_link'
        self.pub_meas.publish(meas)
        if self.pub_imu is not None:
            imu = Imu()
            imu.header.stamp = stamp
            imu.header.frame_id = 'base_link'
            half = -float(noisy[0]) / 2  # nose-up pitch is a negative rotation about FLU y
            imu.orientation.y, imu.orientation.w = math.sin(half), math.cos(half)
            imu.angular_velocity.y = -q
            self.pub_imu.publish(imu)
        if self.pub_pressure is not None:
            fp = FluidPressure()
            fp.header.stamp = stamp
            fp.fluid_pressure = conversions.STANDARD_ATMOSPHERE_PA + float(noisy[1]) * conversions.STANDARD_SEA_WATER_DENSITY * conversions.GRAVITY
            self.pub_pressure.publish(fp)

    def advance(self, t: float) -> None:
        """Hold the latest command over [t, t + dt], publish it as applied, integrate."""
        stamp = to_time_msg(t)
        u = float(np.clip(self.u, -self.limit, self.limit))
        applied = ElevatorCommand(angle=u)
        applied.header.stamp = stamp
        self.pub_applied.publish(applied)
        if self.pub_applied_f64 is not None:
            self.pub_applied_f64.publish(Float64(data=u))
        if self.change and t - self.t0 >= self.change_at - 1e-9:
            for name, value in self.change.items():
                self.p[self.model.index(name)] = value
            self.get_logger().warning(f'truth changed at {t:.2f} s: ' + ', '.join(f'{n} = {v:g}' for n, v in self.change.items()))
            self.change = {}
        try:
            seg = simulate(self.model, self.p, np.array([t, t + self.dt]), np.array([u, u]), self.x, max_step=self.truth_step)
            self.x = seg.states[-1]
        except SysidError as err:
            self.get_logger().error(f'truth simulation stopped: {err}')
            self.finished = True
            return
        self.k += 1
        if self.duration and self.k * self.dt >= self.duration - 1e-9:
            if self.pub_clock is not None:
                self.pub_clock.publish(Clock(clock=to_time_msg(self.t0 + self.k * self.dt)))
            self.get_logger().info(f'finished {self.duration:g} s of simulated time')
            self.finished = True


def _name_numbers(text: str, label: str) -> list[tuple[str, float]]:
    """'A:1,B:-2.5' -> [('A', 1.0), ('B', -2.5)]; ParameterError naming ``label`` for an item that is not NAME:NUMBER."""
    pairs = []
    for item in filter(None, text.split(',')):
        key, _, val = item.partition(':')
        try:
            pairs.append((key, float(val)))
        except ValueError:
            raise ParameterError(f'{label}: {item!r} is not NAME:NUMBER') from None
    return pairs


def _parse_change(spec: str, names: tuple[str, ...]) -> dict[str, float]:
    """'M_de:-0.0015,Z_de:-0.004' -> {name: value}, every name a parameter of the truth."""
    change = {}
    for key, value in _name_numbers(','.join(part.strip() for part in spec.split(',')), 'change'):
        if key not in names:
            raise ParameterError(f'change: {key!r} is not a parameter of the truth (it has {", ".join(names)})')
        if not math.isfinite(value):
            raise ParameterError(f'change: {key} must be finite, got {str(value)!r}')
        change[key] = value
    return change


def _parse_effects(specs: list[str]) -> tuple[list, dict[str, float]]:
    """'quadratic_drag=Z_wabsw:-0.5,M_wabsw:0.2' -> effects and parameter values."""
    effects, values = [], {}
    for spec in specs:
        if not spec:
            continue
        name, _, rest = spec.partition('=')
        options = {}
        for key, number in _name_numbers(rest, 'truth_effects'):
            if key == 'omega':
                options['omega'] = number
            else:
                values[key] = number
        effects.append(make_effect(name.strip(), **options))
    return effects, values


def main(args: list[str] | None = None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
