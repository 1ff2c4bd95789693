"""Regenerate results/: the comparison of every method for both case studies.

Run from the repository root::

    .venv/bin/python tools/make_results.py [--only ecocar|refuse_truck|ecocar_thermal|p2_parallel] [--quiet]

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
figures next to the seed's). The P2 parallel hybrid (issue 16) in ``results/p2_parallel/<case>/``
(the data's UDDS, modes cs and window: DP, PMP, ECMS, i-ECMS and the relaxed collocation, with
``relaxation.csv``: its lower bound, the rounded solution and the gap) and its ``summary.md``.

Every table holds, beside the optimum (DP, collocation, PMP) and the ECMS family, the causal
strategies of issue 17 in closed loop (:func:`causal_methods`): the thermostat and power-follower
rules, MPC over a 60-s horizon with a perfect preview and with the constant-speed predictor, and
stochastic DP trained on the built-in cycles other than the test cycle. ``strategies.csv`` in each
folder says what each row knew of the test cycle (``knowledge``) and what it was trained or tuned
on (``trained_on``); the summaries print it. On a shared 2-core machine ``--only ecocar`` takes
about 5 min and ``--only refuse_truck`` about 31 min (wall; 2 and 13 min of CPU).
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
from hevoc.compare import DEFAULT_METHODS  # noqa: E402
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
#: DP options of a thermal case beyond the default grid (201 x 25). With the 35 C bound active the
#: cost-to-go bends sharply in T_K near the bound, and linear interpolation across a 0.42 K cell is
#: pessimistic (bench/study_dp_thermal_grid.py, DP cost / collocation - 1 on US06 cd 35 C: T_K 25
#: points +0.83 %, 49 +0.38 %, 97 +0.044 %, 193 +0.025 %); the SOE with a constant V_oc moves
#: the cost-to-go linearly (51 points give the same cost as 201 to 2e-5), so the nodes go to T_K.
THERMAL_DP_OPTIONS = {"us06_cd_35C": {"grid": {"zeta": 51, "T_K": 97}}}
OUT_P2 = ROOT / "results" / "p2_parallel"
#: the P2 parallel hybrid (issue 16) on the data's own UDDS trace: (folder, cycle, mode, description)
P2_CASES = [
    ("udds_cs", "udds_p2", "cs", "charge-sustaining: final SOC = initial SOC (0.6)"),
    ("udds_window", "udds_p2", "window", "the published example's final-SOC window [0.599, 0.601]"),
]
#: DynaProg's own DP on this problem (window mode, its grids and recursion), reproduced by
#: tools/p2_reference.py (hevoc/data/p2/ORIGIN.md)
P2_PUBLISHED_G = 368.0649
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


#: the closed-loop rows of every table: label -> what the strategy knows of the test cycle
CAUSAL_KNOWLEDGE = {
    "thermostat": "nothing: SOE hysteresis with defaults from the problem's scales",
    "follower": "nothing: the request corrected towards an SOE reference, defaults from the problem's scales",
    "mpc_perfect_60s": "the next 60 s of the true request; terminal co-state {costate}",
    "mpc_constant_60s": "the current speed, held for 60 s; terminal co-state {costate}",
    "sdp": "a Markov chain of the power request from the training cycles; terminal co-state from their "
           "charge-sustaining optima{sdp_price}",
}
#: what the non-causal rows and the ECMS family know
OTHER_KNOWLEDGE = {
    "dp": "the whole cycle (the reference)",
    "collocation": "the whole cycle",
    "pmp": "the whole cycle",
    "ecms": "the equivalence factors best on the test cycle itself (ecms_sweep.csv)",
    "iecms": "lambda0 of PMP on the test cycle",
    "aecms": "a 60-s preview of the request for its reserve; SOE feedback with fixed gains",
}


def terminal_slope_g(problem) -> float:
    """The slope of the problem's terminal cost, g per unit SOE (the plug-in price of the grid
    electricity, ``-821.8`` on the EcoCAR): the co-state a plug-in controller knows."""
    f = problem.formulation
    return float((f.terminal_cost(problem.zeta_max, problem) - f.terminal_cost(problem.zeta_min, problem))
                 / (problem.zeta_max - problem.zeta_min) * f.grams_per_unit(problem))


def causal_methods(problem) -> list:
    """The closed-loop entries ``(label, method, options)`` of ``hevoc.compare`` on ``problem``.

    Charge-sustaining and free-SOE problems take every strategy's defaults: MPC's terminal
    co-state is ``lambda0`` of the test cycle's charge-sustaining optimum (``costate_source="cs"``,
    the knowledge i-ECMS has too), SDP is trained on the built-in cycles other than the test cycle.
    In the plug-in mode ("cd") the horizon's and the policy's terminal price is the problem's own
    terminal cost, the price of the grid electricity (:func:`terminal_slope_g`; MPC without the
    steering to the initial SOE, which a plug-in trip does not return to), and the follower's
    reference is the thermostat's switch-on SOE, a quarter of the window above the lower bound:
    the rules deplete, then sustain.
    """
    from hevoc.rules import thermostat_settings

    follower = {"rule": "follower"}
    mpc = {"horizon_s": 60.0}
    sdp = {}
    if problem.mode == "cd":
        slope = terminal_slope_g(problem)
        follower["zeta_ref"] = thermostat_settings(problem)[0]
        mpc.update(lambda0_g=slope, soe_weight=0.0)
        sdp["terminal_costate_g"] = slope
    return [("thermostat", "rule", {"rule": "thermostat"}), ("follower", "rule", follower),
            ("mpc_perfect_60s", "mpc", mpc), ("mpc_constant_60s", "mpc", {**mpc, "predictor": "constant"}),
            ("sdp", "sdp", sdp)]


def strategies_table(c, problem) -> pd.DataFrame:
    """What each row of comparison ``c`` knew of the test cycle and what it was trained or tuned on
    (read from the solutions: SDP's training cycles from its diagnostics)."""
    cd = problem.mode == "cd"
    costate = ("the grid price (the plug-in terminal cost)" if cd
               else "lambda0 of the test cycle's charge-sustaining optimum")
    rows = []
    for label, sol in c.solutions.items():
        text = OTHER_KNOWLEDGE.get(label) or CAUSAL_KNOWLEDGE[label].format(
            costate=costate, sdp_price=" (cd: the grid price instead)" if cd else "")
        d = sol.diagnostics
        if label == "sdp":
            trained = "+".join(d["train_cycles"])
        elif label in ("ecms", "iecms"):
            trained = f"{problem.cycle.name} (the test cycle)"
        elif label.startswith("mpc") and not cd:
            trained = f"{problem.cycle.name} (its co-state only)"
        else:
            trained = ""
        rows.append({"method": label, "solver": sol.scalars["method"], "knowledge": text, "trained_on": trained,
                     "trained_on_test_cycle": bool(d.get("trained_on_test_cycle", False))})
    return pd.DataFrame(rows)


def run_case(cycle: str, mode: str, folder: pathlib.Path, problem: str = "ecocar_phev",
             causal: bool = True) -> pd.DataFrame:
    """One comparison into ``folder``: every default method and, with ``causal``, the closed-loop
    strategies of :func:`causal_methods`; returns the table with ``cycle``, ``mode`` and the
    training cycles (``trained_on``) of each row."""
    prob = hevoc.load_problem(problem, cycle=cycle, mode=mode)
    methods = list(DEFAULT_METHODS)
    if causal:
        methods += causal_methods(prob)
    c = hevoc.compare(prob, methods)
    strategies = strategies_table(c, prob)
    folder.parent.mkdir(parents=True, exist_ok=True)
    # every file built in a fresh folder, swapped in whole with its manifest (hevoc._atomic)
    with _atomic.replace_folder(folder, {"command": "tools/make_results.py", "problem": problem, "cycle": cycle,
                                         "mode": mode, "methods": [m if isinstance(m, str) else list(m)
                                                                   for m in methods]}) as stage:
        c.save(stage)
        for f in stage.glob("solution_*.csv"):
            f.unlink()  # the per-method tables are large and regenerate on demand
        c.table[COLUMNS].to_csv(stage / "comparison.csv", index=False, float_format="%.6f")
        strategies.to_csv(stage / "strategies.csv", index=False)
        timing = c.table[["method", "wall_s"]].copy()
        for col in ("median_ms", "p95_ms", "max_ms"):  # MPC's horizon solves (wall clock; vary run to run)
            timing[f"solve_{col}"] = [c.solutions[m].diagnostics.get("solve_time", {}).get(col, np.nan)
                                      for m in timing["method"]]
        timing.to_csv(stage / "timing.csv", index=False, float_format="%.4f")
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
        lines += ["", "What each row knew of this cycle (strategies.csv):", ""]
        for _, r in strategies.iterrows():
            trained = f"; trained or tuned on {r['trained_on']}" if r["trained_on"] else ""
            lines.append(f"- {r['method']}: {r['knowledge']}{trained}")
        (stage / "comparison.md").write_text("\n".join(lines) + "\n")
    return c.table.assign(cycle=cycle, mode=mode).merge(strategies[["method", "trained_on"]], on="method")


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
    all_ = shown(all_)
    piv = all_.pivot(index="cycle", columns="method", values="shown")
    piv = piv.loc[[c for c, _ in TRUCK_CASES], [m for m in ORDER if m in piv.columns]]
    lines = ["# Refuse truck: every method against DP (cf. seed Table 4.9)", "",
             "SOE-corrected fuel (4.62)-(4.64) relative to DP, mode free, synthetic cycles "
             "(hevoc/data/cycles/REFUSE.md); the seed's PMP and ECMS figures (its own measured cycles) on the right. "
             "A strategy whose trajectory leaves the SOE bounds (a causal one that empties the ultracapacitor "
             "before an on-ramp the genset alone cannot climb) is marked infeasible, its ratio in parentheses.",
             "", "| cycle | " + " | ".join(piv.columns) + " | seed PMP | seed ECMS |",
             "|---|" + "---|" * (len(piv.columns) + 2)]
    for cyc, r in piv.iterrows():
        pm, ec = SEED_TABLE_4_9[cyc]
        lines.append(f"| {cyc} | " + " | ".join(r.values) + f" | {pm:.3f} | {ec:.3f} |")
    lines += training_notes(all_, [c for c, _ in TRUCK_CASES])
    (OUT_TRUCK / "summary.md").write_text("\n".join(lines) + "\n")


#: the columns of the summaries, in this order
ORDER = ("dp", "collocation", "pmp", "ecms", "iecms", "aecms", "thermostat", "follower", "mpc_perfect_60s",
         "mpc_constant_60s", "sdp")


def shown(all_: pd.DataFrame) -> pd.DataFrame:
    """``all_`` with the printed ratio of each row: infeasible (the SOE left its bounds) in words."""
    all_ = all_.copy()
    all_["shown"] = [f"{r:.4f}" if np.isfinite(r) and v <= 1e-6 else
                     (f"infeasible ({r:.4f})" if np.isfinite(r) else "infeasible")
                     for r, v in zip(all_["relative_to_dp"], all_["soe_bound_violation"])]
    return all_


def training_notes(all_: pd.DataFrame, cycles) -> list:
    """The summary's paragraph on what each strategy was trained or tuned on (SDP's training cycles
    read from the runs)."""
    sdp = all_[all_["method"] == "sdp"]
    trained = {}
    for _, r in sdp.iterrows():
        trained.setdefault(r["cycle"], r["trained_on"])
    per_cycle = "; ".join(f"{c}: {trained[c]}" for c in cycles if c in trained)
    return ["", "What each strategy was trained or tuned on (each folder's strategies.csv): DP, collocation and "
            "PMP know the whole cycle; ECMS's factors are the best pair of a sweep on the test cycle itself and "
            "i-ECMS takes PMP's lambda0 of it; adaptive ECMS and the rules (thermostat, power follower) use "
            "defaults from the problem's scales, tuned on no cycle; MPC (60-s horizon, re-solved every second, "
            "a perfect preview or the current speed held) prices the SOE at the horizon's end at lambda0 of the "
            "test cycle's charge-sustaining optimum (in the plug-in mode at the grid price); SDP is trained on "
            f"the other cycles, never the test cycle ({per_cycle}).", ""]


def run_thermal_case(folder_name: str, cycle: str, mode: str, overrides: dict, folder: pathlib.Path):
    """One case of the pack-temperature study: DP, collocation and PMP on the two-state model."""
    problem = hevoc.load_problem("ecocar_thermal", cycle=cycle, mode=mode, **overrides)
    dp_options = THERMAL_DP_OPTIONS.get(folder_name)
    c = hevoc.compare(problem, options={"dp": dp_options} if dp_options else None)
    folder.parent.mkdir(parents=True, exist_ok=True)
    with _atomic.replace_folder(folder, {"command": "tools/make_results.py", "problem": "ecocar_thermal",
                                         "cycle": cycle, "mode": mode, "overrides": overrides,
                                         "dp_options": dp_options or {}}) as stage:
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


def run_p2_case(folder_name: str, cycle: str, mode: str, folder: pathlib.Path):
    """One case of the P2 study: DP at the data's grids, PMP, ECMS, i-ECMS and the relaxed
    collocation (its lower bound and gap in the table), with the co-state report."""
    problem = hevoc.load_problem("p2_parallel", cycle=cycle, mode=mode)
    c = hevoc.compare(problem)
    folder.parent.mkdir(parents=True, exist_ok=True)
    with _atomic.replace_folder(folder, {"command": "tools/make_results.py", "problem": "p2_parallel",
                                         "cycle": cycle, "mode": mode, "methods": list(c.solutions)}) as stage:
        c.save(stage)
        c.table[["method", "wall_s"]].to_csv(stage / "timing.csv", index=False, float_format="%.4f")
        col = c.solutions["collocation"]
        rel = col.diagnostics["relaxation"]
        # integer solutions of the model the relaxation bounds (the smooth twin): DP's and PMP's
        # schedules held, the split by Ipopt (collocation (a)), as the relaxation checked its bound
        held = col.diagnostics["twin_schedule_fuel_g"]
        pd.DataFrame([{"lower_bound_g": col.lower_bound_g, "rounded_fuel_g": col.fuel_g, "gap": col.gap,
                       "bound_status": col.bound_status, "bound_margin_g": col.bound_margin_g,
                       "started_from": rel["started_from"],
                       "dp_schedule_smooth_fuel_g": held["dp"], "pmp_schedule_smooth_fuel_g": held["pmp"],
                       "dp_fuel_g": col.diagnostics["dp_fuel_g"],
                       "published_fuel_g": col.diagnostics["published_fuel_g"],
                       "published_zeta_final": col.diagnostics["published_zeta_final"],
                       "published_lower_bound_g": col.scalars.get("published_lower_bound_g", float("nan")),
                       "published_bound_status": col.scalars.get("published_bound_status", ""),
                       "relaxation_iterations": rel["iterations"], "pairs": rel["pairs"],
                       "fractional_steps": rel["fractional_steps"], "max_fractionality": rel["max_fractionality"],
                       "sur_integral_deviation_s": rel["sur_integral_deviation_s"],
                       "engine_fuel_smoothing_gps": col.diagnostics["smooth_deviation"]["engine_fuel_gps"]}]
                     ).to_csv(stage / "relaxation.csv", index=False, float_format="%.9g")
    return c.table.assign(case=folder_name), c, held


def p2(cases: Cases) -> None:
    """results/p2_parallel: issue 16's comparison of every method on the P2 parallel hybrid."""
    lines = ["# P2 parallel hybrid: every method against DP (issue 16)", "",
             "DynaProg's P2 example on ADVISOR data (problems/p2_parallel.toml), the data's UDDS trace; DP at the "
             "data's grids (301 SOC points, 5 gears x 21 split values, engine on/off) with the problem file's "
             "refinement of the split (8 times finer around the 10 least local minima, and each value's one-sided "
             "limits: the published model counts the engine inertia at every split but 1), PMP and the ECMS family on "
             "the same enumeration (the split refined), collocation: the gears and engine states relaxed (partial "
             "outer convexification), sum-up rounded, the split solved again on the rounded schedule, on the "
             "model's smooth twin (its maps' kinks rounded; the rounded solution's controls re-evaluated on the "
             "published model in `relaxation.csv`). Fuel in g; relative to DP. Two lower bounds: the relaxation's "
             "(of the smooth twin) and the Lagrangian dual bound of the problem as stated (hevoc.ocp.dual_bound: "
             "its own piecewise-linear model; gap: the best integer solution meeting the final condition over it).",
             "", "| case | description | DP (g) | PMP / DP | ECMS / DP | i-ECMS / DP | collocation / DP | lower bound, "
             "twin (g) | gap | bound | dual bound, as stated (g) | gap of the best integer | dual bound |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for name, cycle, mode, text in P2_CASES:
        cases.start(f"p2_parallel {name}")
        t, c, held = run_p2_case(name, cycle, mode, OUT_P2 / name)
        cases.done()
        r = t.set_index("method")
        col = c.solutions["collocation"]
        lb = col.lower_bound_g
        others = [(f"{m} (published model)", r.loc[m, "fuel_g"]) for m in ("dp", "pmp", "ecms", "iecms")]
        others += [(f"{m}'s schedule held, smooth model", f) for m, f in held.items()]
        others += [("the rounded schedule, smooth model", col.fuel_g)]
        notes.append(f"- {name}: the bound {lb:.3f} g (started from {col.diagnostics['relaxation']['started_from']}) "
                     "against the integer solutions: " + "; ".join(
                         f"{what} {f:.3f} g ({'above' if f >= lb else 'BELOW'} it)" for what, f in others))
        dual = col.published_lower_bound_g
        prob = hevoc.load_problem("p2_parallel", cycle=cycle, mode=mode)
        flo, fhi = float(prob.x_final_lo[0]) - 1e-9, float(prob.x_final_hi[0]) + 1e-9
        met = {m: float(r.loc[m, "fuel_g"]) for m in ("dp", "pmp", "ecms", "iecms")
               if flo <= r.loc[m, "final_zeta"] <= fhi}
        best = min(met, key=met.get)
        below = [m for m, f in met.items() if f < dual]
        notes.append(f"- {name}: the dual bound of the problem as stated {dual:.4f} g against the published model's "
                     "integer solutions meeting the final condition: " + "; ".join(
                         f"{m} {f:.4f} g ({'above' if f >= dual else 'BELOW'} it)" for m, f in met.items())
                     + f"; the best, {best}, {100 * (met[best] - dual) / dual:.4f} % above it")
        chk = c.costate.checks.set_index("check")
        rows = [(m, chk.loc[f"{m} agrees with collocation [zeta]"]) for m in ("pmp", "dp")]
        rows = [(m, r) for m, r in rows if r["applicable"]]
        agree = [f"{m} {r['error']:.2%} ({'pass' if r['passed'] else 'FAIL'})" for m, r in rows]
        tol = ", ".join(sorted({f"{100 * r['tolerance']:g} %" for _, r in rows}))  # the report's own
        notes.append(f"- {name}: co-states (costate_report.md): {c.costate.reference or 'the collocation'} against "
                     "PMP's lambda and DP's gradient (published model), largest difference over the largest "
                     f"co-state, tolerance {tol}: " + ", ".join(agree))
        lines.append(f"| {name} | {text} | {r.loc['dp', 'fuel_g']:.3f} | {r.loc['pmp', 'relative_to_dp']:.5f} | "
                     f"{r.loc['ecms', 'relative_to_dp']:.5f} | {r.loc['iecms', 'relative_to_dp']:.5f} | "
                     f"{r.loc['collocation', 'relative_to_dp']:.5f} | {col.lower_bound_g:.3f} | "
                     f"{100 * col.gap:.3f} % | {col.bound_status} | {dual:.3f} | "
                     f"{100 * (met[best] - dual) / dual:.3f} % ({best}) | "
                     f"{'contradicted by ' + ', '.join(below) if below else 'dual_grid'} |")
    lines += ["", f"DynaProg's own DP of the published example (window mode, its recursion): {P2_PUBLISHED_G} g "
              "(tools/p2_reference.py). The bound is of the smooth twin's problem, not of the published one: a "
              "nonconvex NLP on the smoothed maps (Ipopt's local optimum), compared like with like, with integer "
              "solutions of the smooth twin (`below_integers`: at or below every one of them; not a certificate). "
              "A solution of the published model is not one of the smooth model (the same controls cost "
              "differently on the smooth maps), so a published figure below the bound neither refutes it as a "
              "bound of the smooth problem nor makes it one of the published problem. The dual bound is of the "
              "published problem itself (weak duality: at or below every feasible cost for any multipliers; each "
              "step's inner minimum over 801 split values per gear and engine state and SOC 0.4:0.01:0.7, the grid's "
              "error measured by bench/bench_p2_dual_bound.py, not certified). Where they lie against every integer "
              "solution:", ""] + notes + [
              "", "Causal strategies (rules, MPC, SDP) are those of the series hybrid's power split and do not apply "
              "to this model.", ""]
    (OUT_P2 / "summary.md").write_text("\n".join(lines) + "\n")
    environment(OUT_P2)
    cases.note(f"wrote {OUT_P2}")


def main() -> int:
    only = sys.argv[sys.argv.index("--only") + 1] if "--only" in sys.argv else None
    if only not in (None, "ecocar", "refuse_truck", "ecocar_thermal", "p2_parallel"):
        print(f"--only takes ecocar, refuse_truck, ecocar_thermal or p2_parallel, got {only!r}", file=sys.stderr)
        return 2
    quiet = "--quiet" in sys.argv
    if quiet:
        hevoc.settings.progress = False
    counts = {"ecocar_thermal": len(THERMAL_CASES), "refuse_truck": len(TRUCK_CASES), "ecocar": len(CASES),
              "p2_parallel": len(P2_CASES)}
    cases = Cases(counts[only] if only else sum(counts.values()), quiet)
    if only in (None, "p2_parallel"):
        p2(cases)
    if only == "p2_parallel":
        return 0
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
    all_ = shown(pd.concat(tables))
    summary = ["# EcoCAR: every method against DP (cf. seed Table 4.8)", "",
               "Relative figure of merit (SOE-corrected fuel for cs, plug-in cost for cd) by cycle and mode; a "
               "strategy whose SOE leaves its bounds is marked infeasible, its ratio in parentheses. The final "
               "SOE of each row is in the case's comparison.md.", ""]
    piv = all_.pivot(index=["cycle", "mode"], columns="method", values="shown")
    piv = piv.loc[sorted(piv.index), [m for m in ORDER if m in piv.columns]]
    summary.append("| cycle | mode | " + " | ".join(piv.columns) + " |")
    summary.append("|---|---|" + "---|" * len(piv.columns))
    for (cyc, mode), r in piv.iterrows():
        summary.append(f"| {cyc} | {mode} | " + " | ".join(r.values) + " |")
    summary += ["", "Seed Table 4.8 (its own vehicle model): UDDS PMP 1.000, ECMS 1.017; US06 1.001 / 1.017; "
                "FTP highway 1.000 / 1.009."]
    summary += training_notes(all_, [c for c, m in CASES if m == "cs"])
    summary += ["In the plug-in mode (cd) the power follower steers to the thermostat's switch-on SOE (a quarter "
                "of the window above its lower bound: deplete, then sustain) and MPC and SDP price the SOE left at "
                "the end at the grid price, the problem's own terminal cost (tools/make_results.py causal_methods).",
                ""]
    (OUT / "summary.md").write_text("\n".join(summary) + "\n")
    environment(OUT)
    cases.note(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
