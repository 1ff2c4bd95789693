"""Benchmark: hevoc's trapezoidal collocation against the same NLP written in GEKKO.

Run from the repository root::

    PYTHONPATH=. .venv/bin/python bench/bench_collocation.py
    PYTHONPATH=. .venv/bin/python bench/bench_collocation.py --repeat 9 --gekko-repeat 3 --json

What is measured, all in one process, with ``time.perf_counter``:

1. hevoc, UDDS charge-sustaining: ``hevoc.load_problem("ecocar_phev", cycle="udds",
   mode="cs")`` followed by ``hevoc.solve(problem)`` (defaults: trapezoidal collocation,
   Ipopt with MUMPS, tol 1e-10), timed from before ``load_problem`` to after ``solve``.
   The first run of the process is timed and reported on its own as the *cold* run (it
   pays for loading Ipopt's shared library); it is not part of the statistics. Then
   ``--repeat`` runs give the median and the minimum.
2. hevoc, plug-in composite: ``cycle=["udds", "hwfet", "us06"] * 2``, ``mode="cd"``,
   timed the same way over ``max(1, repeat // 2)`` runs (after the warm-up of 1).
3. GEKKO (``remote=False``, its bundled APMonitor + IPOPT), the identical NLP of 1:
   the inputs are taken from the hevoc problem object, so both solve the same numbers.
   Timed from ``GEKKO(...)`` to the return of ``m.solve()`` (model build in Python,
   APM model file, APM's parsing and IPOPT), over ``--gekko-repeat`` runs; not preceded
   by a warm-up run. ``load_problem`` (the data) is *not* in GEKKO's time, while it is in
   hevoc's, so if anything the ratio favours GEKKO. The temp directory is removed by
   ``m.cleanup()`` after each run (not timed). The objective is one ``m.Minimize`` term per
   step (APM minimizes their sum), which gives exactly hevoc's variables and constraints;
   ``--gekko-objective sum`` uses ``m.Minimize(m.sum(...))`` instead, for which GEKKO adds
   an intermediate variable and equation per term (a larger NLP, slower to parse).
   Starting points: hevoc's default (``start="pmp"``) is a constant storage power meeting the
   final SOE, with multipliers of the constant co-state it implies; for this problem that guess
   is already the optimum (PMP structure) and Ipopt verifies it in 1 iteration. GEKKO starts
   from zeta = zeta_initial and u = 0 clipped to the bounds. For a like-for-like solver
   comparison, hevoc is also timed from that same point (``start="zero"``); both ratios are
   printed, and iteration counts are reported.

4. (``--day``) A day of driving, ``cycle=["udds"] * n`` for n in ``--day-repeats`` (default 2, 5, 11,
   22: 2,738 to 30,118 steps), mode "cs", each after one untimed warm-up of its size (the compiled NLP
   kernels are loaded once per process), ``--day-runs`` timed runs (median): wall and CPU time
   (``time.process_time``, the figure to compare on a shared machine), Ipopt's iterations, and the
   exponent ``b`` of ``time ~ a n^b`` by least squares on log-log (wall and CPU). The day's fuel
   must be n times the UDDS optimum (a constant co-state: the same policy on every lap); the script
   fails otherwise (``--tolerance-g`` per lap).

GEKKO is not a dependency of hevoc: ``bash scripts/setup.sh --bench`` installs it into ``.venv``
(``requirements/bench.txt``). To leave the project's environment untouched instead, install it in a
throwaway venv without the system site packages, with ``--no-deps`` (its one dependency, numpy,
comes from the project's environment), and put that venv's site-packages on the path after the
repository (how the figures of issue 15 were measured)::

    python -m venv /tmp/gekko-venv && /tmp/gekko-venv/bin/pip install --no-deps gekko
    PYTHONPATH=.:/tmp/gekko-venv/lib/python3.11/site-packages .venv/bin/python bench/bench_collocation.py --gekko-repeat 3

The NLP (piecewise-constant storage power per 1 s step; the trapezoidal rule is exact
here because the SOE rate does not depend on zeta): variables zeta_0..zeta_N in
[zeta_min, zeta_max] with zeta_0 = zeta_N = zeta_initial, and u_k = P_k / 1000 (kW) in
[P_lo_k, P_hi_k] / 1000; for k = 0..N-1 the scaled defect

    D (zeta_{k+1} - zeta_k) + D h_k V I_k / E = 0,   I_k = 2 P_k / (V + sqrt(V^2 - 4 R P_k)),

with D = E / (1000 mean(h)) (hevoc's defect scale, = E/1000 for 1 s steps), and the
objective sum_k h_k (m0 + m1 (P_bus_k - P_k)) / J_scale, J_scale = hevoc's objective
scale (0.1 here). Optimum: about 845.41 g of fuel; the script exits non-zero if the two
optima differ by more than ``--tolerance-g`` (0.05 g).

The headline ratio is GEKKO median / hevoc UDDS median (end to end). A second ratio,
labelled "solver only", compares Ipopt's own "Total seconds in IPOPT" from the APM log
with the wall time of hevoc's ``nlpsol`` call (``Solution.solve_s``); the two include
their own function evaluations (CasADi's generated code versus APM's) and differ in the
linear solver (hevoc: MUMPS; GEKKO's IPOPT reports its own, printed below).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import io
import json
import os
import re
import statistics
import sys
import time

import casadi as ca
import numpy as np

import hevoc

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import basic_info  # noqa: E402

try:
    import gekko
    from gekko import GEKKO
except ImportError:  # GEKKO is only needed for part 3
    gekko = None

PROBLEM = "ecocar_phev"
CS_CYCLE = "udds"
COMPOSITE = ["udds", "hwfet", "us06"] * 2
KW = 1000.0  # the NLP's power unit, as in hevoc.collocation


def log(msg: str) -> None:
    """Progress on stderr, so that stdout holds only the table (or the JSON)."""
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# hevoc
# ----------------------------------------------------------------------------------------------
def run_hevoc(cycle, mode: str, start: str = "pmp") -> dict:
    """One end-to-end run: load_problem + solve, timed; with the solution's own figures.

    ``start="pmp"`` is hevoc's default starting point; ``start="zero"`` starts, like GEKKO here,
    from zero storage power and a constant SOE (the like-for-like solver comparison).
    """
    gc.collect()  # outside the timed region, so a collection of earlier garbage is not billed
    t0, c0 = time.perf_counter(), time.process_time()
    problem = hevoc.load_problem(PROBLEM, cycle=cycle, mode=mode)
    sol = hevoc.solve(problem, start=start)
    t1, c1 = time.perf_counter(), time.process_time()
    s = {**sol.scalars, **sol.diagnostics}  # common figures and the method's own
    return {
        "wall_s": t1 - t0,
        "cpu_s": c1 - c0,
        "lambda0_g": float(s["lambda0_g"]),
        "n_steps": int(problem.n_steps),
        "status": s["status"],
        "iterations": int(s["iterations"]),
        "fuel_g": float(s["fuel_g"]),
        "cost_g": float(s["cost_g"]),
        "zeta_final": float(s["zeta_final"]),
        "objective_scale": float(s["objective_scale"]),
        "nlp_variables": int(s["nlp_variables"]),
        "nlp_constraints": int(s["nlp_constraints"]),
        # hevoc's own split of the wall time: problem build, NLP build, nlpsol call
        "build_s": float(s["build_s"]),
        "transcription_s": float(s["transcription_s"]),
        "solve_s": float(s["solve_s"]),
    }


def summarize(runs: list[dict]) -> dict:
    """Median and min of the wall time (and medians of hevoc's split) over runs."""
    walls = [r["wall_s"] for r in runs]
    out = {
        "runs": len(runs),
        "median_s": statistics.median(walls),
        "min_s": min(walls),
        "max_s": max(walls),
        "all_s": walls,
    }
    for key in ("cpu_s", "build_s", "transcription_s", "solve_s", "ipopt_s", "model_s", "solve_call_s"):
        vals = [r[key] for r in runs if r.get(key) is not None]
        if vals:
            out[f"median_{key}"] = statistics.median(vals)
    return out


# ----------------------------------------------------------------------------------------------
# GEKKO: the same NLP
# ----------------------------------------------------------------------------------------------
def nlp_data(problem, objective_scale: float) -> dict:
    """Every number of the NLP, read from the hevoc problem object."""
    ress, genset = problem.model.ress, problem.model.genset
    if ress.voc_depends_on_soe or problem.soe_dependent_bounds:
        raise SystemExit("bench: the GEKKO model assumes a constant V_oc and fixed power bounds")
    h = np.asarray(problem.h_s, float)
    E = float(problem.model.energy_J)
    return {
        "N": int(problem.n_steps),
        "h": h,
        "P_bus": np.asarray(problem.P_bus_W, float),
        "lo": np.asarray(problem.P_lo_W, float),
        "hi": np.asarray(problem.P_hi_W, float),
        # friction-brake variables at the regenerating steps, as in hevoc's NLP
        "brake_steps": np.asarray(problem.brake_steps, int),
        "brake_max": np.asarray(problem.brake_max_W[problem.brake_steps], float),
        "gen_min": float(genset.power_min_W),
        "gen_max": float(genset.power_max_W),
        "zeta_min": float(problem.zeta_min),
        "zeta_max": float(problem.zeta_max),
        "zeta0": float(problem.zeta_initial),
        "V": float(ress.voc_nominal_V),
        "R": float(ress.resistance_ohm),
        "E": E,
        "m0": float(genset.m0_gps),
        "m1": float(genset.m1_gpJ),
        "D": E / (KW * float(np.mean(h))),  # hevoc's defect scale
        "J_scale": float(objective_scale),  # hevoc's objective scale
    }


def run_gekko(d: dict, tol: float, objective: str) -> dict:
    """Build and solve the NLP in GEKKO (IMODE 3, IPOPT); timed from GEKKO() to after m.solve()."""
    N, h, bus = d["N"], d["h"], d["P_bus"]
    V, R, E, D, Js = d["V"], d["R"], d["E"], d["D"], d["J_scale"]
    z0 = d["zeta0"]
    gc.collect()
    t0 = time.perf_counter()
    m = GEKKO(remote=False)
    try:
        # zeta_0..zeta_N, both ends fixed to zeta_initial
        z = m.Array(m.Var, N + 1, value=z0, lb=d["zeta_min"], ub=d["zeta_max"])
        z[0].LOWER = z[0].UPPER = z0
        z[N].LOWER = z[N].UPPER = z0
        # u_k = P_k / 1000 with per-step bounds; start at the bound-clipped zero power
        u = m.Array(m.Var, N)
        for k in range(N):
            u[k].LOWER = d["lo"][k] / KW
            u[k].UPPER = d["hi"][k] / KW
            u[k].VALUE = min(max(0.0, d["lo"][k] / KW), d["hi"][k] / KW)
        # b_k (kW): brake power at the regenerating steps, 0 <= b_k <= brake_max_k, with the genset
        # limits gen_min <= P_bus_k + b_k - P_k <= gen_max as inequality constraints
        kb = d["brake_steps"]
        b = m.Array(m.Var, kb.size, value=0.0, lb=0.0) if kb.size else []
        for j in range(kb.size):
            b[j].UPPER = d["brake_max"][j] / KW
        brake = {int(k): b[j] for j, k in enumerate(kb)}
        eqs = []
        for k in range(N):
            P = KW * u[k]
            I = 2 * P / (V + m.sqrt(V**2 - 4 * R * P))
            eqs.append(D * (z[k + 1] - z[k]) + D * h[k] * V * I / E == 0)
        for k, bk in brake.items():
            gen = (bus[k] + KW * bk - KW * u[k]) / KW
            eqs.append(gen >= d["gen_min"] / KW)
            eqs.append(gen <= d["gen_max"] / KW)
        m.Equations(eqs)
        terms = [h[k] * (d["m0"] + d["m1"] * (bus[k] + (KW * brake[k] if k in brake else 0.0) - KW * u[k])) / Js
                 for k in range(N)]
        if objective == "terms":
            # one objective term per step; APM minimizes their sum. Same variables and
            # constraints as hevoc's NLP.
            for term in terms:
                m.Minimize(term)
        else:
            # m.sum: GEKKO adds an intermediate variable per term (a larger NLP)
            m.Minimize(m.sum(terms))
        m.options.IMODE = 3  # steady-state optimization
        m.options.SOLVER = 3  # IPOPT
        m.options.OTOL = tol
        m.options.RTOL = tol
        t1 = time.perf_counter()
        # disp=True only makes GEKKO print the APM log it has already captured from the
        # subprocess; it goes to a buffer, from which Ipopt's figures are read.
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            m.solve(disp=True)
        t2 = time.perf_counter()
        zeta = np.array([v.value[0] for v in z])
        P_W = KW * np.array([v.value[0] for v in u])
        B_W = np.zeros(N)
        for k, bk in brake.items():
            B_W[k] = KW * bk.value[0]
        text = buf.getvalue()
        app_status = int(m.options.APPSTATUS)
        objfcn = float(m.options.OBJFCNVAL)
        apm_solvetime = float(m.options.SOLVETIME)
    finally:
        m.cleanup()  # remove GEKKO's temp directory

    def grab(pattern, cast):
        hit = re.search(pattern, text)
        return cast(hit.group(1)) if hit else None

    # independent check of GEKKO's point, in numpy: fuel and the unscaled SOE defects
    I = 2 * P_W / (V + np.sqrt(V**2 - 4 * R * P_W))
    defect = zeta[1:] - zeta[:-1] + h * V * I / E
    return {
        "wall_s": t2 - t0,
        "model_s": t1 - t0,  # Python-side model construction
        "solve_call_s": t2 - t1,  # m.solve(): APM file, APM subprocess (parse + IPOPT), results
        "apm_solvetime_s": apm_solvetime,
        "ipopt_s": grab(r"Total seconds in IPOPT\s*=\s*([0-9.eE+-]+)", float),
        "iterations": grab(r"Number of Iterations\.*:\s*(\d+)", int),
        "linear_solver": grab(r"running with linear solver (\w+)", str),
        "ipopt_version": grab(r"This is Ipopt version ([\w.]+)", str),
        "nlp_variables": grab(r"Total number of variables\.*:\s*(\d+)", int),
        "nlp_constraints": grab(r"Total number of equality constraints\.*:\s*(\d+)", int),
        "app_status": app_status,
        "objective_g": objfcn * Js,  # GEKKO's objective, unscaled
        "fuel_g": float(np.sum(h * (d["m0"] + d["m1"] * (bus + B_W - P_W)))),  # recomputed from its u, b
        "zeta_final": float(zeta[-1]),
        "max_soe_defect": float(np.max(np.abs(defect))),
        "max_bound_violation_W": float(max(np.max(d["lo"] - P_W), np.max(P_W - d["hi"]), 0.0)),
    }


# ----------------------------------------------------------------------------------------------
# a day of driving: the scaling with the horizon
# ----------------------------------------------------------------------------------------------
def fit_exponent(ns, ts) -> tuple[float, float]:
    """``b`` and ``R^2`` of ``t ~ a n^b`` by least squares on log-log."""
    x, y = np.log(np.asarray(ns, float)), np.log(np.asarray(ts, float))
    b, a = np.polyfit(x, y, 1)
    r2 = 1 - np.sum((y - (a + b * x)) ** 2) / np.sum((y - y.mean()) ** 2)
    return float(b), float(r2)


def run_day(repeats: list[int], runs: int, udds_fuel_g: float, tolerance_g: float) -> tuple[dict, list[str]]:
    """UDDS x n for n in ``repeats``: median wall and CPU time of ``runs`` runs after a warm-up of the
    size; the scaling exponents; the check fuel = n x the UDDS optimum."""
    points, failures = [], []
    for n in repeats:
        log(f"day: UDDS x {n}: warm-up + {runs} runs")
        run_hevoc([CS_CYCLE] * n, "cs")
        rs = [run_hevoc([CS_CYCLE] * n, "cs") for _ in range(runs)]
        st = summarize(rs)
        last = rs[-1]
        points.append({"laps": n, "n_steps": last["n_steps"], "median_s": st["median_s"], "min_s": st["min_s"],
                       "median_cpu_s": st["median_cpu_s"], "iterations": last["iterations"],
                       "status": last["status"], "fuel_g": last["fuel_g"], "fuel_per_lap_g": last["fuel_g"] / n,
                       "lambda0_g": last["lambda0_g"], "median_transcription_s": st["median_transcription_s"],
                       "median_solve_s": st["median_solve_s"]})
        if last["status"] != "Solve_Succeeded":
            failures.append(f"day UDDS x {n}: status {last['status']}")
        if abs(last["fuel_g"] / n - udds_fuel_g) > tolerance_g:
            failures.append(f"day UDDS x {n}: {last['fuel_g'] / n:.5f} g per lap, UDDS alone {udds_fuel_g:.5f} g")
    ns = [pt["n_steps"] for pt in points]
    out = {"points": points}
    if len(points) >= 2:
        out["wall_exponent"], out["wall_r2"] = fit_exponent(ns, [pt["median_s"] for pt in points])
        out["cpu_exponent"], out["cpu_r2"] = fit_exponent(ns, [pt["median_cpu_s"] for pt in points])
    return out, failures


def print_day(day: dict) -> None:
    print()
    print("4. a day of driving (UDDS x n, cs): median of the timed runs")
    print(f"  {'laps':>5}{'steps':>8}{'wall ms':>10}{'cpu ms':>10}{'NLP ms':>9}{'nlpsol ms':>11}{'iter':>6}"
          f"{'g per lap':>12}{'lambda0 g':>12}")
    for pt in day["points"]:
        print(f"  {pt['laps']:>5}{pt['n_steps']:>8}{1e3 * pt['median_s']:>10.1f}{1e3 * pt['median_cpu_s']:>10.1f}"
              f"{1e3 * pt['median_transcription_s']:>9.1f}{1e3 * pt['median_solve_s']:>11.1f}{pt['iterations']:>6}"
              f"{pt['fuel_per_lap_g']:>12.5f}{pt['lambda0_g']:>12.4f}")
    if "wall_exponent" in day:
        print(f"  time ~ n^b: wall b = {day['wall_exponent']:.3f} (R^2 {day['wall_r2']:.3f}), "
              f"cpu b = {day['cpu_exponent']:.3f} (R^2 {day['cpu_r2']:.3f})")


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------
def machine_info() -> dict:
    return {
        **basic_info(),
        "numpy": np.__version__,
        "casadi": ca.__version__,
        "gekko": getattr(gekko, "__version__", None) if gekko else None,
        "hevoc": hevoc.__version__,
    }


def print_table(r: dict) -> None:
    def ms(x):
        return "-" if x is None else f"{1e3 * x:9.1f}"

    cs, comp, g = r["hevoc_udds_cs"], r["hevoc_composite_cd"], r.get("gekko_udds_cs")
    z = r["hevoc_udds_cs_zero_start"]
    mi = r["machine"]
    print(f"hevoc collocation benchmark  ({PROBLEM})")
    print(f"  {mi['platform']}, {mi['cpu_count']} CPUs, {mi['cpu']}")
    print(f"  python {mi['python']}, casadi {mi['casadi']}, gekko {mi['gekko']}, hevoc {mi['hevoc']}")
    print()
    print("end to end, ms (hevoc: load_problem + solve; GEKKO: model build + m.solve)")
    print(f"  {'case':<34}{'runs':>5}{'first*':>10}{'median':>10}{'min':>10}{'max':>10}{'cpu**':>10}")
    rows = [
        (f"hevoc UDDS cs ({cs['n_steps']} steps)", cs),
        ("hevoc UDDS cs, start='zero'", z),
        (f"hevoc composite cd ({comp['n_steps']} steps)", comp),
    ]
    if g:
        rows.append((f"GEKKO UDDS cs, '{g['objective_form']}'", g))
    for name, x in rows:
        st = x["stats"]
        print(f"  {name:<34}{st['runs']:>5}{ms(x.get('cold_s', x.get('first_run_s'))):>10}{ms(st['median_s']):>10}"
              f"{ms(st['min_s']):>10}{ms(st['max_s']):>10}{ms(st.get('median_cpu_s')):>10}")
    print("  * first run of the case, not in the statistics; for hevoc UDDS it is the cold run of the")
    print("    process (first nlpsol, loads Ipopt). GEKKO has no warm-up: all its runs are in the statistics.")
    print("  ** median CPU time of this process (time.process_time); GEKKO's runs in a subprocess: not counted")
    print()
    print("where the time goes, medians in ms")
    for name, x in rows[:3]:
        st = x["stats"]
        print(f"  {name:<34} problem {ms(st['median_build_s'])}  NLP build {ms(st['median_transcription_s'])}"
              f"  nlpsol call {ms(st['median_solve_s'])}  ({x['iterations']} iterations)")
    if g:
        st = g["stats"]
        print(f"  {'GEKKO UDDS cs':<34} model   {ms(st['median_model_s'])}  m.solve() {ms(st['median_solve_call_s'])}"
              f"  of which Ipopt {ms(st.get('median_ipopt_s'))}  ({g['iterations']} iterations,"
              f" {g['linear_solver']})")
    print()
    print("optimum, UDDS charge-sustaining (g of fuel)")
    print(f"  hevoc  fuel {cs['fuel_g']:.4f}   (status {cs['status']}, zeta_final {cs['zeta_final']:.6f},"
          f" {cs['nlp_variables']} vars incl. the 2 fixed end SOEs, {cs['nlp_constraints']} constraints)")
    if g:
        print(f"  GEKKO  objective x J_scale {g['objective_g']:.4f}   fuel from its u {g['fuel_g']:.4f}"
              f"   (APPSTATUS {g['app_status']}, zeta_final {g['zeta_final']:.6f},"
              f" {g['nlp_variables']} free vars, {g['nlp_constraints']} constraints)")
        print(f"  difference {r['checks']['fuel_difference_g']:+.2e} g; max |SOE defect| of GEKKO's point"
              f" {g['max_soe_defect']:.1e}")
    print(f"  composite cd: fuel {comp['fuel_g']:.2f} g, cost {comp['cost_g']:.2f} g-equivalent,"
          f" zeta_final {comp['zeta_final']:.4f} (status {comp['status']})")
    if g:
        print()
        print(f"ratio GEKKO / hevoc, UDDS cs, end to end (median / median): {r['ratios']['gekko_over_hevoc']:.2f}")
        print(f"  same, hevoc from GEKKO's starting point (start='zero'):     "
              f"{r['ratios']['gekko_over_hevoc_zero_start']:.2f}")
        so = r["ratios"].get("solver_only")
        if so is not None:
            print(f"ratio solver only (Ipopt's own seconds in APM / hevoc's nlpsol call): {so:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed hevoc UDDS runs (default 5)")
    ap.add_argument("--gekko-repeat", type=int, default=1, help="timed GEKKO runs (default 1; 0 skips GEKKO)")
    ap.add_argument("--gekko-tol", type=float, default=1e-10, help="GEKKO OTOL and RTOL (default 1e-10, hevoc's tol)")
    ap.add_argument("--gekko-objective", choices=("terms", "sum"), default="terms",
                    help="'terms': one m.Minimize per step (default, the same NLP as hevoc); "
                         "'sum': m.Minimize(m.sum(...)), which adds a variable per term")
    ap.add_argument("--tolerance-g", type=float, default=0.05,
                    help="fail if the two optima differ by more than this, g (default 0.05)")
    ap.add_argument("--day", action="store_true", help="part 4: a day of driving, the scaling with the horizon")
    ap.add_argument("--day-repeats", type=int, nargs="+", default=[2, 5, 11, 22],
                    help="UDDS laps of the day's points (default 2 5 11 22)")
    ap.add_argument("--day-runs", type=int, default=3, help="timed runs per day point (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)
    if args.repeat < 1 or args.gekko_repeat < 0:
        ap.error("--repeat must be >= 1 and --gekko-repeat >= 0")
    if args.gekko_repeat and gekko is None:
        ap.error("GEKKO is not installed (pip install gekko), or pass --gekko-repeat 0")

    # 1. hevoc, UDDS cs: the first run is the cold one (loads Ipopt), then the timed runs
    log(f"hevoc UDDS cs: cold run + {args.repeat} runs")
    cold = run_hevoc(CS_CYCLE, "cs")
    cs_runs = [run_hevoc(CS_CYCLE, "cs") for _ in range(args.repeat)]
    cs = dict(cs_runs[-1], cold_s=cold["wall_s"], stats=summarize(cs_runs))
    del cs["wall_s"]

    # 1b. hevoc, UDDS cs from GEKKO's starting point (like for like)
    log(f"hevoc UDDS cs, start='zero': {args.repeat} runs")
    z_runs = [run_hevoc(CS_CYCLE, "cs", start="zero") for _ in range(args.repeat)]
    zero = dict(z_runs[-1], stats=summarize(z_runs))
    del zero["wall_s"]

    # 2. hevoc, plug-in composite (one untimed warm-up of this size, then the timed runs)
    n_comp = max(1, args.repeat // 2)
    log(f"hevoc composite cd: warm-up + {n_comp} runs")
    comp_first = run_hevoc(COMPOSITE, "cd")
    comp_runs = [run_hevoc(COMPOSITE, "cd") for _ in range(n_comp)]
    comp = dict(comp_runs[-1], first_run_s=comp_first["wall_s"], stats=summarize(comp_runs))
    del comp["wall_s"]

    result = {
        "problem": PROBLEM,
        "machine": machine_info(),
        "options": vars(args),
        "hevoc_udds_cs": cs,
        "hevoc_composite_cd": comp,
        "hevoc_udds_cs_zero_start": zero,
        "ratios": {},
        "checks": {},
    }
    failures = [f"hevoc {name}: status {x['status']}"
                for name, x in (("udds cs", cs), ("udds cs zero start", zero), ("composite cd", comp))
                if x["status"] != "Solve_Succeeded"]

    # 3. GEKKO, the same NLP, inputs from the hevoc problem object
    if args.gekko_repeat:
        problem = hevoc.load_problem(PROBLEM, cycle=CS_CYCLE, mode="cs")
        data = nlp_data(problem, cs["objective_scale"])
        log(f"GEKKO UDDS cs: {args.gekko_repeat} run(s), N = {data['N']}")
        g_runs = [run_gekko(data, args.gekko_tol, args.gekko_objective) for _ in range(args.gekko_repeat)]
        g = dict(g_runs[-1], objective_form=args.gekko_objective, tol=args.gekko_tol, stats=summarize(g_runs))
        del g["wall_s"]
        result["gekko_udds_cs"] = g
        result["ratios"]["gekko_over_hevoc"] = g["stats"]["median_s"] / cs["stats"]["median_s"]
        result["ratios"]["gekko_over_hevoc_zero_start"] = g["stats"]["median_s"] / zero["stats"]["median_s"]
        if g["stats"].get("median_ipopt_s") is not None:
            result["ratios"]["solver_only"] = g["stats"]["median_ipopt_s"] / cs["stats"]["median_solve_s"]
        diff = g["objective_g"] - cs["fuel_g"]
        result["checks"] = {
            "fuel_difference_g": diff,
            "fuel_from_u_difference_g": g["fuel_g"] - cs["fuel_g"],
            "agree_to_0.01_g": abs(diff) <= 0.01,
            "tolerance_g": args.tolerance_g,
        }
        if any(r["app_status"] != 1 for r in g_runs):
            failures.append(f"GEKKO: APPSTATUS {[r['app_status'] for r in g_runs]} (1 = success)")
        for r in g_runs:
            if abs(r["objective_g"] - cs["fuel_g"]) > args.tolerance_g:
                failures.append(
                    f"GEKKO's optimum {r['objective_g']:.4f} g differs from hevoc's {cs['fuel_g']:.4f} g "
                    f"by more than {args.tolerance_g} g: the two NLPs are not the same"
                )
    # 4. a day of driving
    if args.day:
        result["day"], day_failures = run_day(args.day_repeats, args.day_runs, cs["fuel_g"], args.tolerance_g)
        failures += day_failures
    result["ok"] = not failures
    result["failures"] = failures

    if args.json:
        print(json.dumps(result, indent=2, default=float))
    else:
        print_table(result)
        if args.day:
            print_day(result["day"])
    for msg in failures:
        print(f"bench_collocation: FAILED: {msg}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
