"""Issue 13, the rest: --cap-power in every method and in compare, results that are right or
flagged (exit 3), strict JSON, the lambda0 the causal strategies use, memory estimated before
allocating."""

import json
import math
import pathlib
import re

import numpy as np
import pytest

import hevoc
from hevoc.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[2]

#: measured on the EcoCAR with a 40 kW genset on US06: 19 steps ask for more than storage (29.7 kW at
#: 150 A) and genset can give together; what they could not have is 264.6 kJ
CAPPED_STEPS = 19
UNMET_J = 264601.62


def _strict(text):
    def refuse(name):
        raise AssertionError(f"bare {name} in JSON output")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def genset40(tmp_path_factory):
    """The EcoCAR with a 40 kW genset (problems/ecocar_phev.toml, one value changed)."""
    text = (ROOT / "problems" / "ecocar_phev.toml").read_text()
    assert "power_max_W = 95.0e3" in text
    path = tmp_path_factory.mktemp("genset40") / "ecocar_40kW.toml"
    path.write_text(text.replace("power_max_W = 95.0e3", "power_max_W = 40.0e3", 1))
    return path


def test_capped_request_is_refused_without_cap_power(genset40):
    with pytest.raises(hevoc.InfeasibleProblemError, match="cap_power=True"):
        hevoc.load_problem(genset40, cycle="us06", mode="cs")


def test_collocation_solves_a_capped_problem_and_reports_the_unmet_energy(genset40):
    p = hevoc.load_problem(genset40, cycle="us06", mode="cs", cap_power=True)
    # the capped steps have one control (full storage and genset): its bounds are equal, never crossed
    assert np.all(p.P_lo_W <= p.P_hi_W)
    col = hevoc.solve(p)  # was CasADi's "Ill-posed problem detected: LBX[690] <= UBX[690]"
    pmp = hevoc.solve(p, method="pmp")
    assert col.success and col.status == "Solve_Succeeded"
    assert col.fuel_g == pytest.approx(pmp.fuel_g, rel=1e-6)
    for sol in (col, pmp):
        assert sol.unmet_energy_J == pytest.approx(UNMET_J, rel=1e-6)
        assert sol.capped_steps == CAPPED_STEPS
        t = sol.table
        unmet = t["P_unmet_W"].to_numpy()[:-1]
        assert np.count_nonzero(unmet) == CAPPED_STEPS
        assert float(np.sum(unmet * p.h_s)) == pytest.approx(sol.unmet_energy_J, rel=1e-12)
        capped = unmet > 0
        # at a capped step the storage gives its most and the genset its most
        np.testing.assert_allclose(t["P_ress_W"].to_numpy()[:-1][capped], p.P_hi_W[capped], rtol=1e-6)
        np.testing.assert_allclose(t["P_gen_W"].to_numpy()[:-1][capped], 40e3, rtol=1e-6)


def test_compare_with_cap_power_reports_the_unmet_energy(genset40, capsys):
    p = hevoc.load_problem(genset40, cycle="us06", mode="cs", cap_power=True)
    c = hevoc.compare(p, ["dp", "collocation"], costate=False)
    assert list(c.table["unmet_energy_J"]) == pytest.approx([UNMET_J] * 2, rel=1e-6)
    assert c.table["success"].all()
    assert f"UNMET request: {UNMET_J / 3.6e6:.4f} kWh at {CAPPED_STEPS} capped step(s)" in c.to_markdown()
    rc = main(["compare", str(genset40), "--cycle", "us06", "--mode", "cs", "--cap-power", "--methods",
               "collocation", "--json"])
    assert rc == 0
    data = _strict(capsys.readouterr().out)
    assert data["methods"]["collocation"]["unmet_energy_J"] == pytest.approx(UNMET_J, rel=1e-6)


def test_costate_report_passes_on_a_capped_problem(genset40):
    # the capped US06 touches zeta_min at 334, 424-426 and 445 s; the first contacts move lambda by
    # 0.4-0.9 %, less than a detected jump (1 %): the arcs of the constancy check still end there
    p = hevoc.load_problem(genset40, cycle="us06", mode="cs", cap_power=True)
    rep = hevoc.costate_report(p)
    row = rep.checks.set_index("check").loc["lambda constant when d eps/d zeta = 0"]
    assert row["applicable"] and row["passed"] and row["error"] < 1e-6, row
    assert rep.passed, rep.to_markdown()


def test_a_window_no_strategy_can_keep_is_refused_at_load(genset40):
    # a window of +-0.005 around zeta0 with a 40 kW genset on US06: the capped steps' forced
    # discharges (29.7 kW each) empty it, whatever the strategy: the highest-SOE envelope (the
    # genset at its maximum throughout) proves it before any method runs
    with pytest.raises(hevoc.InfeasibleProblemError, match=r"the SOE falls below zeta_min = 0.345 at t = \d+ s .*"
                       r"whatever the energy management"):
        hevoc.load_problem(genset40, cycle="us06", mode="free", cap_power=True, zeta_min=0.345, zeta_max=0.355)


