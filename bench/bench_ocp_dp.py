"""Benchmark: dynamic programming on the general model interface (``hevoc.ocp.dp.solve_dp``).

Run from the repository root::

    .venv/bin/python bench/bench_ocp_dp.py [--repeat 1] [--quick] [--json]

All in one process, timed with ``time.perf_counter`` around the solve only (problems are loaded
before), on a shared machine (the general DP is single-threaded by default):

1. UDDS charge-sustaining, one state (``from_problem`` of the one-state EcoCAR problem), at SOE
   grids 301, 601 (the default) and 1201 with 101 candidates; and the one-state
   ``hevoc.solve(problem, method="dp")`` at its default grid (601 x 201) in the same process:
   time, fuel, gap to collocation, and the time ratio general / one-state.
2. US06 charge-sustaining with the pack temperature and R(T) (``ecocar_thermal``, two states,
   600 steps) at grids 101 x 13, 151 x 17 and 201 x 25 (zeta x T_K): time, fuel, gap to the
   collocation optimum (``hevoc.ocp.collocation``, trapezoidal), the split of the time
   (``grid_s``: the reachable and feasible sets, ``backward_s``, ``forward_s``) and the memory
   of the cost-to-go tables; and the one-state DP of the same cycle without the temperature
   (``ecocar_phev`` us06 cs, default grid) for the time ratio.

The first solve of each model compiles its arc kernels (numba, a few seconds, counted in
``grid_s`` of that solve); every grid is first solved once untimed, so the timed runs are warm.
The generic kernels load from numba's disk cache (``hevoc/ocp/dp/__pycache__``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import hevoc
from hevoc.ocp import from_problem
from hevoc.ocp.collocation import solve_collocation
from hevoc.ocp.dp import solve_dp

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _machine import basic_info  # noqa: E402


def timed(fn, repeat: int):
    """(median wall time over ``repeat`` runs after one untimed warm-up, the last result)."""
    fn()
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def row(label, seconds, sol, ref_fuel, one_state_s=None) -> dict:
    d = sol.scalars.get("diagnostics") or {}
    d = d if "cost_to_go_bytes" in d else {}  # the one-state DP reports other figures
    return {
        "case": label,
        "time_s": round(seconds, 3),
        "fuel_g": round(sol.fuel_g, 4),
        "gap_pct": round(100 * (sol.fuel_g / ref_fuel - 1), 4),
        "ratio_to_one_state_dp": None if one_state_s is None else round(seconds / one_state_s, 2),
        "grid_s": round(d.get("grid_s", float("nan")), 3) if d else None,
        "backward_s": round(d.get("backward_s", float("nan")), 3) if d else None,
        "forward_s": round(d.get("forward_s", float("nan")), 3) if d else None,
        "cost_to_go_MB": round(d["cost_to_go_bytes"] / 2**20, 2) if d else None,
        "arc_grid": d.get("arc_grid") if d else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="one grid per problem")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = []

    p1 = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    o1 = from_problem(p1)
    ref1 = hevoc.solve(p1).fuel_g
    t_one, one = timed(lambda: hevoc.solve(p1, method="dp"), args.repeat)
    rows.append(row("udds 1-state hevoc.solve dp 601x201", t_one, one, ref1))
    for n in ((601,) if args.quick else (301, 601, 1201)):
        t, sol = timed(lambda n=n: solve_dp(o1, grid={"zeta": n}), args.repeat)
        rows.append(row(f"udds ocp dp zeta {n} x 101 controls", t, sol, ref1, t_one))
        print(f"  {rows[-1]}", file=sys.stderr)

    p2 = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    t_one2, one2 = timed(lambda: hevoc.solve(p2, method="dp"), args.repeat)
    rows.append(row("us06 1-state hevoc.solve dp 601x201 (no temperature)", t_one2, one2, hevoc.solve(p2).fuel_g))
    o2 = hevoc.load_problem("ecocar_thermal", cycle="us06", mode="cs")
    ref2 = solve_collocation(o2, transcription="trapezoidal").fuel_g
    for g in (((101, 13),) if args.quick else ((101, 13), (151, 17), (201, 25))):
        grid = {"zeta": g[0], "T_K": g[1]}
        t, sol = timed(lambda grid=grid: solve_dp(o2, grid=grid), args.repeat)
        rows.append(row(f"us06 thermal ocp dp {g[0]}x{g[1]} x 101 controls", t, sol, ref2, t_one2))
        print(f"  {rows[-1]}", file=sys.stderr)

    if args.json:
        print(json.dumps({"machine": basic_info(), "rows": rows}, indent=1))
        return 0
    print(f"machine: {basic_info()}")
    print(f"collocation optimum: UDDS one-state {ref1:.4f} g, US06 thermal {ref2:.4f} g")
    head = f"{'case':58s} {'time_s':>8s} {'fuel_g':>11s} {'gap_%':>8s} {'ratio':>6s} {'grid_s':>7s} {'back_s':>7s} " \
           f"{'fwd_s':>6s} {'V_MB':>6s}"
    print(head)
    for r in rows:
        def f(v, w, fmt):
            return f"{'-':>{w}s}" if v is None else f"{v:{w}{fmt}}"
        print(f"{r['case']:58s} {r['time_s']:8.2f} {r['fuel_g']:11.4f} {r['gap_pct']:8.4f} "
              f"{f(r['ratio_to_one_state_dp'], 6, '.2f')} {f(r['grid_s'], 7, '.2f')} {f(r['backward_s'], 7, '.2f')} "
              f"{f(r['forward_s'], 6, '.2f')} {f(r['cost_to_go_MB'], 6, '.1f')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
