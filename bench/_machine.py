"""What machine a benchmark ran on, and what the solvers print (shared by the scripts of bench/)."""

from __future__ import annotations

import contextlib
import os
import platform
import sys
import tempfile


def cpu_name() -> str | None:
    """The CPU model from /proc/cpuinfo (Linux), else what platform reports."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def basic_info() -> dict:
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu_name(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }


@contextlib.contextmanager
def captured_stdout():
    """The solvers (Ipopt, fatrop) write to file descriptor 1: capture it through a temporary file;
    the text is in the yielded dict's ``"text"`` after the block."""
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        out = {}
        try:
            yield out
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            out["text"] = tmp.read().decode(errors="replace")


def timed(fn):
    """``fn()``, its wall time and its CPU time (of this process): ``(out, wall_s, cpu_s)``."""
    import time

    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def p2_problem(steps=None, mode="cs"):
    """The P2 on the data's UDDS trace (``load_problem("p2_parallel", cycle="udds_p2")``), or on its
    first ``steps`` samples (``parallel_ocp``, with the problem file's method defaults)."""
    import hevoc
    from hevoc.components import p2_data
    from hevoc.ocp.parallel import parallel_ocp

    full = hevoc.load_problem("p2_parallel", cycle="udds_p2", mode=mode)
    if steps is None:
        return full
    ocp = parallel_ocp(speed_mps=p2_data.cycle().speed_mps[:steps], mode=mode)
    ocp.method_defaults = full.method_defaults
    return ocp
