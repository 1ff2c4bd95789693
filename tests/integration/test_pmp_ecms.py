"""Pontryagin shooting and the causal strategies against collocation and DP (issue targets)."""

import numpy as np
import pytest

import hevoc
from conftest import COMPOSITE, solved
from hevoc.ecms import ecms_sweep


@pytest.fixture(scope="module")
def dp_cs():
    return {c: hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=c, mode="cs"), method="dp")
            for c in ("udds", "hwfet", "us06")}


@pytest.mark.parametrize("cycle", ["udds", "hwfet", "us06"])
def test_pmp_matches_collocation_charge_sustaining(cycle):
    p = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
    col, pmp = solved(cycle, "cs"), hevoc.solve(p, method="pmp")
    assert pmp.fuel_g == pytest.approx(col.fuel_g, rel=5e-4)  # issue: 0.05 %
    assert pmp.lambda0_g == pytest.approx(col.lambda0_g, rel=5e-3)  # issue: 0.5 %
    # in fact both solve the same continuous problem: they agree to solver tolerance
    assert pmp.fuel_g == pytest.approx(col.fuel_g, rel=1e-7)
    assert pmp.zeta_final == pytest.approx(0.35, abs=1e-9)
    np.testing.assert_allclose(pmp.table["lambda_g"], col.table["lambda_g"], rtol=1e-5)


def test_pmp_with_an_active_bound_us06():
    """US06 charge-sustaining touches zeta_min: the co-state jumps there (-2290.9 -> -2161.9 g)."""
    pmp = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs"), method="pmp")
    col = solved("us06", "cs")
    assert len(pmp.touch_steps) == 1
    k = pmp.touch_steps[0]
    assert pmp.table["zeta"][k] == pytest.approx(0.32, abs=1e-9)
    jump_col = np.flatnonzero(np.abs(np.diff(col.table["lambda_g"])) > 1.0)
    assert abs(jump_col[0] + 1 - k) <= 1
    assert pmp.lambda_final_g == pytest.approx(col.lambda_final_g, rel=1e-5)
    assert pmp.soe_bound_violation < 1e-9


def test_pmp_plugin_composite(composite_cd):
    pmp = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=COMPOSITE, mode="cd"), method="pmp")
    assert pmp.cost_g == pytest.approx(composite_cd.cost_g, rel=5e-4)
    assert pmp.cost_g == pytest.approx(composite_cd.cost_g, rel=1e-7)
    assert pmp.lambda0_g == pytest.approx(composite_cd.lambda0_g, rel=5e-3)
    assert pmp.lambda_final_g == pytest.approx(-821.80, abs=0.01)  # (4.78)
    assert len(pmp.touch_steps) == 2  # zeta touches zeta_min twice, lambda takes three values


def test_pmp_free_final_soe_satisfies_transversality():
    p = hevoc.load_problem("ecocar_phev", cycle="hwfet", mode="free")
    pmp, col = hevoc.solve(p, method="pmp"), hevoc.solve(p)
    assert pmp.cost_g == pytest.approx(col.cost_g, rel=1e-6)
    # lambda(tf) = dphi/dzeta = -m1 E / eps_bar, unless a bound is active at tf
    if p.zeta_min + 1e-6 < pmp.zeta_final < p.zeta_max - 1e-6:
        assert pmp.lambda_final_g == pytest.approx(-1e-4 * 24.8e6 / 1.04, rel=1e-6)


@pytest.mark.parametrize("cycle", ["udds", "hwfet", "us06"])
def test_ecms_best_pair_within_target(cycle, dp_cs):
    p = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
    grid = np.arange(2.4, 3.21, 0.1)
    table, best = ecms_sweep(p, grid, grid)
    assert len(table) == grid.size**2 and {"fuel_corrected_g", "delta_zeta"} <= set(table.columns)
    assert abs(best["delta_zeta"]) <= 0.01
    ratio = best["fuel_corrected_g"] / dp_cs[cycle].fuel_corrected_g
    assert ratio < 1.015  # issue: within 1.5 % of DP (seed: 0.9 to 1.7 %)
    sol = hevoc.solve(p, method="ecms", s_dis=best["s_dis"], s_chg=best["s_chg"])
    assert sol.fuel_corrected_g == pytest.approx(best["fuel_corrected_g"], rel=2e-3)  # refined re-run


@pytest.mark.parametrize("cycle", ["udds", "hwfet", "us06"])
def test_iecms_and_adaptive_ecms(cycle, dp_cs):
    p = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
    ref = dp_cs[cycle].fuel_corrected_g
    ie = hevoc.solve(p, method="iecms")
    assert abs(ie.fuel_corrected_g / ref - 1) < 3e-3  # issue: within 0.3 %
    ae = hevoc.solve(p, method="aecms")  # the same default settings on every cycle
    assert abs(ae.fuel_corrected_g / ref - 1) < 3e-2  # issue: within 3 %
    assert abs(ae.delta_zeta) <= 0.01  # and charge-sustaining within 0.01 SOE


def test_ecms_penalty_shape():
    from hevoc.ecms import penalty

    z = np.array([0.32, 0.35, 0.38])
    np.testing.assert_allclose(penalty(z, 0.35, 0.32, 0.38, 1, 1), [2.0, 1.0, 0.0])


def test_pmp_reports_a_failure_it_cannot_handle():
    """A window so narrow that the co-state must turn positive (brakes) to keep zeta under zeta_max:
    PMP says so with a status instead of returning a wrong trajectory (collocation and DP solve it)."""
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs", zeta_min=0.347, zeta_max=0.353)
    with pytest.raises(hevoc.SolverError) as info:
        hevoc.solve(p, method="pmp")
    assert info.value.status in ("no_root", "two_bound_arc", "no_bracket")
    assert hevoc.solve(p).success
