#!/usr/bin/env bash
# The main job on a fresh machine: set up .venv, then run `slim demo` (the shipped skill
# policy in the world, recorded to a bag and a Rerun file, with its metrics). No ROS needed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/slim demo "$@"
