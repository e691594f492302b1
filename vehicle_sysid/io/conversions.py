"""Standard ROS messages -> the product's SI quantities and sign conventions.

ROS (REP 103) uses a world frame ENU (z up) and a body frame FLU (x forward, y left,
z up).  A positive rotation about the body y-axis (left) turns the nose *down*, so the
product's nose-up pitch is minus the FLU pitch; depth is minus the ENU z.

These functions read message fields by attribute, so they serve rclpy messages and
messages decoded from bags alike.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = [
    'pitch_from_quaternion', 'depth_from_pressure', 'depth_from_enu_z', 'stamp_seconds',
    'STANDARD_SEA_WATER_DENSITY', 'STANDARD_ATMOSPHERE_PA', 'MESSAGE_KINDS',
]

STANDARD_SEA_WATER_DENSITY = 1025.0  # kg/m^3
STANDARD_ATMOSPHERE_PA = 101325.0
GRAVITY = 9.80665

#: message type -> what it can give ('elevator', 'pitch', 'depth')
MESSAGE_KINDS: dict[str, tuple[str, ...]] = {
    'vehicle_sysid_msgs/msg/ElevatorCommand': ('elevator',),
    'std_msgs/msg/Float64': ('elevator',),
    'vehicle_sysid_msgs/msg/PitchDepth': ('pitch', 'depth'),
    'sensor_msgs/msg/Imu': ('pitch',),
    'sensor_msgs/msg/FluidPressure': ('depth',),
    'geometry_msgs/msg/PoseStamped': ('pitch', 'depth'),
    'nav_msgs/msg/Odometry': ('pitch', 'depth'),
}


def pitch_from_quaternion(q: Any) -> float:
    """Nose-up pitch (rad) from an FLU-body-to-ENU-world orientation quaternion."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm > 0 or not math.isfinite(norm):
        return math.nan
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    sin_pitch_flu = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return -math.asin(sin_pitch_flu)


def depth_from_pressure(pressure_pa: float, surface_pa: float = STANDARD_ATMOSPHERE_PA,
                        density: float = STANDARD_SEA_WATER_DENSITY) -> float:
    """Depth (m, positive down) from absolute pressure (Pa) under a water column."""
    return (float(pressure_pa) - surface_pa) / (density * GRAVITY)


def depth_from_enu_z(z: float) -> float:
    """Depth (m, positive down) from an ENU position z (m, up)."""
    return -float(z)


def stamp_seconds(stamp: Any) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def extract(msgtype: str, msg: Any, kind: str, surface_pa: float = STANDARD_ATMOSPHERE_PA,
            density: float = STANDARD_SEA_WATER_DENSITY) -> float:
    """The ``kind`` ('elevator', 'pitch', 'depth') carried by ``msg`` of ``msgtype``."""
    if kind == 'elevator':
        return float(msg.angle) if msgtype.endswith('ElevatorCommand') else float(msg.data)
    if msgtype.endswith('PitchDepth'):
        return float(getattr(msg, kind))
    if kind == 'pitch':
        if msgtype.endswith('Imu'):
            return pitch_from_quaternion(msg.orientation)
        pose = msg.pose.pose if msgtype.endswith('Odometry') else msg.pose
        return pitch_from_quaternion(pose.orientation)
    if msgtype.endswith('FluidPressure'):
        return depth_from_pressure(msg.fluid_pressure, surface_pa, density)
    pose = msg.pose.pose if msgtype.endswith('Odometry') else msg.pose
    return depth_from_enu_z(pose.position.z)


def has_header(msgtype: str) -> bool:
    return msgtype != 'std_msgs/msg/Float64'
