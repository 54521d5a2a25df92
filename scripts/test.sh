#!/usr/bin/env bash
# Fresh machine -> installed package -> lint -> full test suite. This is the README's test command.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh .venv
. .venv/bin/activate
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   # DDS discovery stays on loopback
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 1 ))}"   # own domain per run
ruff check drillsim_ros test bench scripts
python -m pytest -q "$@"
