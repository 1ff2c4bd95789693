"""Benchmark: hevoc's dynamic programming (``method="dp"``): accuracy, time, scaling, memory.

Run from the repository root::

    .venv/bin/python bench/bench_dp.py [--repeat 3] [--json] [--quick] [--compete N]

``--quick`` skips the day-long run (part 3) and uses fewer scaling points (part 2).
``--compete N`` runs everything beside N CPU-bound processes (``python -c 'while True: pass'``,
started before the first solve, killed at the end): the same command without it is the baseline
(each case's median wall and CPU time, ``median_s`` and ``median_cpu_s``, side by side).
``--json`` prints one JSON object on stdout instead of the table. Progress goes to stderr.
The exit status is non-zero if a solve fails, a check of part 3 fails, the repeated solves
of a case disagree, or a source file read during the run was edited on disk while it ran.

What is measured, all in one process, with ``time.perf_counter``, on the EcoCAR PHEV
(``hevoc.load_problem("ecocar_phev", ...)``):

0. The first DP solve of the process (UDDS cs, default grid) is timed on its own as the
   *cold* run: it loads numba's on-disk cache of the compiled kernels (or compiles them if
   the cache is missing). It is in no statistic.
1. Accuracy and time, UDDS charge-sustaining (1369 steps), grids ``grid_soe x grid_control``
   101x51, 121x121, 201x101, 401x201, 601x201 (the default), 601x401 and 1201x201
   (121x121 and 601x401 are the grids of the external figures of 5).
   For each grid: one untimed warm-up solve, then ``--repeat`` timed solves of
   ``hevoc.solve(p, method="dp", grid_soe=..., grid_control=..., quiet=True)`` on the same,
   already loaded problem ``p`` (``load_problem`` is not timed). Reported: the median wall
   time, the solution's own ``backward_s`` and ``forward_s`` (medians), ``arc_evaluations``,
   ``interpolations`` (as the solver reports it: grid_soe x grid_control x backward steps,
   i.e. N - 1 steps for a fixed final SOE, whose last step is the exact landing), the
   throughput ``interpolations / backward_s`` (``backward_s`` runs from the start of the solve
   to the end of the backward recursion, so it also holds the arc evaluations in CasADi and
   the exact-landing set-up: the throughput is that of the whole backward pass, a lower bound
   for the compiled kernel alone) and the gap
   ``dp.fuel_g / collocation.fuel_g - 1`` in percent, against ``hevoc.solve(p)`` (Ipopt).
   The wall time also contains what ``backward_s + forward_s`` does not: the co-state
   estimate and the Solution table.
2. Scaling: median wall time (and backward_s) against grid_soe at grid_control 201, against
   grid_control at grid_soe 601, and against the horizon (``cycle=["udds"] * n``, n = 1, 2,
   4, 8, mode "cs", default grid; UDDS ends at rest, so the copies join). For each series
   the exponent ``b`` of ``time ~ a * size**b`` is the least-squares slope of log(time)
   against log(size), with its R^2. Fixed per-solve costs pull the exponents below their
   asymptotic values at small sizes. Points that repeat a part-1 measurement (same problem
   and grid) reuse it instead of being measured again.
3. A full day of driving: ``cycle=["udds"] * 22`` (30,118 steps), mode "cs", default grid.
   One timed solve (the process is warm: numba's kernels are loaded; the problem's CasADi
   Functions are built inside this solve, as for any first solve of a problem); reported:
   wall time, backward_s, forward_s, ``memory_value_function_MB`` and ``peak_rss_MB`` from
   the solution (``peak_rss_MB`` is the process's high-water mark, ``ru_maxrss``, so the
   high-water mark before this solve is printed next to it), and checks: success, 30,118
   steps, the final SOE on its target, a finite fuel, and the gap to the collocation optimum.
   This case runs right after 0 (and is printed in its place), so that the high-water mark
   it reports is its own rather than one left by an earlier case.
4. The plug-in composite ``cycle=["udds", "hwfet", "us06"] * 2``, mode "cd" (free final
   SOE, the cost is fuel plus electricity in g-equivalent), default grid: median wall time
   as in 1, and the gaps of the cost (``cost_g``) and of the fuel to the collocation optimum.
5. External reference figures, quoted from the project issue and NOT measured by this
   script (ETH DPM and DynaProg, UDDS cs, 1369 steps, "same machine type"), with the
   speed-up ratios of hevoc's measured 601x401 median time against them and whether
   hevoc's gap is smaller. The quoted gaps are relative to the optimum used in the issue,
   hevoc's to its own collocation optimum; the grids have the same sizes, but hevoc's
   control grid spans each step's admissible interval (see ``hevoc/dp/``).

Noise: the backward pass runs one parallel (numba ``prange``) region per step, so on a machine
where other processes compete for the CPUs a solve can slow down far more than in proportion
(one scheduler time slice per step). The table prints the load average at the start (before
this script's own work) and at the end, and the fastest run of each case next to its median;
a median far above the minimum means the measurement was disturbed. Also printed: the git
commit and the files with uncommitted changes, since the results are those of the working tree.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time

import casadi as ca
import numba
import numpy as np

import hevoc

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import basic_info  # noqa: E402

PROBLEM = "ecocar_phev"
DEFAULT_GRID = (601, 201)
ACCURACY_GRIDS = [(101, 51), (121, 121), (201, 101), (401, 201), (601, 201), (601, 401), (1201, 201)]
SOE_SERIES = {"full": [101, 201, 401, 801, 1601, 3201], "quick": [101, 401, 1601]}
CONTROL_SERIES = {"full": [51, 101, 201, 401, 801, 1601], "quick": [51, 201, 801]}
HORIZON_SERIES = {"full": [1, 2, 4, 8], "quick": [1, 2, 4]}
SCALING_FIXED_CONTROL = 201
SCALING_FIXED_SOE = 601
DAY_REPEATS = 22  # 22 x UDDS = 30,118 steps
DAY_STEPS = 30118
COMPOSITE = ["udds", "hwfet", "us06"] * 2

# Quoted from the project issue (UDDS cs, 1369 steps, same machine type); not measured here.
EXTERNAL = [
    {"tool": "ETH DPM (Matlab v1.0.6, boundary line) under Octave", "grid": (601, 401), "time_s": 53.0, "gap_pct": 0.053, "quoted": "53 s, +0.053 %"},
    {"tool": "ETH DPM (Matlab v1.0.6, boundary line) under Octave", "grid": (121, 121), "time_s": 9.9, "gap_pct": 0.19, "quoted": "9.9 s, +0.19 %"},
    {"tool": "DynaProg (level set)", "grid": (601, 401), "time_s": 62.0, "gap_pct": 0.10, "quoted": "62 s, +0.10 %"},
]
EXTERNAL_TEXT = ("ETH DPM (Matlab v1.0.6, boundary line) under Octave: 53 s at 601x401, +0.053 %; "
                 "9.9 s at 121x121, +0.19 %. DynaProg (level set): 62 s at 601x401, +0.10 %")


def log(msg: str) -> None:
    """Progress on stderr, so that stdout holds only the table (or the JSON)."""
    print(msg, file=sys.stderr, flush=True)


def rss_high_water_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ----------------------------------------------------------------------------------------------
# measurements
# ----------------------------------------------------------------------------------------------
class Bench:
    """Problems, collocation references and DP measurements, each computed once."""

    def __init__(self, repeat: int):
        self.repeat = repeat
        self.problems: dict = {}
        self.references: dict = {}
        self.measured: dict = {}

    def problem(self, cycle, mode: str):
        key = (json.dumps(cycle), mode)
        if key not in self.problems:
            self.problems[key] = hevoc.load_problem(PROBLEM, cycle=cycle, mode=mode)
        return self.problems[key]

    def reference(self, cycle, mode: str) -> dict:
        """The collocation optimum (Ipopt) of the problem."""
        key = (json.dumps(cycle), mode)
        if key not in self.references:
            sol = hevoc.solve(self.problem(cycle, mode))
            s = {**sol.scalars, **sol.diagnostics}  # common figures and the method's own
            self.references[key] = {"fuel_g": float(s["fuel_g"]), "cost_g": float(s["cost_g"]),
                                    "status": s["status"], "zeta_final": float(s["zeta_final"])}
        return self.references[key]

    def dp(self, cycle, mode: str, grid: tuple[int, int], warm_up: bool = True, repeat: int | None = None) -> dict:
        """Warm-up (untimed) + timed DP solves of one problem on one grid; medians and figures."""
        repeat = self.repeat if repeat is None else repeat
        key = (json.dumps(cycle), mode, grid, warm_up, repeat)
        if key in self.measured:
            return self.measured[key]
        p = self.problem(cycle, mode)
        nz, M = grid
        if warm_up:
            hevoc.solve(p, method="dp", grid_soe=nz, grid_control=M, quiet=True)
        runs = []
        for _ in range(repeat):
            gc.collect()  # outside the timed region
            t0, c0 = time.perf_counter(), time.process_time()
            sol = hevoc.solve(p, method="dp", grid_soe=nz, grid_control=M, quiet=True)
            t1, c1 = time.perf_counter(), time.process_time()
            s = {**sol.scalars, **sol.diagnostics}  # common figures and the method's own
            runs.append({"wall_s": t1 - t0, "cpu_s": c1 - c0, "backward_s": float(s["backward_s"]), "forward_s": float(s["forward_s"]),
                         "fuel_g": float(s["fuel_g"]), "cost_g": float(s["cost_g"])})
        s = {**sol.scalars, **sol.diagnostics}  # common figures and the method's own
        walls = [r["wall_s"] for r in runs]
        back = statistics.median(r["backward_s"] for r in runs)
        out = {
            "grid_soe": nz,
            "grid_control": M,
            "n_steps": int(p.n_steps),
            "runs": repeat,
            "warm_up": warm_up,
            "median_s": statistics.median(walls),
            "median_cpu_s": statistics.median(r["cpu_s"] for r in runs),
            "min_s": min(walls),
            "max_s": max(walls),
            "all_s": walls,
            "median_backward_s": back,
            "median_forward_s": statistics.median(r["forward_s"] for r in runs),
            "arc_evaluations": int(s["arc_evaluations"]),
            "interpolations": int(s["interpolations"]),
            "throughput_interp_per_s": int(s["interpolations"]) / back,
            "separable": bool(s["separable"]),
            "fuel_g": float(s["fuel_g"]),
            "cost_g": float(s["cost_g"]),
            "zeta_final": float(s["zeta_final"]),
            "status": s["status"],
            "success": bool(s["success"]),
            "memory_value_function_MB": float(s["memory_value_function_MB"]),
            "peak_rss_MB": float(s["peak_rss_MB"]),
            # DP is deterministic: every run must give the same trajectory
            "deterministic": len({r["fuel_g"] for r in runs}) == 1,
        }
        ref = self.reference(cycle, mode)
        out["collocation_fuel_g"] = ref["fuel_g"]
        out["collocation_cost_g"] = ref["cost_g"]
        out["fuel_gap_pct"] = 100.0 * (out["fuel_g"] / ref["fuel_g"] - 1.0)
        out["cost_gap_pct"] = 100.0 * (out["cost_g"] / ref["cost_g"] - 1.0)
        self.measured[key] = out
        return out


def fit_exponent(sizes, times) -> dict:
    """Least-squares fit of log(time) = log(a) + b log(size): exponent b, prefactor a, R^2."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.asarray(times, float))
    b, loga = np.polyfit(x, y, 1)
    resid = y - (loga + b * x)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else float("nan")
    return {"exponent": float(b), "prefactor_s": float(math.exp(loga)), "r2": r2}


