#!/usr/bin/env bash
# The test suite: set up .venv (pinned dependencies), then run every unit, integration and doc test,
# one line per file with its progress, and the 10 slowest tests at the end. Extra arguments go to
# pytest (e.g. `bash scripts/test.sh tests/unit`, `-x`, `-m "not slow"`).
# Threads: conftest.py pins numba and OpenMP to one thread per process unless NUMBA_NUM_THREADS or
# OMP_NUM_THREADS is set. The slow studies (`@pytest.mark.slow`) run too; `-m "not slow"` skips them.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
start=$(date +%s)
status=0
MPLBACKEND=Agg .venv/bin/python -m pytest --verbosity=0 --durations=10 --durations-min=1.0 "$@" || status=$?
echo "test.sh: pytest exited $status after $(( $(date +%s) - start )) s (load average: $(cut -d' ' -f1-3 /proc/loadavg))" >&2
exit $status
