"""Benchmark: the refuse truck's 31,200-step shift by collocation alone (issue 15), with Ipopt's own
time split, against the previous configuration in the same process.

Run from the repository root::

    NUMBA_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python bench/bench_truck_collocation.py [--steps 31200] [--previous] [--baseline] [--scaling] [--profile] [--json]
    NUMBA_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python bench/bench_truck_collocation.py --against DIR [--repeat 3] [--plain] [--busy]

What is measured, in one process, wall (``time.perf_counter``) and CPU (``time.process_time``), the
problem (``load_problem("refuse_truck", cycle=shift.head(steps), mode="free")``) not timed:

1. ``hevoc.solve(p)`` after a warm-up solve on the approach cycle (the compiled NLP kernels loaded
   once per process; compiled once per machine): wall, CPU, Ipopt's iterations, its "Total seconds
   in IPOPT" and "in NLP function evaluations" (``print_timing_statistics``, parsed from the log,
   which Ipopt prints to the process's stdout, captured here), NLP build and ``nlpsol`` call,
   whether the re-evaluated trajectory is valid (a :class:`hevoc.SolverError` otherwise), the SOE
   model error and the corrected fuel.
2. ``--previous``: the same in the configuration before the presolve (the 1-substep twin of the NLP
   solved first, its primal-dual point starting the 4-substep NLP), the lazy charge rows, Ipopt's
   ``min_refinement_steps=0`` and ``fast_step_computation`` and the kernels mapped in chunks
   (:data:`PREVIOUS`): ratios previous / this.
3. ``--baseline``: the same with the configuration before issue 15's work, in the same process:
   the rk4 transcription with 2 RK4 substeps, Ipopt's adaptive barrier strategy (not Mehrotra's
   predictor-corrector), its default bound relaxation (1e-8) and MUMPS's automatic ordering; the
   ratios baseline / this (without the presolve). (The baseline's shift is flagged invalid: its
   re-evaluated SOE leaves ``zeta_max`` by 2.65e-4.)
4. ``--scaling``: the first 3,900, 7,800, 15,600 and 31,200 steps, the exponent of
   ``time ~ a n^b`` (wall and CPU) and of the time per iteration.
5. ``--profile``: item 1 once more under ``cProfile``: the solve split into its parts (the calls
   that take the most cumulative time: the NLP build, ``nlpsol``, the Ipopt runs, the solution), and
   Ipopt's own timing statistics of each run (the presolve's and the solve's: linear solves,
   function evaluations by kind, the rest of Ipopt), printed to stderr.
6. ``--against DIR``: item 1 in fresh processes of this script, ``--repeat`` times with another
   checkout of hevoc (``PYTHONPATH=DIR``: e.g. a ``git worktree`` of an earlier commit) and as many
   with this one, interleaved run by run so both see the same load: the medians and their ratios
   (other / this), and whether both reach the same optimum (corrected fuel, iterations). The
   other checkout runs this file's measurement, so it needs only ``hevoc.solve`` and the
   diagnostics it reads.

``--plain``: items 1 and 6 as a user calls them, ``hevoc.solve(p)`` without Ipopt's log and timing
statistics (``print_level=3``, ``print_timing_statistics``; Ipopt's own times are then not reported).
``--busy``: one competing CPU-bound process (``python -c "while True: pass"``, started by this script,
so in its session and scheduling group) runs through the measured solves (issue 15: no method more
than 2.5x slower than idle beside one).

The machine is shared: compare the ratios and the CPU times, not the absolute wall times, across runs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _machine  # noqa: E402

import hevoc  # noqa: E402
from hevoc import cycles  # noqa: E402
from hevoc.collocation import kernel, rk4  # noqa: E402

#: the Ipopt options of the configuration before issue 15's work (adaptive barrier, no Mehrotra)
BASELINE_IPOPT = {"bound_relax_factor": 1e-8, "mumps_pivot_order": 7, "mehrotra_algorithm": "no"}
BASELINE_SUBSTEPS = 2


#: the configuration before this session's work (``--previous``): no presolve, every path row,
#: Mehrotra alone among the rk4 options, the kernels called once per interval
PREVIOUS = {(rk4, "PRESOLVE_SUBSTEPS"): None, (rk4.RK4, "lazy_path_rows"): False,
            (rk4.RK4, "ipopt_options"): {"mehrotra_algorithm": "yes"}, (kernel, "CHUNK"): 1}


@contextlib.contextmanager
def patched(values: dict):
    """``{(owner, attribute): value}`` set for a block."""
    saved = {key: getattr(*key) for key in values}
    try:
        for (owner, name), value in values.items():
            setattr(owner, name, value)
        yield
    finally:
        for (owner, name), value in saved.items():
            setattr(owner, name, value)


def no_presolve():
    """The configuration before this session's work for a block (:data:`PREVIOUS`)."""
    return patched(PREVIOUS)


