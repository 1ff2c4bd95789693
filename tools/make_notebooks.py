"""Write the research notebooks of notebooks/ from the cell sources below (no outputs).

Run from the repository root: ``.venv/bin/python tools/make_notebooks.py``. The notebooks are
committed without outputs; the test suite executes them (tests/integration/test_notebooks.py)
with ``HEVOC_QUICK=1``, which the notebooks read to keep sweeps small.
"""

from __future__ import annotations

import pathlib

import nbformat as nbf

OUT = pathlib.Path(__file__).resolve().parents[1] / "notebooks"

SETUP = """import os
import numpy as np
import pandas as pd
import matplotlib.pyplot as plt
import hevoc

QUICK = os.environ.get("HEVOC_QUICK") == "1"  # the test suite sets it: smaller sweeps
pd.set_option("display.precision", 4)"""

NOTEBOOKS = {
    "01_quickstart": [
        ("md", """# Quick start: EcoCAR on UDDS, charge-sustaining

The series plug-in SUV of Serrao (2009, section 4.3) on the UDDS cycle: minimise the fuel
(4.48) with the final state of energy equal to the initial one, zeta in [0.32, 0.38], by direct
collocation (trapezoidal rule, Ipopt). Every parameter lives in `problems/ecocar_phev.toml`."""),
        ("code", SETUP),
        ("code", """problem = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
sol = hevoc.solve(problem)
sol"""),
        ("md", """The table holds one row per time node; the co-state `lambda_g` comes from the multipliers of
the collocation equations, with the sign and scale of H = L + lambda f (grams per unit SOE).
With a constant open-circuit voltage nothing in H depends on zeta, so lambda is constant."""),
        ("code", """sol.table.head()"""),
        ("code", """print(f"fuel {sol.fuel_g:.2f} g, lambda {sol.lambda0_g:.2f} g, "
      f"spread of lambda {np.ptp(sol.table.lambda_g):.1e} g, solved in {sol.wall_s:.3f} s")
fig = sol.plot()"""),
        ("md", """## Change a parameter and solve again

A heavier vehicle (+300 kg, e.g. a full load): the power request changes, the NLP has the same
size, so the earlier solution is a good starting point (`warm_start`)."""),
        ("code", """from hevoc.config import build_model, read_problem_file

data = read_problem_file("ecocar_phev")
data["vehicle"] = dict(data["vehicle"], mass_kg=data["vehicle"]["mass_kg"] + 300)
heavy = hevoc.Problem(build_model(data), hevoc.cycles.load("udds"), hevoc.ChargeSustaining(),
                      zeta_min=0.32, zeta_max=0.38, zeta_initial=0.35, name="udds-cs-heavy")
sol_heavy = hevoc.solve(heavy, warm_start=sol)
pd.DataFrame([sol.summary(), sol_heavy.summary()], index=["1900 kg", "2200 kg"])[
    ["fuel_g", "lambda0_g", "iterations", "wall_s"]]"""),
        ("code", """axes = sol.plot().axes
sol_heavy.plot(axes=axes, label="2200 kg");"""),
    ],
    "02_custom_cost": [
        ("md", """# Your own cost

A formulation is separate from the method: `hevoc.CustomCost(running, terminal)` takes Python
callables that receive CasADi symbols (`s.zeta`, `s.P_ress_W`, `s.fuel_rate_gps`, `s.current_A`,
`s.P_internal_W`, `s.t_s`, ...) and return CasADi expressions. Three costs on the plug-in
problem (UDDS, zeta from 0.9, free final SOE):

1. the trip cost in dollars (4.51), with a time-of-use electricity price for the recharge;
2. fuel plus a battery-wear term in I^2;
3. a CO2 weighting of fuel and grid electricity."""),
        ("code", SETUP),
        ("code", """base = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd")
prices = base.formulation.prices
E, rho, lhv = base.model.energy_J, base.model.fuel_density_kgpL, base.model.fuel_lhv_Jpkg
usd_per_g = prices.fuel_usd_per_g(rho)
ref = hevoc.solve(base)   # grams-equivalent plug-in cost (4.52)-(4.53)
ref"""),
        ("md", """**Time-of-use price.** The price of the electricity the battery spends depends on when it is
spent (a toy tariff: 0.13 $/kWh for the first 600 s, 0.30 $/kWh after), charged as a running
cost on the internal battery power; the cost is in dollars (`grams_per_unit` converts)."""),
        ("code", """import casadi as ca

# the electricity a discharge uses is charged when it is used: a running term on internal power
def tou_running(s):
    price = ca.if_else(s.t_s < 600, 0.13, 0.30) / 3.6e6           # $/J
    return s.fuel_rate_gps * usd_per_g + price * s.P_internal_W     # $/s

def tou_terminal(zf, p):
    return 0 * zf   # the whole electricity bill is in the running term

tou = hevoc.CustomCost(tou_running, tou_terminal, grams_per_unit=1 / usd_per_g, name="time-of-use $")
sol_tou = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd", formulation=tou))"""),
        ("code", """wear = hevoc.CustomCost(lambda s: s.fuel_rate_gps + 2e-4 * s.current_A**2,
                        lambda zf, p: (p.zeta_max - zf) * prices.grams_per_full_battery(E, rho), name="wear")
sol_wear = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd", formulation=wear))

co2_fuel = 3.0              # g CO2 per g of E85 burned (assumption for the illustration)
co2_grid = 400 / 3.6e6      # g CO2 per J of grid electricity (assumption)
co2 = hevoc.CustomCost(lambda s: co2_fuel * s.fuel_rate_gps,                 # g CO2 per s
                       lambda zf, p: (p.zeta_max - zf) * E * co2_grid,       # g CO2 of the recharge
                       grams_per_unit=1 / co2_fuel, name="CO2")              # 1 g CO2 = 1/3 g of fuel
sol_co2 = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd", formulation=co2))

rows = {"plug-in cost (4.52)": ref, "time-of-use $": sol_tou, "battery wear": sol_wear, "CO2": sol_co2}
pd.DataFrame({k: {"fuel_g": v.fuel_g, "zeta_final": v.zeta_final, "lambda(tf) g": v.lambda_final_g,
                  "RMS current A": float(np.sqrt(np.mean(v.table.current_A.iloc[:-1] ** 2)))}
              for k, v in rows.items()}).T"""),
        ("md", """**Terminal co-state against its analytical value.** With a terminal cost phi(zeta(tf)) and a
free final SOE, (4.78) gives lambda(tf) = dphi/dzeta, independent of the cycle: for the plug-in
cost -E C_elec / (Q_lhv C_fuel), for the CO2 cost -E c_grid / c_fuel (in grams of fuel)."""),
        ("code", """expected = {"plug-in cost (4.52)": -prices.grams_per_full_battery(E, rho),
            "CO2": -E * co2_grid / co2_fuel}
for name, value in expected.items():
    got = rows[name].lambda_final_g
    print(f"{name:22s} lambda(tf) = {got:10.4f} g, dphi/dzeta = {value:10.4f} g, "
          f"relative error {abs(got - value) / abs(value):.1e}")"""),
        ("code", """fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7), constrained_layout=True)
for name, sol in rows.items():
    sol.plot(axes=axes, label=name)
axes[0].set_title("Custom costs change the optimum (SOE, storage power, co-state)");"""),
    ],
    "03_costate_validation": [
        ("md", """# The co-state, three ways

Collocation multipliers, Pontryagin shooting and the dynamic-programming cost-to-go give three
independent estimates of lambda(t). On US06 charge-sustaining the SOE touches its lower bound,
so lambda jumps there; everything else about it is fixed by the theory (seed section 4.8)."""),
        ("code", SETUP),
        ("code", """problem = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
report = hevoc.costate_report(problem)
report.checks[["check", "applicable", "passed", "error", "tolerance"]]"""),
        ("code", """fig = report.plot()"""),
        ("md", """## The Hamiltonian at one instant (cf. seed Fig. 4.37)

H(P) = m_f(P) + lambda * d zeta/dt over the admissible battery power at one step: its minimum is
the optimal control there."""),
        ("code", """col = hevoc.solve(problem)
k = int(np.argmax(problem.P_req_W))               # the step of peak power request
lam = col.table.lambda_g[k]
P = np.linspace(problem.P_lo_W[k], problem.P_hi_nobrake_W[k], 400)
hu = problem.numpy("hamiltonian_u")
ode = problem.numpy("ode")
zk = col.table.zeta[k]
exo = problem.exogenous()[:, [k]].repeat(P.size, axis=1)
_, H = hu(np.full(P.size, zk), P, np.full(P.size, problem.P_bus_W[k]), np.full(P.size, problem.t_s[k]), exo,
          np.full(P.size, lam))
fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(P / 1e3, H)
ax.axvline(col.table.P_ress_W[k] / 1e3, color="k", ls="--", label="collocation's control")
ax.set_xlabel("battery power P (kW)"); ax.set_ylabel("H (g/s)"); ax.legend()
ax.set_title(f"Hamiltonian at t = {problem.t_s[k]:.0f} s, request {problem.P_req_W[k] / 1e3:.1f} kW");"""),
        ("md", """## ECMS cost terms at one instant (cf. seed Fig. 4.52)

The equivalent fuel m_eqv = m_f + m_ress: the engine's fuel falls as the battery delivers more,
the battery's equivalent fuel rises; with s = -lambda Q_lhv / E the minimum of their sum is the
PMP control."""),
        ("code", """q = problem.model.fuel_lhv_Jpkg / 1000
s = -lam * q / problem.model.energy_J
fdot, _, mf = ode(np.full(P.size, zk), P, np.full(P.size, problem.P_bus_W[k]), np.full(P.size, problem.t_s[k]), exo)
m_ress = -s * fdot * problem.model.energy_J / q     # s * P_internal / Q_lhv
fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(P / 1e3, mf, label="engine fuel m_f")
ax.plot(P / 1e3, m_ress, label="battery equivalent m_ress")
ax.plot(P / 1e3, mf + m_ress, label="m_eqv")
ax.set_xlabel("battery power P (kW)"); ax.set_ylabel("g/s"); ax.legend()
ax.set_title(f"ECMS terms at t = {problem.t_s[k]:.0f} s (s = {s:.3f})");"""),
    ],
    "04_strategy_comparison": [
        ("md", """# Every strategy against dynamic programming (cf. seed Table 4.8)

DP is the reference; collocation and PMP are the other two optimal methods; ECMS (best pair of
a sweep), i-ECMS (lambda0 from PMP) and adaptive ECMS (no knowledge of the future) are causal.
The figure of merit is the SOE-corrected fuel (4.62)-(4.64)."""),
        ("code", SETUP),
        ("code", """grid = np.round(np.arange(2.4, 3.21, 0.2 if QUICK else 0.1), 3)
results = {}
for cycle in ["udds", "us06", "hwfet"]:
    problem = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
    results[cycle] = hevoc.compare(problem, sweep_grid=grid)
table = pd.DataFrame({c: r.table.set_index("method")["relative_to_dp"] for c, r in results.items()}).T
table"""),
        ("md", """The seed's Table 4.8 (fuel normalised to DP, its own vehicle model): UDDS PMP 1.000,
ECMS 1.017; US06 1.001 / 1.017; FTP highway 1.000 / 1.009."""),
        ("code", """seed = pd.DataFrame({"pmp (seed)": [1.000, 1.001, 1.000], "ecms (seed)": [1.017, 1.017, 1.009]},
                    index=["udds", "us06", "hwfet"])
pd.concat([table[["pmp", "ecms", "iecms", "aecms"]], seed], axis=1)"""),
        ("md", """## ECMS sweep maps (cf. seed Figs 4.44-4.49)

Corrected fuel and final SOE deviation over the pairs of equivalence factors, UDDS."""),
        ("code", """sw = results["udds"].sweep
F = sw.pivot(index="s_chg", columns="s_dis", values="fuel_corrected_g")
D = sw.pivot(index="s_chg", columns="s_dis", values="delta_zeta")
fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
for ax, M, title in ((axes[0], F, "corrected fuel (g)"), (axes[1], D, "delta SOE (-)")):
    cs = ax.contourf(M.columns, M.index, M.values, 20)
    fig.colorbar(cs, ax=ax)
    ax.set_xlabel("s_dis"); ax.set_ylabel("s_chg"); ax.set_title(title)"""),
        ("code", """fig = results["us06"].plot()"""),
    ],
}


def main() -> None:
    OUT.mkdir(exist_ok=True)
    for name, cells in NOTEBOOKS.items():
        nb = nbf.v4.new_notebook()
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
        nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
                    for kind, src in cells]
        nbf.write(nb, OUT / f"{name}.ipynb")
        print(f"wrote notebooks/{name}.ipynb")


if __name__ == "__main__":
    main()
