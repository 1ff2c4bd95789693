"""The threads of the tabulated path's walk: numba's threads, fewer where other processes keep
the cores busy.

The walk (:mod:`hevoc.dp.walk`) opens one parallel region per backward step (the steps depend on
each other), a few hundred microseconds of work each: a thread that shares its core with another
busy process makes every region wait for it. So unless the user chose the threads
(``hevoc.settings.threads`` or ``HEVOC_THREADS``), the walk runs on no more threads than the cores
left free by the other runnable tasks (:func:`free_cpus`), counted again at every chunk of steps,
and after a count that found them busy, a second thread only once they were seen free for a few
seconds (``HOLD_S``).
"""

from __future__ import annotations

import os
from time import monotonic, sleep

from .._threads import available_cpus
from ..settings import settings

__all__ = ["free_cpus", "walk_threads"]

#: samples of the run queue per count (:func:`free_cpus`) and the pause between them, s
SAMPLES = 3
PAUSE_S = 1e-3
#: a count of the free cores serves the walk this long, s (a chunk of 2,000 steps takes ~0.3 s)
KEEP_S = 0.2
#: a count holds until a lower one, or until it is this old, s: after a busy count the walk takes
#: a second thread only once the cores were seen free for that long (other processes that come and
#: go, as tests and benchmarks do, made a walk on two threads slower than on one: 10.9 s against
#: 7.9 s on the truck's shift beside them, ``bench/bench_truck.py --dp-only``)
HOLD_S = 5.0

_last = [-1.0, 1, -1.0]  # the time of the last count (monotonic), the count held, its time


def _running() -> int | None:
    """The runnable tasks of the machine now (the fourth field of ``/proc/loadavg``, "running/total"),
    None where it cannot be read."""
    try:
        with open("/proc/loadavg") as f:
            return int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None


def free_cpus(samples: int = SAMPLES, pause_s: float = PAUSE_S) -> int:
    """The CPUs of this process (:func:`hevoc._threads.available_cpus`) less the other tasks that
    were runnable, the most of ``samples`` looks ``pause_s`` apart (this thread counted out), at
    least 1; all of them where the run queue cannot be read (not Linux).

    Examples
    --------
    >>> 1 <= free_cpus() <= available_cpus()
    True
    """
    cpus = available_cpus()
    others = 0
    for s in range(samples):
        n = _running()
        if n is None:
            return cpus
        others = max(others, n - 1)
        if s + 1 < samples:
            sleep(pause_s)
    return max(1, min(cpus, cpus - others))


def walk_threads() -> int:
    """The threads of the walk now: numba's (set by :func:`hevoc.dp.solve.solve_dp`), at most the
    free cores (:func:`free_cpus`, counted again after ``KEEP_S``; a count held until a lower one or
    ``HOLD_S``) unless the user chose the threads."""
    import numba

    n = int(numba.get_num_threads())
    chosen = settings.threads is not None or os.environ.get("HEVOC_THREADS", "").strip()
    if n <= 1 or chosen:
        return n
    now = monotonic()
    if _last[0] < 0 or now - _last[0] > KEEP_S:
        free = free_cpus()
        if _last[0] < 0 or free <= _last[1] or now - _last[2] > HOLD_S:
            _last[1], _last[2] = free, now
        _last[0] = now
    return min(n, _last[1])
