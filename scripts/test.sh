#!/usr/bin/env bash
# The test command: set up what is needed, then run every test (ruff included).
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k point_cloud`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "$ROOT/scripts/env.sh"
cd "$ROOT"
# One torch thread per test process and child (tests/conftest.py says why).
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
exec python -m pytest "$@"
