"""Regenerate results/: the comparison of every method for both case studies.

Run from the repository root::

    .venv/bin/python tools/make_results.py [--only ecocar|refuse_truck|ecocar_thermal] [--quiet]

A progress bar over the cases (and each comparison's over its methods, DP's over its steps) is
drawn on a terminal; ``--quiet`` (or ``HEVOC_PROGRESS=0``) hides it, and where nobody watches (a
pipe, a log) each case is announced on one line of standard error instead.

For each cycle (UDDS, HWFET, US06) and mode (cs, cd) it runs ``hevoc.compare`` and writes
``results/ecocar/<cycle>_<mode>/``: ``comparison.csv`` and ``comparison.md`` (the Table
4.8-style table; wall times are in ``timing.csv`` only, as they change from run to run),
``comparison.png`` (SOE, power, co-state of every method), ``costate_report.md``,
``costate.png`` and ``ecms_sweep.csv``; then ``results/ecocar/summary.md`` with every table and
``results/ecocar/environment.md`` with the software versions and the machine. The same for the
refuse truck (issue 5) on its five cycles, mode free (SOE-corrected fuel), in
``results/refuse_truck/<cycle>_free/`` with ``results/refuse_truck/summary.md`` (the Table 4.9
figures next to the seed's). About 1 min for the EcoCAR, 14 min for the truck (PMP's contact arcs).
"""

from __future__ import annotations

import os
import pathlib
import platform
import sys

import matplotlib

matplotlib.use("Agg")

import casadi  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import hevoc  # noqa: E402
from hevoc import _atomic  # noqa: E402
from hevoc.progress import progress, progress_enabled  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "bench"))
import _machine  # noqa: E402  (bench/_machine.py: the CPU model)

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "ecocar"
CASES = [(c, m) for c in ("udds", "hwfet", "us06") for m in ("cs", "cd")]
OUT_TRUCK = ROOT / "results" / "refuse_truck"
TRUCK_CASES = [(c, "free") for c in ("approach", "route1", "route2", "route3", "return")]
OUT_THERMAL = ROOT / "results" / "ecocar_thermal"
#: the pack-temperature study: (folder, cycle, mode, load_problem overrides, description)
THERMAL_CASES = [
    ("us06_cs", "us06", "cs", {}, "charge-sustaining, R(T), loose 60 C bound (check b)"),
    ("udds_cs", "udds", "cs", {}, "charge-sustaining, R(T), loose 60 C bound (check b)"),
    ("us06_cd", "us06", "cd", {}, "plug-in, R(T), loose 60 C bound: the pack reaches ~44 C"),
    ("us06_cd_35C", "us06", "cd", {"temperature_max_K": 308.15}, "plug-in, R(T), 35 C bound active (check c)"),
]
SEED_TABLE_4_9 = {"approach": (1.005, 1.021), "route1": (1.003, 1.033), "route2": (1.005, 1.030),
                  "route3": (1.005, 1.035), "return": (1.008, 1.076)}
#: columns of the committed tables (reproducible to solver tolerance; wall times are not)
COLUMNS = ["method", "fuel_g", "fuel_corrected_g", "cost_g", "relative_to_dp", "delta_zeta", "lambda0_g",
           "soe_bound_violation", "status"]


class Cases:
    """The run's progress over its cases: a bar where someone watches, else one line per case."""

    def __init__(self, total: int, quiet: bool = False):
        self.bar = progress(total, "make_results", unit="case", leave=True, enabled=False if quiet else None)
        self.quiet, self.lines = quiet, not quiet and not progress_enabled()

    def start(self, text: str) -> None:
        self.bar.set_postfix_str(text)
        if self.lines:
            print(f"comparing {text} ...", file=sys.stderr, flush=True)

    def note(self, text: str) -> None:
        """A line on standard error above the bar (none with ``--quiet``)."""
        if not self.quiet:
            (self.bar.write if hasattr(self.bar, "write") else print)(text, file=sys.stderr)

    def done(self) -> None:
        self.bar.update()


