"""Benchmark: fatrop (the structure-exploiting interior-point solver in CasADi's wheel) against Ipopt
with MUMPS on the same stage-wise NLP of the EcoCAR's charge-sustaining collocation (issue 15's hint).

Run from the repository root::

    NUMBA_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python bench/bench_fatrop.py [--laps 1 4] [--runs 2] [--json]

The NLP is the trapezoidal transcription of hevoc's collocation (exact here: the rates do not
depend on the SOE), written in the stage order fatrop's ``structure_detection="auto"`` needs:
variables ``x_0, u_0, [b_0], x_1, u_1, ...`` (SOE, storage power in kW, the brake power of a
braking step), rows per stage ``x_{k+1} - x_k - D inc_k`` (the gap-closing row with coefficient 1 on
``x_{k+1}``, the state being ``D zeta``, ``D`` hevoc's defect scale, so the state is O(1e4)) and the
genset row of a braking step; the objective hevoc's, divided by its scale. Both solvers get the
same NLP (CasADi's MX graph of the mapped stage Function, its derivatives by CasADi), the same
start (hevoc's constant-power guess, no multipliers) and tolerance 1e-10; Ipopt with hevoc's options
(adaptive barrier, MUMPS with AMD ordering). Timed: the solve call (wall, CPU), iterations, and each
solver's own linear-algebra time: fatrop's ``compute_sd_time`` (its search directions) and Ipopt's
``PDSystemSolverTotal`` (CPU, from ``print_timing_statistics``). Both must reach the UDDS optimum
(845.41496 g per lap).

Measured (2 cores shared with other work, load ~3.5; ``--laps 1 4 --runs 2``, the faster run):

    laps  stages  solver  iterations  solve CPU s  linear algebra s
       1    1369  ipopt           13        0.190             0.046 (CPU)
       1    1369  fatrop          20        0.336             0.182 (wall)
       4    5476  ipopt           13        0.755             0.205 (CPU)
       4    5476  fatrop          20        1.222             0.539 (wall)

fatrop reports its search-direction time as wall time, Ipopt its linear solves as CPU time; on
the solve's CPU time Ipopt is 1.6-1.8x faster, with fewer iterations. With one state and one or
two controls per stage, fatrop's Riccati recursion on tiny dense blocks costs more per stage
(~5 us) than MUMPS's sparse factorization of the banded KKT system, so Ipopt stays hevoc's solver.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time

import casadi as ca
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _machine  # noqa: E402

import hevoc  # noqa: E402
from hevoc.collocation import IPOPT_DEFAULTS  # noqa: E402
from hevoc.collocation.base import objective_scale  # noqa: E402
from hevoc.collocation.rows import KW  # noqa: E402
from hevoc.collocation.transcriptions import make_transcription  # noqa: E402
from hevoc.guess import constant_power_guess  # noqa: E402
from hevoc.problem import row  # noqa: E402

UDDS_FUEL_G = 845.41496


def stage_nlp(p):
    """The stage-ordered NLP, its bounds, start, row kinds (equality or not) and objective scale."""
    N = p.n_steps
    tr = make_transcription(p, "trapezoidal")
    if p.structure.rates_depend_on_soe:
        raise SystemExit("bench_fatrop: the explicit stage form needs rates that do not depend on the SOE")
    f_int = tr.interval_function()
    u_guess, z_guess = constant_power_guess(p)
    Js = objective_scale(p, u_guess)
    D = tr.D
    kb = p.brake_steps
    nb = kb.size
    braking = np.zeros(N, bool)
    braking[kb] = True
    per_stage = 2 + braking.astype(int)
    off = np.concatenate([[0], np.cumsum(per_stage)])
    nv = off[-1] + 1
    ix = np.concatenate([off[:-1], [off[-1]]])
    iu = off[:-1] + 1
    ib = off[:-1][braking] + 2
    V = ca.MX.sym("v", nv)
    X, U, B = V[ix.tolist()], V[iu.tolist()], V[ib.tolist()]
    bus = ca.MX(ca.DM(row(p.P_bus_W)))
    if nb:
        pick = ca.DM.triplet(list(range(nb)), kb.tolist(), ca.DM.ones(nb), nb, N)
        bus = bus + KW * ca.mtimes(B.T, pick)
    xs, us, bs, ts, hs = (ca.SX.sym(k) for k in ("x", "u", "bus", "t", "h"))
    es = ca.SX.sym("exo", p.exogenous().shape[0])
    inc, cost, _ = f_int(xs / D, xs / D, us, bs, ts, hs, es)  # explicit: the rates do not read the SOE
    stage = ca.Function("stage", [xs, us, bs, ts, hs, es], [D * inc, cost / Js])
    incs, costs = stage.map(N)(X[:-1].T, U.T, bus, row(p.t_s[:-1]), row(p.h_s), p.exogenous())
    dyn = (X[1:].T - X[:-1].T - incs).T
    gen = ca.DM(p.P_bus_W[kb] / KW) + B - U[kb.tolist()] if nb else ca.MX(0, 1)
    rows_per = 1 + braking.astype(int)
    roff = np.concatenate([[0], np.cumsum(rows_per)])
    src = np.empty(roff[-1], int)
    src[roff[:-1]] = np.arange(N)
    src[roff[:-1][braking] + 1] = N + np.arange(nb)
    g = ca.vertcat(dyn, gen)[src.tolist()]
    equality = np.zeros(roff[-1], bool)
    equality[roff[:-1]] = True
    lbg, ubg = np.zeros(roff[-1]), np.zeros(roff[-1])
    lbg[roff[:-1][braking] + 1] = p.model.genset.power_min_W / KW
    ubg[roff[:-1][braking] + 1] = p.P_gen_max_W[kb] / KW
    J = ca.sum2(costs) + p.functions()["terminal"](X[-1] / D) / Js
    lbx, ubx, x0 = np.zeros(nv), np.zeros(nv), np.zeros(nv)
    lbx[ix], ubx[ix], x0[ix] = D * p.zeta_min, D * p.zeta_max, D * z_guess
    lbx[iu], ubx[iu] = p.P_lo_W / KW, p.P_hi_W / KW
    x0[iu] = np.clip(u_guess, p.P_lo_W, p.P_hi_W) / KW
    ubx[ib] = p.brake_max_W[kb] / KW
    lbx[0] = ubx[0] = D * p.zeta_initial
    if p.formulation.final_soe == "fixed":
        lbx[ix[-1]] = ubx[ix[-1]] = D * p.zeta_initial
    bounds = dict(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    return {"x": V, "f": J, "g": g}, bounds, equality, Js


def grab(pattern, text):
    hit = re.search(pattern, text)
    return float(hit.group(1)) if hit else None


def run(solver_name, nlp, bounds, equality, Js, runs):
    if solver_name == "fatrop":
        opts = {"structure_detection": "auto", "equality": equality.tolist(), "print_time": False,
                "error_on_fail": False, "fatrop": {"tol": 1e-10, "print_level": 0}}
    else:
        ipopt = dict(IPOPT_DEFAULTS, print_level=3, print_timing_statistics="yes")
        opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
    t = time.process_time()
    solver = ca.nlpsol("s", solver_name, nlp, opts)
    setup = time.process_time() - t
    out = []
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        with _machine.captured_stdout() as log:
            res = solver(**bounds)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        st = solver.stats()
        r = {"wall_s": wall, "cpu_s": cpu, "iterations": int(st["iter_count"]), "status": str(st["return_status"]),
             "objective_g": float(res["f"]) * Js, "setup_cpu_s": setup}
        if solver_name == "fatrop":
            r["linear_algebra_s"] = float(st["fatrop"]["compute_sd_time"])
        else:
            r["linear_algebra_s"] = grab(r"PDSystemSolverTotal\.*:\s*([0-9.eE+-]+)", log["text"])
        r["linear_algebra_per_iteration_ms"] = 1e3 * r["linear_algebra_s"] / max(r["iterations"], 1)
        out.append(r)
    return min(out, key=lambda r: r["cpu_s"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laps", type=int, nargs="+", default=[1, 4], help="UDDS laps (default 1 4)")
    ap.add_argument("--runs", type=int, default=2, help="solves per case; the fastest (CPU) is reported")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    result = {"machine": _machine.basic_info(), "cases": []}
    failures = []
    for laps in args.laps:
        p = hevoc.load_problem("ecocar_phev", cycle=["udds"] * laps, mode="cs")
        nlp, bounds, equality, Js = stage_nlp(p)
        for name in ("ipopt", "fatrop"):
            print(f"UDDS x {laps}: {name}", file=sys.stderr, flush=True)
            r = dict(run(name, nlp, bounds, equality, Js, args.runs), solver=name, laps=laps, stages=p.n_steps)
            result["cases"].append(r)
            if abs(r["objective_g"] / laps - UDDS_FUEL_G) > 1e-3:
                failures.append(f"{name} UDDS x {laps}: {r['objective_g'] / laps:.6f} g per lap")
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(f"{'laps':>5}{'stages':>8}  {'solver':8}{'iter':>6}{'wall s':>9}{'cpu s':>9}{'lin. alg. s':>13}"
              f"{'per iter ms':>13}{'g per lap':>13}")
        for r in result["cases"]:
            print(f"{r['laps']:>5}{r['stages']:>8}  {r['solver']:8}{r['iterations']:>6}{r['wall_s']:>9.3f}"
                  f"{r['cpu_s']:>9.3f}{r['linear_algebra_s']:>13.3f}{r['linear_algebra_per_iteration_ms']:>13.2f}"
                  f"{r['objective_g'] / r['laps']:>13.5f}")
    for f in failures:
        print(f"bench_fatrop: FAILED: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
