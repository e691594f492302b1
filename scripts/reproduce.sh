#!/usr/bin/env bash
# Set up a virtual environment from nothing and reproduce the seed paper's Table 1.
set -euo pipefail
cd "$(dirname "$0")/.."
python3.11 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
# --use-pep517: with the `wheel` package in the venv (the ros2cli kit brings it) pip would
# otherwise fall back to `setup.py develop`, which puts vehicle-sysid under lib/vehicle_sysid
# (setup.cfg's ament layout), not on PATH
.venv/bin/python -m pip install --quiet --disable-pip-version-check --use-pep517 --no-deps -e .
mkdir -p out
.venv/bin/vehicle-sysid reproduce table1 --json out/table1.json --plot out/table1.png "$@"
