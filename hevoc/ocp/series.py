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
from ..errors import InfeasibleProblemError, ParameterError
from ..formulations import Symbols
from .model import Model
from .problem import OCP

__all__ = ["series_hybrid_model", "from_problem", "series_signals", "storage_power_limits_W"]

#: the exogenous signals of the series model, per step
SIGNALS = (("P_req_W", "W"), ("P_regen_W", "W"), ("P_gen_max_W", "W"), ("speed_mps", "m/s"),
           ("accel_mps2", "m/s^2"), ("P_pto_W", "W"), ("P_acc_W", "W"), ("t_s", "s"))


def storage_power_limits_W(powertrain, thermal=None, *, zeta_range=(0.0, 1.0), temperature_range_K=None,
                           n: int = 41) -> tuple[float, float]:
    """The storage's discharge limit at its best and at its worst state: ``(best, guaranteed)``, W.

    ``best`` is the highest ``P_max`` over the SOE range and the temperatures the pack can have, so
    a request beyond ``best`` plus the genset is served in no state; ``guaranteed`` the lowest, so
    the storage gives it in every state the trajectory can reach. With a :class:`PackThermal` the
    resistance ``R(T)`` enters; the pack only gains heat (``R I^2 >= 0``), so it never cools below
    the lower of its initial and the ambient temperature: pass ``temperature_range_K = (that floor,
    the upper bound)``. Evaluated on an ``n x n`` grid of SOE and temperature (the limit is monotone
    in each for the packs here; the grid's ends are the extremes then).

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.ocp import storage_power_limits_W
    >>> pt = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs").model
    >>> [round(v) for v in storage_power_limits_W(pt, zeta_range=(0.32, 0.38))]  # constant V_oc and R
    [29700, 29700]
    >>> uc = hevoc.load_problem("refuse_truck", cycle="approach", mode="free").model
    >>> [round(v) for v in storage_power_limits_W(uc, zeta_range=(0.25, 1.0))]  # V_oc grows with the SOE
    [188480, 88480]
    """
    ress = powertrain.ress
    zs = np.linspace(float(zeta_range[0]), float(zeta_range[1]), n)
    table = getattr(ress, "voc_table_soe", None)
    if table is not None:  # the extremes of a piecewise-linear V_oc sit at its breakpoints
        zs = np.union1d(zs, [z for z in table if zeta_range[0] <= z <= zeta_range[1]])
    if thermal is None:
        R = np.array([ress.resistance_ohm])
    else:
        lo, hi = (float(v) for v in temperature_range_K)
        R = np.array([float(ress.resistance_ohm * thermal.resistance_factor(T)) for T in np.linspace(lo, hi, n)])
    zz, rr = np.meshgrid(zs, R)
    z, r = ca.SX.sym("z"), ca.SX.sym("R")
    # a resistance of its own only with the pack temperature (an ultracapacitor's limits take the SOE alone)
    p_max = ress.power_bounds_W(z)[1] if thermal is None else ress.power_bounds_W(z, r)[1]
    limit = ca.Function("p_max", [z, r], [p_max])
    values = np.asarray(limit(zz.reshape(1, -1), rr.reshape(1, -1))).ravel()
    return float(values.max()), float(values.min())


