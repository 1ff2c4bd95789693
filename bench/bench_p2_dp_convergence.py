"""Study: the P2's DP converging toward PMP as its grids and its refinement of the split grow
(issue 16: "DP with the discrete controls enumerated and the continuous one gridded and refined;
the data's own grid as one setting"; the target: PMP and DP within 0.3 %).

Run from the repository root::

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/bench_p2_dp_convergence.py [--mode cs] [--settings ...]
        [--pmp-fuel-g G] [--json]

Each setting is ``SOCxSPLITxREFINExMINIMAxLIMITS``: SOC grid points, split values of the coarse
grid, the refinement of the split (1: none), how many local minima of the candidates along their
lines (a line: one gear x engine state) are refined (``refine_minima``), and 1 where the refined
positions include each coarse position's one-sided limits (``refine_limits``). The first default
setting is the data's grids (the published example's DP); without refinement it finds no
trajectory that lands on the cs target (the SOC 0.6 exactly): the row says so.

Why the limits matter: the published model keeps the engine's inertia in the torque request for
every split but exactly 1 (MODEL.md section 4), so while braking a split just below 1 regenerates
the engine's kinetic energy too; the supremum sits at the one-sided limit split -> 1-, which no
finite grid holds (PMP's golden-section refinement reaches 1 - 3e-8). Why the minima: the cost
along a line has a minimum per gear and engine state, and the best coarse candidate may lie in
another one than the refined optimum.

Every DP runs on the same problem in this process, with the split backend; the reference is PMP
on the data's 21 split values, refined (the CLI's setting; ``--pmp-fuel-g`` gives its figure
instead of solving it). Printed per setting: fuel (g, re-evaluated on the model), final SOC, the
cost-to-go at the start, fuel relative to PMP, the wall and CPU time of the solve (the first DP
includes the compilation of the kernels), the arcs evaluated.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

sys.path.insert(0, __file__.rsplit("/", 1)[0])

import hevoc  # noqa: E402
from _machine import basic_info  # noqa: E402

DEFAULT_SETTINGS = ("301x21x1x1x0", "301x21x8x1x0", "301x21x8x1x1", "301x21x8x10x1", "301x41x8x10x1",
                    "301x81x8x10x1", "601x21x8x10x1", "601x81x8x10x1")


def parse(spec: str) -> dict:
    soc, split, refine, minima, limits = (int(v) for v in spec.split("x"))
    return {"grid": {"zeta": soc}, "control_points": split, "refine": refine, "refine_minima": minima,
            "refine_limits": bool(limits)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mode", default="cs", choices=("cs", "window"))
    ap.add_argument("--settings", default=",".join(DEFAULT_SETTINGS), help="comma-separated SOCxSPLITxREFINExMINIMAxLIMITS")
    ap.add_argument("--pmp-fuel-g", type=float, default=None, help="PMP's fuel (skip its solve)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    log = sys.stderr if args.json else sys.stdout
    from hevoc.errors import SolverError
    from hevoc.ocp import solve_dp

    def make():
        return hevoc.load_problem("p2_parallel", cycle="udds_p2", mode=args.mode)

    out = {"machine": basic_info(), "mode": args.mode, "rows": []}
    if args.pmp_fuel_g is None:
        from hevoc.ocp.pmp import solve_pmp

        t, c = time.perf_counter(), time.process_time()
        pmp = solve_pmp(make(), control_points=21)
        ref = float(pmp.fuel_g)
        out["pmp"] = {"fuel_g": ref, "zeta_final": pmp.final_state["zeta"], "wall_s": time.perf_counter() - t,
                      "cpu_s": time.process_time() - c}
        print(f"PMP (21 split values, refined): {ref:.4f} g, final SOC {pmp.final_state['zeta']:.9f} "
              f"({out['pmp']['wall_s']:.1f} s wall incl. compilation)", file=log, flush=True)
    else:
        ref = args.pmp_fuel_g
        out["pmp"] = {"fuel_g": ref, "given": True}
    print("| SOC points | split values | refine | minima refined | limits | fuel (g) | DP / PMP | V0 (g) | "
          "wall (s) | CPU (s) | arcs |", file=log)
    print("|---|---|---|---|---|---|---|---|---|---|---|", file=log)
    for spec in [s for s in args.settings.split(",") if s]:
        kw = parse(spec)
        ocp = make()
        t, c = time.perf_counter(), time.process_time()
        row = {"setting": spec, **{k: v for k, v in kw.items() if k != "grid"}, "soc_points": kw["grid"]["zeta"]}
        try:
            sol = solve_dp(ocp, backend="split", quiet=True, **kw)
        except SolverError as exc:
            row.update(status=exc.status, fuel_g=None)
            print(f"| {row['soc_points']} | {kw['control_points']} | {kw['refine']} | {kw['refine_minima']} | "
                  f"{int(kw['refine_limits'])} | {exc.status} | | | {time.perf_counter() - t:.1f} | "
                  f"{time.process_time() - c:.1f} | |", file=log, flush=True)
            out["rows"].append(row)
            continue
        row.update(status=sol.status, fuel_g=float(sol.fuel_g), zeta_final=float(sol.final_state["zeta"]),
                   cost_to_go=float(sol.diagnostics["cost_to_go"]), ratio_to_pmp=float(sol.fuel_g) / ref,
                   wall_s=time.perf_counter() - t, cpu_s=time.process_time() - c,
                   arc_evaluations=int(sol.diagnostics["arc_evaluations"]))
        out["rows"].append(row)
        print(f"| {row['soc_points']} | {kw['control_points']} | {kw['refine']} | {kw['refine_minima']} | "
              f"{int(kw['refine_limits'])} | {row['fuel_g']:.4f} | {row['ratio_to_pmp']:.5f} | {row['cost_to_go']:.4f} | "
              f"{row['wall_s']:.1f} | {row['cpu_s']:.1f} | {row['arc_evaluations']:.3g} |", file=log, flush=True)
    if args.json:
        print(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
