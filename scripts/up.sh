#!/usr/bin/env bash
# Install the service into .venv (versions from requirements/constraints.txt), then run the simulated cell
# (extra arguments go to `up`).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
python -m pip install --quiet -e . -c requirements/constraints.txt
exec finishing-cell up --sim "$@"
