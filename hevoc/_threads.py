"""Threads: one BLAS thread for Ipopt's linear solver; numba's thread count around a parallel kernel.

numba's parallel kernels (the one-state DP's backward steps, the compiled rollouts of PMP and the
ECMS family; the general model's DP and PMP with ``threads`` > 1) run on :func:`kernel_threads`
threads: ``hevoc.settings.threads`` if set, else ``HEVOC_THREADS``, else the CPUs this process may
actually run on (:func:`available_cpus`: its affinity mask, ``os.sched_getaffinity``, within a
cgroup CPU quota), never more than numba's pool (``NUMBA_NUM_THREADS``). A container limited to one
CPU of a large machine, or a process pinned with ``taskset``, thus starts no thread that could only
wait for a core. The tabulated DP path's walk (:mod:`hevoc.dp.walk`) is the exception: one thread
unless the user chose the threads (:func:`threads_chosen`), as two were no faster than one there.

numba's OpenMP layer (GNU libgomp) makes a thread that waits at the end of a parallel region spin
for a while (``GOMP_SPINCOUNT``, 300,000 turns by default) before it sleeps. The DP's backward pass
opens one region per step, so beside other busy processes the spinning thread holds the core the
late one needs: UDDS at the default grid took 24.6 s of wall time (8.0 s of CPU) on two threads at
a load average of 7, 2.6 s on one (``bench/bench_threads.py``). hevoc therefore sets
``OMP_WAIT_POLICY=PASSIVE`` when it is imported (a waiting thread sleeps at once: 1.5 s on two
threads under the same load, 2.7 s beside one more busy process), unless the user set
``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT``; it holds where libgomp was not loaded before hevoc (by
numba code the user ran first).

CasADi's wheel links MUMPS against its own OpenBLAS (``libcasadi-tp-openblas``), which starts
one thread per core. On the banded KKT systems of hevoc's transcriptions MUMPS's dense fronts
are small, and the extra threads spin while waiting: on the refuse truck's 31,200-step shift
(2 cores) Ipopt took 25 s of CPU for 14.4 s of wall time with them, 13.6 s of both without
(``bench/bench_truck.py``). hevoc therefore asks that OpenBLAS for one thread, unless the user
set ``OPENBLAS_NUM_THREADS`` (then theirs holds). numpy's own OpenBLAS is a different library
and is not touched.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import pathlib

from .errors import ParameterError

_DONE = False

#: cgroup v2's CPU quota of this process ("max" or "<quota> <period>" in microseconds)
_CPU_MAX = pathlib.Path("/sys/fs/cgroup/cpu.max")


def passive_openmp() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT`` is set
    (see the module notes); returns whether it was set. Called once, by ``import hevoc``."""
    if "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        return False
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    return True


def available_cpus() -> int:
    """The CPUs this process may run on: its affinity mask (``os.sched_getaffinity``; the machine's
    count where the platform has none), bounded by a cgroup v2 CPU quota rounded up (a container
    given 1.5 CPUs counts 2).

    Examples
    --------
    >>> from hevoc._threads import available_cpus
    >>> 1 <= available_cpus() <= (os.cpu_count() or 1)
    True
    """
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    try:
        quota, period = _CPU_MAX.read_text().split()[:2]
        if quota != "max":
            n = min(n, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, n)


def threads_chosen() -> bool:
    """Whether the user chose the threads: ``hevoc.settings.threads`` or ``HEVOC_THREADS`` set."""
    from .settings import settings

    return settings.threads is not None or bool(os.environ.get("HEVOC_THREADS", "").strip())


def usable_threads() -> int:
    """The threads hevoc may run at once here: ``hevoc.settings.threads``, else ``HEVOC_THREADS``,
    else :func:`available_cpus` (the parallel kernels' threads, capped by numba's pool in
    :func:`kernel_threads`; a study's local worker processes, :mod:`hevoc.study.runners`).

    Raises
    ------
    ParameterError
        A setting or ``HEVOC_THREADS`` that is not an integer >= 1.
    """
    from .settings import settings

    value, where = settings.threads, "hevoc.settings.threads"
    if value is None and os.environ.get("HEVOC_THREADS", "").strip():
        value, where = os.environ["HEVOC_THREADS"].strip(), "HEVOC_THREADS"
    if value is None:
        return available_cpus()
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = 0
    if isinstance(value, bool) or n < 1 or (isinstance(value, float) and not value.is_integer()):
        raise ParameterError(f"{where} must be an integer >= 1 (threads of the parallel kernels), got {value!r}")
    return n


def kernel_threads() -> int:
    """The threads of numba's parallel kernels now (see the module notes): :func:`usable_threads`
    (``hevoc.settings.threads``, else ``HEVOC_THREADS``, else :func:`available_cpus`), at most
    numba's pool.

    Raises
    ------
    ParameterError
        A setting or ``HEVOC_THREADS`` that is not an integer >= 1.
    """
    n = usable_threads()
    import numba

    return max(1, min(n, numba.config.NUMBA_NUM_THREADS))


@contextlib.contextmanager
def kernel_threads_block():
    """Context: numba's thread count set to :func:`kernel_threads` for a block of parallel kernel
    calls (restored after)."""
    import numba

    saved = numba.get_num_threads()
    numba.set_num_threads(kernel_threads())
    try:
        yield
    finally:
        numba.set_num_threads(saved)


def single_threaded_blas() -> str:
    """Set CasADi's OpenBLAS to one thread (once per process); returns what was done."""
    global _DONE
    if "OPENBLAS_NUM_THREADS" in os.environ:
        return f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']} (user's)"
    if _DONE:
        return "1 thread"
    import casadi

    libs = sorted(pathlib.Path(casadi.__file__).parent.glob("libcasadi-tp-openblas.so*"))
    if not libs:  # another platform or build: nothing to set
        _DONE = True
        return "no bundled OpenBLAS"
    try:
        lib = ctypes.CDLL(str(libs[0]))
        lib.openblas_set_num_threads(ctypes.c_int(1))
    except (OSError, AttributeError) as exc:
        _DONE = True
        return f"unchanged ({exc})"
    _DONE = True
    return "1 thread"


class numba_threads:
    """Context: numba's thread count while a parallel kernel runs (restored after), at most
    :func:`kernel_threads` (the CPUs available, or the setting); ``threads`` <= 1 leaves numba alone
    (the kernels then run serially)."""

    def __init__(self, threads: int):
        self.threads = threads

    def __enter__(self):
        if self.threads > 1:
            import numba

            self.saved = numba.get_num_threads()
            numba.set_num_threads(min(self.threads, kernel_threads()))

    def __exit__(self, *exc):
        if self.threads > 1:
            import numba

            numba.set_num_threads(self.saved)
