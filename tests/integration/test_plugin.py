"""The plug-in composite of DESIGN.md: cost, final SOE, and the co-state jump at zeta_min."""

import numpy as np
import pytest

import hevoc
from conftest import (
    COMPOSITE_COST_G,
    COMPOSITE_FUEL_G,
    COMPOSITE_LAMBDA0_G,
    COMPOSITE_LAMBDA_TF_G,
    COMPOSITE_ZETA_FINAL,
)


def test_composite_reference_figures(composite_cd):
    s = composite_cd
    assert s.n_steps == 5468
    assert s.fuel_g == pytest.approx(COMPOSITE_FUEL_G, abs=0.02)
    assert s.cost_g == pytest.approx(COMPOSITE_COST_G, abs=0.02)
    assert s.zeta_final == pytest.approx(COMPOSITE_ZETA_FINAL, abs=1e-4)
    assert s.lambda0_g == pytest.approx(COMPOSITE_LAMBDA0_G, abs=0.1)
    # the cost in dollars is the same number at the fuel price (0.85 $/L, 0.78 kg/L)
    assert s.cost_usd == pytest.approx(s.cost_g * 0.85 / 780, rel=1e-12)


def test_terminal_costate_equals_dphi_dzeta(composite_cd):
    """(4.78): lambda(tf) = dphi/dzeta = -E C_elec / (Q_lhv C_fuel), independent of the cycle."""
    expected = -24.8e6 / 3.6e6 * 0.13 / (0.85 / 780)
    assert expected == pytest.approx(COMPOSITE_LAMBDA_TF_G, abs=0.01)
    # the issue asks 0.1 %; the mapping is exact up to Ipopt's tolerance
    assert composite_cd.lambda_final_g == pytest.approx(expected, rel=1e-6)


def test_costate_piecewise_constant_with_a_jump_at_zeta_min(composite_cd):
    tab = composite_cd.table
    zeta = tab["zeta"].to_numpy()
    lam = tab["lambda_g"].to_numpy()
    touch = np.flatnonzero(zeta <= 0.3 + 1e-6)
    assert touch.size > 0
    first = touch[0]
    before = lam[:first]
    assert np.ptp(before) / abs(before.mean()) < 1e-6  # constant until zeta touches zeta_min
    jumps = np.flatnonzero(np.abs(np.diff(lam)) > 1.0)  # where lambda changes by more than 1 g
    assert jumps.size >= 1
    # every jump sits at a node where zeta is on its lower bound, and raises lambda (less negative):
    # an active lower bound makes electricity cheaper from there on
    for j in jumps:
        assert zeta[j + 1] <= 0.3 + 1e-6 or zeta[j] <= 0.3 + 1e-6
        assert lam[j + 1] > lam[j]
    assert jumps[0] + 1 >= first - 1 and jumps[0] <= first + 1
    after = lam[jumps[-1] + 1:]
    assert np.ptp(after) < 1e-3 and after[-1] == pytest.approx(COMPOSITE_LAMBDA_TF_G, abs=0.01)


def test_dollar_form_has_the_same_optimum():
    p_g = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cd")
    prices = p_g.formulation.prices
    p_usd = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cd", formulation=hevoc.PlugInDollars(prices))
    a, b = hevoc.solve(p_g), hevoc.solve(p_usd)
    assert b.cost_unit == "usd"
    assert b.cost == pytest.approx(a.cost_usd, rel=1e-8)
    assert b.cost_g == pytest.approx(a.cost_g, rel=1e-8)
    assert b.lambda0_g == pytest.approx(a.lambda0_g, rel=1e-6)
