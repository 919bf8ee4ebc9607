#!/usr/bin/env bash
# One-time set-up on a fresh machine (safe to rerun): system GL libraries and a C compiler, a
# virtual environment in .venv, the CPU build of torch, and this project with its test extras and
# Ray (the `ray` extra, for scripts/table3.py --ray and its tests: about 80 MB to download, 255 MB
# installed).
set -euo pipefail
cd "$(dirname "$0")/.."

# Mesa's EGL (the default backend) and OSMesa (the fallback) for headless rendering on a CPU
need=()
ldconfig -p | grep -q 'libEGL.so.1' || need+=(libegl1 libegl-mesa0 libgl1-mesa-dri)
ldconfig -p | grep -q 'libOSMesa.so' || need+=(libosmesa6)
# a C compiler for the agent's GRU kernel (agent/gru_kernel.c, built on first use; without one
# the agent falls back to its slower torch implementation)
command -v cc >/dev/null || command -v gcc >/dev/null || need+=(gcc libc6-dev)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq && apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "setup: please install ${need[*]} (e.g. sudo apt-get install -y ${need[*]})" >&2
  fi
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q --upgrade pip >/dev/null 2>&1 || true
# the CPU build (an open range would pull a CUDA build of several GB)
.venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e ".[dev,ray]"
