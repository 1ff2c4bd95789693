"""Dynamic programming: the benchmark every other method is measured against."""

import numpy as np
import pytest

import hevoc
from conftest import COMPOSITE, COMPOSITE_COST_G, COMPOSITE_ZETA_FINAL, solved


@pytest.fixture(scope="module")
def udds_dp():
    return hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs"), method="dp")


def test_udds_cs_default_grid_within_target(udds_dp, udds_cs):
    """Issue target: at the default grid, no more than 0.05 % above the collocation optimum and never
    below it by more than the collocation's own error (here the collocation NLP is exact for the
    continuous problem up to Ipopt's tolerance, 1e-10 relative)."""
    gap = udds_dp.fuel_g / udds_cs.fuel_g - 1
    assert -1e-8 <= gap <= 5e-4
    assert udds_dp.zeta_final == pytest.approx(0.35, abs=1e-10)  # exact landing, no SOE snapping
    assert udds_dp.soe_model_error < 1e-12  # forward pass = the continuous model
    assert udds_dp.separable and udds_dp.grid_soe == 601 and udds_dp.grid_control == 201
    s = udds_dp.summary()["diagnostics"]
    for key in ("memory_value_function_MB", "peak_rss_MB", "arc_evaluations", "arcs_per_s"):
        assert s[key] > 0


def test_gap_shrinks_as_the_grid_is_refined(udds_cs):
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    gaps = [hevoc.solve(p, method="dp", grid_soe=n, grid_control=m).fuel_g - udds_cs.fuel_g
            for n, m in ((101, 51), (201, 101), (401, 201))]
    assert all(g >= -1e-6 for g in gaps)
    assert gaps[0] > gaps[1] > gaps[2]


def test_plugin_composite_cost_final_soe_and_costate_jump(composite_cd):
    p = hevoc.load_problem("ecocar_phev", cycle=COMPOSITE, mode="cd")
    dp = hevoc.solve(p, method="dp")
    assert dp.cost_g == pytest.approx(composite_cd.cost_g, rel=1e-3)  # issue: 0.1 %
    assert dp.cost_g >= composite_cd.cost_g - 1e-6 * COMPOSITE_COST_G
    assert dp.zeta_final == pytest.approx(COMPOSITE_ZETA_FINAL, abs=5e-4)
    lam = dp.table["lambda_g"].to_numpy()
    zeta = dp.table["zeta"].to_numpy()
    assert lam[-1] == pytest.approx(-821.80, abs=0.01)  # dphi/dzeta at tf (4.78)
    # the jump: constant near -2209.5 until zeta reaches zeta_min, then the higher plateau that
    # collocation finds (-1559 g) from where zeta touches the bound
    lc = composite_cd.table["lambda_g"].to_numpy()
    jump_col = np.flatnonzero(np.abs(np.diff(lc)) > 1.0)[0]
    first = np.flatnonzero(zeta <= 0.3 + 2e-3)[0]
    assert abs(first - jump_col) < 40
    assert np.median(lam[200:first - 200]) == pytest.approx(-2209.5, rel=0.02)
    assert np.median(lam[jump_col + 20:jump_col + 90]) == pytest.approx(lc[jump_col + 50], rel=0.02)
    assert np.all(np.abs(np.diff(lam[200:first - 200])) < 0.02 * 2209.5)  # no spurious jump before


@pytest.mark.parametrize("cycle", ["udds", "hwfet", "us06"])
def test_dp_costate_agrees_with_collocation(cycle):
    """Issue target: within 2 % wherever no SOE bound is active. 'Active' for the grid means within
    five grid cells of an SOE bound, and in the last 5 % of a charge-sustaining horizon (the final
    SOE is a bound at tf: there DP resolves it by charging at the very end, which costs less than
    its grid resolution, and its cost-to-go has a kink along the trajectory)."""
    p = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
    col = solved(cycle, "cs")
    dp = hevoc.solve(p, method="dp")
    lc, ld = col.table["lambda_g"].to_numpy(), dp.table["lambda_g"].to_numpy()
    zc, zd = col.table["zeta"].to_numpy(), dp.table["zeta"].to_numpy()
    cells = 5 * (p.zeta_max - p.zeta_min) / (dp.grid_soe - 1)
    k = np.arange(p.n_steps + 1)
    ok = (
        dp.table["lambda_resolved"].to_numpy()
        & (np.minimum(zc, zd) > p.zeta_min + cells)
        & (np.maximum(zc, zd) < p.zeta_max - cells)
        & (k < 0.95 * p.n_steps)
    )
    assert ok.sum() > 0.5 * p.n_steps
    np.testing.assert_allclose(ld[ok], lc[ok], rtol=0.02)


def test_free_final_soe_with_terminal_cost():
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd")
    col, dp = hevoc.solve(p), hevoc.solve(p, method="dp")
    assert dp.cost_g == pytest.approx(col.cost_g, rel=1e-4)
    assert dp.lambda_final_g == pytest.approx(-821.80, abs=0.01)


