"""Write the research notebooks of notebooks/ from the cell sources below, and execute them.

Run from the repository root::

    .venv/bin/python tools/make_notebooks.py --execute             # write and execute every notebook
    .venv/bin/python tools/make_notebooks.py --execute 05_refuse_truck   # only these (names or prefixes)
    .venv/bin/python tools/make_notebooks.py --check               # are the committed ones current?
    .venv/bin/python tools/make_notebooks.py                       # write the changed ones, no outputs

The notebooks are committed *with* their outputs, executed by ``--execute`` in the full mode (not
``HEVOC_QUICK``), so what a reader sees on the repository page is what the code gives. The
execution is deterministic: progress bars off (``HEVOC_PROGRESS=0``: the kernel's standard error
stays empty), no execution timestamps in the cell metadata, figures as PNG (matplotlib's inline
backend, whose PNG metadata is only the matplotlib version), numbers printed to fixed precision
by the cells themselves (no wall times); an output with an error, text on standard error or a
memory address (``0x7f...``) is refused. Each notebook records the SHA-256 of its cell sources
(``metadata.hevoc.sources_sha256``) and the mode it was executed in; the test suite
(tests/integration/test_notebooks.py) checks that the committed notebooks match the sources
here and carry outputs, and re-executes them with ``HEVOC_QUICK=1`` (smaller sweeps).

A notebook is an entry of ``NOTEBOOKS``: its name, then a list of ``(kind, source)`` cells,
``kind`` ``"md"`` or ``"code"``. The notebooks name the Jupyter kernel ``hevoc``
(``.venv/bin/python -m ipykernel install --user --name hevoc``, notebooks/README.md); this tool
executes them with the kernel of the Python that runs it (ipykernel's ``python3``), whatever is
registered.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import pathlib
import re
import sys
import time

import nbformat as nbf

OUT = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
#: the kernel the notebooks name (notebooks/README.md says how to register it)
KERNELSPEC = {"name": "hevoc", "display_name": "Python (hevoc)", "language": "python"}
#: one cell may run this long when executed (the refuse truck's five comparisons take minutes)
CELL_TIMEOUT_S = 3600
#: what an output must not hold: a memory address (an object's default repr)
ADDRESS = re.compile(r"\b0x[0-9a-fA-F]{6,}\b")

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
print(sol)   # in Jupyter, `sol` alone shows a table of the main figures (with the wall time)"""),
        ("md", """The table holds one row per time node; the co-state `lambda_g` comes from the multipliers of
the collocation equations, with the sign and scale of H = L + lambda f (grams per unit SOE).
With a constant open-circuit voltage nothing in H depends on zeta, so lambda is constant."""),
        ("code", """sol.table.head()"""),
        ("code", """print(f"fuel {sol.fuel_g:.2f} g, lambda {sol.lambda0_g:.2f} g, "
      f"spread of lambda {np.ptp(sol.table.lambda_g):.0e} g")
fig = sol.plot()"""),
        ("md", """## Change a parameter and solve again

A heavier vehicle (+300 kg, e.g. a full load): the power request changes, the NLP has the same
size, so the earlier solution is a good starting point (`warm_start`). Parameters are named by
their table in the problem file (`vehicle.mass_kg`, `battery.energy_J`, ...): `hevoc.parameters`
lists them with their units and sources, `problem.with_params` changes some (the same as
`load_problem(..., params=...)` and, on the command line, `--set vehicle.mass_kg=2200`)."""),
        ("code", """hevoc.parameters("ecocar_phev").query("key.str.startswith('vehicle')")"""),
        ("code", """heavy = problem.with_params({"vehicle.mass_kg": 2200.0})
sol_heavy = hevoc.solve(heavy, warm_start=sol)
pd.DataFrame([sol.summary(), sol_heavy.summary()], index=["1900 kg", "2200 kg"])[
    ["fuel_g", "lambda0_g", "zeta_final", "iterations"]]"""),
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
print(ref)"""),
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
a sweep), i-ECMS (lambda0 from PMP, and a 60-s preview of the power request for its reserve) and
adaptive ECMS (SOE feedback, with the same preview's reserve) are causal.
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
    "05_refuse_truck": [
        ("md", """# The refuse truck: an ultracapacitor, shaft loads, a co-state that moves

The seed's first case study (Serrao 2009, sections 1.6.1, 4.2, 4.6.1): a series hybrid refuse
collection truck whose storage is a 2 MJ ultracapacitor pack and whose diesel engine drives the
generator *and* the hydraulic PTO and accessories on the same shaft. Three things differ from the
EcoCAR: the charge-effectiveness depends on the SOE (V_oc = V_max sqrt(zeta)), so lambda varies in
time; the fuel carries the shaft loads (4.45); the final SOE is free, priced by the SOE correction
(4.62)-(4.64). Parameters: `problems/refuse_truck.toml`; cycles: synthetic, `hevoc/data/cycles/REFUSE.md`."""),
        ("code", SETUP + """
from hevoc import cycles
from hevoc.components import WillansEngine, affine_fit"""),
        ("md", """## From an engine map to the affine fuel law (the seed's Figs 4.7-4.9)

