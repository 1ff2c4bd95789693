"""Benchmark: model predictive control (and the rule-based baselines) in closed loop against DP.

Run from the repository root::

    .venv/bin/python bench/bench_mpc.py [--cycles udds,hwfet,us06] [--truck] [--json]

Measured in one process, on the EcoCAR charge-sustaining (zeta in [0.32, 0.38], zeta0 = 0.35):

1. The targets of issue 17: MPC with a perfect 60-s preview, re-solved every second, within 1 % of
   DP's corrected fuel on each cycle with the SOE inside its bounds at every node; the median
   horizon solve under 20 ms for a 30-s horizon (UDDS). The solve times are those of the Ipopt
   calls (the NLP is built once), wall clock and process CPU time: on a shared, loaded machine the
   wall clock counts the time other processes hold the cores, the CPU time does not.
2. Reported without a target: the constant-speed and decaying-speed predictors (60 s), the
   adaptive co-state (perfect, 60 s), the thermostat and power-follower rules; with ``--truck``
   the same on the refuse truck's cycles (free final SOE, corrected fuel).

DP is ``hevoc.solve(problem, method="dp")`` with its defaults (601 SOE points, 201 controls).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

import hevoc  # noqa: E402
from _machine import basic_info  # noqa: E402


def _row(sol, ref):
    d = sol.diagnostics
    z = sol.table["zeta"].to_numpy()
    return {
        "fuel_corrected_g": sol.fuel_corrected_g, "relative_to_dp": sol.fuel_corrected_g / ref,
        "delta_zeta": sol.delta_zeta, "zeta_min_seen": float(z.min()), "zeta_max_seen": float(z.max()),
        "soe_bound_violation": sol.soe_bound_violation, "success": sol.success, "status": sol.status,
        "solve_time": d.get("solve_time"), "solve_cpu": d.get("solve_cpu"), "solves": d.get("solves"),
        "failed_solves": d.get("failed_solves"), "iterations_median": d.get("iterations_median"),
        "wall_s": sol.wall_s,
    }


def _print(label, r, out):
    t = r.get("solve_time") or {}
    c = r.get("solve_cpu") or {}
    times = (f"  solve wall {t['median_ms']:.1f}/{t['p95_ms']:.1f}/{t['max_ms']:.1f} ms, cpu "
             f"{c['median_ms']:.1f}/{c['p95_ms']:.1f}/{c['max_ms']:.1f} ms (median/p95/max)") if t else ""
    print(f"{label:34s} {r['fuel_corrected_g']:9.2f} g  x{r['relative_to_dp']:.4f} DP  dSOE {r['delta_zeta']:+.4f}  "
          f"SOE [{r['zeta_min_seen']:.4f}, {r['zeta_max_seen']:.4f}]  {'ok' if r['success'] else r['status'][:40]}"
          f"{times}", file=out)


def run(problem_name, cycles, mode, cases, out):
    results = {}
    for cycle in cycles:
        p = hevoc.load_problem(problem_name, cycle=cycle, mode=mode)
        dp = hevoc.solve(p, method="dp")
        ref = dp.fuel_corrected_g
        results[cycle] = {"dp_fuel_corrected_g": ref}
        print(f"{problem_name} {cycle} {mode}: DP {ref:.2f} g", file=out)
        for label, method, opts in cases:
            sol = hevoc.solve(p, method=method, **opts)
            results[cycle][label] = r = _row(sol, ref)
            _print(f"  {label}", r, out)
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", default="udds,hwfet,us06")
    ap.add_argument("--truck", action="store_true", help="also the refuse truck's cycles")
    ap.add_argument("--truck-cycles", default="approach,route1,route2,route3,return")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = sys.stderr if args.json else sys.stdout
    info = {"machine": basic_info(), "load_average": os.getloadavg()}
    print(f"machine: {info['machine']['cpu']}, {info['machine']['cpu_count']} cores, load average "
          f"{info['load_average'][0]:.1f}", file=out)
    t0 = time.perf_counter()
    # warm-up: numba's DP kernels, the NLP's first build
    warm = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(60), mode="cs")
    hevoc.solve(warm, method="dp")
    hevoc.solve(warm, method="mpc", horizon_s=30)

    targets = [("mpc perfect 60 s", "mpc", {"horizon_s": 60.0, "predictor": "perfect"})]
    timing = [("mpc perfect 30 s", "mpc", {"horizon_s": 30.0, "predictor": "perfect"})]
    report = [
        ("mpc constant 60 s", "mpc", {"horizon_s": 60.0, "predictor": "constant"}),
        ("mpc decay 60 s", "mpc", {"horizon_s": 60.0, "predictor": "decay"}),
        ("mpc perfect 60 s adaptive", "mpc", {"horizon_s": 60.0, "predictor": "perfect", "costate_source": "adaptive"}),
        ("rule thermostat", "rule", {"rule": "thermostat"}),
        ("rule follower", "rule", {"rule": "follower"}),
    ]
    cycles = [c.strip() for c in args.cycles.split(",") if c.strip()]
    info["ecocar_cs"] = run("ecocar_phev", cycles, "cs", targets + timing + report, out)
    if args.truck:
        truck = [c.strip() for c in args.truck_cycles.split(",") if c.strip()]
        info["refuse_truck_free"] = run("refuse_truck", truck, "free", targets + report, out)
    res = info["ecocar_cs"]
    if not cycles:  # the truck only: no target to check
        if args.json:
            print(json.dumps(info, default=float))
        return 0
    met_fuel = all(res[c]["mpc perfect 60 s"]["relative_to_dp"] <= 1.01 for c in cycles)
    met_soe = all(res[c]["mpc perfect 60 s"]["soe_bound_violation"] <= 1e-9 for c in cycles)
    med = res[cycles[0]]["mpc perfect 30 s"]["solve_time"]["median_ms"]
    med_cpu = res[cycles[0]]["mpc perfect 30 s"]["solve_cpu"]["median_ms"]
    info["targets"] = {"fuel_within_1pct": met_fuel, "soe_within_bounds": met_soe,
                       "median_solve_30s_ms": med, "median_solve_30s_cpu_ms": med_cpu,
                       "median_under_20ms_wall": med < 20.0, "median_under_20ms_cpu": med_cpu < 20.0}
    info["total_s"] = time.perf_counter() - t0
    print(f"targets: perfect 60 s within 1 % of DP on {', '.join(cycles)}: {met_fuel}; SOE within bounds: {met_soe}; "
          f"median solve, 30-s horizon on {cycles[0]}: {med:.1f} ms wall, {med_cpu:.1f} ms CPU (target 20 ms); "
          f"total {info['total_s']:.0f} s", file=out)
    if args.json:
        print(json.dumps(info, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
