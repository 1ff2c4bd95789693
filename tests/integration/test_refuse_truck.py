"""The refuse truck (issue 5) on short horizons: every method on the ultracapacitor model.

The full cycles and the 31,200-step shift are in bench/bench_truck.py and results/refuse_truck/.
Tolerances: collocation (Ipopt tol 1e-10) and DP (601-point grid) differ by the grid's
interpolation error, measured 1e-6 to 1e-4 relative here; 1e-3 is the bound asserted.
"""

import json
import numpy as np
import pytest

import hevoc
from hevoc import cycles


@pytest.fixture(scope="module")
def route():
    """The first 200 s of Route 1: 8 stops with PTO lifts, no SOE bound reached (the SOE within
    [0.49, 0.75] of [0.25, 1]). 200 s, not 400 s (15 stops): what these tests assert does not depend on
    the length (collocation and DP agree to the grid's interpolation error, 6e-9 relative here; PMP to
    its arcs', 1.4e-6; lambda's spread 7 % of its size, the bound asserted 1 %), and PMP's shooting
    takes most of the three route tests' CPU (13.8 s on 400 s, 9.4 s on 200 s)."""
    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("route1").head(200), mode="free")
    sols = {m: hevoc.solve(p, method=m) for m in ("collocation", "dp", "pmp")}
    return p, sols


@pytest.fixture(scope="module")
def approach():
    """The first 160 s of the Approach: a stop at a traffic light fills the pack (zeta_max), and
    the hard braking charges at the current limit (a mixed constraint P >= P_min(zeta)). Both come
    before 160 s: on 160 s as on 240 s PMP takes 3 arcs, lies 3e-8 (240 s: 1.7e-6) above
    collocation, the pack fills to 4e-12, two steps charge at the limit with the same 6.99 g jump of
    lambda, DP is 4.6e-5 (2.2e-5) above; the three solves 4.2 -> 3.1 s of CPU."""
    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("approach").head(160), mode="free")
    return p, {m: hevoc.solve(p, method=m) for m in ("collocation", "dp", "pmp")}


# Route 3 (600 steps, both SOE bounds touched) takes PMP's contact search ~25 s of CPU per mode: slow
# studies; the Approach (160 steps, a full pack and the current limit) covers the same arcs every run.
_ROUTE3 = pytest.mark.slow


@pytest.mark.parametrize("name, steps, mode", [("approach", 160, "free"),
                                              pytest.param("route3", 600, "free", marks=_ROUTE3),
                                              pytest.param("route3", 600, "cs", marks=_ROUTE3)])
def test_pmp_with_contacts_meets_collocation(name, steps, mode, approach):
    """Contacts with both SOE bounds (the pack emptied before a braking that fills it): PMP's
    contact arcs give the constrained optimum. Tolerance 1e-4: PMP's arcs are the 4-substep RK4
    the re-evaluation uses, as collocation's are; the
    earlier single-co-state arcs were 0.57 % and 0.80 % above on the two free cases, and the
    charge-sustaining one ended in a NaN trajectory."""
    if name == "approach":
        p, s = approach
        col, pm = s["collocation"], s["pmp"]
    else:
        p = hevoc.load_problem("refuse_truck", cycle=cycles.load(name).head(steps), mode=mode)
        col, pm = hevoc.solve(p), hevoc.solve(p, method="pmp")
    if mode == "cs":  # the final SOE back where it started, to the contact search's tolerance
        assert pm.table["zeta"].iloc[-1] == pytest.approx(p.zeta_initial, abs=1e-7)
    assert pm.success and pm.diagnostics["state_constraints"] == "contact arcs"
    assert pm.diagnostics["arcs"] >= 3  # the co-state jumps at the contacts
    assert pm.fuel_corrected_g == pytest.approx(col.fuel_corrected_g, rel=1e-4)
    z = pm.table["zeta"].to_numpy()
    assert z.min() >= p.zeta_min - 1e-9 and z.max() <= p.zeta_max + 1e-9
    rep = hevoc.costate_report(p, col, pm)
    check = rep.checks.set_index("check").loc["PMP co-state within 2 % of collocation (no bound active)"]
    assert check["applicable"] and check["passed"], check["detail"]