def run_case(cycle: str, mode: str, folder: pathlib.Path, problem: str = "ecocar_phev") -> pd.DataFrame:
    c = hevoc.compare(hevoc.load_problem(problem, cycle=cycle, mode=mode))
    folder.parent.mkdir(parents=True, exist_ok=True)
    # every file built in a fresh folder, swapped in whole with its manifest (hevoc._atomic)
    with _atomic.replace_folder(folder, {"command": "tools/make_results.py", "problem": problem, "cycle": cycle,
                                         "mode": mode}) as stage:
        c.save(stage)
        for f in stage.glob("solution_*.csv"):
            f.unlink()  # the per-method tables are large and regenerate on demand
        c.table[COLUMNS].to_csv(stage / "comparison.csv", index=False, float_format="%.6f")
        c.table[["method", "wall_s"]].to_csv(stage / "timing.csv", index=False, float_format="%.4f")
        key = c.table.attrs.get("figure", "fuel_corrected_g")
        title = "EcoCAR" if problem == "ecocar_phev" else problem.replace("_", " ")
        lines = [f"# {title}, {cycle.upper()}, mode {mode}", "",
                 f"Figure of merit: {key}, relative to DP. Co-state checks: "
                 f"{'all pass' if c.costate.passed else 'SOME FAIL'} (costate_report.md).", "",
                 f"| method | {key} | relative to DP | delta SOE | lambda0 (g) |", "|---|---|---|---|---|"]
        for _, r in c.table.iterrows():
            flag = "" if r["soe_bound_violation"] <= 1e-6 else " (leaves the SOE bounds: infeasible)"
            lines.append(f"| {r['method']}{flag} | {r[key]:.2f} | {r['relative_to_dp']:.4f} | {r['delta_zeta']:+.4f} | "
                         f"{r['lambda0_g']:.1f} |")
        (stage / "comparison.md").write_text("\n".join(lines) + "\n")
    return c.table.assign(cycle=cycle, mode=mode)


def environment(folder: pathlib.Path) -> None:
    env = ["# Environment of these results", "",
           f"- hevoc {hevoc.__version__}, casadi {casadi.__version__}, numpy {np.__version__}, pandas {pd.__version__}, "
           f"matplotlib {matplotlib.__version__}",
           f"- Python {platform.python_version()} on {platform.platform()}, {platform.machine()}, "
           f"{_machine.cpu_name() or 'unknown CPU'}, {os.cpu_count()} logical CPUs",
           "- regenerate: `.venv/bin/python tools/make_results.py`", ""]
    (folder / "environment.md").write_text("\n".join(env))


def truck(cases: Cases) -> None:
    tables = []
    for cycle, mode in TRUCK_CASES:
        cases.start(f"refuse_truck {cycle} {mode}")
        tables.append(run_case(cycle, mode, OUT_TRUCK / f"{cycle}_{mode}", problem="refuse_truck"))
        cases.done()
    truck_summary(pd.concat(tables))
    environment(OUT_TRUCK)
    cases.note(f"wrote {OUT_TRUCK}")


def truck_summary(all_: pd.DataFrame) -> None:
    """results/refuse_truck/summary.md from the comparison tables (a method whose trajectory leaves
    the SOE bounds, a causal strategy that empties the pack before a climb to highway speed, is
    marked infeasible rather than given a ratio)."""
    all_ = all_.copy()
    all_["shown"] = [f"{r:.4f}" if np.isfinite(r) and v <= 1e-6 else "infeasible"
                     for r, v in zip(all_["relative_to_dp"], all_["soe_bound_violation"])]
    piv = all_.pivot(index="cycle", columns="method", values="shown")
    piv = piv.loc[[c for c, _ in TRUCK_CASES], [m for m in ("dp", "collocation", "pmp", "ecms", "iecms", "aecms")
                                                if m in piv.columns]]
    lines = ["# Refuse truck: every method against DP (cf. seed Table 4.9)", "",
             "SOE-corrected fuel (4.62)-(4.64) relative to DP, mode free, synthetic cycles "
             "(hevoc/data/cycles/REFUSE.md); the seed's PMP and ECMS figures (its own measured cycles) on the right.",
             "", "| cycle | " + " | ".join(piv.columns) + " | seed PMP | seed ECMS |",
             "|---|" + "---|" * (len(piv.columns) + 2)]
    for cyc, r in piv.iterrows():
        pm, ec = SEED_TABLE_4_9[cyc]
        lines.append(f"| {cyc} | " + " | ".join(r.values) + f" | {pm:.3f} | {ec:.3f} |")
    (OUT_TRUCK / "summary.md").write_text("\n".join(lines) + "\n")


