"""A study's case runner whose worker process dies once (tests/integration/test_sweep.py), in a module
of its own: a pool's worker process imports the module of the function it runs, and this one
imports only what the case needs (not the test module's pytest, CLI and study imports)."""

import os
import pathlib


def dies_once(case):
    """:func:`hevoc.study.worker.run_case`, but the worker process dies (as if killed) on the first
    case it is given whose genset is 20 kW while the marker file ``HEVOC_TEST_DIE_ONCE`` does not
    exist yet; the row also says how many threads numba and hevoc's kernels have in the worker."""
    marker = pathlib.Path(os.environ["HEVOC_TEST_DIE_ONCE"])
    if case.params.get("genset.power_max_W") == 20e3 and not marker.exists():
        marker.write_text("died")
        os._exit(9)
    import numba

    import hevoc._threads
    from hevoc.study.worker import run_case

    result = run_case(case)
    result.row["test.numba_threads"] = numba.config.NUMBA_NUM_THREADS
    result.row["test.kernel_threads"] = hevoc._threads.kernel_threads()
    return result
