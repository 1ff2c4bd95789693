"""Collocation on the general model interface: the one-state figures through the general path, a
two-state problem with an analytic co-state, and the pack-temperature checks (a)-(c) of the
general-model issue."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest

import hevoc
from hevoc.components.thermal import PackThermal
from hevoc.config import build_model, read_problem_file
from hevoc.errors import ParameterError
from hevoc.ocp import OCP, Model, from_problem, series_hybrid_model
from hevoc.ocp.collocation import solve_collocation
from hevoc.ocp.costate import ocp_costate_report

from conftest import (COMPOSITE, COMPOSITE_COST_G, COMPOSITE_FUEL_G, COMPOSITE_LAMBDA_TF_G, UDDS_CS_FUEL_G,
                        UDDS_CS_LAMBDA_G)

#: Ipopt stops at tol 1e-10 on an O(1)-scaled objective; with the bounds relaxed by 1e-8 the
#: re-evaluated final SOE moves by ~1e-9 (measured 2e-9), i.e. ~2e-9 * 2386 g ~ 5e-6 g of fuel
SAME_OPTIMUM_RTOL = 1e-7


@functools.lru_cache(maxsize=None)
def one_state(cycle, mode):
    problem = hevoc.load_problem("ecocar_phev", cycle=cycle, mode=mode)
    return problem, hevoc.solve(problem)


def thermal_without_rt(cycle):
    """EcoCAR with a pack temperature whose resistance does not depend on it (check a)."""
    model = series_hybrid_model(build_model(read_problem_file("ecocar_thermal")),
                                PackThermal(2.0e5, 20.0, 298.15, activation_K=0.0))
    return OCP(model, hevoc.cycles.load(cycle), initial={"zeta": 0.35, "T_K": 298.15},
               final={"zeta": "fixed", "T_K": "free"}, bounds={"zeta": (0.32, 0.38), "T_K": (200.0, 333.15)})


@functools.lru_cache(maxsize=None)
def thermal(cycle, mode, transcription="auto", **overrides):
    problem = hevoc.load_problem("ecocar_thermal", cycle=cycle, mode=mode, **overrides)
    return problem, solve_collocation(problem, transcription=transcription)


@pytest.mark.parametrize("transcription", ["trapezoidal", "rk4", "radau"])
def test_one_state_problem_through_the_general_path(transcription):
    problem, ref = one_state("udds", "cs")
    sol = solve_collocation(from_problem(problem), transcription=transcription)
    assert sol.success and sol.states == ["zeta"]
    assert sol.fuel_g == pytest.approx(ref.fuel_g, rel=SAME_OPTIMUM_RTOL)
    assert sol.fuel_g == pytest.approx(UDDS_CS_FUEL_G, abs=0.01)  # the reference prints 2 decimals
    # constant co-state (constant V_oc), the one-state figure (printed to 0.1 g)
    lam = sol.table["lambda_g"].to_numpy()
    assert np.ptp(lam) < 1e-6 * abs(lam[0])
    assert sol.lambda0["zeta"] == pytest.approx(UDDS_CS_LAMBDA_G, abs=0.05)
    assert sol.lambda0_g == sol.lambda0["zeta"]


def test_plugin_composite_through_the_general_path():
    problem = hevoc.load_problem("ecocar_phev", cycle=COMPOSITE, mode="cd")
    sol = solve_collocation(from_problem(problem))
    assert sol.fuel_g == pytest.approx(COMPOSITE_FUEL_G, abs=0.01)
    assert sol.cost_g == pytest.approx(COMPOSITE_COST_G, abs=0.01)
    assert sol.lambda_final["zeta"] == pytest.approx(COMPOSITE_LAMBDA_TF_G, abs=0.01)


def _analytic_problem(transcription_steps=100, T=10.0):
    """x' = u, y' = x, L = u^2/2, phi = -y(T), x(0) = y(0) = 0, free final states. PMP: lambda_y = -1,
    lambda_x(t) = t - T, u = T - t; the trapezoidal rule reproduces it exactly at the step midpoints."""
    m = Model("analytic", cost_unit="J")
    x = m.state("x", unit="m")
    y = m.state("y", unit="m s")
    u = m.control("u", unit="m/s", lower=-100.0, upper=100.0)
    m.dynamics(x=u, y=x)
    m.cost("effort", u**2 / 2)
    return OCP(m, time_s=np.linspace(0.0, T, transcription_steps + 1), initial={"x": 0.0, "y": 0.0},
               terminal_cost=lambda xf: -xf.y)


@pytest.mark.parametrize("transcription", ["trapezoidal", "rk4", "radau"])
def test_costates_of_two_states_match_the_analytic_solution(transcription):
    T = 10.0
    sol = solve_collocation(_analytic_problem(100, T), transcription=transcription)
    t = sol.table["t_s"].to_numpy()
    lam_x = sol.table["lambda_x_J"].to_numpy()
    lam_y = sol.table["lambda_y_J"].to_numpy()
    # lambda_y = dphi/dy = -1 exactly (nothing depends on y); lambda_x = t - T: the trapezoidal
    # rule is exact for it; RK4 and Radau carry a discretisation error of order h^2 = 0.01
    tol = 1e-7 if transcription == "trapezoidal" else 0.02
    np.testing.assert_allclose(lam_y, -1.0, atol=1e-7)
    np.testing.assert_allclose(lam_x, t - T, atol=tol)
    u = sol.table["u"].to_numpy()[:-1]
    t_mid = 0.5 * (t[:-1] + t[1:])
    np.testing.assert_allclose(u, T - t_mid, atol=tol)


def test_thermal_without_resistance_change_equals_the_one_state_optimum():
    """Check (a): R independent of T, a loose bound: the temperature cannot affect the cost."""
    ocp = thermal_without_rt("us06")
    sol = solve_collocation(ocp)
    _, ref = one_state("us06", "cs")
    assert sol.fuel_g == pytest.approx(ref.fuel_g, rel=1e-6)
    lam_T = sol.table["lambda_T_K_g"].to_numpy()
    assert np.max(np.abs(lam_T)) < 1e-6  # g/K, against |lambda_zeta| ~ 2300 g
    report = ocp_costate_report(ocp, sol)
    row = report.checks.set_index("check").loc["lambda = 0 throughout (the state cannot affect the cost) [T_K]"]
    assert row["applicable"] and row["passed"]


def test_thermal_costate_of_the_temperature():
    """Check (b): with R(T) and a loose bound lambda_T is non-zero, negative (a hotter pack has a
    lower resistance, less loss: the cost falls as T rises), zero at tf (free, unpriced), and obeys
    lambda_T' = -dH/dT along the solution."""
    problem, sol = thermal("us06", "cs")
    lam_T = sol.table["lambda_T_K_g"].to_numpy()
    assert lam_T[0] < -0.5  # measured -1.29 g/K
    assert np.all(lam_T[:-1] < 0)
    assert abs(sol.lambda_final["T_K"]) < 1e-9
    _, ref = one_state("us06", "cs")
    assert sol.fuel_g < ref.fuel_g  # less loss in a warmer pack: measured 1197.07 g against 1198.70 g
    report = ocp_costate_report(problem, sol)
    checks = report.checks.set_index("check")
    for name in ("lambda' = -dH/dx [T_K]", "lambda' = -dH/dx [zeta]", "lambda(tf) = dphi/dx [T_K]",
                 "lambda constant when dH/dx = 0 [zeta]"):
        assert checks.loc[name, "applicable"] and checks.loc[name, "passed"], (name, checks.loc[name, "error"])
    assert report.passed


