import math
from types import SimpleNamespace as NS

import pytest

from vehicle_sysid.io.conversions import depth_from_pressure, extract, pitch_from_quaternion


def _quat_about_flu_y(angle):
    return NS(x=0.0, y=math.sin(angle / 2), z=0.0, w=math.cos(angle / 2))


def test_nose_up_is_a_negative_rotation_about_flu_y():
    # rotating the body +0.1 rad about y (left) turns the nose down: pitch -0.1 nose-up
    assert pitch_from_quaternion(_quat_about_flu_y(0.1)) == pytest.approx(-0.1)
    assert pitch_from_quaternion(_quat_about_flu_y(-0.25)) == pytest.approx(0.25)


def test_heading_does_not_change_pitch():
    yaw, pitch_flu = 1.2, -0.2
    # q = q_z(yaw) * q_y(pitch)
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch_flu / 2), math.sin(pitch_flu / 2)
    q = NS(w=cy * cp, x=-sy * sp, y=cy * sp, z=sy * cp)
    assert pitch_from_quaternion(q) == pytest.approx(0.2)


def test_pressure_and_enu_positions_give_depth_positive_down():
    assert depth_from_pressure(101325.0 + 1025.0 * 9.80665 * 7.5) == pytest.approx(7.5)
    pose = NS(position=NS(z=-3.0), orientation=_quat_about_flu_y(0.0))
    assert extract('geometry_msgs/msg/PoseStamped', NS(pose=pose), 'depth') == pytest.approx(3.0)
    odom = NS(pose=NS(pose=NS(position=NS(z=-4.0), orientation=_quat_about_flu_y(-0.05))))
    assert extract('nav_msgs/msg/Odometry', odom, 'depth') == pytest.approx(4.0)
    assert extract('nav_msgs/msg/Odometry', odom, 'pitch') == pytest.approx(0.05)
    assert extract('std_msgs/msg/Float64', NS(data=0.1), 'elevator') == 0.1


def test_a_zero_quaternion_is_not_a_pitch():
    assert math.isnan(pitch_from_quaternion(NS(x=0.0, y=0.0, z=0.0, w=0.0)))
