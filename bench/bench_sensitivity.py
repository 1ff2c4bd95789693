"""Benchmark: sensitivities of the optimum from the KKT system against finite differences of
re-solves, and the sizing NLP against a loop of re-solves over the battery's scale.

Run from the repository root::

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/bench_sensitivity.py [--json]

Part 1, EcoCAR on the full UDDS (charge-sustaining and plug-in): ``sol.sensitivity(names)`` for
four parameters against central differences of re-solves (two solves per parameter, relative step
1e-5, the step of tests/integration/test_sensitivity.py), wall and process CPU time of each in the
same process, and the largest relative difference between them.

Part 2, ``hevoc.size`` on UDDS + HWFET (weights 0.6 / 0.4) against a loop of ordinary solves over
scales 0.30 to 0.70 in steps of 0.02 (the pack rebuilt with ``scaled_battery_params``): the NLP's
optimum, the loop's best, and the time of each.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402

import hevoc  # noqa: E402
from _machine import basic_info  # noqa: E402
from hevoc.sizing import BatteryCost, scaled_battery_params  # noqa: E402

NAMES = ["vehicle.mass_kg", "battery.energy_J", "genset.m1_gpJ", "battery.cell_resistance_ohm"]
STEP = 1e-5


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def sensitivities(mode):
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode=mode)
    sol = hevoc.solve(p)
    s, wall, cpu = timed(lambda: sol.sensitivity(NAMES))

    def fd():
        out = {}
        for name in NAMES:
            th = s["parameters"][name]
            h = STEP * abs(th)
            hi, lo = (hevoc.solve(p.with_params({name: th + k * h})) for k in (1, -1))
            for key in ("cost_g", "fuel_g", "zeta_final"):
                out[f"d{key}/d{name}"] = (getattr(hi, key) - getattr(lo, key)) / (2 * h)
        return out

    ref, fd_wall, fd_cpu = timed(fd)
    worst = 0.0
    for name in NAMES:
        for key, col in (("cost_g", f"dcost_g/d{name}"), ("fuel_g", f"dfuel_g/d{name}"),
                         ("zeta_final", f"dzeta_final/d{name}")):
            a, b = s[col], ref[f"d{key}/d{name}"]
            if abs(b) > 1e-6 * abs(s["cost_g"]) / (STEP * abs(s["parameters"][name])):  # above the noise floor
                worst = max(worst, abs(a - b) / abs(b))
    return {"mode": mode, "kkt_wall_s": wall, "kkt_cpu_s": cpu, "fd_wall_s": fd_wall, "fd_cpu_s": fd_cpu,
            "speedup_wall": fd_wall / wall, "max_rel_diff": worst,
            "derivatives": {k: v for k, v in s.items() if k.startswith("d")}}


def sizing():
    cycles, weights = ["udds", "hwfet"], [0.6, 0.4]
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    r, wall, cpu = timed(lambda: hevoc.size(p, cycles=cycles, weights=weights))
    grid = np.round(np.arange(0.30, 0.701, 0.02), 10)
    problems = [hevoc.load_problem("ecocar_phev", cycle=c, mode="cs") for c in cycles]
    per_km = [BatteryCost().grams_per_km(q) * q.cycle.distance_m / 1e3 for q in problems]

    def loop():
        out = []
        for s in grid:
            sols = [hevoc.solve(q.with_params(scaled_battery_params(q, s))) for q in problems]
            out.append(sum(w * (x.cost_g + s * c) for w, x, c in zip(weights, sols, per_km)))
        return out

    totals, lwall, lcpu = timed(loop)
    best = int(np.argmin(totals))
    return {"nlp_scale": r.scale, "nlp_cost_g": r.cost_g, "nlp_wall_s": wall, "nlp_cpu_s": cpu,
            "loop_best_scale": float(grid[best]), "loop_best_cost_g": float(totals[best]),
            "loop_wall_s": lwall, "loop_cpu_s": lcpu, "loop_points": int(grid.size)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = {"machine": basic_info(), "sensitivity": [sensitivities(m) for m in ("cs", "cd")], "sizing": sizing()}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for r in out["sensitivity"]:
        print(f"UDDS {r['mode']}: KKT {r['kkt_wall_s']:.2f} s wall / {r['kkt_cpu_s']:.2f} s CPU; "
              f"re-solves {r['fd_wall_s']:.2f} s / {r['fd_cpu_s']:.2f} s; ratio {r['speedup_wall']:.1f}x; "
              f"largest relative difference {r['max_rel_diff']:.2e}")
    z = out["sizing"]
    print(f"sizing UDDS+HWFET: NLP s = {z['nlp_scale']:.4f} ({z['nlp_cost_g']:.4f} g) in {z['nlp_wall_s']:.2f} s wall / "
          f"{z['nlp_cpu_s']:.2f} s CPU; loop of {z['loop_points']} scales: best {z['loop_best_scale']:.2f} "
          f"({z['loop_best_cost_g']:.4f} g) in {z['loop_wall_s']:.2f} s / {z['loop_cpu_s']:.2f} s")


if __name__ == "__main__":
    main()