def test_thermal_transcriptions_agree():
    _, a = thermal("us06", "cs")  # the automatic choice is rk4 here (R(T): the rates depend on the state)
    assert a.diagnostics["transcription"] == "rk4"  # the solve the tests above read, not solved again
    _, b = thermal("us06", "cs", "radau")
    assert a.fuel_g == pytest.approx(b.fuel_g, rel=1e-7)
    np.testing.assert_allclose(a.table["lambda_T_K_g"], b.table["lambda_T_K_g"], atol=1e-4)


def test_thermal_tight_temperature_bound_is_active_and_costs_fuel():
    """Check (c): in the plug-in mode US06 heats the pack to 317 K; a 35 C bound is active."""
    _, loose = thermal("us06", "cd")
    problem, tight = thermal("us06", "cd", temperature_max_K=308.15)
    assert loose.table["T_K"].max() > 315.0
    assert tight.table["T_K"].max() <= 308.15 + 1e-6
    assert tight.table["T_K"].max() > 308.15 - 1e-4
    # the bound limits the current, so the pack can deliver less of its charge: measured cost
    # 711.27 -> 844.71 g-equivalent, final SOE 0.400 -> 0.583
    assert tight.cost_g > loose.cost_g + 100.0
    assert tight.zeta_final > loose.zeta_final + 0.1
    assert tight.success


