"""Regenerate results/: the comparison of every method for the EcoCAR cycles, both modes.

Run from the repository root::

    .venv/bin/python tools/make_results.py

For each cycle (UDDS, HWFET, US06) and mode (cs, cd) it runs ``hevoc.compare`` and writes
``results/ecocar/<cycle>_<mode>/``: ``comparison.csv`` and ``comparison.md`` (the Table
4.8-style table; wall times are in ``timing.csv`` only, as they change from run to run),
``comparison.png`` (SOE, power, co-state of every method), ``costate_report.md``,
``costate.png`` and ``ecms_sweep.csv``; then ``results/ecocar/summary.md`` with every table and
``results/ecocar/environment.md`` with the software versions and the machine.
The refuse-truck case study will be added with its issue.
"""

from __future__ import annotations

import pathlib
import platform
import sys

import matplotlib

matplotlib.use("Agg")

import casadi  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import hevoc  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "ecocar"
CASES = [(c, m) for c in ("udds", "hwfet", "us06") for m in ("cs", "cd")]
#: columns of the committed tables (reproducible to solver tolerance; wall times are not)
COLUMNS = ["method", "fuel_g", "fuel_corrected_g", "cost_g", "relative_to_dp", "delta_zeta", "lambda0_g", "status"]


def run_case(cycle: str, mode: str, folder: pathlib.Path) -> pd.DataFrame:
    c = hevoc.compare(hevoc.load_problem("ecocar_phev", cycle=cycle, mode=mode))
    folder.mkdir(parents=True, exist_ok=True)
    c.save(folder)
    for f in folder.glob("solution_*.csv"):
        f.unlink()  # the per-method tables are large and regenerate on demand
    c.table[COLUMNS].to_csv(folder / "comparison.csv", index=False, float_format="%.6f")
    c.table[["method", "wall_s"]].to_csv(folder / "timing.csv", index=False, float_format="%.4f")
    key = c.table.attrs.get("figure", "fuel_corrected_g")
    lines = [f"# EcoCAR, {cycle.upper()}, mode {mode}", "",
             f"Figure of merit: {key}, relative to DP. Co-state checks: "
             f"{'all pass' if c.costate.passed else 'SOME FAIL'} (costate_report.md).", "",
             f"| method | {key} | relative to DP | delta SOE | lambda0 (g) |", "|---|---|---|---|---|"]
    for _, r in c.table.iterrows():
        lines.append(f"| {r['method']} | {r[key]:.2f} | {r['relative_to_dp']:.4f} | {r['delta_zeta']:+.4f} | {r['lambda0_g']:.1f} |")
    (folder / "comparison.md").write_text("\n".join(lines) + "\n")
    return c.table.assign(cycle=cycle, mode=mode)


def main() -> int:
    tables = []
    for cycle, mode in CASES:
        print(f"comparing {cycle} {mode} ...", file=sys.stderr)
        tables.append(run_case(cycle, mode, OUT / f"{cycle}_{mode}"))
    all_ = pd.concat(tables)
    summary = ["# EcoCAR: every method against DP (cf. seed Table 4.8)", "",
               "Relative figure of merit (SOE-corrected fuel for cs, plug-in cost for cd) by cycle and mode.", ""]
    piv = all_.pivot_table(index=["cycle", "mode"], columns="method", values="relative_to_dp")
    piv = piv[[m for m in ("dp", "collocation", "pmp", "ecms", "iecms", "aecms") if m in piv.columns]]
    summary.append("| cycle | mode | " + " | ".join(piv.columns) + " |")
    summary.append("|---|---|" + "---|" * len(piv.columns))
    for (cyc, mode), r in piv.iterrows():
        summary.append(f"| {cyc} | {mode} | " + " | ".join(f"{v:.4f}" for v in r.values) + " |")
    summary += ["", "Seed Table 4.8 (its own vehicle model): UDDS PMP 1.000, ECMS 1.017; US06 1.001 / 1.017; "
                "FTP highway 1.000 / 1.009.", ""]
    (OUT / "summary.md").write_text("\n".join(summary) + "\n")
    env = ["# Environment of these results", "",
           f"- hevoc {hevoc.__version__}, casadi {casadi.__version__}, numpy {np.__version__}, pandas {pd.__version__}, "
           f"matplotlib {matplotlib.__version__}",
           f"- Python {platform.python_version()} on {platform.platform()}, {platform.machine()}",
           "- regenerate: `.venv/bin/python tools/make_results.py`", ""]
    (OUT / "environment.md").write_text("\n".join(env))
    print(f"wrote {OUT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
