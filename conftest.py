"""pytest's first file (the repository root: loaded before anything imports numba or hevoc).

Threads: the suite runs on one thread per kernel: numba's pool (``NUMBA_NUM_THREADS``, read once,
when numba is imported) and any OpenMP runtime (``OMP_NUM_THREADS``) start one thread, so tests
neither compete with each other's threads nor with other processes on a small machine (numba's
OpenMP threads spin at every parallel step while they wait for a core: ``bench/bench_threads.py``).
A value already in the environment is kept (``NUMBA_NUM_THREADS=2 bash scripts/test.sh`` runs the
parallel kernels on two threads). ``scripts/test.sh`` runs the files on pytest-xdist's worker
processes (one per core, at most 4: ``HEVOC_TEST_WORKERS``), each started after this file set the
variables, so every worker runs one thread per kernel as well.

Slow studies: a test marked ``@pytest.mark.slow`` (tens of seconds: long horizons, PMP's contact
arcs on a full route) is skipped unless ``HEVOC_RUN_SLOW=1`` (CI sets it: ``.ci/run``), so that the
everyday loop stays within minutes; each says what faster test covers the same code.
"""

import os

import pytest

for _name in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_name, "1")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a long study, run only with HEVOC_RUN_SLOW=1 (CI runs it)")


def pytest_collection_modifyitems(config, items):
    if os.environ.get("HEVOC_RUN_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow study: HEVOC_RUN_SLOW=1 runs it (CI does)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