Bring an engine as a Willans line (or a fuel map, `FuelMapEngine`, held as a CasADi interpolant):
hevoc finds the optimal operating line and fits `m0 + m1 P_ice` along it, with the residual. The
coefficients below are illustrative (the seed's Table 4.2 is garbled); the truck file uses the
seed's fitted Table 4.4 directly (m0 = 0.43 g/s, m1 = 5.7e-5 g/J)."""),
        ("code", """eng = WillansEngine(e00=9e3, e01=-40.0, e02=0.25, e10=2.35, e11=-2e-3, e12=8e-6,
                    speed_min_radps=80.0, speed_max_radps=230.0, power_max_W=250e3, fuel_lhv_Jpkg=42.8e6)
fit = affine_fit(eng, 10e3)
print(fit)
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5), constrained_layout=True)
ax[0].plot(fit.line.P_W / 1e3, fit.line.speed_radps * 30 / np.pi); ax[0].set_xlabel("P_ice (kW)")
ax[0].set_ylabel("optimal speed (rpm)")
ax[1].plot(fit.line.P_W / 1e3, fit.line.fuel_gps, label="along the optimal line")
ax[1].plot(fit.line.P_W / 1e3, fit.line.fit_gps, "--", label="affine fit")
ax[1].set_xlabel("P_ice (kW)"); ax[1].set_ylabel("fuel (g/s)"); ax[1].legend();"""),
        ("md", """## The storage: charge-effectiveness against SOE and power (the seed's Fig. 4.3)"""),
        ("code", """problem = hevoc.load_problem("refuse_truck", cycle="route1", mode="free")
uc = problem.model.ress
zs = np.linspace(0.25, 1.0, 61)
fig, ax = plt.subplots(figsize=(6, 3.5), constrained_layout=True)
for P in (-150e3, -50e3, 50e3, 150e3):
    ax.plot(zs, [float(uc.effectiveness(z, P)) for z in zs], label=f"P = {P / 1e3:.0f} kW")
ax.set_xlabel("zeta"); ax.set_ylabel("eps"); ax.legend()
print(f"E = {uc.energy_capacity_J / 1e6:.3f} MJ = {uc.energy_capacity_J / 42.8e3:.0f} g of diesel")"""),
        ("md", """## The cycles: speed, PTO lifts at every stop, a payload that grows"""),
        ("code", """fig, axes = plt.subplots(3, 2, figsize=(11, 6), sharex="col", constrained_layout=True)
for col, name in enumerate(("approach", "route1")):
    c = cycles.load(name)
    axes[0, col].plot(c.time_s, c.speed_mps / 0.44704); axes[0, col].set_ylabel("mph"); axes[0, col].set_title(name)
    axes[1, col].plot(c.time_s, c.P_pto_W / 1e3, label="PTO"); axes[1, col].plot(c.time_s, c.P_acc_W / 1e3, label="accessories")
    axes[1, col].set_ylabel("kW"); axes[1, col].legend()
    axes[2, col].plot(c.time_s, c.mass_kg / 1e3); axes[2, col].set_ylabel("t"); axes[2, col].set_xlabel("t (s)")"""),
        ("md", """## Every method on the five cycles (Table 4.9)

Corrected fuel normalised to DP. In the test suite (`QUICK`) two cycles are cut to their first 300
steps and the ECMS sweep is small; `results/refuse_truck/` holds the full cycles
(`tools/make_results.py`). The seed's figures (its Table 4.9) are printed next to them."""),
        ("code", """SEED = {"approach": (1.005, 1.021), "route1": (1.003, 1.033), "route2": (1.005, 1.030),
        "route3": (1.005, 1.035), "return": (1.008, 1.076)}
from hevoc.progress import progress

grid = [2.0, 2.3, 2.6] if QUICK else None
names = ["approach", "route1"] if QUICK else list(SEED)
rows, comparisons = [], {}
with progress(len(names), "Table 4.9", unit="cycle", leave=True) as bar:   # minutes: a bar over the cycles
    for name in names:
        bar.set_postfix_str(name)
        cyc = cycles.load(name).head(300) if QUICK else cycles.load(name)
        p = hevoc.load_problem("refuse_truck", cycle=cyc, mode="free")
        c = hevoc.compare(p, costate=(name == "route1"), sweep_grid=grid)   # its own bar over the methods
        comparisons[name] = c
        r = c.table.set_index("method")["relative_to_dp"]
        rows.append({"cycle": name, **{m: r[m] for m in r.index}, "seed PMP": SEED[name][0], "seed ECMS": SEED[name][1]})
        bar.update()
pd.DataFrame(rows).set_index("cycle")"""),
        ("md", """## The co-state moves in time

With V_oc = V_max sqrt(zeta), dH/dzeta is not zero and lambda' = -dH/dzeta; at a full pack or at
the current limit (a constraint P >= P_min(zeta) that depends on the SOE) it jumps or moves fast.
The three estimates (collocation multipliers, PMP, DP's dV/dzeta) on Route 1, and the checks."""),
        ("code", """c = comparisons["route1"]
fig = c.costate.plot()
c.costate.checks[["check", "applicable", "passed", "error", "tolerance"]]"""),
        ("md", """The full working day (31,200 steps) is a benchmark, not a notebook cell:
`.venv/bin/python bench/bench_truck.py` solves it by collocation and DP and fits the scaling of
time with the horizon."""),
    ],
    "06_custom_model": [
        ("md", """# Your own model: two states, every method, every co-state

The general interface (`hevoc.ocp.Model`) takes any model written as CasADi expressions: states,
controls (continuous, with bounds that may depend on the state; or discrete), signals from the
cycle, dynamics, cost terms, path constraints. Here a series hybrid with a **pack temperature** is
written from scratch in one cell (not the built-in model): the battery resistance falls as the
pack warms, R(T) = R_25 exp(B (1/T - 1/T_25)), the pack heats by R(T) I^2 and cools to the
ambient. Collocation, two-dimensional DP and two-co-state PMP solve the same model; the co-state
report checks each state's co-state. Parameters: the EcoCAR of `problems/ecocar_thermal.toml`
(DESIGN.md section 5b: thermal values assumed)."""),
        ("code", SETUP),
        ("code", """import casadi as ca
from hevoc.ocp import Model, OCP, series_signals
from hevoc.config import build_model, read_problem_file

V_oc, R_25, E = 363.0, 1.1, 24.8e6              # V, ohm, J: seed Table 4.5 (110 cells)
I_max, I_min = 150.0, -120.0                     # A: seed Table 4.5
C_th, hA, T_amb, B = 2.0e5, 20.0, 298.15, 3500.0  # J/K, W/K, K, K: assumed (DESIGN.md 5b)
m0, m1, P_gen_max = 0.15, 1e-4, 95e3             # g/s, g/J, W: DESIGN.md 4

m = Model("my_thermal_hybrid")
zeta = m.state("zeta", unit="-")
T = m.state("T_K", unit="K")
P_req = m.signal("P_req_W", unit="W")            # electric power request of the step
P_regen = m.signal("P_regen_W", unit="W")        # what the friction brakes may take
R = R_25 * ca.exp(B * (1 / T - 1 / T_amb))
P_lo = V_oc * I_min - R * I_min**2               # charge limit at the current limit
P_hi = V_oc * I_max - R * I_max**2               # discharge limit
P = m.control("P_batt_W", unit="W", lower=ca.fmax(P_lo, P_req - P_gen_max), upper=ca.fmin(P_hi, P_req + P_regen))
Bk = m.control("P_brake_W", unit="W", lower=0.0, upper=P_regen,
               rule=ca.fmin(P_regen, ca.fmax(0.0, P - P_req)))   # grid methods: the least braking
I = 2 * P / (V_oc + ca.sqrt(V_oc**2 - 4 * R * P))
P_gen = P_req + Bk - P
m.dynamics(zeta=-V_oc * I / E, T_K=(R * I**2 - hA * (T - T_amb)) / C_th)
m.cost("fuel_rate_gps", m0 + m1 * P_gen, fuel=True)
m.path("P_gen_W", P_gen, lower=0.0, upper=P_gen_max)
m.output("current_A", I)
m"""),
        ("md", """The signals come from the cycle through the vehicle model of the EcoCAR (the electric power
request per step and the regenerative power); any arrays of one value per step would do."""),
        ("code", """cycle = hevoc.cycles.load("us06")
if QUICK:
    cycle = cycle.head(300)
sig = series_signals(cycle, build_model(read_problem_file("ecocar_thermal")))
ocp = OCP(m, time_s=cycle.time_s, signals={"P_req_W": sig["P_req_W"], "P_regen_W": sig["P_regen_W"]},
          initial={"zeta": 0.35, "T_K": 298.15}, final={"zeta": "fixed", "T_K": "free"},
          bounds={"zeta": (0.32, 0.38), "T_K": (200.0, 333.15)}, mode="cs")
col = hevoc.solve(ocp)                                    # collocation (rk4: the rates depend on T)
col.table[["t_s", "zeta", "T_K", "P_batt_W", "lambda_g", "lambda_T_K_g"]].head()"""),
        ("md", """## The same model, three methods

DP on the tensor grid (SOE x temperature), PMP shooting on the two initial co-states. Fuel is
re-evaluated on the continuous model for every method."""),
        ("code", """dp = hevoc.solve(ocp, method="dp")
pmp = hevoc.solve(ocp, method="pmp")
pd.DataFrame([{"method": s.method, "fuel_g": s.fuel_g, "zeta_final": s.final_state["zeta"],
               "T_final_K": s.final_state["T_K"], "lambda0_zeta_g": s.lambda0["zeta"],
               "lambda0_T_gpK": s.lambda0["T_K"], "status": s.status}
              for s in (col, dp, pmp)]).set_index("method")"""),
        ("code", """axes = col.plot().axes
for s in (dp, pmp):
    s.plot(axes=axes, label=s.method, linestyle="--")"""),
        ("md", """## The co-state of each state

lambda_T is negative: a warmer pack has a lower resistance and loses less, so a kelvin more is worth
grams of fuel. It is zero at the end (the final temperature is free and unpriced) and obeys
lambda_T' = -dH/dT along the solution; the SOE co-state is constant between the bound contacts
(nothing in H depends on zeta with a constant V_oc)."""),
        ("code", """report = hevoc.costate_report(ocp, collocation=col, pmp=pmp, dp=dp)
fig = report.plot()
report.checks[["check", "applicable", "passed", "error", "tolerance"]]"""),
        ("md", """## Three checks with known answers

(a) With R independent of temperature the temperature cannot change the cost: the two-state
optimum equals the one-state one and lambda_T = 0. (c) In the plug-in mode US06 heats the pack to
about 317 K; a 35 C bound becomes active and costs fuel."""),
        ("code", """flat = hevoc.ocp.series_hybrid_model(build_model(read_problem_file("ecocar_thermal")),
                                     hevoc.components.thermal.PackThermal(C_th, hA, T_amb, activation_K=0.0))
ocp_a = OCP(flat, cycle, initial={"zeta": 0.35, "T_K": 298.15}, final={"zeta": "fixed"},
            bounds={"zeta": (0.32, 0.38), "T_K": (200.0, 333.15)})
one = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs"))
a = hevoc.solve(ocp_a)
print(f"(a) fuel {a.fuel_g:.6f} g (one state {one.fuel_g:.6f} g), max |lambda_T| "
      f"{np.max(np.abs(a.table.lambda_T_K_g)):.1e} g/K")"""),
        ("code", """cd_cycle = hevoc.cycles.load("us06")
loose = hevoc.solve(hevoc.load_problem("ecocar_thermal", cycle=cd_cycle, mode="cd"))
tight = hevoc.solve(hevoc.load_problem("ecocar_thermal", cycle=cd_cycle, mode="cd", temperature_max_K=308.15))
print(f"(c) plug-in cost {loose.cost_g:.2f} g (T max {loose.table.T_K.max():.2f} K) -> "
      f"{tight.cost_g:.2f} g with T <= 308.15 K (T max {tight.table.T_K.max():.2f} K)")
axes = loose.plot().axes
tight.plot(axes=axes, label="T <= 35 C");"""),
    ],
    "07_parallel_hybrid": [
        ("md", """# A parallel hybrid with gears and engine on/off: discrete and continuous controls

The P2 car of DynaProg's published example (F. Miretti, DynaProg; NREL ADVISOR components: Geo
1.0 L engine map, 75 kW induction machine, 5-speed gearbox, NiMH pack; `problems/p2_parallel.toml`).
Every step chooses a **gear** (1-5), the **engine state** (on/off) and the **torque split** (the
machine's share of the shaft torque). DP enumerates the discrete choices and grids the split; PMP
and ECMS minimise the Hamiltonian over the same enumeration; collocation cannot pick discrete
controls, so it **relaxes** them (a convex multiplier per gear x engine state), rounds the
multipliers (sum-up rounding) and solves the split again on the rounded schedule: the relaxed
optimum is a lower bound, the rounded solution an integer one, and the gap between them is
reported."""),
        ("code", SETUP),
        ("code", """from hevoc.components import p2_data
from hevoc.ocp.parallel import ParallelHybrid, fixed_schedule, parallel_ocp, relaxed_collocation

hy = ParallelHybrid.from_data()
hy.model()"""),
        ("md", """## DP at the data's own grids: the published problem

The data's terminal condition is a final-SOC window [0.599, 0.601] (mode `window`); its grids are
301 SOC points and 21 split values per gear and engine state."""),
        ("code", """cycle = p2_data.cycle().head(200) if QUICK else "udds_p2"   # the test suite: its first 200 s
win = hevoc.load_problem("p2_parallel", cycle=cycle, mode="window")
dp_win = hevoc.solve(win, method="dp", grid={"zeta": 301}, control_points=21, refine=1)
print(f"DP, data's grids, window: {dp_win.fuel_g:.3f} g, final SOC {dp_win.zeta_final:.4f}")"""),
        ("md", """## Charge-sustaining: DP's choices

Mode `cs` holds the final SOC at the initial 0.6. The problem file's settings of each method (the
data's grids for DP, refined around the 10 least local minima along the split and with each split
value's one-sided limits; the split grid refined for PMP and ECMS) are in `method_defaults`. The
limits matter: the published model counts the engine's inertia at every split but exactly 1, so
braking at a split just below 1 regenerates it, a split no grid holds (without them DP burns
339.903 g, 0.82 % above PMP; `bench/bench_p2_dp_convergence.py`). DP's
gears and engine states along the cycle (PMP and ECMS make the same kind of choices by minimising
the Hamiltonian over the same enumeration: their figures are in the committed comparison below; their
numba kernels take a few minutes to compile in a fresh kernel)."""),
        ("code", """cs = hevoc.load_problem("p2_parallel", cycle=cycle, mode="cs")
dp = hevoc.solve(cs, method="dp", **cs.method_defaults["dp"])
print(f"DP, data's grids refined, cs: {dp.fuel_g:.3f} g, final SOC {dp.zeta_final:.6f}")
t = dp.table
sched = fixed_schedule(dp)
fig, ax = plt.subplots(3, 1, sharex=True, figsize=(10, 6), layout="constrained")
ax[0].plot(t["t_s"], t["zeta"])
ax[1].step(t["t_s"][:-1], sched["gear"], where="post")
ax[2].step(t["t_s"][:-1], sched["engine_on"], where="post")
ax[0].set_ylabel("SOC")
ax[1].set_ylabel("gear")
ax[2].set_ylabel("engine on")
ax[2].set_xlabel("t (s)");"""),
        ("md", """## The relaxation: a lower bound and the gap

On 25 s of the cycle (its first acceleration), collocation relaxes the gears and engine
states: each step gets a multiplier per mode (summing to 1) and a split per mode, the step's SOC
change and fuel the multiplier-weighted sums. Ipopt solves it from DP's solution on the model's
smooth twin (the maps' kinks rounded); sum-up rounding gives a schedule and Ipopt solves the split
on it. The bound is a nonconvex NLP's local optimum, of the smooth twin's problem: it is compared
like with like, with integer solutions of the twin (the rounded one, DP's and PMP's schedules held),
and reported *below the integer solutions* where it lies at or below all of them, *contradicted*
where one lies below it. Started from DP's solution, the relaxation's local optimum here lies above
PMP's schedule held on the twin: the check says so. Started from the cheaper of DP and PMP (the
default, here PMP's) it lies below every one."""),
        ("code", """v = p2_data.cycle().speed_mps[20:28 if QUICK else 45]  # 25 s (the test suite: 8): CasADi's virtual machine solves it in seconds
short = parallel_ocp(speed_mps=v, mode="cs")
for start in ("dp", "best"):
    col = relaxed_collocation(short, start=start, dual=start == "best")  # the dual bound below: once
    rel = col.diagnostics["relaxation"]
    print(f"start {start} (from {rel['started_from']}): lower bound {col.lower_bound_g:.4f} g, rounded "
          f"{col.fuel_g:.4f} g, gap {100 * col.gap:.3f} %, DP (published model) {col.diagnostics['dp_fuel_g']:.4f} g")
    print("  integer solutions of the twin: " + ", ".join(f"{k} {f:.4f} g" for k, f in col.bound_checks.items()))
    print(f"  {col.bound_status}: {col.bound_text}")
print(f"dual bound of the published problem: {col.published_lower_bound_g:.4f} g, its integer solutions "
      + ", ".join(f"{k} {f:.4f} g" for k, f in col.published_bound_checks.items())
      + f", gap {100 * col.published_gap:.3f} % ({col.published_bound_status})")
print(f"{rel['pairs']} (step, mode) pairs, {rel['fractional_steps']} fractional steps, "
      f"SUR's integral deviation {rel['sur_integral_deviation_s']:.2f} s")"""),
        ("md", """## The whole cycle: every method (results/p2_parallel)

`tools/make_results.py --only p2_parallel` runs `hevoc.compare` on the full trace (the relaxation of
its 1370 steps takes minutes); the committed table:"""),
        ("code", """import pathlib
folder = pathlib.Path("..") / "results" / "p2_parallel" / "udds_cs"
table = pd.read_csv(folder / "comparison.csv")[["method", "fuel_g", "relative_to_dp", "final_zeta", "lambda0_zeta",
                                                  "lower_bound_g", "gap"]]
table.set_index("method")"""),
        ("code", """pd.read_csv(folder / "relaxation.csv").T.rename(columns={0: "udds_cs"})"""),
        ("md", """The relaxation is solved on the smooth twin of the model, whose rounded maps cost a little more
than the published ones (the same controls: about 0.2 %): its bound lies below every integer
solution *of that model* (DP's and PMP's schedules held, the rounded one) and below DP's fuel, but
PMP and ECMS on the published model's exact maps reach below it. The problem as stated is
bounded instead by Lagrangian duality on its own model (`hevoc.ocp.dual_bound`: each step's
dynamics priced by a multiplier; at or below every feasible cost for any multipliers, the best
ones from an LP; each step's inner minimum on a grid of 801 split values and 31 SOC values,
measured by refining it, not certified): `published_lower_bound_g` above, and below every method's
solution of the published model. `summary.md` in results/p2_parallel states the figures."""),
    ],
    "08_causal_strategies": [
        ("md", """# Causal strategies in closed loop against the optimum (seed chapter 3)

A controller in a vehicle decides each step from what it has measured: the state of energy now
and the power requested now, plus whatever it predicts of the future. hevoc runs three families
of them in closed loop on the same continuous model as the optimal methods (`hevoc.closed_loop.Plant`:
the step's admissible storage power, the friction brakes, the SOE moved by the problem's exact
step), so their fuel is directly comparable with dynamic programming's:

- rules (`method="rule"`): a **thermostat** (genset on/off with SOE hysteresis) and a **power
  follower** (the genset follows the request, corrected towards an SOE reference);
- **MPC** (`method="mpc"`): receding-horizon collocation over `horizon_s` seconds, re-solved every
  second from the measured SOE, with a perfect, constant-speed or decaying-speed preview of the
  request; the SOE left at the horizon's end is priced by a co-state estimate;
- **stochastic DP** (`method="sdp"`): a Markov chain of the power request estimated from
  *training cycles*, and the policy of a stochastic shortest path to the trip's end on
  (SOE x driving state).

EcoCAR, charge-sustaining (zeta in [0.32, 0.38], zeta0 = 0.35); the figure of merit is the
SOE-corrected fuel (4.62)-(4.64) relative to DP. Under `HEVOC_QUICK=1` (the test suite) the cycle
is the first 150 s of UDDS and the horizons and grids are small; the full study runs the whole
cycle (`results/ecocar/*/comparison.md` has every strategy on every cycle)."""),
        ("code", SETUP),
        ("code", """udds = hevoc.cycles.load("udds")
cycle = udds.head(150) if QUICK else udds
problem = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
TRAIN = ["hwfet", "us06"]                       # SDP never sees the cycle it is scored on
H = 20.0 if QUICK else 60.0                      # MPC horizon, s
sdp_grids = dict(bins=12, grid_soe=41, grid_control=41) if QUICK else {}
policy = hevoc.sdp.train_policy(problem, TRAIN, **sdp_grids)
print(f"{problem.name}: {problem.n_steps} steps; SDP trained on {'+'.join(policy.meta['train_cycles'])}, "
      f"{policy.meta['bins']} request bins x {policy.zeta_grid.size} SOE points, "
      f"{policy.meta['policy_iterations']} policy iterations, terminal co-state "
      f"{policy.meta['terminal_costate_g']:.1f} g per unit SOE (the training cycles' own)")"""),
        ("md", """## Every strategy on one cycle

`hevoc.compare` takes `(label, method, options)` entries, so one method can appear with several
settings. The optimal methods (DP, collocation) know the whole cycle; adaptive ECMS and the rules
know nothing of it; MPC's terminal co-state is lambda0 of this cycle's charge-sustaining optimum
(`costate_source="cs"`, what i-ECMS knows too; `"adaptive"` needs none); SDP uses the policy
trained on the other two cycles."""),
        ("code", """methods = ["dp", "collocation", "aecms",
           ("thermostat", "rule", {"rule": "thermostat"}),
           ("follower", "rule", {"rule": "follower"}),
           (f"mpc_perfect_{H:.0f}s", "mpc", {"horizon_s": H}),
           (f"mpc_constant_{H:.0f}s", "mpc", {"horizon_s": H, "predictor": "constant"}),
           ("sdp", "sdp", {"policy": policy})]
comp = hevoc.compare(problem, methods, costate=False)
comp.table.set_index("method")[["fuel_corrected_g", "relative_to_dp", "delta_zeta", "soe_bound_violation",
                                 "success"]]"""),
        ("code", """from hevoc import style
from hevoc.progress import progress

fig, ax = plt.subplots(figsize=(11, 4), layout="constrained")
shades = {}  # two rows of one method (two rules, two predictors): two shades of its colour
for label, sol in comp.solutions.items():
    m = sol.scalars["method"]
    shades[m] = shades.get(m, -1) + 1
    ax.plot(sol.table.t_s, sol.table.zeta, label=label, lw=2.5 if label == "dp" else 1.1,
            color=style.method_color(m, shades[m]))
for b in (problem.zeta_min, problem.zeta_max):
    ax.axhline(b, color="0.4", ls="--", lw=0.8)
ax.set_xlabel("time (s)"); ax.set_ylabel("SOE zeta (-)"); ax.legend(ncol=4, fontsize=8)
ax.set_title("SOE of every strategy against DP's");"""),
        ("md", """The rules steer the SOE with no idea of what comes: the thermostat swings between its
switching SOEs (a quarter of the window inside each bound), the follower tracks its reference less
the SOE a stop would return. MPC with a 60-s perfect preview stays within 0.15 % of DP on the
full EPA cycles (results/ecocar/summary.md); a short horizon costs more (next section). The
constant-speed predictor sees no stop coming and ends above or below the initial SOE, which the
SOE correction prices (a corrected fuel slightly below DP's is that price, not a better
strategy: the correction credits a unit of SOE at m1 E, above the optimum's co-state)."""),
        ("md", """## MPC: horizon and predictor

The same closed loop for several horizons and the three built-in predictors. Each horizon NLP is
built once and warm-started from the previous plan; its solve times change from run to run and
machine to machine, so they are not printed here: `bench/bench_mpc.py` measures them (median
horizon solve, 95th percentile and maximum; 6.5 ms median for a 30-s horizon on UDDS)."""),
        ("code", """horizons = [10.0] if QUICK else [10.0, 20.0, 30.0, 60.0, 120.0]
predictors = ["perfect", "constant"] if QUICK else ["perfect", "constant", "decay"]
dp = comp.solutions["dp"]
lam = comp.solutions["collocation"].lambda0_g   # the charge-sustaining co-state, computed once
rows = []
with progress(len(predictors) * len(horizons), "MPC sweep", unit="closed loop", leave=True) as bar:
    for pred in predictors:
        for h in horizons:
            s = hevoc.solve(problem, method="mpc", horizon_s=h, predictor=pred, lambda0_g=lam)
            rows.append({"predictor": pred, "horizon_s": h,
                         "relative_to_dp": s.fuel_corrected_g / dp.fuel_corrected_g,
                         "delta_zeta": s.delta_zeta, "ok": s.success})
            bar.update()
mpc = pd.DataFrame(rows)
mpc"""),
        ("code", """fig, ax = plt.subplots(figsize=(6.5, 3.8), layout="constrained")
for i, (pred, g) in enumerate(mpc.groupby("predictor", sort=False)):
    ax.plot(g.horizon_s, g.relative_to_dp, "o-", color=style.method_color("mpc", i), label=pred)
ax.axhline(1.0, color="k", lw=0.8, label="DP")
ax.set_xlabel("horizon (s)"); ax.set_ylabel("corrected fuel / DP"); ax.legend(title="predictor");"""),
        ("md", """## Stochastic DP trained on other cycles

The chain's states are power-request bins (quantiles of the training requests), each represented
by a real training step; the policy gives the genset power on (SOE x bin) and is interpolated in
closed loop. Trained on HWFET and US06 only, it is scored on UDDS; beside it the same training with
UDDS included (an SDP that has seen the test cycle: not a fair score, shown for the gap)."""),
        ("code", """fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
pc = ax.pcolormesh(policy.P_req_W / 1e3, policy.zeta_grid, policy.genset_W / 1e3, shading="nearest")
fig.colorbar(pc, ax=ax, label="genset power (kW)")
ax.set_xlabel("power request of the driving state (kW)"); ax.set_ylabel("SOE zeta (-)")
ax.set_title(f"SDP policy trained on {'+'.join(policy.meta['train_cycles'])}");"""),
        ("code", """import pathlib, tempfile

path = policy.save(pathlib.Path(tempfile.mkdtemp()) / "policy.npz")   # the chain and the policy, one npz
again = hevoc.solve(problem, method="sdp", policy=hevoc.sdp.SDPPolicy.load(path))
seen = hevoc.solve(problem, method="sdp", train_cycles=["udds", "hwfet", "us06"], **sdp_grids)
pd.DataFrame({
    f"SDP on {cycle.name}, trained on " + "+".join(s.diagnostics["train_cycles"]):
        [s.fuel_corrected_g / dp.fuel_corrected_g, s.delta_zeta, s.diagnostics["policy_iterations"]]
    for s in (again, seen)
}, index=["corrected fuel / DP", "delta SOE", "policy iterations"])"""),
        ("md", """## The rules and their parameters

Both rules take their defaults from the problem's own scales (the SOE window, the genset's power
range, the storage energy: `hevoc.rules`). How much the result depends on them: the thermostat's
genset power while on, and the follower's time constant."""),
        ("code", """g = problem.model.genset
gmin, gmax = g.power_min_W, float(np.max(problem.P_gen_max_W))
base = hevoc.solve(problem, method="rule", rule="follower").diagnostics["recharge_s"]
rows = []
for share in ([0.25, 0.5] if QUICK else [0.15, 0.25, 0.35, 0.5, 0.75]):
    s = hevoc.solve(problem, method="rule", rule="thermostat", genset_on_W=gmin + share * (gmax - gmin))
    rows.append({"rule": "thermostat", "setting": f"genset on at {share:.0%} of its range",
                 "relative_to_dp": s.fuel_corrected_g / dp.fuel_corrected_g, "delta_zeta": s.delta_zeta,
                 "ok": s.success})
for k in ([0.5, 1.0, 2.0] if QUICK else [0.25, 0.5, 1.0, 2.0, 4.0]):
    s = hevoc.solve(problem, method="rule", rule="follower", recharge_s=k * base)
    rows.append({"rule": "follower", "setting": f"recharge_s = {k * base:.0f} s",
                 "relative_to_dp": s.fuel_corrected_g / dp.fuel_corrected_g, "delta_zeta": s.delta_zeta,
                 "ok": s.success})
pd.DataFrame(rows)"""),
        ("md", """`ok` is False where the SOE left its window (the thermostat's low genset power on a demanding
stretch): the Solution's status names the violation, and `results/` marks such rows infeasible.
Command line: `hevoc solve ecocar_phev --cycle udds --mode cs --method mpc --horizon-s 30
--predictor constant`, `--method sdp --train-cycle hwfet --train-cycle us06`, `--method rule --rule
thermostat`; `hevoc compare ... --methods dp,collocation,mpc,rule,sdp`."""),
    ],
    "09_design_study": [
        ("md", """# A design study: sweeps, sensitivities of the optimum, and sizing in one NLP

A design question is rarely one solve: *how does the optimal cost change with the battery's size and
the price of electricity?* `hevoc.sweep` solves the full factorial of parameter values, cycles, modes
and methods, one case per task, on this machine's cores (a pool of processes) or on a Dask cluster
(`client=`), into a resumable Parquet store. Each collocation case can also carry the derivatives of
its optimum with respect to named parameters (`sensitivities=`: the NLP's KKT system at the
solution, no re-solve), and `hevoc.size` puts the battery's size into the NLP itself.

The case: the EcoCAR plug-in (`problems/ecocar_phev.toml`) on three UDDS cycles in a row, plug-in
mode (cost = fuel + the grid electricity to recharge, priced by `prices.electricity_usd_per_kWh`, in
grams of E85 of equal price). The pack's energy `battery.energy_J` is swept with its window of SOE
fixed: a larger pack drives further on electricity."""),
        ("code", SETUP),
        ("code", """energies_J = [12e6, 21e6, 30e6] if QUICK else [12e6, 15e6, 18e6, 21e6, 24e6, 27e6, 30e6]
prices = [0.08] if QUICK else [0.08, 0.13, 0.25]
three_udds = ["udds"] * (2 if QUICK else 3)   # a composite cycle: one entry of the list of cycles
study = hevoc.sweep("ecocar_phev",
                    params={"battery.energy_J": energies_J, "prices.electricity_usd_per_kWh": prices},
                    cycles=[three_udds], modes=["cd"], methods=["collocation"],
                    sensitivities=["battery.energy_J"],
                    workers=1 if QUICK else 2)   # two worker processes (the test suite: this one)
print(f"{len(study)} cases, {int(study.success.sum())} solved")
study.pivot_table(index="battery.energy_J", columns="prices.electricity_usd_per_kWh", values="cost_g").round(2)"""),
        ("md", """Every row is one solve with its inputs, status and every scalar of its Solution (a hundred
columns: `fuel_g`, `zeta_final`, the solver's iterations, ...), and with `sensitivities=` the
derivatives `dcost_g/dbattery.energy_J`. Cheap electricity makes a larger pack pay: the optimum
drives more on the grid's energy; at 0.25 $/kWh electricity costs about what the fuel does and the
pack's size matters much less.

## The sensitivity against the sweep's slope

The KKT derivative at each point is the tangent of the cost curve; the sweep's central difference
between neighbours is the secant. They agree to the curvature of the curve over one step."""),
        ("code", """fig, ax = plt.subplots(figsize=(7, 4))
half = 1.5e6
for price, rows in study.groupby("prices.electricity_usd_per_kWh"):
    rows = rows.sort_values("battery.energy_J")
    E, J, dJ = (rows[c].to_numpy() for c in ("battery.energy_J", "cost_g", "dcost_g/dbattery.energy_J"))
    line, = ax.plot(E / 1e6, J, "o-", label=f"{price:.2f} $/kWh")
    for e, j, d in zip(E, J, dJ):   # the tangent from the KKT system, over +-1.5 MJ
        ax.plot([(e - half) / 1e6, (e + half) / 1e6], [j - d * half, j + d * half], color=line.get_color(),
                lw=3, alpha=0.35)
ax.set_xlabel("battery energy (MJ)")
ax.set_ylabel("plug-in cost (g of E85)")
ax.set_title("Optimal plug-in cost on 3 x UDDS: sweep points and KKT tangents")
ax.legend(title="electricity");"""),
        ("code", """rows = []
for price, g in study.groupby("prices.electricity_usd_per_kWh"):
    g = g.sort_values("battery.energy_J").reset_index(drop=True)
    for i in range(1, len(g) - 1):
        secant = (g.cost_g[i + 1] - g.cost_g[i - 1]) / (g["battery.energy_J"][i + 1] - g["battery.energy_J"][i - 1])
        rows.append({"price_usd_per_kWh": price, "energy_MJ": g["battery.energy_J"][i] / 1e6,
                     "KKT dJ/dE (g/MJ)": 1e6 * g["dcost_g/dbattery.energy_J"][i], "sweep secant (g/MJ)": 1e6 * secant})
pd.DataFrame(rows).round(3)"""),
        ("md", """## Sizing the pack in one NLP

`hevoc.size` makes the pack's size a decision variable: a scale factor `s` of its cells in series
(open-circuit voltage, resistance and energy times `s`), shared by the NLPs of several weighted
cycles, with the pack's amortised price (`hevoc.sizing.BatteryCost`: 139 $/kWh over 150,000 miles,
labelled assumptions) in the objective. Here charge-sustaining on UDDS and HWFET (weights 0.6 and
0.4): the pack then only buffers, so its price must be paid by what it saves in fuel. Below, the
same objective from a sweep over `s` (explicit cases: each scale's voltage, resistance and energy
together, `hevoc.sizing.scaled_battery_params`, as the cell's parameters) and the NLP's answer."""),
        ("code", """from hevoc.sizing import BatteryCost, scaled_battery_params

cs = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
weights = {"udds": 0.6, "hwfet": 0.4}
sized = hevoc.size(cs, cycles=list(weights), weights=list(weights.values()))
print(f"NLP: scale {sized.scale:.4f}, weighted cost {sized.cost_g:.3f} g "
      f"(pack {sized.component_cost_g:.3f} g), {sized.status}")

scales = np.round(np.arange(0.3, 0.71, 0.2 if QUICK else 0.05), 10)
cases = [{**scaled_battery_params(cs, s), "cycle": c} for s in scales for c in weights]
loop = hevoc.sweep(cs, cases=cases, workers=1 if QUICK else 2)
per_km = BatteryCost().grams_per_km(cs)
distance_km = {c: hevoc.cycles.load(c).distance_m / 1e3 for c in weights}
loop["scale"] = (loop["battery.energy_J"] / cs.model.energy_J).round(10)
loop["weighted_g"] = [weights[c] * (j + s * per_km * distance_km[c]) for c, j, s in zip(loop.cycle, loop.cost_g, loop.scale)]
total = loop.groupby("scale")["weighted_g"].sum()
best = total.idxmin()
print(f"sweep: best scale {best:.2f} of {len(scales)}, weighted cost {total[best]:.3f} g; "
      f"NLP - sweep's best: {sized.cost_g - total[best]:+.4f} g")"""),
        ("code", """fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(total.index, total.values, "o-", label="sweep: a solve per cycle and scale")
ax.axvline(sized.scale, color="k", ls="--", label=f"NLP optimum s = {sized.scale:.3f}")
ax.plot([sized.scale], [sized.cost_g], "k*", ms=12)
ax.set_xlabel("pack scale s (of the 110 cells in series)")
ax.set_ylabel("weighted fuel + amortised pack (g)")
ax.set_title("Battery sizing, charge-sustaining UDDS (0.6) + HWFET (0.4)")
ax.legend();"""),
        ("md", """The NLP lands within one grid step of the sweep's best, at a lower cost than every grid point
(it optimises the same objective continuously), from one solve instead of one per cycle and scale.

The same studies scale out: `hevoc sweep ecocar_phev --set battery.energy_J=10e6:40e6:31 --cycle udds
--cycle us06 --out study.parquet --scheduler tcp://head:8786` runs each case as a task on a Dask
cluster, resumes an interrupted study from its store, and records a failed case without stopping
(the README's *Design studies* section, with a `dask-jobqueue` example for Slurm)."""),
    ],
}


