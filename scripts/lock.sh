#!/usr/bin/env bash
# Re-resolve requirements/constraints.txt from pyproject.toml: Python 3.11 on x86-64 Linux, the `test` extra.
# Pins already in the file stay where pyproject.toml still allows them; `./scripts/lock.sh --upgrade` moves
# every pin to the newest release allowed (`--upgrade-package NAME` one of them). uv runs from a throwaway
# venv in the temporary folder, never from .venv.
set -euo pipefail
cd "$(dirname "$0")/.."
tools="${TMPDIR:-/tmp}/finishing-cell-lock-uv"
if [ ! -x "$tools/bin/uv" ]; then
  python3 -m venv "$tools"
  "$tools/bin/python" -m pip install --quiet "uv==0.13.15"
fi
"$tools/bin/uv" pip compile pyproject.toml --extra test --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
  --custom-compile-command "./scripts/lock.sh" -o requirements/constraints.txt "$@" --quiet >/dev/null
echo "requirements/constraints.txt: $(grep -c '==' requirements/constraints.txt) pins"
