"""Collocation (b) of the P2 (issue 16): the discrete controls relaxed by partial outer
convexification, sum-up rounding, the final solve on the rounded schedule.

Tolerances: Ipopt's (1e-8 on the scaled KKT conditions: ~1e-8 of SOC, ~1e-7 g of a few grams);
SUR's deviation bound is exact arithmetic on the given multipliers.
"""

from __future__ import annotations

import numpy as np
import pytest

import hevoc
from hevoc.components import p2_data
from hevoc.errors import ParameterError
from hevoc.ocp import solve_dp
from hevoc.ocp.parallel import fixed_schedule, parallel_ocp, relaxed_collocation, schedule_collocation
from hevoc.ocp.relaxation import BOUND_STATUS, admissible_modes, bound_report, relax, sum_up_rounding

#: a 25-s stretch of the data's UDDS (its first acceleration: the engine and the gears all matter)
K0, K1 = 20, 45


def test_sum_up_rounding_keeps_its_integral_bound():
    """SUR's schedule follows the multipliers' integral to (sum_{i=2}^M 1/i) h_max (the tight bound of
    Kirches, Lenders and Manns 2020), takes every integral column as it is, and never picks a mode
    that is not admissible."""
    rng = np.random.default_rng(7)
    M, n = 10, 400
    w = rng.random((M, n)) ** 3
    w /= w.sum(axis=0)
    h = rng.uniform(0.5, 1.0, n)
    b, dev = sum_up_rounding(w, h)
    acc = np.cumsum((w - np.eye(M)[:, b]) * h, axis=1)
    assert dev == pytest.approx(np.max(np.abs(acc)), rel=1e-12)
    assert dev <= sum(1.0 / i for i in range(2, M + 1)) * h.max()
    onehot = np.eye(M)[:, rng.integers(0, M, n)]
    assert np.array_equal(np.eye(M)[:, sum_up_rounding(onehot, h)[0]], onehot)
    adm = np.ones((M, n), dtype=bool)
    adm[0] = False
    assert np.all(sum_up_rounding(w, h, adm)[0] != 0)
    with pytest.raises(ParameterError, match="one column per step"):
        sum_up_rounding(w, h[:-1])


def test_bound_report_says_when_the_bound_is_confirmed():
    class Sol:
        method, cost_g = "dp", 10.0
    rep = bound_report(9.9, 10.0, confirm=Sol())
    assert rep["bound_status"] == "confirmed_by_dp" and rep["bound_rigorous"]
    assert rep["gap"] == pytest.approx(0.1 / 9.9, rel=1e-12)
    assert rep["bound_checks"] == {"dp": 10.0} and rep["bound_margin_g"] == pytest.approx(0.1, rel=1e-12)
    assert bound_report(10.1, 10.2, confirm=Sol())["bound_status"] == "contradicted"
    assert bound_report(9.9, 10.0)["bound_text"] == BOUND_STATUS["local"]
    # integer solutions of the same model: at or below all of them (not a certificate), or refuted by one
    rep = bound_report(9.9, 10.0, integers={"rounded": 10.0, "held": 9.95}, model="the twin")
    assert rep["bound_status"] == "below_integers" and not rep["bound_rigorous"] and rep["bound_model"] == "the twin"
    assert rep["bound_margin_g"] == pytest.approx(0.05, rel=1e-9)
    assert bound_report(9.9, 10.0, integers={"rounded": 10.0, "held": 9.8})["bound_status"] == "contradicted"
    # within Ipopt's tolerance (1e-9 relative) an integer solution at the bound is not below it
    assert bound_report(9.9, 9.9, integers={"rounded": 9.9 * (1 - 1e-10)})["bound_status"] == "below_integers"


@pytest.fixture(scope="module")
def stretch():
    v = p2_data.cycle().speed_mps[K0:K1]
    ocp = parallel_ocp(speed_mps=v, mode="cs")
    # started from DP (the default "best" also runs PMP, whose numba kernels take minutes to compile afresh)
    return ocp, relaxed_collocation(ocp, start="dp", dp_options={"grid": {"zeta": 301}, "control_points": 21,
                                                                 "refine": 1}, check_schedules=("dp",))


