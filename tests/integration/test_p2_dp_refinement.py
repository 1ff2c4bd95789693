"""The DP's refinement of the P2's split (issue 16: DP "with the continuous one gridded and
refined"): the local minima along the lines (``refine_minima``) and the one-sided limits of the
coarse positions (``refine_limits``)."""

from __future__ import annotations

import numpy as np
import pytest

from hevoc.components import p2_data
from hevoc.ocp.dp import kernels as K
from hevoc.ocp.dp.arcs import LIMIT_OFFSET, fine_axis
from hevoc.ocp.dp.forward import least_minima
from hevoc.ocp.parallel import parallel_ocp
from hevoc.ocp import solve_dp

V_ALL = p2_data.cycle().speed_mps
#: UDDS stages 270-339: cruising at ~23 m/s, braking to rest at 333, at rest for the last 7 stages
T0, T1 = 270, 340


def test_fine_axis_holds_the_one_sided_limits():
    axis = fine_axis(21, 8, True)
    assert axis.size == 20 * 10 + 1 and np.all(np.diff(axis) > 0)
    coarse = np.linspace(0.0, 1.0, 21)
    assert np.all(np.isin(coarse, axis))
    np.testing.assert_allclose(axis[1::10], coarse[:-1] + LIMIT_OFFSET, rtol=0, atol=1e-15)
    np.testing.assert_allclose(axis[9::10], coarse[1:] - LIMIT_OFFSET, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(fine_axis(21, 8, False), np.linspace(0.0, 1.0, 161))


def test_line_minima_kernel_and_the_forward_pass_pick_the_same_minima():
    """The backward kernel (cost-to-go 0, no state motion: the totals are the arc costs) and the
    forward pass's helper rank the same local minima along the lines: 200 random nodes of 6 lines
    of 7 candidates, with infeasible candidates and plateaus."""
    rng = np.random.default_rng(7)
    P, line, lines = 200, 7, 6
    C = line * lines
    COST = np.round(rng.uniform(0.0, 5.0, (P, C)), 0)  # ties and plateaus
    COST[rng.uniform(size=(P, C)) < 0.15] = K.BIG
    X0 = np.linspace(0.0, 1.0, P)
    X1 = np.zeros(1)
    Vn = np.zeros((P, 1))
    out = np.empty((P, 5), dtype=np.int64)
    K.line_minima(X0, X1, True, True, np.arange(C), np.zeros((P, C, 2)), COST, line, X0, X1, 1.0 / (X0[1] - X0[0]),
                  0.0, Vn, np.array([0.0, -np.inf]), np.array([1.0, np.inf]), np.zeros(2), out)
    for p in range(P):
        ref = least_minima(COST[p], line, 5)
        assert out[p, :len(ref)].tolist() == ref
        assert np.all(out[p, len(ref):] == -1)
        feasible = COST[p] < K.HALF_BIG
        if feasible.any():  # the least minimum is the best candidate (the first of the least)
            assert ref[0] == int(np.argmin(COST[p]))


@pytest.fixture(scope="module")
def tail():
    ocp = parallel_ocp(speed_mps=V_ALL[T0:T1], mode="cs")
    # the default (split) backend: the numpy backend's decisions (the test below), 10x faster
    sols = {name: solve_dp(ocp, grid={"zeta": 61}, control_points=21, refine=8, quiet=True, **kw)
            for name, kw in (("plain", {}), ("limits", {"refine_limits": True}),
                             ("both", {"refine_limits": True, "refine_minima": 10}))}
    return ocp, sols


def test_the_limits_regenerate_the_engine_inertia_while_braking(tail):
    """The published model keeps the engine's inertia in the torque request at every split but 1,
    so braking at a split just below 1 regenerates it: with the limits, DP brakes at
    1 - 2 LIMIT_OFFSET (the split's span is 2) at several stages, a split the 21 values refined 8
    times (0.9875 next to 1) do not hold. Every added candidate can only lower the cost-to-go (the
    minimum over more arcs, against a lower cost-to-go of the next step): the limits lower it by
    0.10 g on these 70 s, the minima by 0.25 g more (to Ipopt-free round-off: 1e-9 g)."""
    ocp, sols = tail
    for sol in sols.values():
        assert sol.final_state["zeta"] == pytest.approx(0.6, abs=1e-9)
        assert sol.diagnostics["refine"] == 8
    assert sols["both"].diagnostics["refine_minima"] == 10 and sols["both"].diagnostics["refine_limits"] is True
    assert sols["plain"].diagnostics["refine_minima"] == 1 and sols["plain"].diagnostics["refine_limits"] is False
    limit = 1.0 - 2 * LIMIT_OFFSET
    for name in ("limits", "both"):
        tab = sols[name].table.iloc[:-1]
        braking = (tab["T_req_Nm"] < -1.0).to_numpy() & (tab["w_eng_radps"] > 0).to_numpy()
        assert np.count_nonzero(np.abs(tab["split"].to_numpy()[braking] - limit) < 1e-12) >= 5, name
    assert not np.any(np.abs(sols["plain"].table["split"].to_numpy() - limit) < 1e-12)
    v = {name: sol.diagnostics["cost_to_go"] for name, sol in sols.items()}
    assert v["limits"] < v["plain"] - 0.05
    assert v["both"] < v["limits"] - 0.1


def test_refinement_takes_the_same_decisions_on_both_backends():
    """The refined DP (the limits and the minima) on the split backend (the default, which the
    fixture above uses) and on the numpy one: the same trajectory, fuel and cost-to-go, on 15
    stages of the stretch where DP brakes at a limit split (stages 284-287 and 291)."""
    ocp = parallel_ocp(speed_mps=V_ALL[280:295], mode="cs")
    opts = dict(grid={"zeta": 61}, control_points=21, refine=8, refine_limits=True, refine_minima=10, quiet=True)
    a = solve_dp(ocp, backend="numpy", **opts)
    b = solve_dp(ocp, **opts)
    assert b.diagnostics["backend"].startswith("split") and a.diagnostics["backend"] == "numpy"
    assert b.fuel_g == pytest.approx(a.fuel_g, rel=1e-12)
    assert b.diagnostics["cost_to_go"] == pytest.approx(a.diagnostics["cost_to_go"], rel=1e-12)
    for col in ("zeta", "split", "gear", "engine_on"):
        np.testing.assert_allclose(b.table[col].to_numpy(), a.table[col].to_numpy(), rtol=0, atol=1e-12)
    assert np.count_nonzero(np.abs(b.table["split"].to_numpy()[:-1] - (1.0 - 2 * LIMIT_OFFSET)) < 1e-12) >= 3


def test_refine_options_are_checked():
    from hevoc.errors import ParameterError

    ocp = parallel_ocp(speed_mps=V_ALL[T0:T0 + 3], mode="window", window=(0.55, 0.65))
    with pytest.raises(ParameterError, match="refine_minima"):
        solve_dp(ocp, refine_minima=0, backend="numpy")
    with pytest.raises(ParameterError, match="refine_limits"):
        solve_dp(ocp, refine_limits="yes", backend="numpy")


def test_problem_file_dp_settings():
    """The problem file's DP: the data's grids (301 SOC points, 21 split values) with hevoc's refinement
    of the split; ``refine = 1`` on the same grids is the published example's DP."""
    import hevoc

    p = hevoc.load_problem("p2_parallel", cycle="udds_p2", mode="cs")
    assert p.method_defaults["dp"] == {"grid": {"zeta": 301}, "control_points": 21, "refine": 8,
                                       "refine_minima": 10, "refine_limits": True}
    with pytest.raises(hevoc.errors.ParameterError, match="refine_minima"):
        hevoc.load_problem("p2_parallel", cycle="udds_p2", mode="cs", params={"dp.refine_minima": 0})
    with pytest.raises(hevoc.errors.ParameterError, match="refine_limits must be true or false"):
        hevoc.load_problem("p2_parallel", cycle="udds_p2", mode="cs", params={"dp.refine_limits": 1})


def test_edge_flags_beside_the_path_do_not_move_the_forward_pass():
    """The edge flags of the cost-to-go (``Tables.S``: penalised nodes and those whose best arc
    reads them) also cover interior bands of genuine values; on the whole UDDS cs at 301 x 81
    refined, such a band beside the optimum made the forward pass, which kept away from cells
    with a flagged node where it could, burn 368.222 g against a cost-to-go of 337.265 g
    (``bench/bench_p2_dp_convergence.py --settings 301x81x8x10x1``). Here the band is laid by
    hand beside the optimal path of 80 stages (every node below its end state flagged at every
    step, the values untouched): the forward pass must take the same trajectory as without flags,
    and its fuel stays at the cost-to-go (to the gap of the refinement's choice: 0.01 g)."""
    from hevoc.ocp.dp.arcs import Arcs
    from hevoc.ocp.dp.backward import Tables, backward, start_value
    from hevoc.ocp.dp.forward import forward
    from hevoc.ocp.dp.grid import Grid
    from hevoc.ocp.dp.options import parse_options

    ocp = parallel_ocp(speed_mps=V_ALL[440:520], mode="cs")
    opts = parse_options(ocp, {"zeta": 301}, 81, 8, "split", 1, 10, True)
    arcs = Arcs(ocp, opts.control_points, opts.refine, opts.backend, opts.threads, opts.refine_minima,
                opts.refine_limits)
    grid = Grid(ocp, arcs, opts.grid)
    tables = backward(ocp, arcs, grid)
    v0 = start_value(ocp, grid, tables)
    clear = Tables(tables.V, np.zeros_like(tables.S))
    ref = forward(ocp, arcs, grid, clear)
    assert ref.fuel.sum() == pytest.approx(v0, abs=0.01)
    band = np.zeros_like(tables.S)
    for k in range(1, ocp.n_steps + 1):
        band[k, :, 0] = grid.A[0][k] < ref.X[0, k]
    assert band.sum() > 0.2 * band.size  # a wide band, every step's end cell holds a flagged node
    got = forward(ocp, arcs, grid, Tables(tables.V, band))
    np.testing.assert_allclose(got.X, ref.X, rtol=0, atol=1e-12)
    assert got.fuel.sum() == pytest.approx(ref.fuel.sum(), rel=1e-12)
