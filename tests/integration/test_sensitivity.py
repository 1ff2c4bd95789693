"""Sensitivities of the optimum (hevoc.sensitivity) against central differences of re-solves.

The step of the re-solves' central differences is chosen from the solver's tolerance: Ipopt stops
at tol = 1e-10 on the scaled NLP, so J*, zeta_final and the fuel of a re-solve carry a relative
error of ~1e-10; a relative step h adds 1e-10 / h to the difference quotient (1e-5 at h = 1e-5)
and a truncation error of order h^2. A step much larger than that crosses the points where a
step's control leaves or meets its bound: J* stays smooth (envelope) but zeta_final and the fuel
are only piecewise smooth, and a wide difference averages their slopes (measured on the plug-in
case below: dzeta_final/dR off by 2.4 % at h = 1e-3, 0.002 % at 1e-4, 5e-7 at 1e-5). Hence
h = 1e-5 of the parameter, and the 1 % of the issue is then a loose bound on a ~1e-5 agreement.
"""

from __future__ import annotations

import pytest

import hevoc

FD_STEP = 1e-5
TOL = 0.01

CYCLE = hevoc.cycles.load("udds").head(300)
#: charge-sustaining with a window narrow enough to bind (the battery's energy then matters)
CS = {"modes.cs.zeta_min": 0.347, "modes.cs.zeta_max": 0.353}
NAMES = ["vehicle.mass_kg", "battery.energy_J", "genset.m1_gpJ", "battery.cell_resistance_ohm"]


def _fd(problem, name, theta):
    h = FD_STEP * abs(theta)
    hi, lo = (hevoc.solve(problem.with_params({name: theta + s * h})) for s in (1, -1))
    return {k: (getattr(hi, k) - getattr(lo, k)) / (2 * h) for k in ("cost_g", "fuel_g", "zeta_final")}


def _close(value, reference, floor):
    """Within 1 % of the finite difference, plus the difference's own noise floor ``floor`` (what
    a derivative that is zero, e.g. of the fixed final SOE of the charge-sustaining case, shows)."""
    return abs(value - reference) <= TOL * abs(reference) + floor


@pytest.mark.parametrize("mode, params", [("cs", CS), ("cd", {})], ids=["cs", "cd"])
def test_sensitivities_match_resolves(mode, params):
    problem = hevoc.load_problem("ecocar_phev", cycle=CYCLE, mode=mode, params=params)
    sol = hevoc.solve(problem)
    s = sol.sensitivity(NAMES)
    assert s["stationarity"] < 1e-8 and s["envelope_gap"] < 1e-4
    for name in NAMES:
        fd = _fd(problem, name, s["parameters"][name])
        got = {"cost_g": s[f"dcost_g/d{name}"], "fuel_g": s[f"dfuel_g/d{name}"],
               "zeta_final": s[f"dzeta_final/d{name}"]}
        # noise floor: a re-solve's figures carry ~1e-10 of their size, divided by the step 2 h
        h = FD_STEP * abs(s["parameters"][name])
        floor = {"cost_g": 1e-9 * s["cost_g"] / h, "fuel_g": 1e-9 * s["cost_g"] / h, "zeta_final": 1e-9 / h}
        for key in got:
            assert _close(got[key], fd[key], floor[key]), (mode, name, key, got[key], fd[key])
    # each derivative is a real one: the mass, the genset's marginal fuel and the resistance move
    # the cost; the plug-in optimum's final SOE moves with them; the binding window makes the
    # charge-sustaining optimum depend on the battery's energy
    assert s["dcost_g/dvehicle.mass_kg"] > 0.05 and s["dcost_g/dgenset.m1_gpJ"] > 1e5
    if mode == "cd":
        assert s["dzeta_final/dvehicle.mass_kg"] < -1e-5 and s["dzeta_final/dbattery.cell_resistance_ohm"] < -0.5
    else:
        # the final SOE is fixed: its derivative is zero to the linear solve's round-off (1e-16 x the
        # KKT system's condition; the mass's derivative of the cost is 0.06 g/kg)
        assert abs(s["dzeta_final/dvehicle.mass_kg"]) < 1e-12 and s["dcost_g/dbattery.energy_J"] < -1e-9


def test_problem_entry_and_units():
    problem = hevoc.load_problem("ecocar_phev", cycle=CYCLE.head(120), mode="cs")
    s = hevoc.sensitivity(problem, ["genset.m0_gps"])
    # fuel = sum (m0 + m1 P_gen) h: d fuel / d m0 is the duration exactly (the optimum does not move)
    assert s["dfuel_g/dgenset.m0_gps"] == pytest.approx(120.0, rel=1e-7)
    assert set(s) >= {"cost_g", "fuel_g", "zeta_final", "dcost_g/dgenset.m0_gps", "dzeta_final/dgenset.m0_gps"}


