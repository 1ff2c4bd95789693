"""Benchmark: stochastic DP trained on other cycles, in closed loop against DP.

Run from the repository root::

    .venv/bin/python bench/bench_sdp.py [--truck] [--json]

For each EcoCAR charge-sustaining cycle (UDDS, HWFET, US06) a policy is trained on the other two
(:func:`hevoc.sdp.train_policy` with its defaults: 24 power-request bins, 121 SOE points, 201
candidate controls; the terminal co-state the mean charge-sustaining lambda0 of the training
cycles) and run in closed loop on the held-out cycle. Issue 17's targets: within 3 % of DP's
corrected fuel and ``|delta SOE| <= 0.02`` on each. The policy is saved and reloaded, and the
reloaded one must give the identical closed loop. With ``--truck``, the same leave-one-out on the
refuse truck's five cycles (free final SOE, corrected fuel; reported, no target).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402

import hevoc  # noqa: E402
from _machine import basic_info  # noqa: E402
from hevoc.sdp import SDPPolicy, train_policy  # noqa: E402


def run(name, cycles, mode, out):
    rows = {}
    for cycle in cycles:
        p = hevoc.load_problem(name, cycle=cycle, mode=mode)
        dp = hevoc.solve(p, method="dp")
        t = time.perf_counter()
        pol = train_policy(p)
        train_s = time.perf_counter() - t
        sol = hevoc.solve(p, method="sdp", policy=pol)
        with tempfile.TemporaryDirectory() as tmp:
            again = hevoc.solve(p, method="sdp", policy=SDPPolicy.load(pol.save(os.path.join(tmp, "policy.npz"))))
        same = bool(np.array_equal(sol.table["P_ress_W"].to_numpy(), again.table["P_ress_W"].to_numpy(), equal_nan=True))
        z = sol.table["zeta"].to_numpy()
        r = rows[cycle] = {
            "train_cycles": pol.meta["train_cycles"], "terminal_costate_g": pol.meta["terminal_costate_g"],
            "bins": pol.meta["bins"], "policy_iterations": pol.meta["policy_iterations"], "train_s": train_s,
            "dp_fuel_corrected_g": dp.fuel_corrected_g, "fuel_corrected_g": sol.fuel_corrected_g,
            "relative_to_dp": sol.fuel_corrected_g / dp.fuel_corrected_g, "delta_zeta": sol.delta_zeta,
            "zeta_min_seen": float(z.min()), "zeta_max_seen": float(z.max()), "success": sol.success,
            "status": sol.status, "reload_identical": same,
        }
        print(f"{name} {cycle:8s} trained on {'+'.join(r['train_cycles']):28s} DP {dp.fuel_corrected_g:8.2f} g  SDP "
              f"{sol.fuel_corrected_g:8.2f} g  x{r['relative_to_dp']:.4f}  dSOE {sol.delta_zeta:+.4f}  SOE "
              f"[{z.min():.4f}, {z.max():.4f}]  {r['policy_iterations']} PI iterations, {train_s:.1f} s  "
              f"{'ok' if sol.success else sol.status[:50]}  reload identical: {same}", file=out)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--truck", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = sys.stderr if args.json else sys.stdout
    info = {"machine": basic_info(), "load_average": os.getloadavg()}
    t0 = time.perf_counter()
    info["ecocar_cs"] = res = run("ecocar_phev", ["udds", "hwfet", "us06"], "cs", out)
    if args.truck:
        info["refuse_truck_free"] = run("refuse_truck", ["approach", "route1", "route2", "route3", "return"], "free", out)
    met = {c: r["relative_to_dp"] <= 1.03 and abs(r["delta_zeta"]) <= 0.02 for c, r in res.items()}
    info["targets"] = {"within_3pct_and_0.02": met, "all": all(met.values())}
    info["total_s"] = time.perf_counter() - t0
    print(f"targets (3 % of DP, |dSOE| <= 0.02, trained without the test cycle): {met}; total {info['total_s']:.0f} s",
          file=out)
    if args.json:
        print(json.dumps(info, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
