"""The series hybrid written on the general model interface, optionally with a pack temperature.

:func:`series_hybrid_model` composes the same component expressions the one-state
:class:`~hevoc.powertrain.SeriesHybrid` uses (the storage circuit, the genset's fuel line, the
vehicle's power request): nothing is written twice. States: ``zeta`` (SOE), and with a
:class:`~hevoc.components.thermal.PackThermal` the pack temperature ``T_K``. Controls: the
storage power ``P_ress_W`` (bounds: the storage's current limits, which depend on the SOE and,
through ``R(T)``, on the temperature, and the genset's limits) and the friction-brake power
``P_brake_W`` in ``[0, P_regen_W]``, whose rule for grid methods is the least braking that keeps
the genset at or above its minimum power (4.55 with the brakes; more never pays with a fuel
cost). Path constraints: the genset's power ``P_req + P_brake - P_ress`` within its limits.

:func:`from_problem` turns a one-state :class:`~hevoc.Problem` into the same problem on this
model (same signals, SOE bounds, formulation), which is how the general methods are checked
against the one-state ones.

Examples
--------
>>> import hevoc
>>> from hevoc.ocp import from_problem
>>> ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs"))
>>> ocp.model
Model('ecocar_phev': states zeta [-]; controls P_ress_W [W], P_brake_W [W]; signals P_req_W, P_regen_W, P_gen_max_W, speed_mps, accel_mps2, P_pto_W, P_acc_W, t_s; cost cost_rate; path genset_min_margin_W, genset_max_margin_W)
"""

from __future__ import annotations


import casadi as ca
import numpy as np

from ..components import Battery
from ..components.thermal import PackThermal
from ..components.vehicle import power_request
from ..errors import ParameterError
from ..formulations import Symbols
from .model import Model
from .problem import OCP

__all__ = ["series_hybrid_model", "from_problem", "series_signals"]

#: the exogenous signals of the series model, per step
SIGNALS = (("P_req_W", "W"), ("P_regen_W", "W"), ("P_gen_max_W", "W"), ("speed_mps", "m/s"),
           ("accel_mps2", "m/s^2"), ("P_pto_W", "W"), ("P_acc_W", "W"), ("t_s", "s"))


def series_signals(cycle, powertrain, cap_power: bool = False) -> dict:
    """The series model's signals of ``cycle``: the electric power request (motor limits and
    accessories included), the regenerative power the friction brakes may take, the genset's
    electric limit beside the shaft loads, speed, acceleration, shaft loads, step start time."""
    road = power_request(cycle, powertrain.vehicle, powertrain.traction, cap=cap_power)
    pto, acc = cycle.step_mean("P_pto_W"), cycle.step_mean("P_acc_W")
    if cycle.has_shaft_loads and not powertrain.genset.takes_shaft_loads:
        raise ParameterError(f"cycle '{cycle.name}' carries shaft loads but the genset has no shaft to take them")
    return {
        "P_req_W": road.P_req_W,
        "P_regen_W": np.maximum(0.0, -road.P_em_W),
        "P_gen_max_W": powertrain.genset.electric_max_W(pto + acc),
        "speed_mps": road.speed_mean_mps,
        "accel_mps2": road.accel_mps2,
        "P_pto_W": pto,
        "P_acc_W": acc,
        "t_s": np.asarray(cycle.time_s[:-1], dtype=float),
    }