def sources_sha256(cells) -> str:
    """SHA-256 of a notebook's cells ``[(kind, source), ...]`` (recorded in the notebook's metadata)."""
    return hashlib.sha256(json.dumps([[k, src] for k, src in cells]).encode("utf-8")).hexdigest()


def build(name: str, cells) -> nbf.NotebookNode:
    """The notebook ``name`` from its cells, without outputs (deterministic cell ids)."""
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    nb.metadata["hevoc"] = {"sources_sha256": sources_sha256(cells), "executed": None}
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
    for i, cell in enumerate(nb.cells):  # deterministic ids: the same command writes the same files
        cell["id"] = f"{name[:2]}-{i:02d}"
    return nb


def output_problems(nb) -> list[str]:
    """What makes an executed notebook's outputs unfit to commit (empty: none): a code cell not
    executed, an error, text on standard error (a progress bar or warning), a memory address."""
    problems = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        if cell.get("execution_count") is None:
            problems.append(f"cell {i} was not executed")
        for out in cell.get("outputs", []):
            if out.output_type == "error":
                problems.append(f"cell {i} raised {out.get('ename')}: {out.get('evalue')}")
            elif out.output_type == "stream" and out.get("name") == "stderr":
                problems.append(f"cell {i} wrote to standard error: {out.get('text', '')[:200]!r}")
            texts = [out.get("text", "")] + [v for k, v in out.get("data", {}).items() if k.startswith("text/")]
            for text in texts:
                text = "".join(text) if isinstance(text, list) else str(text)
                if ADDRESS.search(text):
                    problems.append(f"cell {i} shows a memory address ({ADDRESS.search(text).group(0)}): "
                                    "end the line with ';' or print what it shows")
    return problems