@contextlib.contextmanager
def baseline_substeps(n: int):
    """The rk4 transcription with ``n`` RK4 substeps and no presolve for a block (the baseline's 2)."""
    saved = rk4.RK4.__init__.__defaults__
    rk4.RK4.__init__.__defaults__ = (n,)
    try:
        with no_presolve():
            yield
    finally:
        rk4.RK4.__init__.__defaults__ = saved


def grab(pattern: str, text: str):
    """The sum over every Ipopt run in ``text`` (the presolve's and the solve's), None if none."""
    hits = re.findall(pattern, text)
    return sum(float(h) for h in hits) if hits else None


def solve_once(p, ipopt_options=None, plain: bool = False) -> dict:
    """One timed solve of ``p``; with ``plain``, without Ipopt's log and timing statistics."""
    opts = dict(ipopt_options or {}) if plain else dict(ipopt_options or {}, print_level=3,
                                                        print_timing_statistics="yes")
    t, c = time.perf_counter(), time.process_time()
    with _machine.captured_stdout() as log:
        try:
            sol, valid = hevoc.solve(p, ipopt_options=opts), True
        except hevoc.SolverError as exc:
            sol, valid = exc.last_iterate, False
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    text = log["text"]
    return {
        "steps": int(p.n_steps), "wall_s": wall, "cpu_s": cpu, "iterations": int(sol.iterations),
        "valid": valid, "status": sol.status, "fuel_corrected_g": float(sol.fuel_corrected_g),
        "soe_model_error": float(sol.scalars["soe_model_error"]),
        "soe_bound_violation": float(sol.scalars["soe_bound_violation"]),
        "transcription_s": float(sol.scalars["transcription_s"]), "solve_s": float(sol.scalars["solve_s"]),
        "ipopt_s": grab(r"Total seconds in IPOPT \(w/o function evaluations\)\s*=\s*([0-9.eE+-]+)", text),
        "function_evaluations_s": grab(r"Total seconds in NLP function evaluations\s*=\s*([0-9.eE+-]+)", text),
        "linear_solves_cpu_s": grab(r"PDSystemSolverTotal\.*:\s*([0-9.eE+-]+)", text),
        "nlp_kernel": sol.diagnostics["nlp_kernel"], "presolve": sol.diagnostics["presolve"],
        "path_rows": sol.diagnostics["path_rows"], "nlp_constraints": int(sol.diagnostics["nlp_constraints"]),
    }


#: Ipopt's timing statistics printed by ``--profile`` (the lines of ``print_timing_statistics``)
TIMING_LINES = ("OverallAlgorithm", "InitializeIterates", "UpdateHessian", "UpdateBarrierParameter",
                "ComputeSearchDirection", "ComputeAcceptableTrialPoint", "CheckConvergence",
                "PDSystemSolverTotal", "LinearSystemBackSolve", "Function Evaluations", "Objective function",
                "Objective function gradient",
                "Equality constraints", "Inequality constraints", "Equality constraint Jacobian",
                "Inequality constraint Jacobian", "Lagrangian Hessian")


def profile(p, log, top: int = 25) -> None:
    """Item 5: one solve of ``p`` under cProfile; the ``top`` calls by cumulative time and Ipopt's
    timing statistics of each of its runs, to ``log``."""
    import cProfile
    import io
    import pstats

    opts = {"print_level": 3, "print_timing_statistics": "yes"}
    prof = cProfile.Profile()
    t, c = time.perf_counter(), time.process_time()
    with _machine.captured_stdout() as out:
        prof.enable()
        sol = hevoc.solve(p, ipopt_options=opts)
        prof.disable()
    log(f"profiled solve: {time.perf_counter() - t:.2f} s wall, {time.process_time() - c:.2f} s CPU, "
        f"{sol.iterations} iterations; presolve: {sol.diagnostics['presolve']}")
    text = io.StringIO()
    pstats.Stats(prof, stream=text).sort_stats("cumulative").print_stats(top)
    log(text.getvalue())
    for i, run in enumerate(out["text"].split("Timing Statistics:")[1:]):
        log(f"Ipopt run {i + 1} (CPU, sys and wall s):")
        for line in run.splitlines():
            if line.strip().split(".")[0] in TIMING_LINES:
                log("  " + line.strip())


