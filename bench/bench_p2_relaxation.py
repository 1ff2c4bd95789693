"""Benchmark: the P2's relaxed collocation (issue 16, collocation (b)) against the fixed-schedule
collocation (a) on the same cycle, in one process.

Run from the repository root::

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/bench_p2_relaxation.py [--steps N] [--start best|dp|pmp] [--json]

The problem: the data's UDDS trace (its first ``--steps`` samples; all 1370 by default), mode
``cs``. First the baseline, :func:`hevoc.ocp.parallel.schedule_collocation` on DP's schedule (DP
at the data's grids; it compiles nothing), then :func:`hevoc.ocp.parallel.relaxed_collocation`
(DP, PMP where ``--start`` asks for it, the relaxation: its NLP compiled to C where it is large,
Ipopt, sum-up rounding, the final solve). Printed: wall time (``time.perf_counter``) and process
CPU time (``time.process_time``) of each, their ratio, the relaxation's own split (build and
compile, Ipopt), the lower bound, the rounded solution, the gap and the bound's status. PMP's numba
kernels compile on their first use in the process (about 90 s of CPU): that is part of the
relaxation's time with ``--start best`` or ``pmp``.
"""

from __future__ import annotations

import argparse
import json
import sys

sys.path.insert(0, __file__.rsplit("/", 1)[0])

from _machine import basic_info, p2_problem, timed  # noqa: E402


def main(argv=None) -> int:
    from hevoc.ocp.parallel import relaxed_collocation, schedule_collocation

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="the first N samples of the trace (default: all)")
    ap.add_argument("--start", default="best", help="best, dp or pmp (relaxed_collocation's start)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    ocp = p2_problem(args.steps)
    base, bw, bc = timed(lambda: schedule_collocation(ocp, schedule="dp"))
    sol, rw, rc = timed(lambda: relaxed_collocation(ocp, start=args.start))
    rel = sol.diagnostics["relaxation"]
    out = {"machine": basic_info(), "steps": ocp.n_steps, "start": args.start,
           "schedule_collocation": {"wall_s": bw, "cpu_s": bc, "fuel_g": base.fuel_g},
           "relaxed_collocation": {"wall_s": rw, "cpu_s": rc, "fuel_g": sol.fuel_g, "zeta_final": sol.zeta_final,
                                   "lower_bound_g": sol.lower_bound_g, "gap": sol.gap,
                                   "bound_status": sol.bound_status, "started_from": rel["started_from"],
                                   "relaxation_build_s": rel["build_s"], "relaxation_ipopt_s": rel["ipopt_s"],
                                   "relaxation_iterations": rel["iterations"], "pairs": rel["pairs"],
                                   "compiled": rel["compiled"]},
           "ratio_wall": rw / bw, "ratio_cpu": rc / bc}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"P2 UDDS cs, {ocp.n_steps} steps; {out['machine']}")
    print(f"  schedule collocation (DP's schedule): {bw:8.1f} s wall {bc:8.1f} s CPU   fuel {base.fuel_g:.4f} g")
    print(f"  relaxed collocation (start {args.start}): {rw:8.1f} s wall {rc:8.1f} s CPU   fuel {sol.fuel_g:.4f} g, "
          f"lower bound {sol.lower_bound_g:.4f} g, gap {100 * sol.gap:.3f} %, {sol.bound_status}")
    print(f"    relaxation: {rel['pairs']} pairs, build+compile {rel['build_s']:.1f} s, Ipopt {rel['ipopt_s']:.1f} s "
          f"({rel['iterations']} iterations), started from {rel['started_from']}")
    print(f"  ratio relaxed / schedule: wall {rw / bw:.2f}, CPU {rc / bc:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
