"""User-defined costs: symbols in, CasADi expressions out; the optimum moves the right way."""

import casadi as ca
import numpy as np
import pytest

import hevoc


def rms_current(sol):
    tab = sol.table.iloc[:-1]
    return float(np.sqrt(np.sum(tab["current_A"] ** 2) / len(tab)))


def test_battery_wear_term_lowers_the_rms_current():
    """Plug-in cost plus a wear term w I^2 (g per A^2 s). (Charge-sustaining would not show it: there
    the fuel optimum already spreads the discharge evenly, which also minimises sum I^2.)"""
    k = 24.8e6 / 3.6e6 * 0.13 / (0.85 / 780)  # plug-in terminal cost, g per unit SOE
    rms, fuel, zf = [], [], []
    for w in (0.0, 1e-4, 1e-3):
        cost = hevoc.CustomCost(
            lambda s, w=w: s.fuel_rate_gps + w * s.current_A**2,
            terminal=lambda z, p: (p.zeta_max - z) * k,
            name=f"wear{w}",
        )
        sol = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd", formulation=cost))
        rms.append(rms_current(sol))
        fuel.append(sol.fuel_g)
        zf.append(sol.zeta_final)
    assert rms[0] > rms[1] > rms[2]
    assert fuel[0] < fuel[1] < fuel[2]  # sparing the battery costs fuel
    assert zf[0] < zf[1] < zf[2]


def test_scaled_cost_gives_the_same_costate_in_grams():
    """A cost in 'half-grams' (2 x fuel, 0.5 g per unit) is the same problem: lambda_g and cost_g unchanged."""
    ref = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs"))
    twice = hevoc.CustomCost(lambda s: 2 * s.fuel_rate_gps, final_soe="fixed", grams_per_unit=0.5)
    sol = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs", formulation=twice))
    assert sol.cost == pytest.approx(2 * ref.cost_g, rel=1e-8)
    assert sol.cost_g == pytest.approx(ref.cost_g, rel=1e-8)
    assert sol.lambda0_g == pytest.approx(ref.lambda0_g, rel=1e-6)


def test_custom_terminal_cost_reproduces_the_plug_in_costate():
    k = 24.8e6 / 3.6e6 * 0.13 / (0.85 / 780)  # g per unit SOE
    cost = hevoc.CustomCost(lambda s: s.fuel_rate_gps, terminal=lambda zf, p: (p.zeta_max - zf) * k)
    sol = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cd", formulation=cost))
    assert sol.lambda_final_g == pytest.approx(-k, rel=1e-6)


def test_time_of_use_price_uses_the_time_symbol():
    """Electricity drawn from the battery is charged at a price that rises after t = 300 s (a toy
    time-of-use weighting): the optimum discharges less in the expensive period."""

    def running(s):
        price = ca.if_else(s.t_s > 300, 2e-4, 0.0)  # g per J of internal battery energy
        return s.fuel_rate_gps + price * s.P_internal_W

    cost = hevoc.CustomCost(running, final_soe="free")
    base = hevoc.CustomCost(lambda s: s.fuel_rate_gps, final_soe="free")
    a = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cd", formulation=base))
    b = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cd", formulation=cost))
    late = a.table["t_s"].to_numpy()[:-1] > 300
    ea = np.sum(a.table["P_ress_W"].to_numpy()[:-1][late])
    eb = np.sum(b.table["P_ress_W"].to_numpy()[:-1][late])
    assert eb < ea