def test_collocation_dp_and_pmp_agree_without_contacts(route):
    p, s = route
    ref = s["collocation"].fuel_corrected_g
    assert s["collocation"].diagnostics["transcription"] == "rk4"
    # the NLP's arcs are the re-evaluation's own (4 RK4 substeps, no bound relaxation): what remains
    # is the defect tolerance, 1e-10 / D per step (D = 2,000 here), measured 7.6e-14 over 400 steps
    # (1.1e-15 over these 200); 2 substeps left 1.8e-10 (9.7e-9 with Ipopt's bound relaxation of 1e-8)
    assert s["collocation"].scalars["soe_model_error"] < 1e-11
    assert s["dp"].diagnostics["arc_path"] == "tabulated"
    for m in ("dp", "pmp"):
        assert s[m].fuel_corrected_g == pytest.approx(ref, rel=1e-3), m
        assert s[m].fuel_corrected_g >= ref * (1 - 1e-8), m  # nothing beats the NLP optimum
    radau = hevoc.solve(p, transcription="radau", degree=3)
    assert radau.fuel_corrected_g == pytest.approx(ref, rel=1e-6)


def test_costate_varies_in_time_and_the_theory_holds(route):
    p, s = route
    lam = s["collocation"].table["lambda_g"].to_numpy()
    assert np.ptp(lam) > 0.01 * np.abs(lam).max()  # eps depends on zeta: lambda is not constant
    rep = hevoc.costate_report(p, s["collocation"], s["pmp"], s["dp"])
    checks = rep.checks.set_index("check")
    for name in ("lambda' = -dH/dzeta along the collocation solution", "lambda(tf) = dphi/dzeta (4.78)",
                 "dH/dP = 0 at interior controls", "i-ECMS factor s(t) = -lambda eps Q_lhv / E (4.84)",
                 "PMP co-state within 2 % of collocation (no bound active)",
                 "DP co-state within 2 % of collocation (no bound active)"):
        assert checks.loc[name, "applicable"] and checks.loc[name, "passed"], (name, checks.loc[name, "detail"])


def test_a_full_pack_and_the_current_limit(approach):
    p, s = approach
    col, dp = s["collocation"], s["dp"]
    assert col.table["zeta"].max() == pytest.approx(p.zeta_max, abs=1e-6)
    assert dp.fuel_corrected_g == pytest.approx(col.fuel_corrected_g, rel=1e-3)
    # charging at the current limit while braking: the co-state moves fast there (mu dP_min/dzeta)
    t = col.table
    lo, _ = p.numpy("power_bounds")(t["zeta"].to_numpy()[:-1])
    at_limit = np.abs(t["P_ress_W"].to_numpy()[:-1] - lo) < 1.0
    assert at_limit.any()
    k = int(np.flatnonzero(at_limit)[0])
    assert t["lambda_g"].iloc[k + 1] - t["lambda_g"].iloc[k] > 1.0  # g, a jump without a bound contact


def test_causal_strategies_on_the_route(route):
    p, s = route
    ref = s["dp"].fuel_corrected_g
    ie = hevoc.solve(p, method="iecms", lambda0_g=s["pmp"].lambda0_g)
    assert ie.diagnostics["penalty"]  # the co-state varies: i-ECMS with the SOE penalty (seed 4.12)
    assert ie.fuel_corrected_g / ref - 1 < 5e-3
    table, best = hevoc.ecms_sweep(p, [2.0, 2.3, 2.6], [2.0, 2.3, 2.6])
    assert best["fuel_corrected_g"] / ref - 1 < 2e-2
    assert (table["fuel_corrected_g"] >= ref * (1 - 1e-6)).all()
    a = hevoc.solve(p, method="aecms")
    assert a.fuel_corrected_g / ref - 1 < 3e-2 and a.scalars["soe_bound_violation"] == 0