#: what a kernel that ran another notebook runs before the next one (:func:`run`): the user's names
#: gone (``%reset -f``: each notebook imports what it uses), its figures closed, matplotlib's settings
#: those of its rc file (as the kernel started: the inline backend adds none) and pandas' display
#: options their defaults; the imported modules (numpy, CasADi, hevoc and their compiled kernels) stay
#: loaded, which is what sharing the kernel saves
RESET = """get_ipython().run_line_magic("reset", "-f")
import matplotlib as _mpl, matplotlib.pyplot as _plt, pandas as _pd
_plt.close("all")
_mpl.rc_file_defaults()
_pd.reset_option("^display")
del _mpl, _plt, _pd"""


@contextlib.contextmanager
def kernel(kernel_name: str = "python3", quick: bool = False):
    """A kernel of this Python started in notebooks/ with the deterministic environment of the module
    notes (``quick``: ``HEVOC_QUICK=1``, the test suite's smaller sweeps), as the client :func:`run`
    executes notebooks with, one after another; shut down on exit. The environment is this
    process's only while the kernel starts (the kernel keeps its copy)."""
    from nbclient import NotebookClient

    env = {"HEVOC_PROGRESS": "0", "PYTHONHASHSEED": "0"}
    saved = {k: os.environ.get(k) for k in ("HEVOC_QUICK", "MPLBACKEND", *env)}
    client = NotebookClient(nbf.v4.new_notebook(), timeout=CELL_TIMEOUT_S, kernel_name=kernel_name,
                            record_timing=False, resources={"metadata": {"path": str(OUT)}})
    with contextlib.ExitStack() as stack:
        try:
            os.environ.update(env)
            os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend draws the figures as PNG
            if quick:
                os.environ["HEVOC_QUICK"] = "1"
            else:
                os.environ.pop("HEVOC_QUICK", None)
            stack.enter_context(client.setup_kernel())
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        client.runs = 0
        yield client


