#!/usr/bin/env bash
# Set up a virtual environment from nothing and reproduce the seed paper's Table 1.
set -euo pipefail
cd "$(dirname "$0")/.."
python3.11 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
mkdir -p out
.venv/bin/vehicle-sysid reproduce table1 --json out/table1.json --plot out/table1.png "$@"
