# Source this (". scripts/ros_env.sh") to use the ROS 2 wheels in .venv and the messages
# built in .ros_ws/ by scripts/setup_ros.sh. On a regular ROS 2 install, source
# /opt/ros/<distro>/setup.bash and install/setup.bash of your colcon workspace instead.
_vs_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export AMENT_PREFIX_PATH="$_vs_root/.ros_ws/install:$_vs_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export LD_LIBRARY_PATH="$_vs_root/.ros_ws/install/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export PYTHONPATH="$_vs_root/.ros_ws/install/lib/python3.11/site-packages${PYTHONPATH:+:$PYTHONPATH}"
export PATH="$_vs_root/.venv/bin:$PATH"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _vs_root
