"""Closed loop on a regular ROS 2 install: simulator, autopilot and identifier on simulated time.

    ros2 launch vehicle_sysid closed_loop.launch.py
    ros2 topic echo /coefficient_estimate

Parameters come from config/closed_loop.yaml (installed to share/vehicle_sysid/config).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description():
    params = os.path.join(get_package_share_directory('vehicle_sysid'), 'config', 'closed_loop.yaml')
    return LaunchDescription([
        Node(package='vehicle_sysid', executable='simulator', name='simulator', parameters=[params], output='screen'),
        Node(package='vehicle_sysid', executable='autopilot', name='autopilot', parameters=[params], output='screen'),
        Node(package='vehicle_sysid', executable='identifier', name='identifier', parameters=[params], output='screen'),
    ])
