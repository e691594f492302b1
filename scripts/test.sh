#!/usr/bin/env bash
# Set up everything from nothing (venv, pinned packages, ROS 2 wheels, the message
# package built with colcon) and run the whole test suite, ROS 2 node tests included.
set -euo pipefail
cd "$(dirname "$0")/.."
python3.11 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements-test.txt
# --use-pep517: with the `wheel` package in the venv (the ros2cli kit brings it) pip would
# otherwise fall back to `setup.py develop`, which puts vehicle-sysid under lib/vehicle_sysid
# (setup.cfg's ament layout), not on PATH
.venv/bin/python -m pip install --quiet --disable-pip-version-check --use-pep517 --no-deps -e .
bash scripts/setup_ros.sh
. scripts/ros_env.sh
export VEHICLE_SYSID_REQUIRE_ROS=1  # the node tests fail, not skip, if ROS is missing here
# with the ros2cli kit installed (setup_ros.sh does when it is beside the checkout), the
# ros2 run / launch / topic / param tests must run too
if [ -x .venv/bin/ros2 ]; then export VEHICLE_SYSID_REQUIRE_ROS2CLI=1; fi
# the linter first (ruff.toml: pyflakes, pycodestyle, import order): a finding fails the run
.venv/bin/ruff check vehicle_sysid tests benchmarks fuzz launch
# -rfER: the summary names failed, errored and rerun tests (the node tests get one retry);
# --rerun-show-tracebacks: and why a rerun test failed the first time
.venv/bin/python -m pytest -q -rfER --rerun-show-tracebacks tests "$@"
