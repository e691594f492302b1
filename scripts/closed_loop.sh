#!/usr/bin/env bash
# Set up everything from nothing, then run the closed loop (simulator, autopilot,
# identifier, recorder as separate ROS 2 processes), record it to MCAP, print the
# identified coefficients against the truth, and replay the recording offline.
set -euo pipefail
cd "$(dirname "$0")/.."
python3.11 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
bash scripts/setup_ros.sh
. scripts/ros_env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
out="out/closed_loop_$(date +%Y%m%d_%H%M%S)"
vehicle-sysid closed-loop --out "$out" "$@"