def series_hybrid_model(powertrain, thermal: PackThermal | None = None, *, running_cost=None,
                        name: str = "series_hybrid", cost_unit: str = "g", cap_power: bool = False) -> Model:
    """The series hybrid (and its pack temperature) as a :class:`~hevoc.ocp.Model`.

    Parameters
    ----------
    powertrain : hevoc.SeriesHybrid
    thermal : PackThermal, optional
        Adds the state ``T_K`` and makes the pack resistance ``R(T)`` (battery packs only).
    running_cost : callable, optional
        ``running_cost(s) -> expression`` over the named symbols ``s`` (those of
        :func:`hevoc.powertrain.signals`, plus ``T_K`` and ``resistance_ohm`` with a thermal
        model); the fuel rate by default.
    name, cost_unit : str
    cap_power : bool
        Passed to the power request of a cycle (cap a trace the motor cannot follow).
    """
    ress, gen = powertrain.ress, powertrain.genset
    m = Model(name, cost_unit=cost_unit)
    z = m.state("zeta", unit="-", lower=0.0, upper=1.0)
    w = {key: None for key, _ in SIGNALS}
    T = None
    if thermal is not None:
        if not isinstance(ress, Battery):
            raise ParameterError(f"a pack thermal model needs a Battery, got {type(ress).__name__}")
        T = m.state("T_K", unit="K", lower=200.0, upper=400.0)
    for key, unit in SIGNALS:
        w[key] = m.signal(key, unit=unit)
    if T is not None:
        R = ress.resistance_ohm * thermal.resistance_factor(T)
        p_min, p_max = ress.power_bounds_W(z, R)
    else:
        R = ress.resistance_ohm
        p_min, p_max = ress.power_bounds_W(z)
    gmin = gen.power_min_W
    P = m.control("P_ress_W", unit="W", lower=ca.fmax(p_min, w["P_req_W"] - w["P_gen_max_W"]),
                  upper=ca.fmin(p_max, w["P_req_W"] + w["P_regen_W"] - gmin))
    B = m.control("P_brake_W", unit="W", lower=0.0, upper=w["P_regen_W"],
                  rule=powertrain.friction_brake_W(P, w["P_req_W"], w["P_regen_W"]))
    bus = w["P_req_W"] + B
    P_gen = bus - P
    mech = w["P_pto_W"] + w["P_acc_W"]
    if T is not None:
        current = ress.current_A(z, P, R)
        eps = ress.effectiveness(z, P, R)
        zdot = ress.soe_rate(z, P, R)
    else:
        current = ress.current_A(z, P)
        eps = ress.effectiveness(z, P)
        zdot = ress.soe_rate(z, P)
    loss = R * current**2
    fuel = gen.fuel_rate_gps(P_gen, mech)
    rates = {"zeta": zdot}
    if T is not None:
        rates["T_K"] = thermal.temperature_rate(T, loss)
    m.dynamics(**rates)
    s = Symbols(zeta=z, P_ress_W=P, P_brake_W=B, P_gen_W=P_gen, P_bus_W=bus, fuel_rate_gps=fuel,
                              P_mech_W=mech, current_A=current, voc_V=ress.voc_V(z), eps=eps,
                              P_internal_W=eps * P, P_loss_W=loss, energy_J=powertrain.energy_J,
                              resistance_ohm=R, **{k: v for k, v in w.items()})
    if T is not None:
        s.T_K = T
    if running_cost is None:
        m.cost("fuel_rate_gps", fuel, fuel=True)
    else:
        m.cost("cost_rate", running_cost(s))
        m.fuel(fuel)
    m.path("genset_min_margin_W", P_gen - gmin, lower=0.0)
    m.path("genset_max_margin_W", w["P_gen_max_W"] - P_gen, lower=0.0)
    m.output("P_gen_W", P_gen)
    m.output("current_A", current)
    m.output("eps", eps)
    m.output("P_loss_W", loss)
    if T is not None:
        m.output("resistance_ohm", R)
    m.signal_source = lambda cycle: series_signals(cycle, powertrain, cap_power)
    return m


def from_problem(problem) -> OCP:
    """The one-state :class:`~hevoc.Problem` ``problem`` on the general series model: the same
    signals (capped request, braking, genset limits), SOE bounds, initial SOE and formulation."""
    form = problem.formulation
    model = series_hybrid_model(problem.model, running_cost=lambda s: form.running_cost(s, problem),
                                name=problem.name.split(":")[0], cost_unit=form.cost_unit)
    signals = {
        "P_req_W": problem.P_req_W,
        "P_regen_W": problem.P_regen_W,
        "P_gen_max_W": problem.P_gen_max_W,
        "speed_mps": problem.speed_mps,
        "accel_mps2": problem.accel_mps2,
        "P_pto_W": problem.P_pto_W,
        "P_acc_W": problem.P_acc_W,
        "t_s": problem.t_s[:-1],
    }
    return OCP(model, time_s=problem.t_s, signals=signals, initial={"zeta": problem.zeta_initial},
               final={"zeta": "fixed" if form.final_soe == "fixed" else "free"},
               bounds={"zeta": (problem.zeta_min, problem.zeta_max)},
               terminal_cost=lambda xf: form.terminal_cost(xf.zeta, problem), mode=problem.mode,
               name=problem.name, soe_correction_gpu=float(problem.soe_correction_g(0.0) - problem.soe_correction_g(1.0)),
               grams_per_unit=form.grams_per_unit(problem))