def test_iecms_keeps_the_reserve_for_the_on_ramp():
    """The first 200 s of Return: a 33-s on-ramp (t = 149-181 s) where the loaded truck asks
    ~15 kW more than the genset's 200 kW, after a 30-mph cruise at which a stop would return more
    than the pack holds (the anticipating reference sits at the bottom of the window). The
    60-s preview reserve keeps i-ECMS in the SOE bounds and within the issue's 0.5 % of DP;
    without it the pack runs empty on the ramp (adaptive ECMS alike)."""
    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("return").head(200), mode="free")
    dp, pm = hevoc.solve(p, method="dp"), hevoc.solve(p, method="pmp")
    ie = hevoc.solve(p, method="iecms", lambda0_g=pm.lambda0_g)
    assert ie.diagnostics["zeta_ref"] == "regen_reference" and ie.diagnostics["reserve_max"] > 0.45
    assert ie.soe_bound_violation == 0
    assert ie.fuel_corrected_g / dp.fuel_corrected_g - 1 < 5e-3  # measured 1.4e-3
    blind = hevoc.solve(p, method="iecms", lambda0_g=pm.lambda0_g, preview_s=0.0)
    assert blind.soe_bound_violation > 0.1  # measured 0.19 below zeta_min
    # adaptive ECMS (SOE feedback, no lambda0) with the same reserve: within the bounds as well
    ae, ae_blind = hevoc.solve(p, method="aecms"), hevoc.solve(p, method="aecms", preview_s=0.0)
    assert ae.soe_bound_violation == 0 and ae_blind.soe_bound_violation > 0.05


def test_discharge_reserve_is_what_the_forced_discharges_take():
    """From the reserve at a node, the forced discharges of the next 60 s (the genset at its
    maximum, the storage supplying the rest) end exactly at zeta_min: the backward integration
    on the model's arcs is exact up to its one fixed-point correction (second order in a step's
    SOE change, ~1e-8 here)."""
    from hevoc.ecms import discharge_reserve
    from hevoc.rollout import ArcModel, CausalRollout

    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("return").head(200), mode="free")
    r = discharge_reserve(p, 60.0)
    assert r.shape == (p.n_steps + 1,)
    # the ramp's need (33 s at ~15 kW: 0.25 of the pack) from 60 s before it, falling through it
    assert r[149] == pytest.approx(0.502, abs=1e-3) and np.all(r[182:] == p.zeta_min)
    assert np.all(np.diff(r[149:183]) < 0)
    m = ArcModel(p, 3)
    for k in (int(np.argmax(r)), 140, 160):
        z, j = r[k], k
        while j < p.n_steps and p.t_s[j] < p.t_s[k] + 60.0:
            d, _ = m.arcs(np.array([z]), np.array([max(p.P_lo_W[j], 0.0)]), np.array([j]))
            z, j = z + d[0], j + 1
        assert z == pytest.approx(p.zeta_min, abs=1e-6), k
    np.testing.assert_array_equal(discharge_reserve(p, 0.0), p.zeta_min)  # no preview: no reserve
    with pytest.raises(hevoc.ParameterError, match="zeta_floor has shape"):
        CausalRollout(p, 21).run_compiled(0, [[-1.0, 0.0]], floor=r[:-1])
    with pytest.raises(hevoc.ParameterError, match="preview_s"):
        discharge_reserve(p, -1.0)


