#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment in .venv and install slim into it.
# Idempotent: it reinstalls only when pyproject.toml changed. torch is pinned to the CPU
# wheel 2.13.0 and installed first, so nothing pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [[ ! -x .venv/bin/python ]]; then
    echo "setup: creating .venv with $($PYTHON --version)"
    "$PYTHON" -m venv .venv
fi
stamp=.venv/.slim-installed
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [[ -f $stamp && "$(cat $stamp)" == "$want" ]]; then
    exit 0
fi
echo "setup: installing slim and its dependencies into .venv (a few minutes the first time)"
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet torch==2.13.0
.venv/bin/python -m pip install --quiet -e '.[ros,dev]'
echo "$want" > "$stamp"
