"""Benchmark: PMP on the general model interface (hevoc.ocp.pmp) against the one-state PMP.

Run from the repository root::

    .venv/bin/python bench/bench_ocp_pmp.py [--repeat 5] [--threads 1] [--json]

Measured in one process, the problem built outside the timed region, after one untimed warm-up
of each case (which builds the numpy versions of the model and compiles the numba kernel of a
state-dependent model; its time is reported apart as ``first_s``):

1. EcoCAR UDDS charge-sustaining, one state: the general PMP on ``from_problem(problem)``
   (vectorised rollouts) and the one-state ``hevoc.solve(problem, method="pmp")``; median and
   min over ``--repeat`` runs, their ratio, the fuel of both.
2. EcoCAR US06 charge-sustaining with the pack temperature and R(T) (``ecocar_thermal``): two
   co-states, nested shooting, compiled rollouts, the SOE touching its upper bound once; the
   one-state US06 PMP beside it for the ratio (a different problem: one state, R fixed).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

sys.path.insert(0, __file__.rsplit("/", 1)[0])

import hevoc  # noqa: E402
from _machine import basic_info  # noqa: E402
from hevoc.ocp import from_problem  # noqa: E402
from hevoc.ocp.pmp import solve_pmp  # noqa: E402


def timed(make, solve, repeat):
    """(first run's seconds, list of timed seconds, last Solution): ``make()`` outside the timing."""
    p = make()
    t = time.perf_counter()
    sol = solve(p)
    first = time.perf_counter() - t
    times = []
    for _ in range(repeat):
        p = make()
        t = time.perf_counter()
        sol = solve(p)
        times.append(time.perf_counter() - t)
    return first, times, sol


def case(name, make_general, make_one, repeat, threads, log):
    g_first, g_times, g = timed(make_general, lambda p: solve_pmp(p, threads=threads), repeat)
    o_first, o_times, o = timed(make_one, lambda p: hevoc.solve(p, method="pmp"), repeat)
    row = {
        "general": {"first_s": g_first, "median_s": statistics.median(g_times), "min_s": min(g_times),
                    "fuel_g": g.fuel_g, "lambda0_g": g.scalars["lambda0"], "rollouts": g.iterations,
                    "rollout": g.diagnostics["rollout"], "arcs": g.diagnostics["arcs"], "status": g.status},
        "one_state": {"first_s": o_first, "median_s": statistics.median(o_times), "min_s": min(o_times),
                      "fuel_g": o.fuel_g, "lambda0_g": o.lambda0_g},
    }
    row["ratio_median"] = row["general"]["median_s"] / row["one_state"]["median_s"]
    print(f"{name}: general PMP median {row['general']['median_s']:.3f} s (min {row['general']['min_s']:.3f} s, "
          f"first run {g_first:.2f} s, {g.iterations} rollouts, {row['general']['rollout']}), fuel {g.fuel_g:.4f} g; "
          f"one-state PMP median {row['one_state']['median_s']:.3f} s, fuel {o.fuel_g:.4f} g; "
          f"ratio {row['ratio_median']:.2f}", file=log)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1, help="numba threads of the compiled rollouts")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    log = sys.stderr if args.json else sys.stdout
    out = {"machine": basic_info(), "repeat": args.repeat, "threads": args.threads}

    def one(cycle):
        return lambda: hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")

    out["udds_cs_one_state"] = case("UDDS cs, one state", lambda: from_problem(one("udds")()), one("udds"),
                                    args.repeat, args.threads, log)
    out["us06_cs_thermal"] = case("US06 cs, SOE + temperature, R(T)",
                                  lambda: hevoc.load_problem("ecocar_thermal", cycle="us06", mode="cs"),
                                  one("us06"), args.repeat, args.threads, log)
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
