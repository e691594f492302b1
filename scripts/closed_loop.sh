#!/usr/bin/env bash
# Set up everything from nothing, then run the closed loop (simulator, autopilot,
# identifier, recorder as separate ROS 2 processes), record it to MCAP, print the
# identified coefficients against the truth, and replay the recording offline.
set -euo pipefail
cd "$(dirname "$0")/.."
python3.11 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
# --use-pep517: with the `wheel` package in the venv (the ros2cli kit brings it) pip would
# otherwise fall back to `setup.py develop`, which puts vehicle-sysid under lib/vehicle_sysid
# (setup.cfg's ament layout), not on PATH
.venv/bin/python -m pip install --quiet --disable-pip-version-check --use-pep517 --no-deps -e .
bash scripts/setup_ros.sh
# the compiled simulation kernel, into numba's cache: about 15 s the first time, then cached
.venv/bin/python -c 'from vehicle_sysid.core import kernel; kernel.warm()'
. scripts/ros_env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
out="out/closed_loop_$(date +%Y%m%d_%H%M%S)"
vehicle-sysid closed-loop --out "$out" "$@"
