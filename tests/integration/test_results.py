"""The committed results/ tables are what tools/make_results.py produces (one case, re-run here)."""

import importlib.util
import pathlib

import numpy as np
import pandas as pd
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def load_tool():
    spec = importlib.util.spec_from_file_location("make_results", ROOT / "tools" / "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_comparison_matches_a_fresh_run(tmp_path):
    """US06 charge-sustaining re-run whole (~15 s of CPU): every row, the closed-loop strategies
    (rules, both MPCs, SDP: deterministic, as the rest) included."""
    tool = load_tool()
    committed = pd.read_csv(ROOT / "results" / "ecocar" / "us06_cs" / "comparison.csv")
    tool.run_case("us06", "cs", tmp_path)
    fresh = pd.read_csv(tmp_path / "comparison.csv")
    assert list(fresh["method"]) == list(committed["method"])
    for col in ("fuel_g", "fuel_corrected_g", "cost_g", "lambda0_g"):
        # printed to 1e-6; the methods are deterministic, so only solver round-off may differ
        np.testing.assert_allclose(fresh[col], committed[col], rtol=1e-6, atol=1e-4, err_msg=col)
    np.testing.assert_allclose(fresh["relative_to_dp"], committed["relative_to_dp"], atol=1e-6)
    assert (tmp_path / "comparison.png").exists() and (tmp_path / "costate_report.md").exists()
    assert {"thermostat", "follower", "mpc_perfect_60s", "mpc_constant_60s", "sdp"} <= set(fresh["method"])
    strategies = pd.read_csv(tmp_path / "strategies.csv", keep_default_na=False).set_index("method")
    assert strategies.loc["sdp", "trained_on"] == "udds+hwfet"
    pd.testing.assert_frame_equal(strategies.reset_index(), pd.read_csv(
        ROOT / "results" / "ecocar" / "us06_cs" / "strategies.csv", keep_default_na=False))


def test_causal_strategies_in_every_table_meet_the_targets():
    """Issue 17's targets on the committed full cycles (the long runs are not repeated here): MPC
    with a perfect 60-s preview within 1 % of DP on UDDS, HWFET and US06 charge-sustaining with the
    SOE inside its bounds; SDP, trained on cycles other than the test cycle, within 3 % and
    |delta SOE| <= 0.02; every causal row in every table of both studies, SDP never trained on the
    cycle it is scored on."""
    import hevoc

    tool = load_tool()
    us06 = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    causal = [label for label, _m, _o in tool.causal_methods(us06)]
    cases = [("ecocar", c) for c in tool.CASES] + [("refuse_truck", c) for c in tool.TRUCK_CASES]
    for study, (cycle, mode) in cases:
        folder = ROOT / "results" / study / f"{cycle}_{mode}"
        t = pd.read_csv(folder / "comparison.csv").set_index("method")
        assert set(causal) <= set(t.index), folder
        strategies = pd.read_csv(folder / "strategies.csv", keep_default_na=False).set_index("method")
        trained = strategies.loc["sdp", "trained_on"].split("+")
        assert cycle not in trained and len(trained) >= 2, (folder, trained)
        assert not strategies["trained_on_test_cycle"].any(), folder
        if study == "ecocar" and mode == "cs":
            assert t.loc["mpc_perfect_60s", "relative_to_dp"] - 1 < 1e-2, cycle
            assert t.loc["mpc_perfect_60s", "soe_bound_violation"] == 0, cycle
            assert t.loc["sdp", "relative_to_dp"] - 1 < 3e-2 and abs(t.loc["sdp", "delta_zeta"]) <= 0.02, cycle
            assert t.loc["sdp", "soe_bound_violation"] == 0, cycle


FILES = ("comparison.csv", "comparison.md", "comparison.png", "costate_report.md", "ecms_sweep.csv",
         "strategies.csv")


def test_every_case_is_committed():
    tool = load_tool()
    cases = [("ecocar", c) for c in tool.CASES] + [("refuse_truck", c) for c in tool.TRUCK_CASES]
    for study, (cycle, mode) in cases:
        folder = ROOT / "results" / study / f"{cycle}_{mode}"
        for name in FILES:
            assert (folder / name).exists(), folder / name
    for name, *_ in tool.THERMAL_CASES:
        for f in ("comparison.csv", "comparison.md", "comparison.png", "costate_report.md", "costate_checks.csv"):
            assert (ROOT / "results" / "ecocar_thermal" / name / f).exists(), (name, f)
    for name, *_ in tool.P2_CASES:
        for f in ("comparison.csv", "comparison.md", "comparison.png", "costate_report.md", "relaxation.csv"):
            assert (ROOT / "results" / "p2_parallel" / name / f).exists(), (name, f)
    for study in ("ecocar", "refuse_truck", "ecocar_thermal", "p2_parallel"):
        assert (ROOT / "results" / study / "summary.md").exists()


def test_refuse_truck_targets_and_a_fresh_iecms_run():
    """Issue 5's targets on the committed full cycles (corrected fuel / DP: collocation and PMP
    within 0.1 %, ECMS's best pair within 2 %, i-ECMS within 0.5 %), and i-ECMS re-run here on
    every full cycle from the committed PMP lambda0 (the same fuel, up to the lambda0's printing)."""
    import hevoc

    tool = load_tool()
    for cycle, mode in tool.TRUCK_CASES:
        t = pd.read_csv(ROOT / "results" / "refuse_truck" / f"{cycle}_{mode}" / "comparison.csv").set_index("method")
        rel = t["relative_to_dp"]
        assert abs(rel["collocation"] - 1) < 1e-3 and abs(rel["pmp"] - 1) < 1e-3, cycle
        assert rel["ecms"] - 1 < 2e-2 and rel["iecms"] - 1 < 5e-3, cycle
        assert (t.loc[["collocation", "pmp", "ecms", "iecms"], "soe_bound_violation"] == 0).all(), cycle
        p = hevoc.load_problem("refuse_truck", cycle=cycle, mode=mode)
        ie = hevoc.solve(p, method="iecms", lambda0_g=t.loc["pmp", "lambda0_g"])
        # the committed lambda0 is printed to 1e-6 g, and a causal rollout's hard switches (the SOE
        # bounds, the reserve) make its fuel a step function of lambda0 at that scale: on Route 3,
        # +-1e-6 g moves it by up to 1.7e-5 (measured); 5e-5 covers that, round-off aside
        np.testing.assert_allclose(ie.fuel_corrected_g, t.loc["iecms", "fuel_corrected_g"], rtol=5e-5, err_msg=cycle)
        assert ie.fuel_corrected_g / t.loc["dp", "fuel_corrected_g"] - 1 < 5e-3, cycle  # the fresh run too
        assert ie.soe_bound_violation == 0, cycle


@pytest.mark.slow  # ~13 s of CPU (a full US06 comparison on two states); the EcoCAR case above reproduces every run
def test_ecocar_thermal_results_meet_the_targets_and_reproduce(tmp_path):
    """results/ecocar_thermal (the general-model issue's pack-temperature study): collocation, DP
    and PMP within 0.1 % of each other where the temperature bound is loose; lambda_T negative and
    zero at tf; the 35 C bound active in the plug-in mode (collocation and DP within 0.1 % there too);
    one case re-run here (the same table)."""
    tool = load_tool()
    for name, _cycle, _mode, overrides, _text in tool.THERMAL_CASES:
        t = pd.read_csv(ROOT / "results" / "ecocar_thermal" / name / "comparison.csv").set_index("method")
        assert t["success"].all() or "temperature_max_K" in overrides, name
        if "temperature_max_K" not in overrides:
            rel = t["relative_to_dp"]
            assert abs(rel["collocation"] - 1) < 1e-3 and abs(rel["pmp"] - 1) < 1e-3, name
            assert t.loc["collocation", "lambda0_T_K"] < 0, name
        else:
            assert t.loc["collocation", "final_T_K"] <= overrides["temperature_max_K"] + 1e-6
            # the active bound: DP on its finer temperature grid (tools/make_results.py
            # THERMAL_DP_OPTIONS) within 0.1 % of collocation as well
            assert abs(t.loc["collocation", "relative_to_dp"] - 1) < 1e-3, name
    name, cycle, mode, overrides, _ = tool.THERMAL_CASES[2]  # us06_cd: the quickest (~12 s)
    committed = pd.read_csv(ROOT / "results" / "ecocar_thermal" / name / "comparison.csv")
    tool.run_thermal_case(name, cycle, mode, overrides, tmp_path)
    fresh = pd.read_csv(tmp_path / "comparison.csv")
    assert list(fresh["method"]) == list(committed["method"])
    for col in ("fuel_g", "cost_g", "lambda0_zeta", "lambda0_T_K", "final_T_K"):
        np.testing.assert_allclose(fresh[col], committed[col], rtol=1e-6, atol=1e-6, err_msg=col)


def test_p2_parallel_results_meet_the_targets():
    """results/p2_parallel (issue 16), the committed tables (no solve): PMP no worse than DP and
    within 0.3 % of it (DP at the data's grids with the problem file's refinement of the split: 10
    local minima and the one-sided limits; without them DP was 0.82 % above PMP on UDDS cs); the
    relaxation's lower bound (a local optimum of the relaxed NLP on the smooth twin) below every
    integer solution of the model it bounds (DP's and PMP's schedules held and the rounded one, on
    the smooth twin: ``below_integers``), its gap at most 1 %. PMP and ECMS on the published model's
    exact maps are *not* asserted above the twin's bound (summary.md states where they lie), but above
    the dual bound of the published problem, the best of them within 1 % of it. That the committed DP
    figure is what the code gives: the slow test below (CI)."""
    import hevoc

    tool = load_tool()
    for name, cycle, mode, _text in tool.P2_CASES:
        folder = ROOT / "results" / "p2_parallel" / name
        t = pd.read_csv(folder / "comparison.csv").set_index("method")
        relax = pd.read_csv(folder / "relaxation.csv").iloc[0]
        assert list(t.index) == ["dp", "pmp", "ecms", "iecms", "collocation"], name
        assert t.loc[["dp", "pmp", "ecms", "collocation"], "success"].all(), name
        assert t.loc["pmp", "relative_to_dp"] <= 1.0, name
        # issue 16: PMP and DP within 0.3 % (DP at the data's grids with the file's refinement of the split)
        assert abs(t.loc["pmp", "relative_to_dp"] - 1.0) <= 0.003, name
        lb = relax["lower_bound_g"]
        assert lb == pytest.approx(t.loc["collocation", "lower_bound_g"], rel=1e-8)
        # not asserted against DP's fuel: DP solves the published model, the bound is of the smooth twin
        # (with the split refined DP now lies below it, 337.266 g against 337.854 g on UDDS cs)
        for col in ("rounded_fuel_g", "dp_schedule_smooth_fuel_g", "pmp_schedule_smooth_fuel_g"):
            assert lb <= relax[col] + 1e-7, (name, col)  # Ipopt's tolerance on a few hundred grams
        # compared like with like: integer solutions of the smooth twin the relaxation bounds
        assert 0 <= relax["gap"] <= 0.01 and relax["bound_status"] == "below_integers", name
        assert relax["bound_margin_g"] >= -1e-7, name
        assert relax["rounded_fuel_g"] == pytest.approx(t.loc["collocation", "fuel_g"], rel=1e-8)
        p = hevoc.load_problem("p2_parallel", cycle=cycle, mode=mode)  # its final condition (no solve)
        # the problem as stated: its dual bound (weak duality on the published model, each step's inner
        # minimum on the grid) below every integer solution of that model meeting the final condition,
        # the best of them at most 1 % above it (issue 16)
        dual = relax["published_lower_bound_g"]
        lo, hi = float(p.x_final_lo[0]) - 1e-9, float(p.x_final_hi[0]) + 1e-9
        met = t.loc[["dp", "pmp", "ecms", "iecms"]]
        met = met[(met["final_zeta"] >= lo) & (met["final_zeta"] <= hi)]
        assert {"dp", "pmp"} <= set(met.index), name
        assert (met["fuel_g"] >= dual).all() and relax["published_bound_status"] == "dual_grid", name
        assert met["fuel_g"].min() / dual - 1 <= 0.01, name
    for f in ("summary.md", "environment.md"):
        assert (ROOT / "results" / "p2_parallel" / f).exists()


@pytest.mark.slow  # ~30 s of CPU (DP refined on the whole UDDS); every run, notebook 07's quick run solves
# DP with the file's settings on the first 300 s and test_p2_dp_refinement.py the same refinement on 70 s
def test_p2_parallel_committed_dp_reproduces():
    """DP re-run with the problem file's settings (as compare's) on each committed P2 case gives the
    committed fuel (deterministic: printed to 1e-6 relative)."""
    import hevoc

    tool = load_tool()
    for name, cycle, mode, _text in tool.P2_CASES:
        t = pd.read_csv(ROOT / "results" / "p2_parallel" / name / "comparison.csv").set_index("method")
        p = hevoc.load_problem("p2_parallel", cycle=cycle, mode=mode)
        dp = hevoc.solve(p, method="dp", **p.method_defaults["dp"])  # the file's settings, as compare's
        assert dp.fuel_g == pytest.approx(t.loc["dp", "fuel_g"], rel=1e-6), name
