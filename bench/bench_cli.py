"""Benchmark: whole-process times of the command line, as a user feels them.

Run from the repository root::

    .venv/bin/python bench/bench_cli.py [--repeat 7] [--method collocation dp pmp] [--against DIR] [--json]

Each case runs ``python -m hevoc solve problems/ecocar_phev.toml --cycle udds --mode cs --json
[--method M]`` as a fresh process ``--repeat`` times (after one untimed run that fills the
caches: bytecode, numba's on-disk kernels, the compiled C libraries) and reports the medians of

- the process's wall time (``time.perf_counter`` around ``subprocess.run``),
- its CPU time (user + system of the child, ``resource.getrusage(RUSAGE_CHILDREN)``),
- the ``wall_s`` the CLI reports (loading the problem and the first solve of the process),

and, as the baseline in the same run, ``python -c "import hevoc"`` and ``python -c pass``.
``PYTHONDONTWRITEBYTECODE`` is removed from the children's environment (a user's Python keeps
its bytecode); ``NUMBA_NUM_THREADS`` is passed on as set.

``--against DIR``: the same cases also with another checkout of hevoc (``PYTHONPATH=DIR``, run
from ``DIR``: e.g. a ``git worktree`` of an earlier commit), interleaved run by run with this one
so both see the same load, and the ratios of the medians (baseline / this).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import basic_info  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd: list[str], env: dict) -> tuple[float, float, str]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if run.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({run.returncode}): {run.stderr[-500:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, run.stdout


def _run_in(cmd, env, root):
    if root is None:
        return _run(cmd, env)
    env = dict(env, PYTHONPATH=str(root))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    run = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if run.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} in {root} failed ({run.returncode}): {run.stderr[-500:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), run.stdout


def _case(name: str, cmd: list[str], env: dict, repeat: int, solve: bool, roots=(None,)) -> list[dict]:
    for root in roots:
        _run_in(cmd, env, root)  # fills the caches
    runs = {root: ([], [], [], [None]) for root in roots}
    for _ in range(repeat):
        for root in roots:  # interleaved: every checkout sees the same load
            wall, cpu, out = _run_in(cmd, env, root)
            walls, cpus, inner, fuel = runs[root]
            walls.append(wall)
            cpus.append(cpu)
            if solve:
                d = json.loads(out)
                inner.append(d["wall_s"])
                fuel[0] = d["fuel_g"]
    rows = []
    for root in roots:
        walls, cpus, inner, fuel = runs[root]
        row = {"case": name, "checkout": "this" if root is None else str(root), "command": " ".join(cmd[1:]),
               "runs": repeat, "process_wall_s": statistics.median(walls), "process_cpu_s": statistics.median(cpus),
               "process_wall_min_s": min(walls)}
        if solve:
            row.update(wall_s=statistics.median(inner), wall_s_min=min(inner), fuel_g=fuel[0])
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--method", nargs="*", default=["collocation", "dp", "pmp"])
    ap.add_argument("--against", type=Path, default=None, help="another checkout of hevoc to compare with")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(ROOT)
    roots = (None,) if args.against is None else (args.against.resolve(), None)
    py = sys.executable
    rows = _case("python -c pass", [py, "-c", "pass"], env, args.repeat, False)
    rows += _case("import hevoc", [py, "-c", "import hevoc"], env, args.repeat, False, roots)
    base = [py, "-m", "hevoc", "solve", "problems/ecocar_phev.toml", "--cycle", "udds", "--mode", "cs", "--json"]
    for m in args.method:
        rows += _case(f"solve {m}", base + ([] if m == "collocation" else ["--method", m]), env, args.repeat, True,
                      roots)
    out = {"machine": basic_info(), "load_1min": os.getloadavg()[0], "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"load average {out['load_1min']:.2f}; medians of {args.repeat} runs")
    for r in rows:
        extra = f"   wall_s {r['wall_s']:.3f} s (min {r['wall_s_min']:.3f}), fuel {r['fuel_g']:.4f} g" if "wall_s" in r else ""
        who = "" if args.against is None else ("  baseline" if r["checkout"] != "this" else "  this    ")
        print(f"{r['case']:18s}{who} process {r['process_wall_s']:.3f} s wall (min {r['process_wall_min_s']:.3f}), "
              f"{r['process_cpu_s']:.3f} s CPU{extra}")
    if args.against is not None:
        print("ratios baseline / this (medians):")
        for base_row, this in zip(rows[1::2], rows[2::2]):
            ratio = [f"process wall {base_row['process_wall_s'] / this['process_wall_s']:.2f}x",
                     f"CPU {base_row['process_cpu_s'] / this['process_cpu_s']:.2f}x"]
            if "wall_s" in this:
                ratio.append(f"wall_s {base_row['wall_s'] / this['wall_s']:.2f}x")
            print(f"  {this['case']:18s} " + ", ".join(ratio))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