def test_discrete_controls_need_a_schedule():
    m = Model("geared")
    z = m.state("zeta", unit="-", lower=0.0, upper=1.0)
    g = m.discrete_control("gear", [1, 2])
    u = m.control("P_W", unit="W", lower=-1.0, upper=1.0)
    m.dynamics(zeta=-u / 100)
    m.cost("fuel_rate_gps", (0.5 - u) ** 2 * g, fuel=True)
    ocp = OCP(m, time_s=np.arange(11.0), initial={"zeta": 0.5})
    with pytest.raises(ParameterError, match="cannot optimise the discrete control"):
        solve_collocation(ocp)
    with pytest.raises(ParameterError, match="is not one of"):
        solve_collocation(ocp, schedule={"gear": np.full(10, 3.0)})
    sol = solve_collocation(ocp, schedule={"gear": np.r_[np.ones(5), 2 * np.ones(5)]})
    assert sol.success and sol.table["gear"].iloc[7] == 2.0
    np.testing.assert_allclose(sol.table["P_W"].to_numpy()[:-1], 0.5, atol=1e-8)


def test_path_multipliers_in_the_table():
    problem, sol = thermal("us06", "cs")
    mu = sol.table["mu_genset_max_margin_W"].to_numpy()[:-1]
    assert np.all(np.isfinite(mu))
    assert "mu_genset_min_margin_W" in sol.table


def test_bad_input_is_named():
    m = Model("m")
    z = m.state("zeta", unit="-", lower=0.0, upper=1.0)
    u = m.control("u", unit="W", lower=-1.0, upper=1.0)
    m.dynamics(zeta=u)
    m.cost("c", u**2)
    t = np.arange(3.0)
    with pytest.raises(ParameterError, match="missing zeta"):
        OCP(m, time_s=t, initial={})
    with pytest.raises(hevoc.UnknownKeyError, match="did you mean 'zeta'"):
        OCP(m, time_s=t, initial={"zeta": 0.5}, final={"zeat": "fixed"})
    with pytest.raises(ParameterError, match="valid: 'fixed', 'free'"):
        OCP(m, time_s=t, initial={"zeta": 0.5}, final={"zeta": "fixd"})
    with pytest.raises(ParameterError, match="outside its bounds"):
        OCP(m, time_s=t, initial={"zeta": 1.5})
    m2 = Model("m2")
    m2.state("x", unit="-")
    other = ca.SX.sym("other")
    m2.control("u", unit="-")
    m2.dynamics(x=other)
    m2.cost("c", other**2)
    with pytest.raises(ParameterError, match="did not declare"):
        OCP(m2, time_s=t, initial={"x": 0.0})


def _toy(name="toy"):
    m = Model(name)
    m.state("zeta", unit="-", lower=0.0, upper=1.0)
    u = m.control("u", unit="-", lower=-1.0, upper=1.0)
    return m, u


