#!/usr/bin/env bash
# Install ROS 2 Kilted wheels into .venv and build the message package msg_defs/ with
# colcon into .ros_ws/. Writes nothing outside the repository and its venv.
# Usage: bash scripts/setup_ros.sh   (after .venv exists; scripts/test.sh calls it)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
[ -x .venv/bin/python ] || python3.11 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements-ros.txt
# ros2cli, launch and launch_ros have no wheels: install them from the offline kit when it
# is beside the checkout (or where ROS2CLI_KIT points); then ros2 run / launch / topic /
# param work on these wheels and tests/nodes/test_ros2_cli.py runs them
kit=${ROS2CLI_KIT:-$root/../shared/ros2cli-kit}
if [ -f "$kit/install.sh" ] && [ ! -x .venv/bin/ros2 ]; then
  bash "$kit/install.sh" "$root/.venv/bin/python" > .venv/ros2cli-kit.log 2>&1 \
    || { tail -20 .venv/ros2cli-kit.log; echo "ERROR: installing $kit failed (log: .venv/ros2cli-kit.log)" >&2; exit 1; }
fi
stamp=.ros_ws/install/.built-from
want=$(cat msg_defs/vehicle_sysid_msgs/CMakeLists.txt msg_defs/vehicle_sysid_msgs/package.xml msg_defs/vehicle_sysid_msgs/msg/*.msg | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0  # messages unchanged since the last build
fi
rm -rf .ros_ws
mkdir -p .ros_ws
(
  cd .ros_ws
  export PATH="$root/.venv/bin:$PATH"
  export AMENT_PREFIX_PATH="$root/.venv" CMAKE_PREFIX_PATH="$root/.venv"
  # colcon warns that the venv has no local_setup files: it is not a ROS workspace, which is fine
  colcon --log-base log build --base-paths "$root/msg_defs" --merge-install \
    --cmake-args -DPython3_EXECUTABLE="$root/.venv/bin/python" -DBUILD_TESTING=OFF > build.log 2>&1 \
    || { tail -40 build.log; echo "ERROR: building msg_defs failed (full log: .ros_ws/build.log)" >&2; exit 1; }
)
echo "$want" > "$stamp"
