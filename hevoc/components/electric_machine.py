"""An electric machine from its efficiency map and speed-dependent torque limits, and the power
electronics between it and the battery.

The data's conventions (``hevoc/data/p2/data.json`` blocks ``electric_machine`` and
``power_electronics``; ADVISOR MC_AC75, whose map includes the motor controller):

- efficiency ``eta(w, T)``: bilinear in the speed x torque map with **linear extrapolation**
  (this matters above 10000 rpm and beyond +-271.1 N m), and 1 at standstill ``w == 0``;
- electrical power ``P = w T eta`` when generating (``T < 0``), ``w T / eta`` when motoring;
- torque limits ``T_max(w)``, ``T_min(w) = -T_max(w)``: linear in speed, linear extrapolation
  (above 10000 rpm the extrapolated limit keeps falling, negative above ~1979 rad/s);
- power electronics: ``P_dc = P + P_acc``; battery power ``P_dc / eta_inv`` when ``P_dc > 0``,
  ``P_dc eta_inv`` otherwise.

Examples
--------
>>> import casadi as ca
>>> em = MapMachine.from_data()
>>> w, T = ca.SX.sym("w"), ca.SX.sym("T")
>>> P = ca.Function("P", [w, T], [em.electric_power_W(w, T)])
>>> round(float(P(104.71975511965977, 0.0)), 9), float(P(0.0, 100.0))
(0.0, 0.0)
>>> pe = PowerElectronics.from_data()
>>> float(ca.Function("b", [w], [pe.battery_power_W(w)])(-700.0)), pe.accessory_W
(0.0, 700.0)
"""

from __future__ import annotations

import dataclasses

import casadi as ca

from ..errors import ParameterError
from .lookup import Table1D, Table2D

__all__ = ["MapMachine", "PowerElectronics"]


@dataclasses.dataclass(frozen=True)
class MapMachine:
    """An electric machine (see the module docstring).

    Parameters
    ----------
    speed_breakpoints_radps : sequence of float
        Speed axis, rad/s.
    torque_breakpoints_Nm : sequence of float
        Torque axis of the efficiency map, N m.
    efficiency_map : nested sequence
        Efficiency ``[i][j]`` at (speed i, torque j), both directions.
    torque_max_table_Nm, torque_min_table_Nm : sequence of float
        Torque limits at each speed breakpoint, N m.
    inertia_kgm2 : float
        Rotor inertia, kg m^2.
    """

    speed_breakpoints_radps: tuple
    torque_breakpoints_Nm: tuple
    efficiency_map: tuple
    torque_max_table_Nm: tuple
    torque_min_table_Nm: tuple
    inertia_kgm2: float = 0.0

    def __post_init__(self) -> None:
        eff = Table2D("em_efficiency", self.speed_breakpoints_radps, self.torque_breakpoints_Nm, self.efficiency_map)
        if (eff.array <= 0).any() or (eff.array > 1).any():
            raise ParameterError("electric machine efficiency map: values must lie in (0, 1]")
        if self.inertia_kgm2 < 0:
            raise ParameterError(f"electric machine inertia_kgm2 must be >= 0, got {self.inertia_kgm2}")
        object.__setattr__(self, "_eff", eff)
        object.__setattr__(self, "_tmax", Table1D("em_torque_max", self.speed_breakpoints_radps, self.torque_max_table_Nm))
        object.__setattr__(self, "_tmin", Table1D("em_torque_min", self.speed_breakpoints_radps, self.torque_min_table_Nm))

    @classmethod
    def from_data(cls, data: dict | None = None) -> "MapMachine":
        """The machine of the P2 data (the packaged ``data.json`` by default)."""
        from . import p2_data

        e = (data or p2_data.load())["electric_machine"]
        return cls(tuple(e["speed_breakpoints_rad_s"]), tuple(e["torque_breakpoints_Nm"]),
                   tuple(map(tuple, e["efficiency_map"])), tuple(e["max_torque_Nm"]), tuple(e["min_torque_Nm"]),
                   float(e["inertia_kg_m2"]))

    @property
    def efficiency_table(self) -> Table2D:
        return self._eff

    def efficiency(self, w_radps, T_Nm, smooth: float | None = None):
        """Efficiency at ``(w_radps, T_Nm)``: the map (linear extrapolation), 1 at ``w == 0`` (SX);
        ``smooth``: the rounded map (:meth:`~hevoc.components.lookup.Table2D.smooth`)."""
        m = self._eff(w_radps, T_Nm) if smooth is None else self._eff.smooth(w_radps, T_Nm, smooth)
        return ca.if_else(w_radps == 0, 1.0, m)

    def electric_power_W(self, w_radps, T_Nm, smooth: float | None = None, smooth_Nm: float | None = None):
        """Electrical power, W (> 0 motoring): ``w T eta`` generating, ``w T / eta`` motoring (SX).

        ``smooth``: the efficiency map's kinks rounded (:meth:`efficiency`); ``smooth_Nm``: for an
        NLP, the switch between generating and motoring blended over about this torque,
        ``s = (1 + T / sqrt(T^2 + d^2)) / 2`` the motoring weight (both branches are 0 at ``T = 0``)."""
        eta = self.efficiency(w_radps, T_Nm, smooth)
        mech = w_radps * T_Nm
        if smooth_Nm is None:
            return ca.if_else(T_Nm < 0, mech * eta, mech / eta)
        d = float(smooth_Nm)
        s = 0.5 * (1.0 + T_Nm / ca.sqrt(T_Nm * T_Nm + d * d))
        return mech * (s / eta + (1 - s) * eta)

    def torque_max_Nm(self, w_radps):
        """Upper torque limit, N m (linear, linear extrapolation; SX)."""
        return self._tmax(w_radps)

    def torque_min_Nm(self, w_radps):
        """Lower torque limit, N m (linear, linear extrapolation; SX)."""
        return self._tmin(w_radps)


@dataclasses.dataclass(frozen=True)
class PowerElectronics:
    """Inverter and accessory load between the machine and the battery.

    Parameters
    ----------
    efficiency : float
        Inverter efficiency, both directions, in (0, 1].
    accessory_W : float
        Electrical accessory load on the DC bus, W.
    """

    efficiency: float
    accessory_W: float

    def __post_init__(self) -> None:
        if not 0 < self.efficiency <= 1:
            raise ParameterError(f"inverter efficiency must lie in (0, 1], got {self.efficiency!r}")

    @classmethod
    def from_data(cls, data: dict | None = None) -> "PowerElectronics":
        from . import p2_data

        e = (data or p2_data.load())["power_electronics"]
        return cls(float(e["inverter_efficiency"]), float(e["accessory_load_W"]))

    def battery_power_W(self, P_em_W, smooth_W: float | None = None):
        """Battery power, W: ``P_dc / eta`` when ``P_dc = P_em + P_acc > 0``, else ``P_dc eta`` (SX).

        ``smooth_W``: for an NLP, the kink at ``P_dc = 0`` rounded,
        ``P_dc (1/eta + eta)/2 + (1/eta - eta)/2 (sqrt(P_dc^2 + d^2) - d)``: at most
        ``(1/eta - eta) d / 2`` from the exact value (5 W for 50 W at 0.95)."""
        P_dc = P_em_W + self.accessory_W
        if smooth_W is None:
            return ca.if_else(P_dc > 0, P_dc / self.efficiency, P_dc * self.efficiency)
        e, d = self.efficiency, float(smooth_W)
        return P_dc * (1 / e + e) / 2 + (1 / e - e) / 2 * (ca.sqrt(P_dc * P_dc + d * d) - d)