def run(client, nb) -> list[tuple[int, float]]:
    """Run every cell of ``nb`` in place in the kernel of ``client`` (:func:`kernel`), after
    :data:`RESET` if the kernel ran a notebook before, and return ``(cell index, wall time in s)`` of
    each code cell."""
    if client.runs:
        client.execute_cell(nbf.v4.new_code_cell(RESET), 0)  # a cell of no notebook: its outputs go nowhere
    client.runs += 1
    client.nb = nb
    times = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        t = time.perf_counter()
        client.execute_cell(cell, i)
        times.append((i, time.perf_counter() - t))
    client.set_widgets_metadata()
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    return times


def execute(nb, kernel_name: str = "python3", quick: bool = False) -> list[tuple[int, float]]:
    """Run every cell of ``nb`` in place in a fresh kernel of this Python (:func:`kernel`, :func:`run`)
    and return ``(cell index, wall time in s)`` of each code cell."""
    with kernel(kernel_name, quick) as client:
        return run(client, nb)


def committed_problems(name: str, cells) -> list[str]:
    """Why ``notebooks/<name>.ipynb`` is not current (empty: it is): missing, its cells or hash not
    those of ``cells``, not executed in the full mode, or outputs unfit (:func:`output_problems`)."""
    path = OUT / f"{name}.ipynb"
    if not path.exists():
        return [f"{path.name} is missing"]
    nb = nbf.read(path, as_version=4)
    problems = []
    if [(c.cell_type, c.source) for c in nb.cells] != [("markdown" if k == "md" else "code", src) for k, src in cells]:
        problems.append(f"{path.name}: its cells differ from the sources in tools/make_notebooks.py")
    meta = nb.metadata.get("hevoc", {})
    if meta.get("sources_sha256") != sources_sha256(cells):
        problems.append(f"{path.name}: metadata.hevoc.sources_sha256 is not the hash of the current sources")
    if meta.get("executed") != "full":
        problems.append(f"{path.name}: not executed in the full mode (metadata.hevoc.executed = {meta.get('executed')!r})")
    if nb.metadata.get("kernelspec", {}).get("name") != KERNELSPEC["name"]:
        problems.append(f"{path.name}: names kernel {nb.metadata.get('kernelspec', {}).get('name')!r}, "
                        f"not {KERNELSPEC['name']!r}")
    problems += [f"{path.name}: {p}" for p in output_problems(nb)]
    return problems


