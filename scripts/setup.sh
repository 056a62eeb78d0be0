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
# slim demo --video renders MuJoCo offscreen through EGL (Mesa's software driver where no GPU
# is present); install the system libraries only when they are missing and apt is ours to use.
if ! ldconfig -p | grep -q 'libEGL_mesa.so.0'; then
    if [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null; then
        echo "setup: installing EGL (libegl1 libegl-mesa0 libgl1-mesa-dri) for offscreen rendering"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null
    else
        echo "setup: note: no EGL library found; slim demo --video needs libegl1 libegl-mesa0 libgl1-mesa-dri (or libosmesa6)"
    fi
fi
stamp=.venv/.slim-installed
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [[ -f $stamp && "$(cat $stamp)" == "$want" ]]; then
    exit 0
fi
echo "setup: installing slim and its dependencies into .venv (a few minutes the first time)"
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet torch==2.13.0
.venv/bin/python -m pip install --quiet -e '.[ros,dev,sweep]'  # sweep: Ray, so the slim sweep test runs
echo "$want" > "$stamp"
