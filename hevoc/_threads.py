"""Threads: one BLAS thread for Ipopt's linear solver; numba's thread count around a parallel kernel.

CasADi's wheel links MUMPS against its own OpenBLAS (``libcasadi-tp-openblas``), which starts
one thread per core. On the banded KKT systems of hevoc's transcriptions MUMPS's dense fronts
are small, and the extra threads spin while waiting: on the refuse truck's 31,200-step shift
(2 cores) Ipopt took 25 s of CPU for 14.4 s of wall time with them, 13.6 s of both without
(``bench/bench_truck.py``). hevoc therefore asks that OpenBLAS for one thread, unless the user
set ``OPENBLAS_NUM_THREADS`` (then theirs holds). numpy's own OpenBLAS is a different library
and is not touched.
"""

from __future__ import annotations

import ctypes
import os
import pathlib

_DONE = False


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
    """Context: numba's thread count while a parallel kernel runs (restored after); ``threads``
    <= 1 leaves numba alone (the kernels then run serially)."""

    def __init__(self, threads: int):
        self.threads = threads

    def __enter__(self):
        if self.threads > 1:
            import numba

            self.saved = numba.get_num_threads()
            numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))

    def __exit__(self, *exc):
        if self.threads > 1:
            import numba

            numba.set_num_threads(self.saved)
