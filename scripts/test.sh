#!/usr/bin/env bash
# The test command: set up .venv, then run the test suite inside a loopback-only network
# namespace (scripts/netns-run), as the project's network rule requires for every process
# that may start ROS 2 / DDS. Extra arguments go to pytest (e.g. -m slow, -k world).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# Two statements: export expands all its arguments before assigning (ROS_HOME would be unbound).
export ROS_HOME="${ROS_HOME:-$(mktemp -d)}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$ROS_HOME/log}"
exec scripts/netns-run .venv/bin/python -m pytest -q "$@"