def test_admissible_modes_cover_the_dp_schedule(stretch):
    """Every (gear, engine state) DP uses is offered by the relaxation at that step (tested on the
    smooth twin at the SOC bounds and the initial SOC), and the engine-off mode has split 1 only."""
    ocp, sol = stretch
    smooth = parallel_ocp(**dict(ocp.parallel_args, variant="smooth"))
    modes, adm, u = admissible_modes(smooth)
    assert modes.shape == (10, 2) and adm.shape == (10, ocp.n_steps)
    dp = solve_dp(ocp, grid={"zeta": 301}, control_points=21, refine=1)
    sched = fixed_schedule(dp)
    for k in range(ocp.n_steps):
        m = np.flatnonzero((modes[:, 0] == sched["gear"][k]) & (modes[:, 1] == sched["engine_on"][k]))[0]
        assert adm[m, k]
    off = modes[:, 1] == 0
    assert np.all(np.isnan(u[0, off]) | (u[0, off] == 1.0))


def test_relaxation_bounds_the_integer_solutions(stretch):
    """The relaxed optimum lies below the rounded schedule's solution and DP's schedule held (both
    integer solutions of the same smooth model), so the bound is reported as below the integer
    solutions of the smooth twin (not rigorous: a local optimum of a nonconvex NLP); it is also
    below DP's fuel on the published model; the gap is at most 1 %, and the rounded solution lands
    on the cs target."""
    ocp, sol = stretch
    assert sol.success and sol.method == "collocation"
    assert sol.final_state["zeta"] == pytest.approx(0.6, abs=1e-8)
    lb = sol.lower_bound_g
    assert lb <= sol.fuel_g + 1e-7
    assert lb <= sol.diagnostics["dp_fuel_g"]
    assert 0.0 <= sol.gap <= 0.01
    assert sol.bound_status == "below_integers" and not sol.bound_rigorous
    assert "smooth twin" in sol.bound_model
    assert set(sol.bound_checks) == {"rounded schedule", "dp's schedule held"}
    assert sol.bound_margin_g >= -1e-7 and sol.bound_checks["rounded schedule"] == pytest.approx(sol.fuel_g, rel=1e-12)
    assert sol.diagnostics["schedule_from"] == "relaxation"
    assert sol.diagnostics["relaxation"]["started_from"] == "dp"
    rel = sol.diagnostics["relaxation"]
    assert rel["status"] == "Solve_Succeeded" and rel["relaxed_state_final"]["zeta"] == pytest.approx(0.6, abs=1e-8)
    assert rel["sur_integral_deviation_s"] <= sum(1.0 / i for i in range(2, 11)) * 1.0


def test_the_published_problem_is_bounded_by_its_dual(stretch):
    """Beside the twin's bound, the dual bound of the published problem itself
    (:mod:`hevoc.ocp.dual_bound`) lies below DP's solution of that model, with a gap under 1 %
    (DP unrefined, 8.059 g against ~7.76 g: 3.9 %; the test of the bound's gap to the refined DP is in
    test_p2_dual_bound)."""
    ocp, sol = stretch
    assert sol.published_bound_status == "dual_grid"
    assert sol.published_bound_checks == {"dp": pytest.approx(sol.diagnostics["dp_fuel_g"], rel=1e-12)}
    assert sol.published_lower_bound_g <= sol.diagnostics["dp_fuel_g"]
    assert sol.published_gap == pytest.approx(sol.diagnostics["dp_fuel_g"] / sol.published_lower_bound_g - 1,
                                              rel=1e-12)
    assert sol.diagnostics["dual_bound"]["split_points"] == 801


def test_relaxation_below_the_dp_schedule_on_the_same_model(stretch):
    """An integer point of the same NLP: DP's schedule held, the split by Ipopt on the smooth twin
    (collocation (a), whose path constraints also hold at each step's end: a subset of the
    relaxation's feasible set) costs no less than the relaxed optimum, to Ipopt's tolerance."""
    ocp, sol = stretch
    fixed = schedule_collocation(ocp, schedule="dp", schedule_options={"grid": {"zeta": 301}, "refine": 1})
    assert sol.lower_bound_g <= fixed.fuel_g + 1e-7
    # the relaxation's own check of its bound is this solution
    assert sol.diagnostics["twin_schedule_fuel_g"]["dp"] == pytest.approx(fixed.fuel_g, rel=1e-7)


def test_solve_routes_collocation_to_the_relaxation(monkeypatch):
    from hevoc.ocp import parallel

    calls = []
    monkeypatch.setattr(parallel, "relaxed_collocation", lambda ocp, **kw: calls.append(kw) or "r")
    ocp = parallel_ocp(speed_mps=[0.0, 1.0, 2.0], mode="cs")
    assert hevoc.solve(ocp, method="collocation", tol=1e-8) == "r"
    assert calls == [{"tol": 1e-8}]