def run_thermal_case(folder_name: str, cycle: str, mode: str, overrides: dict, folder: pathlib.Path):
    """One case of the pack-temperature study: DP, collocation and PMP on the two-state model."""
    problem = hevoc.load_problem("ecocar_thermal", cycle=cycle, mode=mode, **overrides)
    c = hevoc.compare(problem)
    folder.parent.mkdir(parents=True, exist_ok=True)
    with _atomic.replace_folder(folder, {"command": "tools/make_results.py", "problem": "ecocar_thermal",
                                         "cycle": cycle, "mode": mode, "overrides": overrides}) as stage:
        c.save(stage)
        c.table[["method", "wall_s"]].to_csv(stage / "timing.csv", index=False, float_format="%.4f")
    return c.table.assign(case=folder_name)


def thermal(cases: Cases) -> None:
    """results/ecocar_thermal: the general-model issue's pack-temperature checks, every method."""
    tables, lines = [], ["# EcoCAR with a pack temperature: every method against DP", "",
                         "States zeta and T_K (problems/ecocar_thermal.toml: R(T) = 1.1 ohm exp(3500 K (1/T - "
                         "1/298.15 K)), C_th = 2e5 J/K, hA = 20 W/K; assumed values of DESIGN.md 5b). Figure of merit: "
                         "SOE-corrected fuel (cs) or plug-in cost (cd), relative to DP; co-states in g per unit "
                         "of each state.", "",
                         "| case | description | collocation / DP | PMP / DP | T max (K) | lambda0_T collocation "
                         "(g/K) | lambda0_T PMP | lambda0_T DP | co-state checks |", "|---|---|---|---|---|---|---|---|---|"]
    for name, cycle, mode, overrides, text in THERMAL_CASES:
        cases.start(f"ecocar_thermal {name}")
        t = run_thermal_case(name, cycle, mode, overrides, OUT_THERMAL / name)
        cases.done()
        tables.append(t)
        r = t.set_index("method")
        report = (OUT_THERMAL / name / "costate_checks.csv")
        checks = pd.read_csv(report)
        app = checks[checks["applicable"]]
        verdict = "all pass" if app["passed"].all() else f"{int((~app['passed']).sum())} of {len(app)} fail"
        col = hevoc.load_problem("ecocar_thermal", cycle=cycle, mode=mode, **overrides)
        lines.append(f"| {name} | {text} | {r.loc['collocation', 'relative_to_dp']:.5f} | "
                     f"{r.loc['pmp', 'relative_to_dp']:.5f} | {col.x_hi[1].max():.2f} bound | "
                     f"{r.loc['collocation', 'lambda0_T_K']:.4f} | {r.loc['pmp', 'lambda0_T_K']:.4f} | "
                     f"{r.loc['dp', 'lambda0_T_K']:.4f} | {verdict} |")
    (OUT_THERMAL / "summary.md").write_text("\n".join(lines) + "\n")
    environment(OUT_THERMAL)
    cases.note(f"wrote {OUT_THERMAL}")


def main() -> int:
    only = sys.argv[sys.argv.index("--only") + 1] if "--only" in sys.argv else None
    if only not in (None, "ecocar", "refuse_truck", "ecocar_thermal"):
        print(f"--only takes ecocar, refuse_truck or ecocar_thermal, got {only!r}", file=sys.stderr)
        return 2
    quiet = "--quiet" in sys.argv
    if quiet:
        hevoc.settings.progress = False
    counts = {"ecocar_thermal": len(THERMAL_CASES), "refuse_truck": len(TRUCK_CASES), "ecocar": len(CASES)}
    cases = Cases(counts[only] if only else sum(counts.values()), quiet)
    if only in (None, "ecocar_thermal"):
        thermal(cases)
    if only == "ecocar_thermal":
        return 0
    if only != "ecocar":
        truck(cases)
    if only == "refuse_truck":
        return 0
    tables = []
    for cycle, mode in CASES:
        cases.start(f"ecocar {cycle} {mode}")
        tables.append(run_case(cycle, mode, OUT / f"{cycle}_{mode}"))
        cases.done()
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
    environment(OUT)
    cases.note(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