def fit(ns, ts):
    x, y = np.log(ns), np.log(ts)
    b, a = np.polyfit(x, y, 1)
    return float(b), float(1 - np.sum((y - (a + b * x)) ** 2) / np.sum((y - y.mean()) ** 2))


@contextlib.contextmanager
def competing(busy: bool):
    """One CPU-bound process beside the block when ``busy`` (started 0.3 s before it, killed after)."""
    if not busy:
        yield
        return
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        yield
    finally:
        hog.kill()
        hog.wait()


def against(other: Path, steps: int, repeat: int, log, plain: bool = False) -> dict:
    """Item 6: this script's ``--child`` measurement in fresh processes, alternately with the checkout
    ``other`` and this one; the runs, the medians and the ratios (other / this)."""
    here = Path(__file__).resolve().parents[1]
    runs = {"other": [], "this": []}
    for i in range(repeat):
        for who, root in (("other", other.resolve()), ("this", here)):
            env = dict(os.environ, PYTHONPATH=str(root))
            run = subprocess.run([sys.executable, __file__, "--child", "--steps", str(steps)] + (["--plain"] if plain else []),
                                 cwd=root, env=env, capture_output=True, text=True)
            if run.returncode != 0:
                raise SystemExit(f"the {who} checkout's run failed ({run.returncode}): {run.stderr[-800:]}")
            runs[who].append(json.loads(run.stdout.strip().splitlines()[-1]))
            log(f"run {i + 1} {who}: {runs[who][-1]['wall_s']:.2f} s wall, {runs[who][-1]['cpu_s']:.2f} s CPU")
    med = {who: {k: statistics.median(r[k] for r in rs) for k in ("wall_s", "cpu_s")} for who, rs in runs.items()}
    return {"other": str(other), "runs": runs, "medians": med,
            "ratios": {k: med["other"][k] / med["this"][k] for k in ("wall_s", "cpu_s")},
            "same_optimum": all(r["fuel_corrected_g"] == runs["this"][0]["fuel_corrected_g"] and
                                r["iterations"] == runs["this"][0]["iterations"]
                                for rs in runs.values() for r in rs)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=31200, help="first steps of the shift (default: all 31,200)")
    ap.add_argument("--baseline", action="store_true", help="also the configuration before issue 15's work")
    ap.add_argument("--previous", action="store_true",
                    help="also the configuration before the presolve, lazy charge rows, Ipopt options and chunked kernels")
    ap.add_argument("--scaling", action="store_true", help="the first 3,900 to 31,200 steps and the exponent")
    ap.add_argument("--against", type=Path, default=None, help="another checkout of hevoc to compare with (item 6)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per checkout with --against")
    ap.add_argument("--profile", action="store_true", help="also one solve under cProfile with Ipopt's timing (item 5)")
    ap.add_argument("--plain", action="store_true", help="solve as a user does: without Ipopt's log and timing statistics")
    ap.add_argument("--busy", action="store_true", help="one competing CPU-bound process through the measured solves")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731
    out = {"machine": _machine.basic_info(), "command": " ".join(sys.argv), "load_average": os.getloadavg()}
    if args.against is not None:
        with competing(args.busy):
            out["against"] = against(args.against, args.steps, args.repeat, log, args.plain)
        if args.json:
            print(json.dumps(out, indent=1))
            return 0
        a = out["against"]
        for who in ("other", "this"):
            r = a["runs"][who]
            print(f"{who:6s} medians of {len(r)}: {a['medians'][who]['wall_s']:.2f} s wall, "
                  f"{a['medians'][who]['cpu_s']:.2f} s CPU; runs CPU {[round(x['cpu_s'], 2) for x in r]}; "
                  f"corrected fuel {r[0]['fuel_corrected_g']!r} g, {r[0]['iterations']} iterations")
        print(f"ratios other / this: wall {a['ratios']['wall_s']:.2f}, CPU {a['ratios']['cpu_s']:.2f}; "
              f"same optimum and iterations in every run: {a['same_optimum']}")
        return 0

    warm = hevoc.load_problem("refuse_truck", cycle="approach", mode="free")
    hevoc.solve(warm)
    if args.previous:
        with no_presolve():
            hevoc.solve(warm)  # the previous configuration's kernels compiled and loaded too
    if args.baseline:
        with baseline_substeps(BASELINE_SUBSTEPS):
            hevoc.solve(warm, ipopt_options=BASELINE_IPOPT)  # and the baseline's
    shift = cycles.load("shift")
    p = hevoc.load_problem("refuse_truck", cycle=shift.head(args.steps), mode="free")
    if args.child:  # one run of item 6: item 1 alone, as one JSON line
        print(json.dumps(solve_once(p, plain=args.plain)))
        return 0
    log(f"this configuration, {p.n_steps} steps")
    with competing(args.busy):
        out["this"] = solve_once(p, plain=args.plain)
    log(json.dumps(out["this"]))
    if args.profile:
        profile(hevoc.load_problem("refuse_truck", cycle=shift.head(args.steps), mode="free"), log)
    if args.previous:
        log("previous configuration (no presolve)")
        with no_presolve():
            out["previous"] = solve_once(p)
        log(json.dumps(out["previous"]))
        out["ratios_previous"] = {k: out["previous"][k] / out["this"][k] for k in ("wall_s", "cpu_s")}
    if args.baseline:
        log("baseline configuration")
        with baseline_substeps(BASELINE_SUBSTEPS):
            out["baseline"] = solve_once(p, BASELINE_IPOPT)
        log(json.dumps(out["baseline"]))
        out["ratios"] = {k: out["baseline"][k] / out["this"][k] for k in ("wall_s", "cpu_s")}
    if args.scaling:
        ns = [3900, 7800, 15600, 31200]
        pts = []
        for n in ns:
            q = hevoc.load_problem("refuse_truck", cycle=shift.head(n), mode="free")
            pts.append(solve_once(q))
            log(f"scaling {n}: {pts[-1]['cpu_s']:.2f} s CPU, {pts[-1]['iterations']} iterations")
        cpu = [pt["cpu_s"] for pt in pts]
        its = [pt["iterations"] for pt in pts]
        out["scaling"] = {"steps": ns, "points": pts, "cpu_exponent": fit(ns, cpu),
                          "wall_exponent": fit(ns, [pt["wall_s"] for pt in pts]),
                          "cpu_per_iteration_exponent": fit(ns, np.array(cpu) / np.array(its))}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    for name in ("this", "previous", "baseline"):
        if name not in out:
            continue
        r = out[name]
        print(f"{name:9s} {r['steps']} steps: {r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} s CPU, {r['iterations']} "
              f"iterations ({r['nlp_kernel']}); NLP build {r['transcription_s']:.2f} s, nlpsol call "
              f"{r['solve_s']:.2f} s (Ipopt {r['ipopt_s']} s, function evaluations {r['function_evaluations_s']} s, "
              f"linear solves {r['linear_solves_cpu_s']} s CPU)")
        print(f"          {'valid' if r['valid'] else 'INVALID'}: corrected fuel {r['fuel_corrected_g']:.4f} g, SOE model "
              f"error {r['soe_model_error']:.1e}, bound violation {r['soe_bound_violation']:.1e}")
        print(f"          presolve: {r['presolve']}; path rows: {r['path_rows']}; {r['nlp_constraints']} NLP rows")
    if "ratios_previous" in out:
        print(f"ratios previous / this: wall {out['ratios_previous']['wall_s']:.2f}, "
              f"CPU {out['ratios_previous']['cpu_s']:.2f}")
    if "ratios" in out:
        print(f"ratios baseline / this: wall {out['ratios']['wall_s']:.2f}, CPU {out['ratios']['cpu_s']:.2f}")
    if "scaling" in out:
        sc = out["scaling"]
        print(f"scaling over {sc['steps']} steps: CPU n^{sc['cpu_exponent'][0]:.2f} (R^2 {sc['cpu_exponent'][1]:.3f}), "
              f"wall n^{sc['wall_exponent'][0]:.2f}, CPU per iteration n^{sc['cpu_per_iteration_exponent'][0]:.2f}; "
              f"iterations {[pt['iterations'] for pt in sc['points']]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
