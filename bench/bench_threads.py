"""Benchmark: numba's threads on a shared machine, the one-state DP and the compiled rollouts.

Run from the repository root::

    .venv/bin/python bench/bench_threads.py [--repeat 5] [--json]

What is measured, in one process, with ``time.perf_counter`` (wall) and ``time.process_time``
(CPU of every thread of this process):

- ``dp``: ``hevoc.solve(p, method="dp", quiet=True)`` on EcoCAR UDDS charge-sustaining, the
  default grid 601 x 201 (the backward pass runs one numba parallel region per step);
- ``rollouts``: ``hevoc.ecms_sweep`` on EcoCAR UDDS with a sloped V_oc(zeta) (eps depends on the
  SOE, so each of the 5 x 5 pairs is a compiled rollout, run in parallel across the batch).

each with ``hevoc.settings.threads`` = the CPUs available (:func:`hevoc._threads.available_cpus`,
the default) and = 1, on an otherwise unchanged machine ("idle") and beside one CPU-bound process
started by this script (``python -c 'while 1: pass'``, killed after). One untimed warm-up per case
(numba's compile or cache load), then ``--repeat`` timed runs; the median wall and CPU times are
printed with the ratio of the median wall time to the default case (available CPUs, idle) of the
same operation. The load average is printed at the start and the end: other processes of the
machine count as load the script does not control.

OpenMP's wait policy is fixed when its library loads, so the script runs the measurements twice,
each in a fresh child process: with hevoc's default (``OMP_WAIT_POLICY=PASSIVE``, set by ``import
hevoc``: a waiting thread sleeps) and with libgomp's own (``GOMP_SPINCOUNT=300000``: a waiting
thread spins that long first, what numba did before). The ratios are within each child (to its own
case with the CPUs available, idle); the last column compares every case with the same operation
on libgomp's default, idle.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numba

import hevoc
from hevoc._threads import available_cpus
from hevoc.config import build_model, read_problem_file


def _voc_problem():
    """EcoCAR with a sloped V_oc(zeta) (3.1 V to 3.5 V per cell): the rollouts are compiled."""
    data = read_problem_file("ecocar_phev")
    data["battery"] = dict(data["battery"], voc_table_soe=[0.0, 1.0], voc_table_cell_V=[3.1, 3.5])
    return hevoc.Problem(build_model(data), hevoc.cycles.load("udds"), hevoc.ChargeSustaining(),
                         zeta_min=0.32, zeta_max=0.38, zeta_initial=0.35)


def _operations():
    dp_problem = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    voc = _voc_problem()
    grid = [2.2, 2.4, 2.6, 2.8, 3.0]
    return {
        "dp": lambda: hevoc.solve(dp_problem, method="dp", quiet=True),
        "rollouts": lambda: hevoc.ecms_sweep(voc, grid, grid),
    }


def _measure(fn, repeat: int) -> dict:
    fn()  # warm-up: numba's compile or cache load, CasADi's Functions
    walls, cpus = [], []
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return {"wall_s": statistics.median(walls), "wall_min_s": min(walls), "cpu_s": statistics.median(cpus)}


#: the wait policies compared, each in its own child process: (label, environment changes)
POLICIES = [("libgomp default (spin, then sleep)", {"GOMP_SPINCOUNT": "300000"}),
            ("hevoc default (OMP_WAIT_POLICY=PASSIVE)", {})]


def parent(args) -> int:
    rows, infos = [], []
    for label, env in POLICIES:
        child_env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
        child_env.update(env)
        print(f"== {label}", file=sys.stderr, flush=True)
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", "--repeat", str(args.repeat)],
                             env=child_env, check=True, stdout=subprocess.PIPE, text=True).stdout
        got = json.loads(out)
        infos.append({"policy": label, **got["machine"]})
        rows += [{"policy": label, **r} for r in got["rows"]]
    spin = {r["operation"]: r["wall_s"] for r in rows
            if r["policy"] == POLICIES[0][0] and r["threads"] == infos[0]["available_cpus"] and not r["competing"]}
    for r in rows:
        r["ratio_to_spin_idle"] = r["wall_s"] / spin[r["operation"]]
    if args.json:
        print(json.dumps({"children": infos, "rows": rows}, indent=1))
        return 0
    for i in infos:
        print(f"{i['policy']}: available CPUs {i['available_cpus']}, numba pool {i['numba_pool']}, threading layer "
              f"{i['threading_layer']}, OMP_WAIT_POLICY {i['omp_wait_policy']}; load average at start "
              f"{' '.join(f'{x:.2f}' for x in i['load_start'])}, at end {' '.join(f'{x:.2f}' for x in i['load_end'])}")
    print(f"median of {args.repeat} runs after one warm-up; ratio: median wall time / the same operation's with the "
          "CPUs available on the idle machine, same process; last column: / libgomp's default, idle")
    print("| wait policy | operation | threads | competing process | wall (s) | fastest (s) | CPU (s) | ratio | "
          "vs spin idle |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['policy']} | {r['operation']} | {r['threads']} | {'yes' if r['competing'] else 'no'} | "
              f"{r['wall_s']:.3f} | {r['wall_min_s']:.3f} | {r['cpu_s']:.3f} | {r['ratio_to_default_idle']:.2f} | "
              f"{r['ratio_to_spin_idle']:.2f} |")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per case, after one warm-up (default 5)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--child", action="store_true", help="(internal) measure in this process, print JSON")
    args = ap.parse_args()
    if not args.child:
        return parent(args)
    cpus = available_cpus()
    info = {"available_cpus": cpus, "numba_pool": numba.config.NUMBA_NUM_THREADS,
            "threading_layer_env": os.environ.get("NUMBA_THREADING_LAYER", "default"),
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
            "load_start": os.getloadavg()}
    ops = _operations()
    rows = []
    for busy in (False, True):
        hog = subprocess.Popen([sys.executable, "-c", "while 1: pass"]) if busy else None
        try:
            if hog is not None:
                time.sleep(0.5)  # let it take its core
            for threads in (cpus, 1):
                with hevoc.settings.override(threads=threads):
                    for name, fn in ops.items():
                        print(f"{name}, threads {threads}, {'beside a busy process' if busy else 'idle'} ...",
                              file=sys.stderr, flush=True)
                        rows.append({"operation": name, "threads": threads, "competing": busy,
                                     **_measure(fn, args.repeat)})
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
    info["threading_layer"] = numba.threading_layer()
    base = {r["operation"]: r["wall_s"] for r in rows if r["threads"] == cpus and not r["competing"]}
    for r in rows:
        r["ratio_to_default_idle"] = r["wall_s"] / base[r["operation"]]
    info["load_end"] = os.getloadavg()
    print(json.dumps({"machine": info, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
