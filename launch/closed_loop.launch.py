"""Closed loop on a regular ROS 2 install: simulator, autopilot and identifier on simulated time.

    ros2 launch vehicle_sysid closed_loop.launch.py
    ros2 launch vehicle_sysid closed_loop.launch.py excitation:=prbs pitch_noise:=0.0005 depth_noise:=0.005 duration:=60.0
    ros2 launch vehicle_sysid closed_loop.launch.py truth_effects:='[actuator_lag=tau_servo:0.15]' diagnose:=true record:=run1
    ros2 launch vehicle_sysid closed_loop.launch.py --show-args
    ros2 topic echo /coefficient_estimate

Parameters come from config/closed_loop.yaml (installed to share/vehicle_sysid/config);
the launch arguments override the ones most often changed.
"""

import os
from typing import List

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription

#: (name, default, description, node, type) of each launch argument
ARGUMENTS = (
    ('excitation', '3-2-1-1', 'autopilot excitation: none, doublet, 3-2-1-1 or prbs', 'autopilot', str),
    ('pitch_noise', '0.0', 'simulated pitch noise, 1 sigma (rad)', 'simulator', float),
    ('depth_noise', '0.0', 'simulated depth noise, 1 sigma (m)', 'simulator', float),
    ('truth_step', '0.005', "the simulated truth's largest RK4 step (s), at most the 0.05-s sample period", 'simulator', float),
    ('duration', '0.0', 'simulated seconds to run (0: until stopped)', 'simulator', float),
    ('seed', '0', 'noise seed of the simulator', 'simulator', int),
    ('window', '5.0', 'identifier window length (s)', 'identifier', float),
    ('priors_file', '', 'identifier priors YAML (NAME: {value, std}); empty: none', 'identifier', str),
    ('truth_effects', "['']", "effects the simulated vehicle has and the identifier's model lacks, a YAML list, e.g. "
                              "'[actuator_lag=tau_servo:0.15]'; default none", 'simulator', List[str]),
    ('diagnose', 'false', 'the identifier also diagnoses every window (publishes /diagnosis)', 'identifier', bool),
)
#: the recorder runs when this launch argument names a bag directory to create
RECORD = ('record', '', 'rosbag2/MCAP directory to record pitch_depth, elevator, elevator_applied and the estimates to; '
                        'empty: no recorder')


def generate_launch_description():
    params = os.path.join(get_package_share_directory('vehicle_sysid'), 'config', 'closed_loop.yaml')
    declared = [DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text, _, _ in ARGUMENTS]

    def overrides(node: str) -> dict:
        return {name: ParameterValue(LaunchConfiguration(name), value_type=kind)
                for name, _, _, owner, kind in ARGUMENTS if owner == node}

    nodes = [Node(package='vehicle_sysid', executable=name, name=name, parameters=[params, overrides(name)], output='screen')
             for name in ('simulator', 'autopilot', 'identifier')]
    record = LaunchConfiguration(RECORD[0])
    recorder = Node(package='vehicle_sysid', executable='recorder', name='recorder', output='screen',
                    parameters=[{'output': record, 'topics': ['/pitch_depth', '/elevator', '/elevator_applied', '/coefficient_estimate',
                                                              '/running_estimate']}],
                    condition=IfCondition(PythonExpression(["'", record, "' != ''"])))
    return LaunchDescription([*declared, DeclareLaunchArgument(RECORD[0], default_value=RECORD[1], description=RECORD[2]),
                              *nodes, recorder])