def scaling_series(points: list[dict], size_key: str) -> dict:
    sizes = [pt[size_key] for pt in points]
    return {
        "size": size_key,
        "points": [{size_key: pt[size_key], "median_s": pt["median_s"], "median_backward_s": pt["median_backward_s"],
                    "interpolations": pt["interpolations"]} for pt in points],
        "fit_wall": fit_exponent(sizes, [pt["median_s"] for pt in points]),
        "fit_backward": fit_exponent(sizes, [pt["median_backward_s"] for pt in points]),
    }


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------
def git_state() -> dict | None:
    """The repository's commit and whether the working tree differs from it (results are of the tree)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.split("\n")
    except (OSError, subprocess.CalledProcessError):
        return None
    return {"commit": head, "modified_files": sorted(line[3:] for line in dirty if line.strip())}


def source_digests() -> dict:
    """SHA-256 (16 hex digits) of each of hevoc's Python sources and problem files."""
    pkg = os.path.dirname(os.path.abspath(hevoc.__file__))
    out = {}
    for root in (pkg,):  # the problem files live in the package (problems/ links to hevoc/data/problems)
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = [d for d in dirnames if d != "__pycache__"]
            for name in filenames:
                if name.endswith((".py", ".toml")):
                    path = os.path.join(dirpath, name)
                    with open(path, "rb") as fh:
                        out[os.path.relpath(path, os.path.dirname(pkg))] = hashlib.sha256(fh.read()).hexdigest()[:16]
    return out


