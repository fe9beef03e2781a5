#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite: lint, then pytest. Extra args go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/ruff check src tests benchmarks
.venv/bin/python -m pytest -q "$@"