def series_signals(cycle, powertrain, cap_power: bool = False, power_limits_W=None) -> dict:
    """The series model's signals of ``cycle``: the electric power request (motor limits and
    accessories included), the regenerative power the friction brakes may take, the genset's
    electric limit beside the shaft loads, speed, acceleration, shaft loads, step start time.

    ``power_limits_W = (best, guaranteed)`` (:func:`storage_power_limits_W`): a request beyond the
    storage at its best plus the genset is refused, or with ``cap_power`` capped at what the
    storage gives in every state plus the genset, its excess in the signal ``P_unmet_W`` (present
    with ``cap_power``)."""
    road = power_request(cycle, powertrain.vehicle, powertrain.traction, cap=cap_power)
    pto, acc = cycle.step_mean("P_pto_W"), cycle.step_mean("P_acc_W")
    if cycle.has_shaft_loads and not powertrain.genset.takes_shaft_loads:
        raise ParameterError(f"cycle '{cycle.name}' carries shaft loads but the genset has no shaft to take them")
    P_req = np.array(road.P_req_W, dtype=float)
    unmet = np.array(road.unmet_W, dtype=float)
    gmax = powertrain.genset.electric_max_W(pto + acc)
    if power_limits_W is not None:
        best, guaranteed = power_limits_W
        short = np.flatnonzero(P_req - (best + gmax) > 1e-9)
        if short.size and not cap_power:
            k = int(short[np.argmax((P_req - gmax)[short])])
            raise InfeasibleProblemError(
                f"cycle '{cycle.name}': storage and genset cannot deliver the power request at {short.size} "
                f"step(s) (first at step {short[0]}, t = {cycle.time_s[short[0]]:g} s; worst at step {k}: request "
                f"{P_req[k] / 1e3:.2f} kW, at most {(best + gmax[k]) / 1e3:.2f} kW available with the storage at "
                f"its best SOE and temperature); pass cap_power=True (--cap-power) to cap it and report the "
                "unmet energy")
        if cap_power:
            over = np.flatnonzero(P_req > guaranteed + gmax)
            unmet[over] += P_req[over] - (guaranteed + gmax[over])
            P_req[over] = guaranteed + gmax[over]
    out = {
        "P_req_W": P_req,
        "P_regen_W": np.maximum(0.0, -road.P_em_W),
        "P_gen_max_W": gmax,
        "speed_mps": road.speed_mean_mps,
        "accel_mps2": road.accel_mps2,
        "P_pto_W": pto,
        "P_acc_W": acc,
        "t_s": np.asarray(cycle.time_s[:-1], dtype=float),
    }
    if cap_power:
        out["P_unmet_W"] = unmet
    return out


def series_hybrid_model(powertrain, thermal: PackThermal | None = None, *, running_cost=None,
                        name: str = "series_hybrid", cost_unit: str = "g", cap_power: bool = False,
                        power_limits_W=None) -> Model:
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
        Cap a cycle's request the powertrain cannot serve (beyond the motor's limit, and with
        ``power_limits_W`` beyond the storage and genset), the excess in the signal ``P_unmet_W``
        (``unmet_energy_J`` and ``capped_steps`` in a Solution's scalars).
    power_limits_W : (float, float), optional
        The storage's discharge limit at its best and worst reachable state
        (:func:`storage_power_limits_W`); :func:`series_signals` checks a cycle's request against them.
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
    if cap_power:
        m.signal("P_unmet_W", unit="W")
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
    m.signal_source = lambda cycle: series_signals(cycle, powertrain, cap_power, power_limits_W)
    return m


def from_problem(problem) -> OCP:
    """The one-state :class:`~hevoc.Problem` ``problem`` on the general series model: the same
    signals (capped request, braking, genset limits), SOE bounds, initial SOE and formulation."""
    form = problem.formulation
    model = series_hybrid_model(problem.model, running_cost=lambda s: form.running_cost(s, problem),
                                name=problem.name.split(":")[0], cost_unit=form.cost_unit, cap_power=problem.cap_power)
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
    if problem.cap_power:
        signals["P_unmet_W"] = problem.P_unmet_W
    return OCP(model, time_s=problem.t_s, signals=signals, initial={"zeta": problem.zeta_initial},
               final={"zeta": "fixed" if form.final_soe == "fixed" else "free"},
               bounds={"zeta": (problem.zeta_min, problem.zeta_max)},
               terminal_cost=lambda xf: form.terminal_cost(xf.zeta, problem), mode=problem.mode,
               name=problem.name, soe_correction_gpu=float(problem.soe_correction_g(0.0) - problem.soe_correction_g(1.0)),
               grams_per_unit=form.grams_per_unit(problem))
