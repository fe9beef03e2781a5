#!/usr/bin/env bash
# Create (or reuse) .venv and install mrest with its test tools. Idempotent.
# TORCH_SPEC picks the torch build (README: Install). The default, torch==2.13.0, is the CPU
# wheel this project's machines have on disk; from PyPI on Linux x86_64 it is the CUDA build
# (several GB). CPU-only from PyTorch's index:
#   TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"
# With a GPU, use your CUDA index the same way, or install your CUDA torch into .venv first and
# set TORCH_SPEC=skip.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
if [ "$TORCH_SPEC" != "skip" ]; then
  # shellcheck disable=SC2086
  .venv/bin/python -m pip install -q $TORCH_SPEC
fi
.venv/bin/python -m pip install -q -e '.[dev]'