def _selected(names) -> dict:
    if not names:
        return dict(NOTEBOOKS)
    chosen = {}
    for want in names:
        hits = [n for n in NOTEBOOKS if n == want or n.startswith(want)]
        if len(hits) != 1:
            raise SystemExit(f"make_notebooks: {want!r} names {len(hits)} notebooks; valid: {', '.join(NOTEBOOKS)}")
        chosen[hits[0]] = NOTEBOOKS[hits[0]]
    return chosen


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write (and execute) the notebooks of notebooks/ from their sources.")
    ap.add_argument("names", nargs="*", help="notebooks to write (a name or its prefix, e.g. 05); default: all")
    ap.add_argument("--execute", action="store_true",
                    help="execute each notebook in the full mode and write it with its outputs")
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 if a committed notebook is not current (sources, outputs)")
    ap.add_argument("--kernel", default="python3",
                    help="the Jupyter kernel to execute with (default python3: ipykernel of this Python)")
    args = ap.parse_args(argv)
    chosen = _selected(args.names)
    if args.check:
        problems = [p for name, cells in chosen.items() for p in committed_problems(name, cells)]
        known = set(NOTEBOOKS)
        problems += [f"{p.name} has no sources in tools/make_notebooks.py" for p in sorted(OUT.glob("*.ipynb"))
                     if p.stem not in known]
        for p in problems:
            print(f"make_notebooks: {p}", file=sys.stderr)
        print(f"make_notebooks: {len(chosen)} notebooks, {len(problems)} problems", file=sys.stderr)
        return 1 if problems else 0
    OUT.mkdir(exist_ok=True)
    status = 0
    for name, cells in chosen.items():
        path = OUT / f"{name}.ipynb"
        if not args.execute:
            if path.exists() and nbf.read(path, as_version=4).metadata.get("hevoc", {}).get("sources_sha256") == \
                    sources_sha256(cells):
                print(f"notebooks/{name}.ipynb is current (sources unchanged)", file=sys.stderr)
                continue
            nbf.write(build(name, cells), path)
            print(f"wrote notebooks/{name}.ipynb without outputs: run with --execute {name} before committing",
                  file=sys.stderr)
            continue
        nb = build(name, cells)
        print(f"executing notebooks/{name}.ipynb ...", file=sys.stderr, flush=True)
        t = time.perf_counter()
        times = execute(nb, args.kernel)
        problems = output_problems(nb)
        slow = ", ".join(f"cell {i}: {s:.0f} s" for i, s in times if s > 5)
        print(f"  {time.perf_counter() - t:.0f} s" + (f" (code cells over 5 s: {slow})" if slow else ""), file=sys.stderr)
        if problems:
            for p in problems:
                print(f"  not written: {p}", file=sys.stderr)
            status = 1
            continue
        nb.metadata["hevoc"]["executed"] = "full"
        nbf.write(nb, path)
        print(f"wrote notebooks/{name}.ipynb with its outputs", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
