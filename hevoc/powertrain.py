"""The series-hybrid powertrain: the one symbolic model every method evaluates.

Power balance (4.55): ``P_req + P_brake = P_gen + P_ress``; the genset covers what
the storage does not, and regenerative power that neither can absorb goes to the
friction brakes (``P_brake >= 0``). The equations live here once, as CasADi
expressions; :meth:`SeriesHybrid.functions` wraps them in ``casadi.Function``
objects that the collocation NLP calls symbolically and that grid methods call
numerically on whole arrays.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from .components import AffineGenset, Battery, ShaftGenset, Traction, Ultracapacitor, Vehicle
from .formulations import Symbols

__all__ = ["SeriesHybrid", "signals"]


@dataclasses.dataclass(frozen=True)
class SeriesHybrid:
    """A series hybrid: storage (``ress``) and genset on one electric bus, driving a vehicle.

    Parameters
    ----------
    ress : Battery or Ultracapacitor
        The rechargeable energy storage system.
    genset : AffineGenset or ShaftGenset
    vehicle : Vehicle
    traction : Traction
    fuel_lhv_Jpkg : float
        Lower heating value of the fuel, J/kg.
    fuel_density_kgpL : float
        Fuel density, kg/L.
    """

    ress: Battery | Ultracapacitor
    genset: AffineGenset | ShaftGenset
    vehicle: Vehicle
    traction: Traction
    fuel_lhv_Jpkg: float
    fuel_density_kgpL: float

    def __post_init__(self) -> None:
        from ._checks import positive

        positive(self.fuel_lhv_Jpkg, "fuel.lhv_Jpkg")
        positive(self.fuel_density_kgpL, "fuel.density_kgpL")

    @property
    def energy_J(self) -> float:
        """Energy capacity of the storage, J."""
        return self.ress.energy_capacity_J

    def functions(self) -> dict[str, ca.Function]:
        """CasADi Functions of the model (built once per powertrain and cached).

        ``soe_rate(zeta, P_ress) -> d zeta/dt``;
        ``fuel_rate(zeta, P_ress, P_bus, P_mech) -> g/s`` with ``P_bus = P_req + P_brake`` and
        ``P_mech`` the mechanical (PTO + accessory) load on the engine shaft;
        ``power_bounds(zeta) -> [P_min, P_max]``;
        ``current(zeta, P_ress) -> A``; ``effectiveness(zeta, P_ress) -> eps``.
        """
        cache = self.__dict__.get("_functions")
        if cache is None:
            z = ca.SX.sym("zeta")
            p = ca.SX.sym("P_ress_W")
            bus = ca.SX.sym("P_bus_W")
            mech = ca.SX.sym("P_mech_W")
            p_min, p_max = self.ress.power_bounds_W(z)
            cache = {
                "soe_rate": ca.Function("soe_rate", [z, p], [self.ress.soe_rate(z, p)]),
                "fuel_rate": ca.Function(
                    "fuel_rate", [z, p, bus, mech], [self.genset.fuel_rate_gps(bus - p, mech) + 0 * z]
                ),
                "power_bounds": ca.Function("power_bounds", [z], [p_min, p_max]),
                "current": ca.Function("current", [z, p], [self.ress.current_A(z, p)]),
                "effectiveness": ca.Function("effectiveness", [z, p], [self.ress.effectiveness(z, p)]),
            }
            object.__setattr__(self, "_functions", cache)
        return cache

    def friction_brake_W(self, P_ress_W, P_req_W, P_regen_W):
        """The friction-brake power of a storage power: the least that keeps the genset at or above
        its minimum (4.55 with the brakes: ``P_gen = P_req + P_brake - P_ress >= P_gen_min``),
        within the regenerative power the brakes may take (more never pays with a fuel cost).

        The rule the grid methods use for the brake decision; CasADi or numpy arguments.

        Examples
        --------
        >>> import hevoc
        >>> m = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs").model
        >>> float(m.friction_brake_W(-20e3, -25e3, 30e3)), float(m.friction_brake_W(-30e3, -25e3, 30e3))
        (5000.0, 0.0)
        """
        return ca.fmin(P_regen_W, ca.fmax(0.0, self.genset.power_min_W + P_ress_W - P_req_W))

    def bounds_depend_on_soe(self) -> bool:
        """True if the storage power limits vary with the SOE."""
        if "_bounds_depend" not in self.__dict__:
            f = self.functions()["power_bounds"]
            z = ca.SX.sym("z")
            lo, hi = f(z)
            object.__setattr__(self, "_bounds_depend", bool(ca.depends_on(ca.vertcat(lo, hi), z)))
        return self.__dict__["_bounds_depend"]

    def power_bounds_range_W(self, zeta_min: float, zeta_max: float, n: int = 401):
        """(max over zeta of P_min, min over zeta of P_min, max over zeta of P_max) on a fine grid.

        Used to size the friction-brake slack and to flag steps no SOE can serve.
        """
        # kept per model (frozen: the same numbers every time), as a model predictive controller
        # discretises one horizon per step (601 CasADi calls on US06, a fifth of its predictor's time)
        memo = self.__dict__.setdefault("_bounds_range", {})
        key = (float(zeta_min), float(zeta_max), int(n))
        if key not in memo:
            zs = np.linspace(zeta_min, zeta_max, n)
            table = getattr(self.ress, "voc_table_soe", None)
            if table is not None:  # the extremes of a piecewise-linear V_oc sit at its breakpoints
                zs = np.union1d(zs, [z for z in table if zeta_min <= z <= zeta_max])
            lo, hi = self.functions()["power_bounds"](zs.reshape(1, -1))
            lo = np.asarray(lo).ravel()
            hi = np.asarray(hi).ravel()
            memo[key] = (float(lo.max()), float(lo.min()), float(hi.max()))
        return memo[key]


def signals(model: SeriesHybrid, zeta, P_ress_W, P_bus_W, exogenous: dict) -> Symbols:
    """Named symbols a cost function receives (CasADi expressions).

    Attributes
    ----------
    zeta : state of energy
    P_ress_W : storage terminal power (control), W, positive discharging
    P_gen_W : genset electric power, W
    P_req_W : electric power request of the step, W (after the motor limits)
    P_brake_W : power sent to the friction brakes, W (>= 0)
    fuel_rate_gps : fuel mass rate, g/s
    current_A : storage current, A; voc_V : open-circuit voltage, V
    eps : charge-effectiveness; P_internal_W : eps * P_ress_W
    P_loss_W : resistive loss R I^2, W
    P_pto_W, P_acc_W : mechanical loads on the engine shaft, W; P_mech_W their sum
    t_s, speed_mps, accel_mps2 and any other exogenous signal of the step.
    """
    ress = model.ress
    f = model.functions()
    mech = exogenous.get("P_pto_W", 0.0) + exogenous.get("P_acc_W", 0.0)
    current = f["current"](zeta, P_ress_W)
    eps = f["effectiveness"](zeta, P_ress_W)
    ns = Symbols(
        zeta=zeta,
        P_ress_W=P_ress_W,
        P_gen_W=P_bus_W - P_ress_W,
        P_bus_W=P_bus_W,
        fuel_rate_gps=f["fuel_rate"](zeta, P_ress_W, P_bus_W, mech),
        P_mech_W=mech,
        current_A=current,
        voc_V=ress.voc_V(zeta),
        eps=eps,
        P_internal_W=eps * P_ress_W,
        P_loss_W=ress.resistance_ohm * current**2,
        energy_J=model.energy_J,
    )
    for key, value in exogenous.items():
        setattr(ns, key, value)
    ns.P_brake_W = P_bus_W - exogenous["P_req_W"]
    return ns
