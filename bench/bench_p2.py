"""Benchmark: DP and PMP on the P2 parallel hybrid (issue 16), UDDS (the data's trace), mode
``window`` (``--mode cs``: charge-sustaining), the data's grids (301 SOC points, 21 split values x
5 gears x engine on/off).

Run from the repository root::

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/bench_p2.py [--repeat 3] [--methods dp,pmp]
        [--arcs plain,split] [--pmp-rollouts tabulated,compiled] [--mode window|cs] [--json]

``--methods dynaprog``: DynaProg's own recursion on the data's SOC nodes
(:func:`hevoc.ocp.dp.solve_dynaprog`). Measured in one process, the problem built outside the
timed region. Each case runs once
untimed first (numba compiles the model's kernels on first use: that run's wall time is
reported apart as ``first_s``), then ``--repeat`` timed runs: the median and min of the wall
time (``time.perf_counter``) and of the process CPU time (``time.process_time``), and the fuel,
final SOC and cost-to-go of the last run, so a speed change is shown not to change the answer;
for DP also the last run's split of the time (``compile_s``: the arcs and their state-free
tables, ``grid_s``: the reachable and feasible sets, ``backward_s``, ``forward_s``).
``--arcs``: the DP's evaluation of the model's arcs (``plain``: ``backend="compiled"``, the whole
fused Function at every SOC node and candidate; ``split``: ``backend="split"``, the SOC-free part
once per candidate, the SOC-dependent rest on the grid); the ratio of each to the first listed is printed (same process, same machine).
``--pmp-rollouts``: ``tabulated`` (the Hamiltonian minimised exactly over the 210 candidates of
every step, ``refine_iterations=0``, the state-free part tabulated once per solve) and/or
``compiled`` (the numba kernel with its default golden-section refinement).
``--settings file``: the problem file's own settings instead (``problem.method_defaults``, what
``hevoc.solve``, ``hevoc solve`` and ``hevoc compare`` run and what results/p2_parallel holds): DP
with the split refined (``refine=8``, ``refine_minima=10``, ``refine_limits``), PMP from the split
grid with its default rollout (``--arcs`` and ``--pmp-rollouts`` then do not apply).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

sys.path.insert(0, __file__.rsplit("/", 1)[0])

import numpy as np  # noqa: E402

import hevoc  # noqa: E402
from _machine import basic_info  # noqa: E402


MODE = "window"


def make():
    return hevoc.load_problem("p2_parallel", cycle="udds_p2", mode=MODE)


def timed(solve, repeat):
    """(first run's wall seconds, wall seconds, CPU seconds, last Solution)."""
    ocp = make()
    t = time.perf_counter()
    sol = solve(ocp)
    first = time.perf_counter() - t
    wall, cpu = [], []
    for _ in range(repeat):
        ocp = make()
        t, c = time.perf_counter(), time.process_time()
        sol = solve(ocp)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return first, wall, cpu, sol


def row(first, wall, cpu, sol, extra):
    out = {"first_s": first, "median_wall_s": statistics.median(wall), "min_wall_s": min(wall),
           "median_cpu_s": statistics.median(cpu), "min_cpu_s": min(cpu), "fuel_g": sol.fuel_g,
           "zeta_final": sol.final_state["zeta"], "status": sol.status}
    out.update(extra(sol))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--methods", default="dp,pmp", help="comma-separated: dp, dynaprog, pmp")
    ap.add_argument("--arcs", default="plain,split", help="DP arc evaluations to time, comma-separated")
    ap.add_argument("--pmp-rollouts", default="tabulated", help="PMP rollouts to time, comma-separated "
                    "(tabulated, compiled)")
    ap.add_argument("--mode", default="window", choices=("window", "cs"), help="the final condition")
    ap.add_argument("--settings", default="data", choices=("data", "file"),
                    help="data: the data's grids, no refinement; file: the problem file's own settings")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    global MODE
    MODE = args.mode
    log = sys.stderr if args.json else sys.stdout
    out = {"machine": basic_info(), "repeat": args.repeat, "mode": args.mode, "cases": {}}
    methods = [m for m in args.methods.split(",") if m]
    from hevoc.ocp import solve_dp
    from hevoc.ocp.parallel import dp_settings
    from hevoc.config import parse_toml, problem_path

    # the data's grids, no refinement of the split (the published example's DP; refine=8, the
    # general DP's default, finds no feasible trajectory on this problem: see the report of issue 16)
    grids = dp_settings(parse_toml(problem_path("p2_parallel")))
    settings = {"grid": grids["grid"], "control_points": grids["control_points"], "refine": 1}
    if args.settings == "file":
        return file_settings(args, methods, out, log)
    if "dp" in methods:
        base = None
        for arcs in [a for a in args.arcs.split(",") if a]:
            backend = {"plain": "compiled", "split": "split"}[arcs]
            res = timed(lambda ocp: solve_dp(ocp, **settings, backend=backend), args.repeat)
            r = row(*res, lambda s: {"cost_to_go": s.diagnostics["cost_to_go"],
                                     "arc_evaluations": s.diagnostics["arc_evaluations"],
                                     "phases_s": {k: s.diagnostics[k] for k in ("compile_s", "grid_s", "backward_s",
                                                                                "forward_s")}})
            base = base or r
            r["ratio_median_wall"] = r["median_wall_s"] / base["median_wall_s"]
            r["fuel_rel_diff"] = abs(r["fuel_g"] - base["fuel_g"]) / base["fuel_g"]
            out["cases"][f"dp_{arcs}"] = r
            print(f"DP ({arcs} arcs, {settings}): wall median {r['median_wall_s']:.3f} s (min {r['min_wall_s']:.3f}), "
                  f"CPU median {r['median_cpu_s']:.3f} s, first run {r['first_s']:.2f} s; fuel {r['fuel_g']:.9f} g, "
                  f"zeta_final {r['zeta_final']:.9f}, V0 {r['cost_to_go']:.9f}; ratio {r['ratio_median_wall']:.4f}, "
                  f"fuel rel. diff {r['fuel_rel_diff']:.2e}; last run's phases (wall s): "
                  + ", ".join(f"{k[:-2]} {v:.3f}" for k, v in r["phases_s"].items()), file=log, flush=True)
    if "dynaprog" in methods:
        from hevoc.components import p2_data
        from hevoc.ocp.dp import solve_dynaprog

        nodes = p2_data.load()["optimal_control_problem"]["soc_grid"]["values"]
        res = timed(lambda ocp: solve_dynaprog(ocp, nodes, control_points=settings.get("control_points", 21)),
                    args.repeat)
        r = row(*res, lambda s: {"cost_to_go": s.diagnostics["cost_to_go"]})
        out["cases"]["dynaprog"] = r
        print(f"DynaProg's recursion (data's SOC nodes): wall median {r['median_wall_s']:.3f} s (min "
              f"{r['min_wall_s']:.3f}), CPU median {r['median_cpu_s']:.3f} s, first run {r['first_s']:.2f} s; fuel "
              f"{r['fuel_g']:.9f} g, zeta_final {r['zeta_final']:.9f}, V0 {r['cost_to_go']:.9f}", file=log, flush=True)
    if "pmp" in methods:
        from hevoc.ocp.pmp import solve_pmp

        for rollout in [r for r in args.pmp_rollouts.split(",") if r]:
            # tabulated: the grid's exact minimum (no refinement); compiled: the kernel's default refinement
            kw = {"refine_iterations": 0} if rollout == "tabulated" else {}
            res = timed(lambda ocp: solve_pmp(ocp, control_points=settings.get("control_points", 21), rollout=rollout,
                                              **kw), args.repeat)
            r = row(*res, lambda s: {"lambda0": s.scalars.get("lambda0"), "rollouts": s.iterations,
                                     "rollout": s.diagnostics.get("rollout")})
            out["cases"][f"pmp_{rollout}"] = r
            print(f"PMP ({rollout} rollout{', refine_iterations=0' if kw else ''}): wall median {r['median_wall_s']:.3f} s "
                  f"(min {r['min_wall_s']:.3f}), CPU median {r['median_cpu_s']:.3f} s, first run {r['first_s']:.2f} s; "
                  f"fuel {r['fuel_g']:.9f} g, zeta_final {r['zeta_final']:.9f}, {r['rollouts']} rollouts, "
                  f"status {r['status']}", file=log, flush=True)
    if args.json:
        print(json.dumps(out, indent=2, default=float))
    return 0


def file_settings(args, methods, out, log) -> int:
    """``--settings file``: each method with the problem file's settings (``method_defaults``)."""
    from hevoc.ocp import solve_dp
    from hevoc.ocp.pmp import solve_pmp

    defaults = make().method_defaults
    solvers = {"dp": solve_dp, "pmp": solve_pmp}
    for m in [m for m in methods if m in solvers]:
        res = timed(lambda ocp: solvers[m](ocp, **defaults[m]), args.repeat)
        extra = {"dp": lambda s: {"cost_to_go": s.diagnostics["cost_to_go"],
                                  "phases_s": {k: s.diagnostics[k] for k in ("compile_s", "grid_s", "backward_s",
                                                                             "forward_s")}},
                 "pmp": lambda s: {"lambda0": s.scalars.get("lambda0"), "rollouts": s.iterations}}[m]
        r = row(*res, extra)
        out["cases"][f"{m}_file"] = r
        print(f"{m.upper()} (the file's settings {defaults[m]}): wall median {r['median_wall_s']:.3f} s (min "
              f"{r['min_wall_s']:.3f}), CPU median {r['median_cpu_s']:.3f} s, first run {r['first_s']:.2f} s; fuel "
              f"{r['fuel_g']:.9f} g, zeta_final {r['zeta_final']:.9f}; "
              + ", ".join(f"{k} {v}" for k, v in r.items() if k in ("cost_to_go", "lambda0", "rollouts", "phases_s")),
              file=log, flush=True)
    if args.json:
        print(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
