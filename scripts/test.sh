#!/usr/bin/env bash
# The test suite: set up .venv (pinned dependencies), then run every unit, integration and doc test
# with progress, and the 10 slowest tests at the end. Extra arguments go to pytest (e.g.
# `bash scripts/test.sh tests/unit`, `-x`, `-k notebook`).
# Workers: pytest-xdist runs the files on one process per core (at most 4; HEVOC_TEST_WORKERS=N sets
# the number, HEVOC_TEST_WORKERS=0 runs them in this one process), each file whole on one worker
# (`--dist loadfile`: its fixtures are built once), in the order of collection (the integration
# files, the longest, first). Threads: conftest.py pins numba and OpenMP to one thread per process
# unless NUMBA_NUM_THREADS or OMP_NUM_THREADS is set. The slow studies (`@pytest.mark.slow`) are
# skipped unless HEVOC_RUN_SLOW=1 (CI sets it: .ci/run). Bytecode: Python keeps its compiled modules
# (and pytest its assertion-rewritten test modules) in __pycache__ (git-ignored; numba's kernel caches
# live there already) even where PYTHONDONTWRITEBYTECODE is set, as many container images set it:
# without them each worker, notebook kernel and subprocess compiles the sources again on every run
# (collecting the suite took 11.1 s of CPU per worker, 5.4 s with them).
set -euo pipefail
cd "$(dirname "$0")/.."
unset PYTHONDONTWRITEBYTECODE
bash scripts/setup.sh
cores=$(nproc 2>/dev/null || echo 1)
workers=${HEVOC_TEST_WORKERS:-$(( cores > 4 ? 4 : (cores > 1 ? cores : 0) ))}
start=$(date +%s)
status=0
MPLBACKEND=Agg .venv/bin/python -m pytest -n "$workers" --dist loadfile --no-loadscope-reorder --verbosity=0 \
    --durations=10 --durations-min=1.0 "$@" || status=$?
echo "test.sh: pytest exited $status after $(( $(date +%s) - start )) s on $workers workers" \
     "(load average: $(cut -d' ' -f1-3 /proc/loadavg))" >&2
exit $status
