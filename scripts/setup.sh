#!/usr/bin/env bash
# Create ./.venv (if missing) and install drillsim_ros with its runtime + test dependencies.
# Usage: scripts/setup.sh [VENV_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-.venv}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q ".[test]" colcon-common-extensions
# the compiled kernel also in the working tree (tests import the package from here)
"$venv/bin/python" setup.py -q build_ext --inplace
echo "drillsim_ros installed in $venv"
