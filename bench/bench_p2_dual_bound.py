"""Benchmark: the P2's Lagrangian dual bound on its published model (hevoc.ocp.dual_bound, issue 16)
against the published model's integer solutions (DP, PMP, ECMS), and how the bound moves as its
grids are refined, in one process.

Run from the repository root::

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/bench_p2_dual_bound.py [--mode cs|window] [--steps N]
        [--grids 401x31,801x31,401x61] [--json]

The problem: ``problems/p2_parallel.toml`` on the data's UDDS trace (its first ``--steps`` samples;
all 1370 by default). First the integer solutions with the problem file's settings (DP at the data's
grids refined, PMP, ECMS: each a solution of the published model, its fuel on that model), then
:func:`hevoc.ocp.dual_bound.dual_bound` at each grid (``splits x states``: values of the split per
gear and engine state, SOC values per step). Printed: each bound, wall (``time.perf_counter``) and
process CPU (``time.process_time``) time with its split (hulls, LP), the gap of each integer solution
to the bound (``(fuel - bound) / bound``) and the bound's change between grids (the grid error of
each step's inner minimum, which the bound does not certify). The first bound's time includes the
compilation of its kernel on a first run (kept on disk after).
"""

from __future__ import annotations

import argparse
import json
import sys

sys.path.insert(0, __file__.rsplit("/", 1)[0])

from _machine import basic_info, p2_problem, timed  # noqa: E402


def main(argv=None) -> int:
    from hevoc.ocp import solve_dp, solve_ecms, solve_pmp
    from hevoc.ocp.dual_bound import dual_bound

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", default="cs", help="cs or window")
    ap.add_argument("--steps", type=int, default=None, help="the first N samples of the trace (default: all)")
    ap.add_argument("--grids", default="401x31,801x31,401x61", help="splits x states, comma-separated")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    ocp = p2_problem(args.steps, args.mode)
    md = ocp.method_defaults
    integers = {}
    for name, fn in (("dp", lambda: solve_dp(ocp, **md["dp"])), ("pmp", lambda: solve_pmp(ocp, **md["pmp"])),
                     ("ecms", lambda: solve_ecms(ocp, **md["ecms"]))):
        sol, w, c = timed(fn)
        met = bool(ocp.x_final_lo[0] - 1e-9 <= sol.zeta_final <= ocp.x_final_hi[0] + 1e-9)
        integers[name] = {"fuel_g": float(sol.fuel_g), "zeta_final": float(sol.zeta_final), "final_met": met,
                          "wall_s": w, "cpu_s": c}
    bounds = []
    for spec in args.grids.split(","):
        s, x = (int(v) for v in spec.lower().split("x"))
        b, w, c = timed(lambda: dual_bound(ocp, split_points=s, state_points=x))
        d = b.diagnostics
        bounds.append({"split_points": s, "state_points": x, "lower_bound_g": b.lower_bound_g, "lp_g": b.lp_g,
                       "wall_s": w, "cpu_s": c, "hull_s": d["hull_s"], "lp_s": d["lp_s"],
                       "lp_variables": d["lp_variables"], "mu_min": float(b.multipliers.min()),
                       "mu_max": float(b.multipliers.max())})
    best = bounds[0]["lower_bound_g"]
    feasible = {k: v["fuel_g"] for k, v in integers.items() if v["final_met"]}
    out = {"machine": basic_info(), "steps": ocp.n_steps, "mode": args.mode, "integers": integers, "bounds": bounds,
           "gaps": {k: (f - best) / best for k, f in feasible.items()},
           "bound_change_between_grids_g": [b["lower_bound_g"] - best for b in bounds[1:]]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"P2 UDDS {args.mode}, {ocp.n_steps} steps; {out['machine']}")
    for k, v in integers.items():
        met = "met" if v["final_met"] else "NOT met"
        print(f"  {k:5s} {v['fuel_g']:10.4f} g  final SOC {v['zeta_final']:.6f} ({met})"
              f"  {v['wall_s']:7.1f} s wall {v['cpu_s']:7.1f} s CPU")
    for b in bounds:
        print(f"  bound {b['split_points']}x{b['state_points']}: {b['lower_bound_g']:10.4f} g (LP {b['lp_g']:.4f}), "
              f"{b['wall_s']:6.1f} s wall {b['cpu_s']:6.1f} s CPU (hulls {b['hull_s']:.1f} s, LP {b['lp_s']:.1f} s, "
              f"{b['lp_variables']} weights), mu in [{b['mu_min']:.2f}, {b['mu_max']:.2f}] g per unit SOC")
    for k, gap in out["gaps"].items():
        print(f"  gap of {k} to the {bounds[0]['split_points']}x{bounds[0]['state_points']} bound: {100 * gap:.4f} %")
    for b, dchg in zip(bounds[1:], out["bound_change_between_grids_g"]):
        print(f"  bound change {bounds[0]['split_points']}x{bounds[0]['state_points']} -> "
              f"{b['split_points']}x{b['state_points']}: {dchg:+.4f} g")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