def test_more_bad_input_is_named():
    t = np.arange(11.0)
    # a notebook cell run twice: the symbol of the first model has the same name, not the same identity
    _, stale = _toy()
    m, _ = _toy()
    m.dynamics(zeta=stale)
    m.cost("c", stale**2)
    with pytest.raises(ParameterError, match="did not declare"):
        OCP(m, time_s=t, initial={"zeta": 0.5})
    with pytest.raises(ParameterError, match="lower bound is NaN"):
        Model("x").control("u", unit="-", lower=float("nan"))
    with pytest.raises(ParameterError, match="lower bound 1 above upper bound -1"):
        Model("x").control("u", unit="-", lower=1, upper=-1)
    with pytest.raises(ParameterError, match="must be a number, got 'a'"):
        Model("x").state("z", unit="-", lower="a")
    m, u = _toy()
    w = m.signal("w", unit="-")
    m.dynamics(zeta=u * w)
    m.cost("c", u**2)
    with pytest.raises(ParameterError, match="need one value per step"):
        OCP(m, time_s=t, initial={"zeta": 0.5}, signals={"w": np.ones((2, 5))})
    good = {"w": np.ones(10)}
    with pytest.raises(ParameterError, match=r"give \(lower, upper\)"):
        OCP(m, time_s=t, signals=good, initial={"zeta": 0.5}, bounds={"zeta": 0.3})
    with pytest.raises(ParameterError, match="not a number: None"):
        OCP(m, time_s=t, signals=good, initial={"zeta": 0.5}, final={"zeta": None})
    with pytest.raises(ParameterError, match=r"must be \(lo, hi\)"):
        OCP(m, time_s=t, signals=good, initial={"zeta": 0.5}, final={"zeta": (0.1, 0.2, 0.3)})
    with pytest.raises(hevoc.UnknownKeyError, match="unknown state 'soc'"):
        OCP(m, time_s=t, signals=good, initial={"zeta": 0.5}, terminal_cost=lambda xf: xf.soc)
    ocp = OCP(m, time_s=t, signals=good, initial={"zeta": 0.5})
    with pytest.raises(ParameterError, match="ipopt_options must be a dict"):
        hevoc.solve(ocp, ipopt_options=[1])
    with pytest.raises(ParameterError, match="No such IPOPT option: nope"):
        hevoc.solve(ocp, ipopt_options={"nope": 1})
    with pytest.raises(ParameterError, match="cycle must be a hevoc Cycle"):
        OCP(m, t, signals=good, initial={"zeta": 0.5})


def test_a_solution_that_breaks_a_control_bound_or_its_final_condition_is_flagged():
    """The Solution re-checks the returned controls and every final condition itself."""
    from hevoc.ocp.solution import build_ocp_solution

    m, u = _toy()
    m.dynamics(zeta=u / 10)
    m.cost("c", u**2)
    ocp = OCP(m, time_s=np.arange(11.0), initial={"zeta": 0.5}, final={"zeta": (0.55, 0.6)})
    X = np.full((1, 11), 0.5)
    ok = build_ocp_solution(ocp, "collocation", X, np.zeros((1, 10)), None, np.zeros((1, 11)), status="s",
                            success=True, iterations=0, solve_s=0.0)
    assert not ok.success and "final condition of zeta not met" in ok.status
    U = np.full((1, 10), 2.0)  # beyond the upper bound 1
    bad = build_ocp_solution(ocp, "ecms", 0.5 + np.r_[0, np.cumsum(U[0]) / 10][None], U, None, np.zeros((1, 11)),
                             status="s", success=True, iterations=0, solve_s=0.0)
    assert not bad.success and bad.control_violations == {"u": 10}
    # a causal strategy that ends outside a final window: invalid too (a bound at tf), and says where it ended
    low = build_ocp_solution(ocp, "ecms", X, np.zeros((1, 10)), None, np.zeros((1, 11)), status="causal rollout",
                             success=True, iterations=0, solve_s=0.0)
    assert not low.success
    assert low.status == "causal rollout; final condition of zeta not met (final window of zeta [0.55, 0.6], reached 0.5)"
    fixed = OCP(m, time_s=np.arange(11.0), initial={"zeta": 0.5}, final={"zeta": "fixed"})
    miss = build_ocp_solution(fixed, "ecms", 0.5 + np.r_[0, np.full(10, 0.01).cumsum()][None], np.full((1, 10), 0.1),
                              None, np.zeros((1, 11)), status="causal rollout", success=True, iterations=0, solve_s=0.0)
    assert miss.success and miss.status == "causal rollout; final condition of zeta not met"  # cannot impose it