def loaded_sources() -> set:
    """hevoc's source files imported by this process so far (relative paths)."""
    base = os.path.dirname(os.path.dirname(os.path.abspath(hevoc.__file__)))
    return {os.path.relpath(m.__file__, base) for name, m in list(sys.modules.items())
            if (name == "hevoc" or name.startswith("hevoc.")) and getattr(m, "__file__", None)}


def combined_digest(d: dict) -> str:
    return hashlib.sha256(json.dumps(sorted(d.items())).encode()).hexdigest()[:16]


def machine_info() -> dict:
    return {
        **basic_info(),
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": _threading_layer(),
        "load_average_1_5_15": list(os.getloadavg()),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "casadi": ca.__version__,
        "hevoc": hevoc.__version__,
    }


def _threading_layer():
    try:
        return numba.threading_layer()  # known only after a parallel kernel has run
    except ValueError:
        return None


def print_table(r: dict) -> None:
    mi = r["machine"]
    print(f"hevoc dynamic programming benchmark  ({PROBLEM}, method='dp'){'  [--quick]' if r['options']['quick'] else ''}")
    print(f"  {mi['platform']}, {mi['cpu_count']} CPUs ({mi['numba_threads']} numba threads, "
          f"{mi['numba_threading_layer']} layer), {mi['cpu']}")
    print(f"  python {mi['python']}, numpy {mi['numpy']}, numba {mi['numba']}, casadi {mi['casadi']}, hevoc {mi['hevoc']}")
    la0, la1 = r["load_average_at_start"], mi["load_average_1_5_15"]
    print(f"  load average (1, 5, 15 min) at start {la0[0]:.2f} {la0[1]:.2f} {la0[2]:.2f}, at end {la1[0]:.2f} "
          f"{la1[1]:.2f} {la1[2]:.2f}  (the end figures include this script's own threads; a load from other")
    print("  processes slows the per-step parallel kernels far more than in proportion: check min vs median)")
    gs = r["git"]
    if gs:
        mod = ", ".join(gs["modified_files"]) if gs["modified_files"] else "none"
        print(f"  hevoc tree: commit {gs['commit']}, uncommitted changes to tracked files: {mod};"
              f" source digest {r['source_digest']}")
    if r["sources_changed_during_run"]:
        print(f"  files edited on disk during the run (by another process): {', '.join(r['sources_changed_during_run'])};")
        print("  modules imported before the edit keep their imported version (failure only if read after it)")
    print(f"  times: median of {r['options']['repeat']} solves after 1 untimed warm-up per case; cold first DP solve "
          f"of the process (loads numba's cache): {r['cold_first_solve_s']:.3f} s")
    print()

    acc = r["accuracy_udds_cs"]
    ref = acc["collocation"]
    print(f"1. UDDS charge-sustaining ({acc['n_steps']} steps); collocation optimum {ref['fuel_g']:.4f} g ({ref['status']})")
    print(f"  {'grid':>9}{'wall s':>9}{'min s':>8}{'backward':>10}{'forward':>9}{'fuel g':>11}{'gap %':>10}"
          f"{'arc evals':>11}{'interpolations':>16}{'interp/s':>10}")
    for g in acc["grids"]:
        print(f"  {g['grid_soe']:>5}x{g['grid_control']:<3}{g['median_s']:>9.3f}{g['min_s']:>8.3f}{g['median_backward_s']:>10.3f}"
              f"{g['median_forward_s']:>9.3f}{g['fuel_g']:>11.4f}{g['fuel_gap_pct']:>+10.4f}"
              f"{g['arc_evaluations']:>11,}{g['interpolations']:>16,}{g['throughput_interp_per_s']:>10.2e}")
    print("  wall s: median; min s: fastest run; backward, forward: the solution's backward_s, forward_s (medians);")
    print("  gap = dp.fuel_g / collocation.fuel_g - 1; interp/s = interpolations / backward_s")
    print()

    sc = r["scaling"]
    print("2. scaling: median wall time (backward_s), fit time ~ size^b by least squares on log-log")
    labels = {"grid_soe": f"vs grid_soe (grid_control {SCALING_FIXED_CONTROL}, UDDS cs)",
              "grid_control": f"vs grid_control (grid_soe {SCALING_FIXED_SOE}, UDDS cs)",
              "horizon": f"vs horizon, n_steps of ['udds'] * n (grid {DEFAULT_GRID[0]}x{DEFAULT_GRID[1]}, cs)"}
    for name in ("grid_soe", "grid_control", "horizon"):
        s = sc[name]
        key = s["size"]
        pts = "  ".join(f"{pt[key]}: {pt['median_s']:.3f} ({pt['median_backward_s']:.3f})" for pt in s["points"])
        fw, fb = s["fit_wall"], s["fit_backward"]
        print(f"  {labels[name]}")
        print(f"    {pts}")
        print(f"    exponent: wall {fw['exponent']:.3f} (R^2 {fw['r2']:.4f}),  backward {fb['exponent']:.3f}"
              f" (R^2 {fb['r2']:.4f})")
    print()

    d = r.get("day_long")
    if d is None:
        print("3. full day of driving: skipped (--quick)")
    else:
        print(f"3. full day of driving: ['udds'] * {DAY_REPEATS}, {d['n_steps']:,} steps, cs, grid "
              f"{d['grid_soe']}x{d['grid_control']} (1 timed solve)")
        print(f"  wall {d['median_s']:.2f} s  (backward {d['median_backward_s']:.2f} s, forward "
              f"{d['median_forward_s']:.2f} s), {d['interpolations']:,} interpolations, "
              f"{d['throughput_interp_per_s']:.2e} interp/s")
        print(f"  memory_value_function_MB {d['memory_value_function_MB']:.1f}, peak_rss_MB {d['peak_rss_MB']:.1f}"
              f" (process high-water mark; it was {d['rss_high_water_before_MB']:.1f} MB before this solve)")
        print(f"  fuel {d['fuel_g']:.3f} g, collocation {d['collocation_fuel_g']:.3f} g, gap {d['fuel_gap_pct']:+.4f} %;"
              f" zeta_final {d['zeta_final']:.6f} (target {d['zeta_target']:.6f}); status {d['status']}")
        ck = d["checks"]
        print("  checks: " + ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in ck.items()))
    print()

    c = r["composite_cd"]
    print(f"4. plug-in composite {'+'.join(COMPOSITE[:3])} x 2, cd ({c['n_steps']} steps), grid "
          f"{c['grid_soe']}x{c['grid_control']}")
    print(f"  wall {c['median_s']:.3f} s (backward {c['median_backward_s']:.3f}, forward {c['median_forward_s']:.3f});"
          f" cost {c['cost_g']:.3f} g-eq vs collocation {c['collocation_cost_g']:.3f}: gap {c['cost_gap_pct']:+.4f} %"
          f"  (fuel {c['fuel_g']:.3f} vs {c['collocation_fuel_g']:.3f}: {c['fuel_gap_pct']:+.4f} %);"
          f" zeta_final {c['zeta_final']:.4f}")
    print()

    x = r["external_reference"]
    print("5. EXTERNAL REFERENCE FIGURES, quoted from the project issue, NOT measured by this script")
    print(f"   (UDDS cs, 1369 steps, same machine type): {EXTERNAL_TEXT}")
    for cmp_ in x["comparisons"]:
        gs, gcn = cmp_["grid"]
        print(f"  {cmp_['tool']} at {gs}x{gcn}: {cmp_['quoted']}   |  hevoc measured "
              f"{cmp_['hevoc_s']:.3f} s, {cmp_['hevoc_gap_pct']:+.4f} %   ->  speed-up {cmp_['speedup']:.1f}x, "
              f"hevoc's gap smaller: {'yes' if cmp_['hevoc_gap_smaller'] else 'no'}")
    print("  (the quoted gaps are against the issue's reference optimum, hevoc's against its own collocation")
    print("   optimum; hevoc's control grid spans each step's admissible interval)")
    print()
    if r["noisy_cases"]:
        print(f"NOISY (slowest run > 1.5 x fastest; other processes were competing?): {', '.join(r['noisy_cases'])}")
    else:
        print("noise check: in every case the slowest timed run is within 1.5 x the fastest")
    if r["failures"]:
        print()
        for msg in r["failures"]:
            print(f"FAILED: {msg}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="timed solves per case, after 1 warm-up (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--quick", action="store_true", help="skip the day-long run; fewer scaling points")
    ap.add_argument("--compete", type=int, default=0, metavar="N",
                    help="run beside N CPU-bound processes (python -c 'while True: pass'), started before the "
                         "first solve and killed at the end: compare with a run without (default 0)")
    args = ap.parse_args(argv)
    if args.compete < 0:
        ap.error("--compete must be >= 0")
    rivals = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.compete)]
    try:
        return _main(args)
    finally:
        for r in rivals:
            r.kill()
            r.wait()


