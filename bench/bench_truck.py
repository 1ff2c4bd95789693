"""Benchmark: the refuse truck's day-long horizon (issue 5): collocation and DP on the full shift,
memory, the scaling of time with the horizon, and the agreement of the methods on the five cycles.

Run from the repository root::

    .venv/bin/python bench/bench_truck.py [--quick] [--json]
    .venv/bin/python bench/bench_truck.py --dp-only [--repeat 2]   # DP on the full shift alone

``--dp-only``: after the warm-up DP on the approach cycle, DP on the full shift ``--repeat``
times: wall and CPU time (``time.process_time``) of each, the backward and forward times, the
walk's figures (its threads: one, or numba's where ``HEVOC_THREADS`` chooses them) and the
corrected fuel as Python prints it (every digit: to compare checkouts run with ``PYTHONPATH`` of
each, one after the other, the same fuel to the bit). One thread: ``NUMBA_NUM_THREADS=1``; the walk
on two on a two-core machine: ``HEVOC_THREADS=2``.

What is measured, in one process, with ``time.perf_counter`` (``load_problem`` not timed):

0. The NLP kernels against CasADi's own derivatives (the baseline, ``hevoc.settings.nlp_kernels = False``) on
   the first 7,800 steps of the shift: both times, the speed-up, the iterations, the fuel difference.
1. The full shift (``cycle="shift"``: approach, 16 routes, return; 31,200 steps at 1 s), mode
   "free" (SOE-corrected fuel): ``hevoc.solve(p)`` (collocation, the ``auto`` transcription,
   i.e. the one-step RK4 defect for this state-dependent model) and ``hevoc.solve(p, method="dp")``
   (601 x 201, the tabulated state-dependent path). Each after a warm-up solve on the approach
   cycle in the same process (numba compiles the model's Functions once per process: that
   cost, a few seconds, is reported separately as ``warmup_s``). Reported: wall time, Ipopt
   iterations, DP backward/forward time, the DP cost-to-go memory, the process's peak RSS, the
   corrected fuel of both and their gap, and the collocation's SOE model error.
2. Scaling: the first 3,900, 7,800, 15,600 and 31,200 steps of the shift (``Cycle.head``), both
   methods; the exponent ``b`` of ``time ~ a n^b`` by least squares on log-log (R^2 given).
3. (skipped with ``--quick``) The five cycles: corrected fuel of collocation, DP, PMP and i-ECMS
   (with PMP's lambda0) and the ratios to DP (the Table 4.9 figures; the full comparison with
   ECMS is ``hevoc compare``).

The machine is shared: compare the ratios, not the absolute times, across runs.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
import _machine  # noqa: E402

import hevoc  # noqa: E402
from hevoc import cycles  # noqa: E402


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def fit(ns, ts):
    x, y = np.log(ns), np.log(ts)
    b, a = np.polyfit(x, y, 1)
    r2 = 1 - np.sum((y - (a + b * x)) ** 2) / np.sum((y - y.mean()) ** 2)
    return float(b), float(r2)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--dp-only", action="store_true", help="DP on the full shift alone (see the docstring)")
    ap.add_argument("--repeat", type=int, default=2, help="shift solves with --dp-only")
    args = ap.parse_args()
    out = {"machine": _machine.basic_info()}
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731
    if args.dp_only:
        return dp_only(args, out)

    warm = hevoc.load_problem("refuse_truck", cycle="approach", mode="free")
    _, w1 = timed(lambda: hevoc.solve(warm))
    _, w2 = timed(lambda: hevoc.solve(warm, method="dp", quiet=True))
    shift = cycles.load("shift")
    # the compiled NLP kernels (hevoc.collocation.kernel): compiled once per model and machine, cached
    warm_k = hevoc.load_problem("refuse_truck", cycle=shift.head(hevoc.settings.compile_from_intervals), mode="free")
    wk, w3 = timed(lambda: hevoc.solve(warm_k))
    out["warmup_s"] = {"collocation": w1, "dp": w2, "collocation_kernels": w3}
    out["nlp_kernel"] = wk.diagnostics["nlp_kernel"]
    log(f"warm-up on approach: collocation {w1:.1f} s, dp {w2:.1f} s; kernels ({wk.diagnostics['nlp_kernel']}) "
        f"{w3:.1f} s")

    # baseline in this process: the same NLP with CasADi's derivatives of the mapped interval
    # Function (hevoc.settings.nlp_kernels = False), a quarter of the shift
    quarter = hevoc.load_problem("refuse_truck", cycle=shift.head(7800), mode="free")
    qk, tqk = timed(lambda: hevoc.solve(quarter))
    with hevoc.settings.override(nlp_kernels=False):
        qg, tqg = timed(lambda: hevoc.solve(quarter))
    out["kernels_vs_graph"] = {
        "steps": quarter.n_steps, "kernels_s": tqk, "graph_s": tqg, "speedup": tqg / tqk,
        "kernels_iterations": qk.iterations, "graph_iterations": qg.iterations,
        "fuel_relative_difference": abs(qk.fuel_g / qg.fuel_g - 1),
    }
    log(json.dumps(out["kernels_vs_graph"], indent=1))

    p = hevoc.load_problem("refuse_truck", cycle=shift, mode="free")
    rss0 = rss_mb()
    col, tc = timed(lambda: hevoc.solve(p))
    rss_c = rss_mb()
    dp, td = timed(lambda: hevoc.solve(p, method="dp", quiet=True))
    out["shift"] = {
        "steps": p.n_steps,
        "collocation_s": tc, "collocation_iterations": col.scalars["iterations"],
        "collocation_transcription": col.diagnostics["transcription"],
        "collocation_soe_model_error": col.scalars["soe_model_error"],
        "dp_s": td, "dp_backward_s": dp.diagnostics["backward_s"], "dp_forward_s": dp.diagnostics["forward_s"],
        "dp_value_function_MB": dp.diagnostics["memory_value_function_MB"],
        "peak_rss_before_MB": rss0, "peak_rss_after_collocation_MB": rss_c, "peak_rss_after_dp_MB": rss_mb(),
        "collocation_fuel_corrected_g": col.fuel_corrected_g, "dp_fuel_corrected_g": dp.fuel_corrected_g,
        "dp_gap_percent": 100 * (dp.fuel_corrected_g / col.fuel_corrected_g - 1),
    }
    log(json.dumps(out["shift"], indent=1))

    ns = [3900, 7800, 15600, 31200]
    tcs, tds, its = [], [], []
    for n in ns:
        q = hevoc.load_problem("refuse_truck", cycle=shift.head(n), mode="free")
        c, a = timed(lambda: hevoc.solve(q))
        _, b = timed(lambda: hevoc.solve(q, method="dp", quiet=True))
        tcs.append(a)
        tds.append(b)
        its.append(c.iterations)
        log(f"horizon {n}: collocation {a:.1f} s ({c.iterations} iterations), dp {b:.1f} s")
    bc, rc = fit(ns, tcs)
    bd, rd = fit(ns, tds)
    bi, ri = fit(ns, np.array(tcs) / np.array(its))
    out["scaling"] = {"steps": ns, "collocation_s": tcs, "collocation_iterations": its, "dp_s": tds,
                      "collocation_exponent": bc, "collocation_r2": rc,
                      "collocation_per_iteration_exponent": bi, "collocation_per_iteration_r2": ri,
                      "dp_exponent": bd, "dp_r2": rd}

    if not args.quick:
        rows = []
        for name in ("approach", "route1", "route2", "route3", "return"):
            q = hevoc.load_problem("refuse_truck", cycle=name, mode="free")
            c = hevoc.solve(q)
            d = hevoc.solve(q, method="dp", quiet=True)
            m, tm = timed(lambda: hevoc.solve(q, method="pmp"))
            ie, ti = timed(lambda: hevoc.solve(q, method="iecms", lambda0_g=m.lambda0_g))
            rows.append({"cycle": name, "collocation_g": c.fuel_corrected_g, "dp_g": d.fuel_corrected_g,
                         "pmp_g": m.fuel_corrected_g, "collocation_to_dp": c.fuel_corrected_g / d.fuel_corrected_g,
                         "pmp_to_dp": m.fuel_corrected_g / d.fuel_corrected_g, "pmp_s": tm,
                         "iecms_to_dp": ie.fuel_corrected_g / d.fuel_corrected_g, "iecms_s": ti,
                         "iecms_soe_bound_violation": ie.soe_bound_violation})
            log(rows[-1])
        out["cycles"] = rows

    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    kg = out["kernels_vs_graph"]
    print(f"NLP kernels ({out['nlp_kernel']}) vs CasADi's derivatives of the mapped interval Function, "
          f"{kg['steps']} steps: {kg['kernels_s']:.1f} s vs {kg['graph_s']:.1f} s ({kg['speedup']:.2f}x; "
          f"{kg['kernels_iterations']} / {kg['graph_iterations']} iterations, fuel differs by "
          f"{kg['fuel_relative_difference']:.1e})")
    s = out["shift"]
    print(f"full shift, {s['steps']} steps:")
    print(f"  collocation ({s['collocation_transcription']}): {s['collocation_s']:.1f} s, "
          f"{s['collocation_iterations']} iterations, SOE model error {s['collocation_soe_model_error']:.1e}")
    print(f"  dp 601x201: {s['dp_s']:.1f} s (backward {s['dp_backward_s']:.1f} s, forward {s['dp_forward_s']:.1f} s), "
          f"cost-to-go {s['dp_value_function_MB']:.0f} MB, peak RSS {s['peak_rss_after_dp_MB']:.0f} MB")
    print(f"  corrected fuel: collocation {s['collocation_fuel_corrected_g']:.2f} g, dp "
          f"{s['dp_fuel_corrected_g']:.2f} g ({s['dp_gap_percent']:+.4f} %)")
    sc = out["scaling"]
    print(f"scaling over {sc['steps']} steps: collocation n^{sc['collocation_exponent']:.2f} (R^2 "
          f"{sc['collocation_r2']:.3f}; iterations {sc['collocation_iterations']}, time per iteration "
          f"n^{sc['collocation_per_iteration_exponent']:.2f}), dp n^{sc['dp_exponent']:.2f} (R^2 {sc['dp_r2']:.3f})")
    for r in out.get("cycles", []):
        flag = "" if r["iecms_soe_bound_violation"] == 0 else " (leaves the SOE bounds)"
        print(f"  {r['cycle']:9s} collocation/DP {r['collocation_to_dp']:.5f}  PMP/DP {r['pmp_to_dp']:.4f} "
              f"({r['pmp_s']:.0f} s)  i-ECMS/DP {r['iecms_to_dp']:.4f}{flag} ({r['iecms_s']:.2f} s)")
    return 0


def dp_only(args, out) -> int:
    """DP on the full shift ``args.repeat`` times after a warm-up on the approach cycle."""
    warm = hevoc.load_problem("refuse_truck", cycle="approach", mode="free")
    _, out["warmup_s"] = timed(lambda: hevoc.solve(warm, method="dp", quiet=True))
    runs = []
    for _ in range(args.repeat):
        p = hevoc.load_problem("refuse_truck", cycle=cycles.load("shift"), mode="free")
        c0 = time.process_time()
        dp, wall = timed(lambda: hevoc.solve(p, method="dp", quiet=True))
        d = dp.diagnostics
        runs.append({"steps": p.n_steps, "wall_s": wall, "cpu_s": time.process_time() - c0,
                     "backward_s": d["backward_s"], "forward_s": d["forward_s"], "arc_path": d["arc_path"],
                     "backward_search": d.get("backward_search"), "walk_steps": d.get("walk_steps"),
                     "walk_candidates_per_state": d.get("walk_candidates_per_state"),
                     "threads": d.get("threads"), "walk_threads": d.get("walk_threads"),
                     "fuel_corrected_g": repr(dp.fuel_corrected_g), "peak_rss_MB": rss_mb()})
    out["dp_shift"] = runs
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"warm-up DP on approach {out['warmup_s']:.1f} s")
    for r in runs:
        print(f"dp 601x201 on the shift ({r['steps']} steps, {r['arc_path']}, {r['backward_search']}: "
              f"{r['walk_steps']} walking steps, {r['walk_candidates_per_state']:.2f} candidates per state, "
              f"{r['threads']} threads, the walk on {r['walk_threads']}): "
              f"{r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU (backward {r['backward_s']:.1f} s, forward "
              f"{r['forward_s']:.1f} s), corrected fuel {r['fuel_corrected_g']} g, peak RSS {r['peak_rss_MB']:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
