"""Benchmark: a design study on the local default (a pool of processes, one per usable core) against
the same study in one process (issue 18's target: at least 1.7x on 2 cores).

Run from the repository root::

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/bench_sweep.py [--quick] [--workers N] [--json]

The study: EcoCAR (``problems/ecocar_phev.toml``), charge-sustaining, direct collocation with its
defaults, on UDDS and US06, over 10 battery energies (15-35 MJ) x 10 genset ratings (95-140 kW):
200 cases (``--quick``: 4 x 4 x 2 = 32). Each run writes its own store in a temporary folder (the
chunks are part of the cost) and starts from nothing: the one-process run pays this process's first
solve (numba's loops of the PMP start), the pool its workers' start-up (a fresh interpreter each,
hevoc imported, the first solve); both are what a user waits for. Measured: wall time, CPU time (this
process; the pool's workers are counted as reaped children, ``RUSAGE_CHILDREN``), the speed-up
(one-process wall / pool wall), and that both give the same table (the columns that do not vary from
run to run: :func:`hevoc.study.volatile_columns`). The load average before and after says how
busy the machine was: on a shared machine another process's work takes the cores from the pool
(with the kernel's autogroup scheduling, a session's processes share one slot, so a pool gains
nothing while other sessions keep the cores busy). Beside the measured speed-up the script prints
the most the pool's CPU time allows on free cores (workers x one process's CPU / the pool's CPU):
a bound, not a measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402

import hevoc  # noqa: E402
from _machine import basic_info  # noqa: E402


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _run(label, params, cycles, store, workers, out):
    load0 = os.getloadavg()
    t0, c0 = time.perf_counter(), _cpu_s()
    result = hevoc.study.run_sweep("ecocar_phev", params, cycles, ["cs"], ["collocation"], store=store,
                                   workers=workers)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    load1 = os.getloadavg()
    t = result.table
    row = {"runner": result.runner, "cases": result.cases, "failed": result.failed, "wall_s": wall, "cpu_s": cpu,
           "case_wall_median_s": float(np.median(t["wall_s"])), "case_cpu_sum_s": float(t["cpu_s"].sum()),
           "load_before": load0, "load_after": load1}
    print(f"{label:14s} {result.runner:22s} {result.cases} cases ({result.failed} failed): wall {wall:7.1f} s, "
          f"CPU {cpu:7.1f} s; a case's median wall {row['case_wall_median_s']:.2f} s; load "
          f"{load0[0]:.2f} -> {load1[0]:.2f}", file=out)
    return row, t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="4 x 4 x 2 = 32 cases instead of 200")
    ap.add_argument("--workers", type=int, default=None, help="the pool's processes (default: every usable core)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = sys.stderr if args.json else sys.stdout
    n = 4 if args.quick else 10
    params = {"battery.energy_J": [float(v) for v in np.linspace(15e6, 35e6, n)],
              "genset.power_max_W": [float(v) for v in np.linspace(95e3, 140e3, n)]}
    cycles = ["udds", "us06"]
    info = basic_info()
    usable = hevoc._threads.usable_threads()
    print(f"{info['cpu']} ({info['cpu_count']} CPUs, {usable} usable); NUMBA_NUM_THREADS="
          f"{os.environ.get('NUMBA_NUM_THREADS')}; {n} x {n} x {len(cycles)} cases", file=out)
    with tempfile.TemporaryDirectory() as tmp, hevoc.settings.override(progress=False):
        serial, t1 = _run("one process", params, cycles, os.path.join(tmp, "one.parquet"), 1, out)
        pool, t2 = _run("local default", params, cycles, os.path.join(tmp, "pool.parquet"), args.workers, out)
    stable = [c for c in t1.columns if c not in hevoc.study.volatile_columns(t1)]
    same = t1[stable].equals(t2[stable])
    speedup = serial["wall_s"] / pool["wall_s"]
    workers = usable if args.workers is None else args.workers
    # not a measurement: the speed-up the pool's CPU time allows on free cores (its workers' start-up and
    # the chunks counted), to read beside the measured one on a busy machine
    bound = workers * serial["cpu_s"] / pool["cpu_s"]
    print(f"speed-up {speedup:.2f}x on {pool['runner']} (target >= 1.7x on 2 cores); the same table: {same}",
          file=out)
    print(f"CPU: the pool {pool['cpu_s']:.1f} s against one process's {serial['cpu_s']:.1f} s: on {workers} free "
          f"cores at most {bound:.2f}x", file=out)
    if args.json:
        print(json.dumps({"machine": info, "usable_threads": usable, "one_process": serial, "local_default": pool,
                          "speedup": speedup, "cpu_bound_speedup": bound, "same_table": bool(same)}, indent=1))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
