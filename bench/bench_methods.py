"""Benchmark: Pontryagin shooting and the full comparison on the EcoCAR cycles.

Run from the repository root::

    .venv/bin/python bench/bench_methods.py [--repeat 5] [--pmp-only] [--json]

Measured in one process, after one untimed warm-up of each case (which loads numba's
cache and builds the numpy versions of the model):

1. PMP on UDDS charge-sustaining: ``hevoc.solve(problem, method="pmp")``, median and min
   over ``--repeat`` runs (problem built outside the timed region), with the number of
   shooting evaluations and the gap to collocation.
2. ``hevoc compare`` (every method: DP, collocation, PMP, ECMS, i-ECMS, adaptive ECMS, and
   the co-state report) on UDDS, HWFET and US06 in both modes (cs, cd): wall time without
   the ECMS sweep (``Comparison.wall_s``), the sweep's time apart, and the total; the target
   is under 30 s for the six, sweep excluded. (Skipped with ``--pmp-only``.)

With ``--pmp-only`` the bench runs with another checkout's hevoc (``PYTHONPATH=DIR``) as well: run
it with each, one after the other, for a before/after of case 1.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import hevoc
from hevoc.compare import compare


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--pmp-only", action="store_true", help="case 1 only (PMP on UDDS charge-sustaining)")
    args = ap.parse_args(argv)
    out = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                       "load_start": os.getloadavg()}}

    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    col = hevoc.solve(p)
    hevoc.solve(p, method="pmp")  # warm-up
    times, cpus, sol = [], [], None
    for _ in range(args.repeat):
        p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
        t, c = time.perf_counter(), time.process_time()
        sol = hevoc.solve(p, method="pmp")
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    out["pmp_udds_cs"] = {
        "median_s": statistics.median(times), "min_s": min(times), "runs": len(times),
        "cpu_median_s": statistics.median(cpus),
        "shooting_evaluations": sol.shooting_evaluations,
        "gap_to_collocation": sol.fuel_g / col.fuel_g - 1, "lambda0_g": sol.lambda0_g,
    }
    print("PMP, UDDS charge-sustaining: median %.3f s (min %.3f s, %d runs; CPU median %.3f s), %d shooting "
          "evaluations, fuel %+.2e relative to collocation" % (out["pmp_udds_cs"]["median_s"], min(times), len(times),
                                                             statistics.median(cpus),
                                                  sol.shooting_evaluations, out["pmp_udds_cs"]["gap_to_collocation"]),
          file=sys.stderr if args.json else sys.stdout)
    if args.pmp_only:
        if args.json:
            print(json.dumps(out, indent=2, default=float))
        return 0

    compare(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs"))  # warm-up
    rows, total_wall, total_sweep, total_cpu = [], 0.0, 0.0, 0.0
    for cycle in ("udds", "hwfet", "us06"):
        for mode in ("cs", "cd"):
            problem = hevoc.load_problem("ecocar_phev", cycle=cycle, mode=mode)
            cpu0 = time.process_time()
            c = compare(problem)
            cpu = time.process_time() - cpu0
            total_wall += c.wall_s
            total_sweep += c.sweep_s
            total_cpu += cpu
            t = c.table.set_index("method")
            rows.append({"cycle": cycle, "mode": mode, "wall_s": c.wall_s, "sweep_s": c.sweep_s, "cpu_s": cpu,
                         "relative_to_dp": t["relative_to_dp"].round(5).to_dict(),
                         "costate_checks_passed": bool(c.costate.passed)})
            if not args.json:
                rel = "  ".join(f"{m} {v:.4f}" for m, v in t["relative_to_dp"].items())
                print(f"compare {cycle:5s} {mode}: {c.wall_s:5.2f} s (+ sweep {c.sweep_s:4.2f} s; CPU of both "
                      f"{cpu:4.2f} s)  {rel}"
                      f"  co-state checks {'pass' if c.costate.passed else 'FAIL'}")
    out["compare"] = {"cases": rows, "total_s_without_sweep": total_wall, "sweeps_s": total_sweep,
                      "total_s": total_wall + total_sweep, "cpu_s": total_cpu}
    out["machine"]["load_end"] = os.getloadavg()
    if args.json:
        print(json.dumps(out, indent=2, default=float))
    else:
        print(f"compare, three cycles x two modes: {total_wall:.2f} s without the ECMS sweeps "
              f"(target < 30 s), sweeps {total_sweep:.2f} s, in all {total_wall + total_sweep:.2f} s (target < 10 s); "
              f"CPU {total_cpu:.2f} s; load average {out['machine']['load_start'][0]:.2f} at the start, "
              f"{out['machine']['load_end'][0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