def test_relaxed_collocation_names_a_bad_start():
    ocp = parallel_ocp(speed_mps=[0.0, 1.0, 2.0], mode="cs")
    with pytest.raises(ParameterError, match="start 'ecms' is not one of best, dp, pmp"):
        relaxed_collocation(ocp, start="ecms")
    with pytest.raises(ParameterError, match="check_schedules: 'ecms' is not one of dp, pmp"):
        relaxed_collocation(ocp, check_schedules=("ecms",))


def test_relax_needs_discrete_controls():
    from hevoc.ocp import Model, OCP

    m = Model("plain", step="euler")
    m.state("zeta", unit="-", lower=0.0, upper=1.0)
    u = m.control("u", unit="-", lower=0.0, upper=1.0)
    m.dynamics(zeta=0.001 * u)
    m.cost("fuel_rate_gps", (1 - u) ** 2, fuel=True)
    with pytest.raises(ParameterError, match="no discrete control"):
        relax(OCP(m, time_s=np.arange(4.0), initial={"zeta": 0.5}))


@pytest.mark.slow  # bonmin's branch and bound over 58 binaries: ~25 s of CPU (on 10 s of driving, 75 binaries: 144 s)
def test_bonmin_minlp_check_on_a_short_horizon():
    """An independent check by bonmin (CasADi's MINLP plugin: branch and bound on the same NLP with
    the multipliers binary) on 8 s of driving (13 fractional steps in the relaxation): its integer
    solution is binary, costs no less than the relaxed optimum (to Ipopt's tolerance) and lies within
    the 1 % gap of it, as SUR's rounded one."""
    v = p2_data.cycle().speed_mps[K0:K0 + 8]
    ocp = parallel_ocp(speed_mps=v, mode="cs")
    smooth = parallel_ocp(speed_mps=v, mode="cs", variant="smooth")
    dp = solve_dp(ocp, grid={"zeta": 301}, control_points=21, refine=1)
    rel = relax(smooth, warm_start=dp, warm_schedule=fixed_schedule(dp))
    mi = relax(smooth, warm_start=dp, warm_schedule=fixed_schedule(dp), integer=True)
    assert mi.diagnostics["solver"] == "bonmin"
    w = mi.multipliers[mi.admissible]
    assert np.all((np.abs(w) < 1e-6) | (np.abs(w - 1) < 1e-6))
    assert rel.lower_bound_g <= mi.lower_bound_g + 1e-7
    assert (mi.lower_bound_g - rel.lower_bound_g) / rel.lower_bound_g <= 0.01


def test_costate_report_compares_pmp_with_the_nlp_on_its_schedule():
    """The comparison's co-state report takes the collocation's multipliers from the NLP on PMP's
    discrete schedule (issue 16: "the PMP lambda against the NLP's multipliers on the fixed
    schedule"), which the relaxation solved to check its bound, not from the rounded relaxation's
    schedule (another schedule: its multipliers price other arcs), and says so."""
    from hevoc.ocp.compare import compare_ocp

    ocp = parallel_ocp(speed_mps=p2_data.cycle().speed_mps[20:35], mode="cs")
    grids = {"grid": {"zeta": 301}, "control_points": 21, "refine": 1}
    c = compare_ocp(ocp, ["pmp", "collocation"],
                    options={"dp": grids, "pmp": {"control_points": 21},
                             "collocation": {"dual": False, "dp_options": grids, "pmp_options": {"control_points": 21}}})
    col = c.solutions["collocation"]
    held = col.related["pmp_schedule"]
    assert set(col.related) == {"dp_schedule", "pmp_schedule"} and held.success
    assert col.diagnostics["twin_schedule_fuel_g"]["pmp"] == pytest.approx(held.cost_g, rel=1e-12)
    np.testing.assert_array_equal(c.costate.table["lambda_collocation_g"], held.table["lambda_g"])
    assert "PMP's discrete schedule" in c.costate.reference
    assert c.costate.to_markdown().splitlines()[2].startswith("Collocation's co-state: the NLP on PMP's")
    # the schedule held is PMP's (its gears; engine off where PMP's split is 1)
    np.testing.assert_array_equal(held.table["gear"].to_numpy()[:-1], c.solutions["pmp"].table["gear"].to_numpy()[:-1])