def test_custom_cost_and_soe_dependent_model():
    """A zeta-dependent V_oc takes the general (non-separable) path; DP still matches collocation."""
    from conftest import voc_problem

    p = voc_problem(cycle="us06")
    col = hevoc.solve(p)
    dp = hevoc.solve(p, method="dp", grid_soe=201, grid_control=61)
    assert not dp.separable
    assert dp.cost_g == pytest.approx(col.cost_g, rel=2e-3)
    assert dp.cost_g >= col.cost_g * (1 - 1e-6)


def test_compiled_and_numpy_paths_agree_where_the_storage_limits_bind():
    """The first 240 s of the truck's Approach with every seventh sample dropped (unequal steps:
    the general state-dependent paths), where the hard braking charges near the current limit.
    The numpy forward pass did not test the storage's SOE-dependent limits: it chose a control
    11 kW beyond the charge limit (and 0.05 % below the collocation optimum), while the compiled
    pass, which tests them, chose otherwise."""
    from hevoc import cycles

    c = cycles.load("approach").head(240)
    keep = np.arange(c.time_s.size) % 7 != 3
    p = hevoc.load_problem("refuse_truck", cycle=cycles.Cycle("approach-uneven", c.time_s[keep], c.speed_mps[keep]),
                           mode="free")
    a = hevoc.solve(p, method="dp", grid_soe=101, grid_control=31)
    with hevoc.settings.override(dp_compile_above=0):
        b = hevoc.solve(p, method="dp", grid_soe=101, grid_control=31)
    assert (a.diagnostics["arc_path"], b.diagnostics["arc_path"]) == ("numpy", "compiled")
    assert b.cost_g == pytest.approx(a.cost_g, rel=1e-10)
    for s in (a, b):
        z, u = s.table["zeta"].to_numpy(), s.table["P_ress_W"].to_numpy()[:-1]
        (lo0, hi0), (lo1, hi1) = p.numpy("power_bounds")(z[:-1]), p.numpy("power_bounds")(z[1:])
        assert (u >= np.maximum(lo0, lo1) - 1e-6).all() and (u <= np.minimum(hi0, hi1) + 1e-6).all()


def test_no_nan_or_inf_leaks(udds_dp):
    tab = udds_dp.table.iloc[:-1]
    assert np.all(np.isfinite(tab.drop(columns=["lambda_resolved"]).to_numpy(dtype=float)))
    assert np.isfinite(udds_dp.table["lambda_g"]).all()


def test_bad_grid_options():
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    with pytest.raises(hevoc.ParameterError, match="grid_soe must be an integer >= 3, got 2"):
        hevoc.solve(p, method="dp", grid_soe=2)
    with pytest.raises(hevoc.UnknownKeyError, match="did you mean 'grid_soe'"):
        hevoc.solve(p, method="dp", grid_so=100)


# the truck's case (~5.5 s of CPU) is a slow study: tests/integration/test_fast_paths.py's
# test_the_walks_steps_are_the_full_searchs_on_the_truck holds the walk to the full search, to the bit,
# on the truck's backward steps every run (one block and cut into blocks); EcoCAR's case runs here
@pytest.mark.parametrize("case", [pytest.param("truck", marks=pytest.mark.slow), "voc"])
def test_the_tabulated_paths_walk_is_its_full_search_to_the_bit(case):
    """The tabulated path's backward steps by the walk (hevoc.dp.walk.backward_table_walk, the
    default) and by the full search over every candidate (settings.dp_monotone off) give the same
    cost-to-go and forward trajectory to the bit: the refuse truck (an ultracapacitor: SOE-dependent
    increments and power limits) on 400 s of Route 1, and EcoCAR with a sloped V_oc(zeta) on 250 s
    of UDDS (charge-sustaining; on 400 s the walk ran on 70 % of the steps, 3.5 candidates per state,
    on 250 s on 89 %, 3.6, for 5.2 instead of 8.5 s of CPU); the walk ran on most steps and evaluated
    a few candidates per state."""
    from conftest import voc_problem

    if case == "truck":
        p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("route1").head(400), mode="free")
    else:
        p = voc_problem(cycle=hevoc.cycles.load("udds").head(250))
    walk = hevoc.solve(p, method="dp", quiet=True)
    with hevoc.settings.override(dp_monotone=False):
        full = hevoc.solve(p, method="dp", quiet=True)
    dw, df = walk.diagnostics, full.diagnostics
    assert dw["arc_path"] == "tabulated" and dw["backward_search"] == "walk" and df["backward_search"] == "full"
    # charge-sustaining (voc): near the end the cost-to-go rises on both sides of the target SOE, and
    # a cost-to-go that increases somewhere is searched in full
    assert dw["walk_steps"] >= (0.8 if case == "truck" else 0.6) * dw["backward_steps"]
    assert dw["walk_candidates_per_state"] < 40
    assert dw["cost_to_go_g"] == df["cost_to_go_g"] and walk.fuel_g == full.fuel_g
    assert np.array_equal(walk.table["P_ress_W"].to_numpy(), full.table["P_ress_W"].to_numpy(), equal_nan=True)