def test_iecms_reference_per_step():
    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("route2").head(120), mode="free")
    const = hevoc.solve(p, method="iecms", lambda0_g=-115.0, zeta_ref=0.6)
    steps = hevoc.solve(p, method="iecms", lambda0_g=-115.0, zeta_ref=np.full(p.n_steps, 0.6))
    assert (const.diagnostics["zeta_ref"], steps.diagnostics["zeta_ref"]) == ("constant", "per_step")
    np.testing.assert_array_equal(const.table["zeta"], steps.table["zeta"])
    with pytest.raises(hevoc.ParameterError, match=r"shape \(3,\).*shape \(120,\)"):
        hevoc.solve(p, method="iecms", lambda0_g=-115.0, zeta_ref=[0.5, 0.5, 0.5])
    with pytest.raises(hevoc.ParameterError, match=r"zeta_ref\[0\]=0.1 \(120 values\)"):
        hevoc.solve(p, method="iecms", lambda0_g=-115.0, zeta_ref=np.full(p.n_steps, 0.1))


def test_iecms_with_a_reserve_beyond_the_pack(monkeypatch):
    """A 15 % heavier truck with 40 kW more PTO on Return's on-ramp: the forced discharges of the
    preview take more than the pack holds (reserve above zeta_max). No strategy can keep the SOE
    bounds there, and loading the problem says so; with that check off, i-ECMS keeps the pack full,
    stays within zeta_max, counts the nodes and flags the trajectory that falls below zeta_min."""
    import hevoc.problem

    c = cycles.load("return").head(260)
    heavy = cycles.Cycle("heavy", c.time_s, c.speed_mps, c.grade_rad, c.P_pto_W + 40e3, c.P_acc_W, c.mass_kg * 1.15)
    with pytest.raises(hevoc.InfeasibleProblemError, match=r"the SOE falls below zeta_min = 0.25 at t = 180 s"):
        hevoc.load_problem("refuse_truck", mode="free", cycle=heavy)
    monkeypatch.setattr(hevoc.problem, "check_servable", lambda spec, steps: None)
    q = hevoc.load_problem("refuse_truck", mode="free", cycle=heavy)
    s = hevoc.solve(q, method="iecms", lambda0_g=-114.5)
    assert s.diagnostics["reserve_max"] > q.zeta_max and s.diagnostics["reserve_above_zeta_max_nodes"] > 0
    assert s.table["zeta"].max() <= q.zeta_max + 1e-9
    assert not s.success and "the SOE leaves its bounds [0.25, 1]" in s.status


def test_iecms_options_are_checked():
    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("route2").head(60), mode="free", zeta_initial=1.0)
    s = hevoc.solve(p, method="iecms", lambda0_g=-115.0, zeta_ref=np.full(p.n_steps, 0.6))  # zeta0 on a bound
    assert s.diagnostics["zeta_ref"] == "per_step"
    with pytest.raises(hevoc.ParameterError, match="zeta_ref, n_p1 shape the SOE penalty, which is off"):
        hevoc.solve(p, method="iecms", lambda0_g=-115.0, penalty_on=False, zeta_ref=0.6, n_p1=3)
    with pytest.raises(hevoc.ParameterError, match="not numeric"):
        hevoc.solve(p, method="iecms", lambda0_g=-115.0, zeta_ref=["a"] * p.n_steps)
    off = hevoc.solve(p, method="iecms", lambda0_g=-115.0, penalty_on=False)
    assert (off.diagnostics["zeta_ref"], off.diagnostics["n_p1"]) == (None, None)


def test_compare_on_the_command_line(tmp_path, capsys):
    from hevoc.cli import main

    path = tmp_path / "route3_head.csv"
    cycles.load("route3").head(150).to_frame().to_csv(path, index=False)
    rc = main(["compare", "problems/refuse_truck.toml", "--cycle", str(path), "--mode", "free",
               "--methods", "dp,collocation,ecms", "--ecms-factors", "2.3,2.3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["methods"]
    assert rows["collocation"]["relative_to_dp"] == pytest.approx(1.0, abs=1e-3)
    assert rows["ecms"]["relative_to_dp"] < 1.05