def _main(args) -> int:
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    level = "quick" if args.quick else "full"
    b = Bench(args.repeat)
    from hevoc._threads import kernel_threads

    log(f"{args.compete} competing CPU-bound process(es); the DP's parallel kernels on {kernel_threads()} thread(s)")
    t_start = time.perf_counter()
    load_start = list(os.getloadavg())
    git_start = git_state()

    # 0. cold: the first DP solve of the process loads numba's cache
    p = b.problem("udds", "cs")
    log("cold first DP solve (loads numba's cache)")
    t0 = time.perf_counter()
    hevoc.solve(p, method="dp", grid_soe=DEFAULT_GRID[0], grid_control=DEFAULT_GRID[1], quiet=True)
    cold = time.perf_counter() - t0
    log("collocation reference, UDDS cs")
    ref = b.reference("udds", "cs")
    # the sources as the modules imported so far (the DP kernels, the collocation) were read
    digests_start, loaded_start = source_digests(), loaded_sources()
    failures = []

    # 3. (run first, so that the peak RSS it reports is its own, not a high-water mark left by
    # an earlier case) a full day of driving
    day = None
    if not args.quick:
        cyc = ["udds"] * DAY_REPEATS
        pd_ = b.problem(cyc, "cs")
        log(f"3. day-long: {pd_.n_steps} steps, 1 timed solve")
        before = rss_high_water_mb()
        try:
            day = dict(b.dp(cyc, "cs", DEFAULT_GRID, warm_up=False, repeat=1), rss_high_water_before_MB=before)
        except hevoc.HevocError as exc:
            failures.append(f"day-long: the solve raised {type(exc).__name__}: {exc}")
        else:
            day["zeta_target"] = float(pd_.zeta_initial)
            day["checks"] = {
                "success": day["success"],
                f"n_steps == {DAY_STEPS}": day["n_steps"] == DAY_STEPS,
                "final SOE on target (1e-9)": abs(day["zeta_final"] - day["zeta_target"]) <= 1e-9,
                "finite fuel": math.isfinite(day["fuel_g"]) and day["fuel_g"] > 0,
                "gap to collocation within [-0.001, 0.1] %": -1e-3 <= day["fuel_gap_pct"] <= 0.1,
            }
            failures += [f"day-long: {k}" for k, v in day["checks"].items() if not v]

    # 1. accuracy and time, UDDS cs
    grids = []
    for grid in ACCURACY_GRIDS:
        log(f"1. UDDS cs {grid[0]}x{grid[1]}: warm-up + {args.repeat}")
        grids.append(b.dp("udds", "cs", grid))
    accuracy = {"n_steps": int(p.n_steps), "collocation": ref, "grids": grids}

    # 2. scaling
    soe_pts, ctl_pts, hor_pts = [], [], []
    for nz in SOE_SERIES[level]:
        log(f"2. scaling grid_soe {nz}x{SCALING_FIXED_CONTROL}")
        soe_pts.append(b.dp("udds", "cs", (nz, SCALING_FIXED_CONTROL)))
    for M in CONTROL_SERIES[level]:
        log(f"2. scaling grid_control {SCALING_FIXED_SOE}x{M}")
        ctl_pts.append(b.dp("udds", "cs", (SCALING_FIXED_SOE, M)))
    for n in HORIZON_SERIES[level]:
        log(f"2. scaling horizon ['udds'] * {n}")
        hor_pts.append(b.dp(["udds"] * n, "cs", DEFAULT_GRID))
    hor = scaling_series(hor_pts, "n_steps")
    for pt, n in zip(hor["points"], HORIZON_SERIES[level]):
        pt["udds_copies"] = n
    scaling = {
        "grid_soe": scaling_series(soe_pts, "grid_soe"),
        "grid_control": scaling_series(ctl_pts, "grid_control"),
        "horizon": hor,
    }

    # 4. plug-in composite
    log(f"4. composite cd: warm-up + {args.repeat}")
    comp = b.dp(COMPOSITE, "cd", DEFAULT_GRID)

    # 5. the external figures against hevoc's measurements
    by_grid = {(g["grid_soe"], g["grid_control"]): g for g in grids}
    comparisons = []
    for e in EXTERNAL:
        h = by_grid[e["grid"]]
        comparisons.append(dict(e, hevoc_s=h["median_s"], hevoc_gap_pct=h["fuel_gap_pct"],
                                speedup=e["time_s"] / h["median_s"],
                                hevoc_gap_smaller=abs(h["fuel_gap_pct"]) < abs(e["gap_pct"])))
    external = {"note": "quoted from the project issue; not measured by this script", "text": EXTERNAL_TEXT,
                "comparisons": comparisons}

    for name, x in [(f"UDDS cs {g['grid_soe']}x{g['grid_control']}", g) for g in grids] + [("composite cd", comp)]:
        if not x["success"]:
            failures.append(f"{name}: status {x['status']}")
        if not x["deterministic"]:
            failures.append(f"{name}: the repeated solves gave different fuel")
    for key, rf in b.references.items():
        if rf["status"] != "Solve_Succeeded":
            failures.append(f"collocation {key}: status {rf['status']}")

    # disturbed measurements: a deterministic workload whose repeated runs differ by > 50 %
    cases = [(f"UDDS cs {g['grid_soe']}x{g['grid_control']}", g) for g in grids]
    cases += [(f"UDDS cs {x['grid_soe']}x{x['grid_control']}", x) for x in soe_pts + ctl_pts]
    cases += [(f"['udds'] * {n} cs", x) for n, x in zip(HORIZON_SERIES[level], hor_pts)] + [("composite cd", comp)]
    noisy = sorted({name for name, x in cases if x["runs"] > 1 and x["max_s"] > 1.5 * x["min_s"]})

    # edits to the sources during the run: a module imported before the snapshot keeps the version
    # it was imported with (noted); a module imported later, or a problem file read later, mixes
    # versions (a failure)
    digests_end = source_digests()
    changed = sorted(k for k in set(digests_start) | set(digests_end) if digests_start.get(k) != digests_end.get(k))
    late = loaded_sources() - loaded_start
    mixed = [k for k in changed if k in late or k.endswith(".toml")]
    if mixed:
        failures.append(f"sources changed on disk during the run and were read after the change: {', '.join(mixed)}")

    result = {
        "problem": PROBLEM,
        "machine": machine_info(),
        "load_average_at_start": load_start,
        "load_average_at_end": list(os.getloadavg()),
        "kernel_threads": kernel_threads(),
        "git": git_start,
        "source_digest": combined_digest(digests_start),
        "sources_changed_during_run": changed,
        "noisy_cases": noisy,
        "options": vars(args),
        "cold_first_solve_s": cold,
        "accuracy_udds_cs": accuracy,
        "scaling": scaling,
        "day_long": day,
        "composite_cd": comp,
        "external_reference": external,
        "total_s": time.perf_counter() - t_start,
        "ok": not failures,
        "failures": failures,
    }
    log(f"done in {result['total_s']:.0f} s")
    if args.json:
        print(json.dumps(result, indent=2, default=float))
    else:
        print_table(result)
    for msg in failures:
        print(f"bench_dp: FAILED: {msg}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
