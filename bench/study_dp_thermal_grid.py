"""Study: grid convergence of the two-state DP where the second state's bound is active.

Run from the repository root::

    .venv/bin/python bench/study_dp_thermal_grid.py [--quick] [--json]

The EcoCAR with a pack temperature (``problems/ecocar_thermal.toml``) on US06 in the plug-in
mode with the 35 C bound (``temperature_max_K = 308.15``), the active case of
results/ecocar_thermal/ (check c). The optimum heats the pack to the bound at the end of the
cycle: the cost-to-go ``V_k(zeta, T)`` bends sharply in ``T`` near the bound, where the
trajectory runs, and linear interpolation across a coarse ``T`` cell overestimates it, so DP
saves heat (current) it could have spent. Reported for each grid ``zeta x T_K``: the DP cost
(g), its ratio to the collocation optimum (Ipopt, the same problem), the final state, the DP
temperature co-state at ``t0`` against collocation's, and the wall and process CPU time of the
solve (one run each: this is a convergence study, not a speed benchmark).

``--quick`` runs the three smallest grids only. ``--json`` prints the rows as JSON on stdout.
The exit status is non-zero if a solve fails.
"""

from __future__ import annotations

import json
import sys
import time

import hevoc
from hevoc.ocp import dp as ocp_dp

GRIDS = [(201, 25), (201, 49), (51, 49), (51, 97), (51, 193)]


def main(argv: list[str]) -> int:
    grids = GRIDS[:3] if "--quick" in argv else GRIDS
    problem = hevoc.load_problem("ecocar_thermal", cycle="us06", mode="cd", temperature_max_K=308.15)
    ref = hevoc.solve(problem, method="collocation")
    if not ref.success:
        print(f"collocation failed: {ref.status}", file=sys.stderr)
        return 1
    lam_ref = float(ref.table["lambda_T_K_g"].iloc[0])
    rows = []
    for nz, nT in grids:
        print(f"DP {nz} x {nT} ...", file=sys.stderr, flush=True)
        wall, cpu = time.perf_counter(), time.process_time()
        sol = ocp_dp.solve_dp(problem, grid={"zeta": nz, "T_K": nT})
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        if not sol.success:
            print(f"DP {nz} x {nT} failed: {sol.status}", file=sys.stderr)
            return 1
        last = sol.table.iloc[-1]
        rows.append({"grid_zeta": nz, "grid_T_K": nT, "cost_g": sol.cost_g,
                     "relative_to_collocation": sol.cost_g / ref.cost_g,
                     "zeta_final": float(last["zeta"]), "T_final_K": float(last["T_K"]),
                     "lambda0_T_gpK": float(sol.table["lambda_T_K_g"].iloc[0]), "wall_s": wall, "cpu_s": cpu})
    if "--json" in argv:
        print(json.dumps({"collocation_cost_g": ref.cost_g, "collocation_lambda0_T_gpK": lam_ref, "rows": rows}))
        return 0
    print(f"collocation: cost {ref.cost_g:.3f} g, lambda_T(t0) {lam_ref:.4f} g/K, "
          f"final T {float(ref.table['T_K'].iloc[-1]):.3f} K")
    print("| zeta x T_K | DP cost (g) | DP / collocation - 1 | final zeta | final T (K) | lambda_T(t0) (g/K) | wall (s) | CPU (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['grid_zeta']} x {r['grid_T_K']} | {r['cost_g']:.3f} | {100 * (r['relative_to_collocation'] - 1):+.3f} % "
              f"| {r['zeta_final']:.5f} | {r['T_final_K']:.3f} | {r['lambda0_T_gpK']:.4f} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