def test_bad_names_refused():
    sol = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=CYCLE.head(60), mode="cs"))
    with pytest.raises(hevoc.UnknownKeyError, match="did you mean 'vehicle.mass_kg'"):
        sol.sensitivity(["vehicle.mas_kg"])
    with pytest.raises(hevoc.ParameterError, match="not a continuous number"):
        sol.sensitivity(["battery.cells_series"])
    with pytest.raises(hevoc.ParameterError, match="no value"):
        sol.sensitivity(["genset.g00_W"])
    with pytest.raises(hevoc.ParameterError, match="list of dotted parameter names"):
        sol.sensitivity("vehicle.mass_kg")
    dp = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=CYCLE.head(60), mode="cs"), method="dp", grid_soe=41)
    with pytest.raises(hevoc.ParameterError, match="collocation solution"):
        dp.sensitivity(["vehicle.mass_kg"])


def test_general_model_with_an_active_temperature_bound():
    # ecocar_thermal (states zeta and T_K) on US06's first 150 s with T_max = 298.4 K, which the
    # pack reaches (299.02 K without the bound): the temperature bound is active, its multiplier
    # prices it
    ocp = hevoc.load_problem("problems/ecocar_thermal.toml", cycle=hevoc.cycles.load("us06").head(150), mode="cs",
                             params={"modes.cs.temperature_max_K": 298.4})
    sol = hevoc.solve(ocp)
    names = ["vehicle.mass_kg", "modes.cs.temperature_max_K"]
    s = sol.sensitivity(names)
    assert s["T_K_final"] == pytest.approx(298.4, abs=1e-6) and s["envelope_gap"] < 1e-4
    for name in names:
        theta = s["parameters"][name]
        h = FD_STEP * abs(theta)
        hi, lo = (hevoc.solve(ocp.with_params({name: theta + k * h})) for k in (1, -1))
        fd = {"cost_g": (hi.cost_g - lo.cost_g) / (2 * h), "fuel_g": (hi.fuel_g - lo.fuel_g) / (2 * h),
              "T_K_final": (hi.final_state["T_K"] - lo.final_state["T_K"]) / (2 * h)}
        floor = {"cost_g": 1e-9 * s["cost_g"] / h, "fuel_g": 1e-9 * s["cost_g"] / h, "T_K_final": 1e-7 / h}
        for key, col in (("cost_g", f"dcost_g/d{name}"), ("fuel_g", f"dfuel_g/d{name}"),
                         ("T_K_final", f"dT_K_final/d{name}")):
            assert _close(s[col], fd[key], floor[key]), (name, key, s[col], fd[key])
    # the bound's price: relaxing T_max by 1 K saves fuel; the final temperature follows the bound
    assert s["dcost_g/dmodes.cs.temperature_max_K"] < -10
    assert s["dT_K_final/dmodes.cs.temperature_max_K"] == pytest.approx(1.0, rel=1e-6)


def test_solution_keeps_its_problem_but_pickles_without_it():
    import pickle

    problem = hevoc.load_problem("ecocar_phev", cycle=CYCLE.head(60), mode="cs")
    sol = hevoc.solve(problem)
    assert sol.source is problem
    back = pickle.loads(pickle.dumps(sol))  # a sweep's worker sends Solutions back: no CasADi Functions
    assert back.source is None and back.fuel_g == sol.fuel_g
    with pytest.raises(hevoc.ParameterError, match="does not hold its problem"):
        back.sensitivity(["vehicle.mass_kg"])


def test_parameter_at_the_edge_of_its_range_one_sided():
    # genset.power_min_W = 0 cannot go below 0: its derivative is taken into the range, and checked
    # against a forward difference of re-solves (truncation of order h: 0.03 % at h = 1 W, measured)
    problem = hevoc.load_problem("ecocar_phev", cycle=CYCLE.head(200), mode="cs")
    sol = hevoc.solve(problem)
    s = sol.sensitivity(["genset.power_min_W"])
    assert s["one_sided"] == ["genset.power_min_W"]
    fd = (hevoc.solve(problem.with_params({"genset.power_min_W": 1.0})).cost_g - sol.cost_g) / 1.0
    assert s["dcost_g/dgenset.power_min_W"] == pytest.approx(fd, rel=TOL)
