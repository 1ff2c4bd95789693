"""The Lagrangian dual bound of the P2 on its own (published) model (hevoc.ocp.dual_bound, issue 16).

Tolerances: weak duality is exact arithmetic on the grid (a dual value at any multipliers is at or
below any feasible cost: no tolerance but the floating-point sums, 1e-9 g); the LP's optimum against
the dual value at its multipliers: HiGHS's interior point (1e-7 relative, its default tolerances
without crossover); the hull against brute force: the same model evaluations, 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevoc.components import p2_data
from hevoc.errors import ParameterError
from hevoc.ocp import solve_dp
from hevoc.ocp.dual_bound import DUAL_STATUS, dual_bound, dual_value, step_hulls
from hevoc.ocp.parallel import parallel_ocp

#: the stretch of test_p2_relaxation (UDDS 20-45 s: the first acceleration, every gear and engine state)
K0, K1 = 20, 45
SPLIT = 101


@pytest.fixture(scope="module")
def stretch():
    ocp = parallel_ocp(speed_mps=p2_data.cycle().speed_mps[K0:K1], mode="cs")
    hulls = step_hulls(ocp, split_points=SPLIT, state_points=31)
    bound = dual_bound(ocp, hulls=hulls, split_points=SPLIT)
    # DP at the data's grids with the problem file's refinement of the split (7.808 g; unrefined 8.059 g)
    dp = solve_dp(ocp, grid={"zeta": 301}, control_points=21, refine=8, refine_minima=10, refine_limits=True)
    return ocp, hulls, bound, dp


def final(ocp):
    return float(ocp.x_final_lo[0]), float(ocp.x_final_hi[0])


def test_the_bound_lies_below_the_integer_solutions_of_the_published_model(stretch):
    """DP's solution is an integer solution of the published model (its own model: no smooth twin),
    so the dual bound lies below it; the LP's multipliers maximise the dual value (LP duality); the
    gap to DP at the data's grids (refined) is under the issue's 1 % (0.65 %; PMP's fuel, 7.7597 g,
    lies 0.03 % above the bound); the multipliers are SOC prices of
    PMP's magnitude (~2300 g per unit SOC on this stretch, ~-lambda)."""
    ocp, hulls, b, dp = stretch
    assert dp.fuel_g == pytest.approx(float(np.sum(ocp.simulate(dp.table["split"].to_numpy()[None, :-1], np.vstack(
        [dp.table["gear"].to_numpy()[:-1], dp.table["engine_on"].to_numpy()[:-1]])).fuel_g)), rel=1e-9)
    assert b.lower_bound_g <= dp.fuel_g
    assert (dp.fuel_g - b.lower_bound_g) / b.lower_bound_g <= 0.01
    assert b.lower_bound_g == pytest.approx(b.lp_g, rel=1e-7)
    assert np.all((b.multipliers > 1000.0) & (b.multipliers < 4000.0))
    assert b.diagnostics["status_text"] == DUAL_STATUS


def test_weak_duality_holds_at_any_multipliers(stretch):
    """Any multipliers give a value at or below DP's fuel, and none above the LP's optimum (it is the
    maximum of the concave dual on the hulls)."""
    ocp, hulls, b, dp = stretch
    rng = np.random.default_rng(3)
    x0 = float(ocp.x0[0])
    for scale in (1.0, 30.0, 300.0):
        mu = b.multipliers + scale * rng.standard_normal(b.multipliers.size)
        g, _ = dual_value(hulls, mu, x0, final(ocp))
        assert g <= dp.fuel_g + 1e-9
        assert g <= b.lp_g * (1 + 1e-7)
    g0, _ = dual_value(hulls, np.zeros_like(b.multipliers), x0, final(ocp))
    assert g0 <= b.lower_bound_g  # SOC for free: the fuel of the cheapest candidate of each step


def test_the_hulls_hold_each_steps_minimum_over_every_candidate(stretch):
    """The minimum of C - mu Delta over a step's hull vertices at a state equals the minimum over
    every feasible candidate of the grid, evaluated here straight from the model's functions."""
    ocp, hulls, b, dp = stretch
    fn = ocp.functions
    modes = ocp.model.discrete_combinations()
    i = int(np.flatnonzero(hulls.x == 0.55)[0])
    for k in (3, 12, 20):
        U, D = [], []
        for m in modes:
            lo, hi = (float(np.asarray(v).ravel()[0]) for v in
                      fn.numpy("control_bounds")(ocp.x0[:, None], m[:, None], ocp.W[:, k:k + 1]))
            u = np.array([lo]) if hi <= lo else np.append(np.linspace(lo, hi, SPLIT), hi - 1e-9 * (hi - lo))
            U.append(u)
            D.append(np.repeat(m[:, None], u.size, axis=1))
        U, D = np.concatenate(U)[None, :], np.hstack(D)
        P = U.shape[1]
        X = np.full((1, P), 0.55)
        Wk = np.repeat(ocp.W[:, k:k + 1], P, axis=1)
        dx, cost, _ = fn.numpy("rk4_increment")(X, U, D, Wk, np.full((1, P), ocp.h_s[k]))
        g = fn.numpy("path")(X, U, D, Wk)[0]
        ok = np.all((g >= fn.path_lower[:, None] - 1e-9) & (g <= fn.path_upper[:, None] + 1e-9), axis=0)
        ok &= np.isfinite(dx[0]) & np.isfinite(cost[0])
        n = hulls.count[k, i]
        for mu in (1500.0, 2300.0, 3000.0):
            brute = np.min(cost[0, ok] - mu * dx[0, ok])
            hull = np.min(hulls.cost[k, i, :n] - mu * hulls.delta[k, i, :n])
            assert hull == pytest.approx(brute, rel=1e-12, abs=1e-12)


def test_bad_grids_are_refused():
    ocp = parallel_ocp(speed_mps=[0.0, 1.0, 2.0], mode="cs")
    with pytest.raises(ParameterError, match="split_points must be an integer >= 2"):
        step_hulls(ocp, split_points=1)
    with pytest.raises(ParameterError, match="state_points must be an integer >= 2"):
        step_hulls(ocp, state_points=2.5)


def test_the_final_window_is_priced_by_its_nearer_end():
    """Mode window: the final SOC in [0.599, 0.601]; the bound lies below DP's solution of that
    problem and below the cs problem's bound (a window holds the cs target: a larger feasible set)."""
    v = p2_data.cycle().speed_mps[K0:K1]
    ocp = parallel_ocp(speed_mps=v, mode="window")
    b = dual_bound(ocp, split_points=SPLIT)
    dp = solve_dp(ocp, grid={"zeta": 301}, control_points=21, refine=8, refine_minima=10, refine_limits=True)
    assert 0.599 - 1e-9 <= dp.zeta_final <= 0.601 + 1e-9
    assert b.lower_bound_g <= dp.fuel_g
    assert b.lower_bound_g == pytest.approx(b.lp_g, rel=1e-7)
    cs = dual_bound(parallel_ocp(speed_mps=v, mode="cs"), split_points=SPLIT)
    assert b.lower_bound_g <= cs.lower_bound_g * (1 + 1e-7)