def test_ecms_flags_a_trajectory_that_leaves_the_soe_bounds():
    # a window of +-0.001 the plain ECMS (no SOE feedback) leaves on US06 though strategies that keep it exist
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="free", zeta_min=0.349, zeta_max=0.351)
    sol = hevoc.solve(p, method="ecms")
    assert not sol.success
    assert sol.soe_bound_violation > 5e-4
    assert "the SOE leaves its bounds [0.349, 0.351] by up to" in sol.status
    # the EcoCAR's own window is kept (US06, the causal strategies' defaults)
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="free")
    for method in ("ecms", "iecms", "aecms"):
        sol = hevoc.solve(p, method=method)
        assert sol.success and sol.status == "completed" and sol.soe_bound_violation == 0.0, method


def test_cli_exits_3_on_an_invalid_causal_result(tmp_path, capsys):
    text = (ROOT / "problems" / "ecocar_phev.toml").read_text()
    narrow, n = re.subn(r"\[modes\.free\][^\[]*", "[modes.free]\nzeta_min = 0.349\nzeta_max = 0.351\n"
                        "zeta_initial = 0.35\n\n", text)
    assert n == 1
    path = tmp_path / "narrow.toml"
    path.write_text(narrow)
    rc = main(["solve", str(path), "--cycle", "us06", "--mode", "free", "--method", "ecms"])
    cap = capsys.readouterr()
    assert rc == 3
    assert "NOT A VALID SOLUTION" in cap.out and "the SOE leaves its bounds [0.349, 0.351]" in cap.out
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hevoc: solver failed: ecms on ")
    rc = main(["solve", str(path), "--cycle", "us06", "--mode", "free", "--method", "ecms", "--json"])
    cap = capsys.readouterr()
    assert rc == 3 and _strict(cap.out)["success"] is False


def test_a_nan_cost_is_flagged_with_strict_json():
    import casadi as ca

    cyc = hevoc.cycles.load("udds").head(200)
    # the terminal cost is NaN below zeta = 0.36: where ECMS ends
    f = hevoc.CustomCost(lambda s: s.fuel_rate_gps, terminal=lambda zf, pr: 1000 * ca.sqrt(zf - 0.36))
    p = hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cs", formulation=f)
    sol = hevoc.solve(p, method="ecms")
    assert not sol.success and "cost_g is nan (not finite)" in sol.status
    data = _strict(sol.to_json())
    assert data["cost_g"] is None and data["null_reasons"]["cost_g"] == "NaN (not a number)"


def test_causal_strategies_report_the_costate_they_used():
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    a = hevoc.solve(p, method="aecms")
    # adaptive ECMS starts on its prior -m1 E = -1e-4 g/J x 24.8 MJ with no SOE error
    assert a.lambda0_g == pytest.approx(-2480.0, abs=1e-9)
    assert a.diagnostics["lambda_prior_g"] == pytest.approx(-2480.0, abs=1e-9)
    i = hevoc.solve(p, method="iecms", lambda0_g=-2385.6)
    assert i.lambda0_g == pytest.approx(-2385.6, abs=1e-9) and i.lambda_final_g == pytest.approx(-2385.6, abs=1e-9)
    e = hevoc.solve(p, method="ecms", s_dis=2.8, s_chg=2.8)
    # -s p(zeta0) E / Q_lhv with p(zeta0) = 1: -2.8 x 24.8e6 / 29.2e3 g
    assert e.lambda0_g == pytest.approx(-2.8 * 24.8e6 / 29.2e3, rel=1e-12)
    assert np.all(np.isfinite(a.table["lambda_g"])) and np.all(np.isfinite(e.table["lambda_g"]))
    # at standstill every step keeps the storage idle (no SOE change to divide the price by): the
    # co-state reported was 0.0 there, for the -2480 g the strategies used
    idle = hevoc.cycles.Cycle("idle", np.arange(31.0), np.zeros(31))
    q = hevoc.load_problem("ecocar_phev", cycle=idle, mode="cs")
    assert hevoc.solve(q, method="aecms").lambda0_g == pytest.approx(-2480.0, abs=1e-9)
    s = hevoc.solve(q, method="iecms", lambda0_g=-2480.0)
    assert s.lambda0_g == pytest.approx(-2480.0, abs=1e-9) and s.lambda_final_g == pytest.approx(-2480.0, abs=1e-9)


def test_compare_json_is_strict_with_reasons(capsys):
    rc = main(["compare", "problems/ecocar_phev.toml", "--cycle", "us06", "--mode", "cs", "--methods",
               "collocation,pmp", "--json"])
    assert rc == 0
    data = _strict(capsys.readouterr().out)
    tf = next(c for c in data["costate_checks"] if c["check"].startswith("lambda(tf) = dphi/dzeta"))
    assert tf["applicable"] is False and tf["error"] is None
    assert tf["null_reasons"] == {"error": "NaN (not a number)"}


