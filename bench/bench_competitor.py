"""Benchmark: every one-state method idle and beside one CPU-bound process, in the same run.

Run from the repository root (numba's pool as the machine gives it, i.e. without
``NUMBA_NUM_THREADS=1``: the point is the thread choice)::

    .venv/bin/python bench/bench_competitor.py [--repeat 5] [--quick] [--json]

Each case is solved once untimed (numba's compile or cache load, the C libraries, CasADi's
Functions), then ``--repeat`` times idle and ``--repeat`` times beside a competitor
(``python -c 'while True: pass'``, started 0.3 s before the run and killed after it), the idle and
the competing runs interleaved so that both see the same background load. Reported per case: the
median wall time (``time.perf_counter``) and CPU time of this process (``time.process_time``, all
its threads) idle and competing, the ratio of the wall medians (competing / idle; the target of
issue 15 is <= 2.5), and the threads the method ran (``diagnostics["threads"]`` where it reports
them). The load average at the start and the end says what else ran on the machine.

Cases: EcoCAR UDDS charge-sustaining by collocation, DP (601 x 201, the separable path's C loops),
PMP, ECMS, i-ECMS and adaptive ECMS; the refuse truck (state-dependent: numba's parallel kernels)
on the first ``--truck-steps`` steps of Route 1 by DP (the tabulated path) and PMP (contact arcs,
compiled rollouts); an ECMS sweep of 3 x 3 pairs on EcoCAR UDDS with a sloped V_oc(zeta) (compiled
rollouts, parallel over the batch). ``--quick`` runs the EcoCAR cases only.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _machine  # noqa: E402

import hevoc  # noqa: E402
from hevoc.config import build_model, read_problem_file  # noqa: E402


def _voc_problem():
    data = read_problem_file("ecocar_phev")
    data["battery"] = dict(data["battery"], voc_table_soe=[0.0, 1.0], voc_table_cell_V=[3.1, 3.5])
    return hevoc.Problem(build_model(data), hevoc.cycles.load("udds"), hevoc.ChargeSustaining(),
                         zeta_min=0.32, zeta_max=0.38, zeta_initial=0.35)


def cases(quick: bool, truck_steps: int) -> dict:
    eco = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    out = {f"ecocar udds cs {m}": (lambda m=m: hevoc.solve(eco, method=m, **({"quiet": True} if m == "dp" else {})))
           for m in ("collocation", "dp", "pmp", "ecms", "iecms", "aecms")}
    if quick:
        return out
    truck = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("route1").head(truck_steps), mode="free")
    out[f"truck route1[:{truck_steps}] dp"] = lambda: hevoc.solve(truck, method="dp", quiet=True)
    out[f"truck route1[:{truck_steps}] pmp"] = lambda: hevoc.solve(truck, method="pmp")
    voc = _voc_problem()
    out["ecocar V_oc(zeta) udds sweep 3x3"] = lambda: hevoc.ecms_sweep(voc, [2.6, 2.8, 3.0], [2.6, 2.8, 3.0])
    return out


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def measure(fn, repeat: int) -> dict:
    _, _, first = _timed(fn)  # warm-up
    idle, busy = [], []
    for _ in range(repeat):
        idle.append(_timed(fn)[:2])
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            time.sleep(0.3)  # let it take its core
            busy.append(_timed(fn)[:2])
        finally:
            hog.kill()
            hog.wait()
    med = lambda xs, i: statistics.median(x[i] for x in xs)  # noqa: E731
    threads = getattr(first, "diagnostics", {}).get("threads") if hasattr(first, "diagnostics") else None
    return {"idle_wall_s": med(idle, 0), "idle_cpu_s": med(idle, 1), "busy_wall_s": med(busy, 0),
            "busy_cpu_s": med(busy, 1), "ratio": med(busy, 0) / med(idle, 0), "threads": threads}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="the EcoCAR cases only")
    ap.add_argument("--truck-steps", type=int, default=600)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from hevoc._threads import available_cpus

    info = {**_machine.basic_info(), "available_cpus": available_cpus(),
            "NUMBA_NUM_THREADS": os.environ.get("NUMBA_NUM_THREADS", "unset"), "load_start": os.getloadavg()}
    rows = []
    for name, fn in cases(args.quick, args.truck_steps).items():
        print(f"{name} ...", file=sys.stderr, flush=True)
        rows.append({"case": name, **measure(fn, args.repeat)})
    info["load_end"] = os.getloadavg()
    if args.json:
        print(json.dumps({"machine": info, "rows": rows}, indent=1))
        return 0
    print(f"{info['cpu']}, {info['cpu_count']} CPUs ({info['available_cpus']} available), NUMBA_NUM_THREADS "
          f"{info['NUMBA_NUM_THREADS']}; load average at start {' '.join(f'{x:.2f}' for x in info['load_start'])}, "
          f"at end {' '.join(f'{x:.2f}' for x in info['load_end'])}")
    print(f"medians of {args.repeat} interleaved runs after one warm-up; ratio = competing wall / idle wall")
    print("| case | threads | idle wall (s) | idle CPU (s) | competing wall (s) | competing CPU (s) | ratio |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {r['threads'] if r['threads'] is not None else '-'} | {r['idle_wall_s']:.3f} | "
              f"{r['idle_cpu_s']:.3f} | {r['busy_wall_s']:.3f} | {r['busy_cpu_s']:.3f} | {r['ratio']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
