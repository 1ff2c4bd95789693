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


# -- mistakes in a custom cost: one line each, a HevocError naming what is wrong ------------------
X = ca.SX.sym("x")
MISTAKES = {
    "unknown symbol": (lambda s: s.fuel_rate + 0, hevoc.UnknownSymbolError,
                       "custom cost 'c': running(s): unknown symbol s.fuel_rate (did you mean 'fuel_rate_gps'?); "
                       "valid symbols: P_acc_W, P_brake_W, P_bus_W, P_gen_W, P_internal_W, P_loss_W, P_mech_W, "
                       "P_pto_W, P_req_W, P_ress_W, accel_mps2, current_A, energy_J, eps, fuel_rate_gps, speed_mps, "
                       "t_s, voc_V, zeta"),
    "None": (lambda s: None, hevoc.CustomCostError, "custom cost 'c': running(s) returned None (a missing return?)"),
    "float": (lambda s: 1.5, hevoc.CustomCostError,
              "custom cost 'c': running(s) returned the constant 1.5 (float), which reads none of the symbols"),
    "string": (lambda s: "fuel", hevoc.CustomCostError, "custom cost 'c': running(s) returned 'fuel' (str)"),
    "vector": (lambda s: ca.vertcat(s.fuel_rate_gps, s.current_A), hevoc.CustomCostError,
               "custom cost 'c': running(s) returned an expression of shape (2, 1)"),
    "numpy array": (lambda s: np.array([s.fuel_rate_gps, s.zeta]), hevoc.CustomCostError,
                    "custom cost 'c': running(s) returned a numpy array of shape (2,)"),
    "own symbol": (lambda s: s.fuel_rate_gps + X, hevoc.CustomCostError,
                   "custom cost 'c': running(s) returned an expression of symbol(s) x that it was not given"),
    "MX": (lambda s: ca.MX.sym("m"), hevoc.CustomCostError,
           "custom cost 'c': running(s) returned a CasADi MX expression"),
    "raises": (lambda s: 1 / 0, hevoc.CustomCostError,
               "custom cost 'c': running(s) raised ZeroDivisionError: division by zero"),
    "CasADi error": (lambda s: ca.mtimes(ca.SX.sym("a", 2, 3), ca.SX.sym("b", 2, 3)), hevoc.CustomCostError,
                     "custom cost 'c': running(s) raised RuntimeError: Matrix product with incompatible dimensions. "
                     "Lhs is 2x3 and rhs is 2x3."),
}


@pytest.mark.parametrize("case", list(MISTAKES))
def test_custom_cost_mistakes_are_one_line_errors(case):
    running, error, message = MISTAKES[case]
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(30), mode="cs",
                           formulation=hevoc.CustomCost(running, final_soe="fixed", name="c"))
    with pytest.raises(error) as info:
        hevoc.solve(p, method="ecms")
    text = str(info.value)
    assert text.startswith(message) and "\n" not in text
    assert isinstance(info.value, hevoc.ParameterError)
    if case == "unknown symbol":
        assert isinstance(info.value, AttributeError) and isinstance(info.value, KeyError)


def test_terminal_cost_mistakes_and_a_constant_terminal_cost():
    cyc = hevoc.cycles.load("udds").head(30)
    bad = hevoc.CustomCost(lambda s: s.fuel_rate_gps, terminal=lambda zf, p: p.zeta_maximum - zf, name="t")
    with pytest.raises(hevoc.CustomCostError,
                       match=r"^custom cost 't': terminal\(zeta_final, problem\) raised AttributeError: 'Problem' object "
                             r"has no attribute 'zeta_maximum'"):
        hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cs", formulation=bad), method="ecms")
    const = hevoc.CustomCost(lambda s: s.fuel_rate_gps, terminal=lambda zf, p: 0.0)  # no terminal cost: fine
    sol = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cs", formulation=const), method="ecms")
    assert sol.success and sol.cost_g == pytest.approx(sol.fuel_g, rel=1e-12)


def test_the_same_checks_on_the_model_with_a_pack_temperature():
    cost = hevoc.CustomCost(lambda s: s.fuel_rate_gps + 1e-3 * s.T, final_soe="fixed", name="hot")
    with pytest.raises(hevoc.UnknownSymbolError, match=r"unknown symbol s\.T \(did you mean 'T_K'\?\)"):
        hevoc.load_problem("ecocar_thermal", cycle=hevoc.cycles.load("us06").head(30), mode="cs", formulation=cost)


def test_a_cost_nan_for_every_control_is_an_error_naming_the_step_for_every_method():
    """sqrt(P - 1 GW) is NaN at every admissible power: every method refuses it before running (DP
    ended in numpy's "zero-size array to reduction operation minimum which has no identity")."""
    cost = hevoc.CustomCost(lambda s: s.fuel_rate_gps + ca.sqrt(s.P_ress_W - 1e9), final_soe="fixed", name="nan")
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(30), mode="cs", formulation=cost)
    for method in ("dp", "collocation", "pmp", "ecms", "iecms", "aecms"):
        with pytest.raises(hevoc.CustomCostError) as info:
            hevoc.solve(p, method=method)
        text = str(info.value)
        assert text.startswith("ecocar_phev:udds[:30]:cs: the running cost (or the SOE rate) is not finite at 30 "
                               "step(s), first at step 0 (t = 0 s), for every storage power in"), method
        assert "cost nan" in text and "\n" not in text


def test_a_cost_nan_on_part_of_the_controls_leaves_them_out():
    """log(P) is NaN below P = 0 (no charging at all): DP finds no charge-sustaining trajectory and
    says so; ECMS never picks a control of NaN cost."""
    cost = hevoc.CustomCost(lambda s: s.fuel_rate_gps + ca.log(s.P_ress_W + 1e5), final_soe="fixed", name="log")
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(120), mode="cs", formulation=cost)
    sol = hevoc.solve(p, method="ecms")
    assert sol.success and np.isfinite(sol.cost_g)
    assert np.all(sol.table["P_ress_W"].to_numpy()[:-1] > -1e5)