def test_memory_is_estimated_before_allocating(capsys):
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    with hevoc.settings.override(memory_limit_MB=50.0):
        # 1370 x 10001 cost-to-go (8 bytes each, 104.5 MiB) and its mask (1 byte each, 13.1 MiB), and the
        # candidates of a chunk of 1369 steps with their arcs (3 x 1369 x 206 x 8 bytes, 6.45 MiB)
        with pytest.raises(hevoc.InsufficientMemoryError) as info:
            hevoc.solve(p, method="dp", grid_soe=10001)
        msg = str(info.value)
        assert ("needs about 124 MiB (cost-to-go 105 MiB, its penalty mask 13.1 MiB, candidate controls and arcs "
                "6.45 MiB), more than the 50 MiB allowed (hevoc.settings.memory_limit_MB); reduce grid_soe") in msg
        with pytest.raises(hevoc.InsufficientMemoryError,
                           match=r"collocation on .* \(136900 mesh intervals: 1369 steps x intervals_per_step=100.*"
                                 r"reduce intervals_per_step"):
            hevoc.solve(p, intervals_per_step=100)
        assert isinstance(info.value, MemoryError) and isinstance(info.value, hevoc.ParameterError)
    # without a setting: what the machine has (no machine has a terabyte for one DP)
    rc = main(["solve", "problems/ecocar_phev.toml", "--cycle", "udds", "--mode", "cs", "--method", "dp",
               "--grid-soe", "100000000"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "needs about 1.12 TiB" in err and "reduce grid_soe" in err
    rc = main(["solve", "problems/ecocar_thermal.toml", "--cycle", "us06", "--mode", "cs", "--method", "dp",
               "--grid", "zeta=100000", "--grid", "T_K=100000"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "needs about 60.1 TiB" in err and "reduce the grid points of the states" in err  # 11 bytes per node
    # the general DP checks it itself, called directly too (a state the grid does not name counts
    # with its default points: 201 SOE nodes here beside 10^6 temperatures, 601 time nodes)
    from hevoc.ocp.dp import solve_dp

    thermal = hevoc.load_problem("ecocar_thermal", cycle="us06", mode="cs")
    with pytest.raises(hevoc.InsufficientMemoryError,
                       match=r"grid zeta=201, T_K=1000000\) needs about 1.21 TiB \(cost-to-go 900 GiB, "
                             r"its penalty masks 225 GiB, outside-bound masks 113 GiB"):
        solve_dp(thermal, grid={"T_K": 1_000_000})


def test_check_fits_without_a_known_limit(monkeypatch):
    from hevoc import _memory

    monkeypatch.setattr(_memory, "available_bytes", lambda: (None, "unknown"))
    _memory.check_fits(math.inf, "anything", "nothing")  # nothing can be told: nothing is refused


def test_cap_power_on_the_thermal_model():
    """A 40 kW genset on US06 with the pack temperature: without cap_power the request the storage cannot
    serve at its best SOE and temperature is refused at load; with it the request is capped at what the
    pack gives in every state it can reach (its current limit at the coldest temperature it can have:
    it only gains heat, from 25 C), the excess reported, and collocation solves the capped problem."""
    from hevoc.ocp import storage_power_limits_W

    params = {"genset.power_max_W": 40e3}
    cycle = hevoc.cycles.load("us06").head(420)
    with pytest.raises(hevoc.InfeasibleProblemError, match=r"cannot deliver the power request at 3 step\(s\) .*best SOE "
                       r"and temperature\); pass cap_power=True"):
        hevoc.load_problem("ecocar_thermal", cycle=cycle, mode="cs", params=params)
    p = hevoc.load_problem("ecocar_thermal", cycle=cycle, mode="cs", params=params, cap_power=True)
    # V_oc = 363 V, I_max = 150 A: P_max = V I - R(T) I^2, R(T) = 1.1 ohm exp(3500 K (1/T - 1/298.15 K))
    from hevoc.components.thermal import PackThermal

    powertrain = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs").model
    pack = PackThermal(heat_capacity_JpK=2e5, conductance_WpK=20.0, ambient_K=298.15, activation_K=3500.0)
    best, guaranteed = storage_power_limits_W(powertrain, pack, zeta_range=(0.32, 0.38),
                                              temperature_range_K=(298.15, 333.15))
    assert guaranteed == pytest.approx(363 * 150 - 1.1 * 150**2, rel=1e-12)
    R_hot = 1.1 * math.exp(3500 * (1 / 333.15 - 1 / 298.15))
    assert best == pytest.approx(363 * 150 - R_hot * 150**2, rel=1e-12)
    names = p.model.signal_names
    W = dict(zip(names, p.W))
    assert np.all(W["P_req_W"] <= 29.7e3 + W["P_gen_max_W"] + 1e-6)
    capped = W["P_unmet_W"] > 0
    assert capped.sum() >= 3
    sol = hevoc.solve(p, method="collocation")
    assert sol.success, sol.status
    assert sol.scalars["capped_steps"] == capped.sum()
    assert sol.scalars["unmet_energy_J"] == pytest.approx(float(np.sum(W["P_unmet_W"] * p.h_s)), rel=1e-12)
    assert sol.final_state["zeta"] == pytest.approx(0.35, abs=1e-6)
