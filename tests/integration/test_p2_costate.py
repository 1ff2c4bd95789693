"""The co-state check lambda' = -dH/dx on the P2 (issue 16): its model is one explicit Euler step
per stage, so the check is that step's own co-state equation (hevoc.ocp.costate, check 1)."""

from __future__ import annotations

import numpy as np
import pytest

from hevoc.components import p2_data
from hevoc.ocp import solve_dp
from hevoc.ocp.costate import DYNAMICS_TOL, ocp_costate_report
from hevoc.ocp.parallel import parallel_ocp, schedule_collocation

#: UDDS stages 20-80: the first accelerations and stops; a cs trajectory runs about SOC 0.6, a
#: breakpoint of the pack's V_oc and resistance tables (0:0.1:1), and steps straddle it (stages
#: 20-120 before: both tests pass on either, the 60 stages for less CPU)
K0, K1 = 20, 80


@pytest.fixture(scope="module")
def solved():
    v = p2_data.cycle().speed_mps[K0:K1]
    ocp = parallel_ocp(speed_mps=v, mode="cs")
    # the default (split) backend: the numpy backend's decisions (test_p2_tables), 15x faster
    dp = solve_dp(ocp, grid={"zeta": 61}, control_points=21, refine=1, quiet=True)
    col = schedule_collocation(ocp, schedule=dp)
    smooth = parallel_ocp(speed_mps=v, mode="cs", variant="smooth")
    return smooth, col


def test_costate_equation_of_the_euler_step_holds(solved):
    """The collocation's co-states (the NLP's multipliers) satisfy the Euler step's co-state
    equation lambda_k = lambda_{k+1} + h H_x(x_k, u_k, lambda_{k+1}) to Ipopt's tolerance: the check
    passes far inside its 1 % (measured 1e-6 and below)."""
    smooth, col = solved
    assert col.success
    rep = ocp_costate_report(smooth, col)
    row = rep.checks.set_index("check").loc["lambda' = -dH/dx [zeta]"]
    assert row["applicable"] and row["passed"], row["detail"]
    assert row["error"] < 1e-2 * DYNAMICS_TOL
    assert "explicit Euler" in row["detail"]


def test_the_midpoint_rule_is_what_failed(solved):
    """Why the check failed before (0.425 on UDDS cs): the midpoint rule evaluates H_x between the
    step's ends, and the SOC derivative of the pack's V_oc(SOC) and R(SOC) (linear between the
    breakpoints 0.1 apart) jumps at 0.6, where the trajectory runs; the Euler step evaluates it at
    the step's start. The midpoint rule's worst residual on this stretch is on a step whose start
    and midpoint lie on either side of 0.6 (how large it is there depends on how far the step
    crosses: 1e-3 to 5e-2 of max |H_x| in the runs measured), while the Euler step's own equation
    holds to 1e-6 on every step."""
    smooth, col = solved
    fn = smooth.functions
    tab = col.table
    X = tab[["zeta"]].to_numpy().T
    U = tab[["split"]].to_numpy()[:-1].T
    D = tab[["gear", "engine_on"]].to_numpy()[:-1].T
    lam = tab[["lambda_g"]].to_numpy().T
    H = fn.numpy("hamiltonian")
    dlam = np.diff(lam[0]) / smooth.h_s
    euler = H(X[:, :-1], U, D, smooth.W, lam[:, 1:])[1][0]
    mid = H(0.5 * (X[:, :-1] + X[:, 1:]), U, D, smooth.W, 0.5 * (lam[:, :-1] + lam[:, 1:]))[1][0]
    scale = np.max(np.abs(euler))
    x_mid = 0.5 * (X[0, :-1] + X[0, 1:])
    straddles = (X[0, :-1] - 0.6) * (x_mid - 0.6) < 0
    assert straddles.any()
    assert straddles[np.argmax(np.abs(dlam + mid))]
    assert np.max(np.abs(dlam + euler)) < 1e-6 * scale
