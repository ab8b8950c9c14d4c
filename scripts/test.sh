#!/usr/bin/env bash
# Install everything the tests need into .venv (versions from requirements/constraints.txt), then run the suite.
set -euo pipefail
cd "$(dirname "$0")/.."
# Headless Chromium for the operators' page test (Debian's package; playwright drives it as it is).
if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null 2>&1; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
python3 -m venv .venv
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
python -m pip install --quiet -e '.[test]' -c requirements/constraints.txt
ruff check .
python -m pytest -q --durations=25 "$@"
