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
# One pytest worker per core and one more (TEST_WORKERS=0: none): a third of the DDS tests' time is
# waiting (throttles, ages, timeouts), which the extra worker fills; measured on this 2-core machine,
# the same tree: 443 s with 3 workers, 483 s with 2. Tests that start busy processes of their own run
# one at a time on one worker (the "serial" group, tests/conftest.py).
# (Not nproc: it answers OMP_NUM_THREADS, just set to 1.)
workers="${TEST_WORKERS:-$(python -c 'import os; print(len(os.sched_getaffinity(0)) + 1)')}"
if [[ $workers == 0 ]]; then
  exec python -m pytest "$@"
fi
exec python -m pytest -n "$workers" --dist loadgroup "$@"
