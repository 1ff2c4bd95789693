"""Dynamic programming on the general model interface (hevoc.ocp.dp): the one-state figures through
the general path, the pack temperature that cannot matter, the one that does, and a temperature
bound that binds; the shared candidate grid, the two backends, the terminal conditions and the
option checks.

Horizons are short where the answer allows (US06's first 200 s: the pack warms by 0.84 K), and every
solution is computed once per module."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest

import hevoc
from hevoc.components.thermal import PackThermal
from hevoc.config import build_model, read_problem_file
from hevoc.errors import ParameterError, UnknownKeyError
from hevoc.ocp import OCP, Model, from_problem, series_hybrid_model
from hevoc.ocp.candidates import evaluate_candidates, step_candidates
from hevoc.ocp.collocation import solve_collocation
from hevoc.ocp.dp import Arcs, solve_dp

from conftest import UDDS_CS_FUEL_G, UDDS_CS_LAMBDA_G

#: the 2-D grid of the thermal checks: 101 SOE x 13 temperature nodes (US06 head: 0.0094 % above
#: collocation; 201 x 13 and 201 x 25 give the same to 1e-4 %, so the SOE grid is not what limits)
THERMAL_GRID = {"zeta": 101, "T_K": 13}
#: a temperature bound that binds on US06's first 200 s (the unconstrained optimum reaches 298.99 K)
T_TIGHT_K = 298.7


def head(n: int):
    return hevoc.cycles.load("us06").head(n)


@functools.lru_cache(maxsize=None)
def thermal(activation_K=None, temperature_max_K=None, steps=200):
    """The thermal OCP on US06's head: from the problem file (R(T)), or built publicly with a
    given activation temperature (0: R independent of T)."""
    if activation_K is None:
        kw = {} if temperature_max_K is None else {"temperature_max_K": temperature_max_K}
        return hevoc.load_problem("ecocar_thermal", cycle=head(steps), mode="cs", **kw)
    model = series_hybrid_model(build_model(read_problem_file("ecocar_thermal")),
                                PackThermal(2.0e5, 20.0, 298.15, activation_K=activation_K))
    return OCP(model, head(steps), initial={"zeta": 0.35, "T_K": 298.15}, final={"zeta": "fixed", "T_K": "free"},
               bounds={"zeta": (0.32, 0.38), "T_K": (200.0, 333.15)})


@functools.lru_cache(maxsize=None)
def one_state_ocp(cycle="udds", steps=None, mode="cs"):
    cyc = hevoc.cycles.load(cycle) if steps is None else hevoc.cycles.load(cycle).head(steps)
    return from_problem(hevoc.load_problem("ecocar_phev", cycle=cyc, mode=mode))


@pytest.fixture(scope="module")
def udds():
    """(general DP at the default grid, the one-state DP) on UDDS charge-sustaining."""
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    return solve_dp(from_problem(p)), hevoc.solve(p, method="dp")


@pytest.fixture(scope="module")
def thermal_loose():
    ocp = thermal()
    return solve_dp(ocp, grid=THERMAL_GRID), solve_collocation(ocp, transcription="trapezoidal")


# -- 1. the one-state problem through the general path ------------------------------------------
def test_udds_fuel_costate_and_landing(udds, udds_cs):
    """Tolerance 0.05 %: at the default grid (601 SOE nodes, 101 candidates refined 8 times between
    the best one's neighbours) the DP is 0.015 % above the optimum (measured); its gap is set by the
    control grid where the optimum sits on a kink of the cost (the genset at its minimum as the
    brakes start): 0.13 % without the refinement, 0.008 % with 201 candidates. 0.05 % leaves a
    factor 3 over the default and is the one-state DP's own target."""
    dp, one = udds
    assert dp.success, dp.status
    assert dp.fuel_g == pytest.approx(UDDS_CS_FUEL_G, rel=5e-4)
    assert dp.fuel_g == pytest.approx(one.fuel_g, rel=5e-4)
    assert dp.fuel_g >= udds_cs.fuel_g - 1e-6  # a feasible policy of the same problem
    assert dp.final_state["zeta"] == pytest.approx(0.35, abs=1e-10)  # exact landing, no SOE snapping
    assert dp.state_model_error["zeta"] < 1e-12  # the forward pass is the model's own step
    lam = dp.table["lambda_g"].to_numpy()
    ok = dp.table["lambda_resolved"].to_numpy()
    assert ok.mean() > 0.9
    assert np.all(np.abs(lam[ok] / UDDS_CS_LAMBDA_G - 1) < 0.01)
    d = dp.diagnostics
    N = dp.n_steps
    assert d["grid"] == {"zeta": 601} and d["candidates_per_step"] == 101 and d["refine"] == 8
    assert d["arc_grid"] == "none (every state passive)" and d["passive_states"] == ["zeta"]
    assert d["landing"] == "zeta" and d["backend"] == "compiled"
    assert d["cost_to_go_bytes"] == (N + 1) * 601 * 9  # float64 values and a bool flag per node
    assert d["cost_to_go"] == pytest.approx(dp.fuel_g, rel=1e-4)


# -- 2. a temperature that cannot affect the cost ------------------------------------------------
def test_temperature_independent_resistance_changes_nothing():
    """R independent of T: the temperature enters neither the SOE's dynamics nor the cost, so the
    2-D DP is the 1-D DP of the one-state problem on the same signals (the same SOE grid, arcs
    and choices: equal to round-off) and lambda_T = dV/dT = 0."""
    two = solve_dp(thermal(activation_K=0.0), grid={"zeta": 201, "T_K": 9})
    one = solve_dp(one_state_ocp("us06", 200), grid={"zeta": 201})
    assert two.success and one.success
    assert two.diagnostics["arc_grid"] == "T_K" and two.diagnostics["passive_states"] == ["zeta"]
    assert two.fuel_g == pytest.approx(one.fuel_g, rel=1e-9)
    assert np.max(np.abs(two.table["lambda_T_K_g"])) < 1e-9
    np.testing.assert_allclose(two.table["lambda_g"], one.table["lambda_g"], atol=1e-6)


# -- 3. a temperature that does ------------------------------------------------------------------
def test_thermal_fuel_and_negative_temperature_costate(thermal_loose):
    """R(T): a hotter pack has a lower resistance, loses less and so saves fuel later, so the cost-to-go
    falls as T rises: lambda_T = dV/dT < 0 (zero at t_f, where T is free and has no cost). Fuel within
    0.1 % of collocation (measured 0.0094 %), never below it; lambda_T within 5 % of collocation's
    range (measured 2.6 %: the temperature grid's 0.07 K cells)."""
    dp, col = thermal_loose
    assert dp.success, dp.status
    assert col.fuel_g - 1e-6 <= dp.fuel_g <= col.fuel_g * (1 + 1e-3)
    assert dp.final_state["zeta"] == pytest.approx(0.35, abs=1e-10)
    lam = dp.table["lambda_T_K_g"].to_numpy()
    ok = dp.table["lambda_resolved"].to_numpy()
    assert ok.mean() > 0.8
    assert np.all(lam[ok][:-1] < 0) and lam[-1] == 0.0
    ref = col.table["lambda_T_K_g"].to_numpy()
    assert np.max(np.abs(lam - ref)[ok]) < 0.05 * np.max(np.abs(ref))


@pytest.mark.slow
def test_full_us06_within_target_of_collocation():
    """The issue's case: US06 charge-sustaining with R(T), 600 steps, 101 x 13 nodes (measured
    0.035 % above collocation, about 9 s on a shared 2-core machine; ~16 s of CPU with the
    collocation: a slow study, the thermal fixtures' shorter horizons check the same DP every run)."""
    ocp = hevoc.load_problem("ecocar_thermal", cycle="us06", mode="cs")
    dp = solve_dp(ocp, grid=THERMAL_GRID)
    col = solve_collocation(ocp, transcription="trapezoidal")
    assert dp.success
    assert col.fuel_g - 1e-6 <= dp.fuel_g <= col.fuel_g * (1 + 1e-3)


# -- 4. a temperature bound that binds -----------------------------------------------------------
def test_tight_temperature_bound_binds(thermal_loose):
    """T <= 298.7 K binds on this horizon: the optimum costs more and keeps to the bound. Near the
    bound the DP is pessimistic (the nodes it cannot keep feasible carry a steep penalty, so the
    path stays about a temperature cell below the bound: 298.687 K vs collocation's 298.700 K),
    1.8 % above collocation at 13 temperature nodes, 1.2 % at 25: an upper bound that converges.
    lambda_T is positive here: heat now brings the bound closer, which costs fuel later."""
    loose, _col = thermal_loose
    ocp = thermal(temperature_max_K=T_TIGHT_K)
    dp = solve_dp(ocp, grid=THERMAL_GRID)
    col = solve_collocation(ocp, transcription="trapezoidal")
    assert dp.success, dp.status
    assert dp.fuel_g > loose.fuel_g + 5.0  # the bound changes the optimum (collocation: +10.3 g)
    assert dp.table["T_K"].max() <= T_TIGHT_K + 1e-9
    assert dp.bound_violation["T_K"] == 0.0
    assert col.fuel_g - 1e-6 <= dp.fuel_g <= col.fuel_g * 1.025
    lam = dp.table["lambda_T_K_g"].to_numpy()
    ok = dp.table["lambda_resolved"].to_numpy()
    assert np.median(lam[ok]) > 0


# -- the candidates, the backends -----------------------------------------------------------------
def test_candidates_are_the_shared_grid():
    """The fused arc Function evaluates exactly the candidates of hevoc.ocp.candidates (the set PMP
    uses): same feasibility, same end states and costs."""
    ocp = thermal()
    arcs = Arcs(ocp, (21,), 1, "compiled", 1)
    X = np.array([[0.35, 298.15], [0.33, 299.0], [0.379, 310.0]])
    for k in (0, 37, 120):
        cand = step_candidates(ocp, k, X.T, points=21)
        xn, cost, _fuel = evaluate_candidates(ocp, k, X.T, cand)
        DX, COST = arcs.grid(k, X)
        feasible = np.isfinite(cost)
        np.testing.assert_array_equal(COST < 1e29, feasible)
        np.testing.assert_allclose(COST[feasible], cost[feasible], rtol=1e-12)
        np.testing.assert_allclose((X[:, None, :] + DX[:, :, :2])[feasible], np.moveaxis(xn, 0, -1)[feasible],
                                   rtol=1e-12)


def test_numpy_backend_is_the_compiled_one():
    ocp = thermal(steps=40)
    a = solve_dp(ocp, grid={"zeta": 41, "T_K": 7}, backend="compiled")
    b = solve_dp(ocp, grid={"zeta": 41, "T_K": 7}, backend="numpy")
    assert b.diagnostics["backend"] == "numpy"
    assert a.fuel_g == pytest.approx(b.fuel_g, rel=1e-10)
    np.testing.assert_allclose(a.table["P_ress_W"], b.table["P_ress_W"], rtol=1e-9, atol=1e-6)


def test_dispatch_and_options():
    ocp = one_state_ocp("udds", 60)
    sol = hevoc.solve(ocp, method="dp", grid={"zeta": 61}, backend="numpy")
    assert sol.method == "dp" and sol.diagnostics["grid"] == {"zeta": 61}
    with pytest.raises(UnknownKeyError, match="did you mean 'grid'"):
        hevoc.solve(ocp, method="dp", gird={"zeta": 61})


@pytest.mark.parametrize("kwargs, message", [
    ({"grid": {"soc": 101}}, "unknown state 'soc' in grid; states: zeta"),
    ({"grid": {"zetta": 101}}, r"unknown state 'zetta' in grid \(did you mean 'zeta'\?\); states: zeta"),
    ({"grid": {"zeta": 2}}, r"grid\['zeta'\] \(points\) must be an integer >= 3, got 2"),
    ({"grid": {"zeta": [0.32, 0.36, 0.34]}}, "strictly increasing"),
    ({"grid": {"zeta": np.linspace(0.36, 0.38, 5)}}, r"spans \[0.36, 0.38\] but the initial value is 0.35"),
    ({"grid": 101}, "grid must be a dict"),
    ({"control_points": 1}, "control_points must be an integer >= 2"),
    ({"control_points": (11, 11)}, r"one per gridded control \(1: P_ress_W\), got 2"),
    ({"refine": 0}, "refine must be an integer >= 1, got 0"),
    ({"backend": "fast"}, "unknown backend 'fast'.*valid: auto, split, compiled, numpy"),
    ({"threads": 0}, "threads must be an integer >= 1"),
])
def test_bad_options_are_named(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        solve_dp(one_state_ocp("udds", 60), **kwargs)


def test_three_states_and_two_fixed_states_are_refused():
    m = Model("three")
    a, b, c = (m.state(n, unit="-", lower=0, upper=1) for n in ("a", "b", "c"))
    u = m.control("u", unit="-", lower=-1, upper=1)
    m.dynamics(a=u, b=-u, c=u * a)
    m.cost("fuel_rate_gps", u**2, fuel=True)
    ocp = OCP(m, time_s=np.arange(4.0), initial={"a": 0.5, "b": 0.5, "c": 0.5})
    with pytest.raises(ParameterError, match="at most two states.*this problem has 3: a, b, c"):
        solve_dp(ocp)
    m2 = Model("two")
    a, b = (m2.state(n, unit="-", lower=0, upper=1) for n in ("a", "b"))
    u = m2.control("u", unit="-", lower=-1, upper=1)
    m2.dynamics(a=u, b=-u)
    m2.cost("fuel_rate_gps", u**2, fuel=True)
    ocp2 = OCP(m2, time_s=np.arange(4.0), initial={"a": 0.5, "b": 0.5}, final={"a": "fixed", "b": "fixed"})
    with pytest.raises(ParameterError, match="lands exactly on one fixed final state; a, b are all fixed"):
        solve_dp(ocp2)


# -- terminal conditions, bounds, grids ------------------------------------------------------------
def test_free_final_state_with_terminal_cost():
    """SOE-corrected fuel as a terminal cost: the last step reads phi exactly; the co-state at t_f is
    dphi/dzeta."""
    ocp = one_state_ocp("udds", 200, mode="free")
    dp = solve_dp(ocp, grid={"zeta": 301})
    col = solve_collocation(ocp)
    assert dp.success
    assert col.cost_g - 1e-6 <= dp.cost_g <= col.cost_g * (1 + 1e-3)
    xf = ca.SX.sym("xf")
    dphi = float(ca.Function("d", [xf], [ca.gradient(ocp.terminal(xf)[0], xf)])(dp.final_state["zeta"]))
    assert dp.table["lambda_g"].iloc[-1] == pytest.approx(dphi, rel=1e-12)
    assert bool(dp.table["lambda_resolved"].iloc[-1])


def test_window_final_state_and_time_varying_bound():
    """A final window, and a lower SOE bound that rises to 0.349 from t = 100 s (the unconstrained
    optimum falls to 0.3478 there): the grid follows the bound, the trajectory keeps to both."""
    base = one_state_ocp("udds", 200)
    lower = np.where(base.t_s >= 100.0, 0.349, 0.32)
    ocp = OCP(base.model, time_s=base.t_s, signals=dict(zip(base.model.signal_names, base.W)),
              initial={"zeta": 0.35}, final={"zeta": (0.3495, 0.351)}, bounds={"zeta": (lower, 0.38)})
    dp = solve_dp(ocp, grid={"zeta": 201})
    free = solve_dp(base, grid={"zeta": 201})
    z = dp.table["zeta"].to_numpy()
    assert dp.success, dp.status
    assert 0.3495 - 1e-12 <= z[-1] <= 0.351 + 1e-12
    assert np.all(z >= lower - 1e-12)
    assert z[100:].min() == pytest.approx(0.349, abs=1e-4)  # the bound binds
    assert free.table["zeta"].to_numpy()[100:].min() < 0.348
    assert dp.bound_violation["zeta"] == 0.0


def test_explicit_nonuniform_grid():
    ocp = one_state_ocp("udds", 200)
    nodes = np.concatenate([np.linspace(0.32, 0.345, 40), np.linspace(0.3455, 0.38, 120)])
    a = solve_dp(ocp, grid={"zeta": nodes})
    b = solve_dp(ocp, grid={"zeta": 201})
    assert a.success and not a.diagnostics["grid_varying"] and b.diagnostics["grid_varying"]
    assert a.fuel_g == pytest.approx(b.fuel_g, rel=5e-4)
