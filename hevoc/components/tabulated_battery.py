"""A battery pack with SOC-dependent open-circuit voltage and charge/discharge resistances.

The data's model (``hevoc/data/p2/data.json`` block ``battery``: 25 ADVISOR ESS_PB25 modules in
series; the conventions of DynaProg's ``hev.m``), with ``P`` the battery power (> 0 discharging):

- ``V_oc(SOC)``, ``R_dis(SOC)``, ``R_chg(SOC)``: pack values, linear in SOC over the breakpoints,
  linear extrapolation; ``R = R_dis`` when ``P > 0``, else ``R_chg``;
- current ``I = eta_c (V_oc - sqrt(V_oc^2 - 4 R P)) / (2 R)``, the real part (``sqrt`` of 0
  where the discriminant is negative), ``eta_c = 1`` when ``P > 0`` and the coulombic factor
  (0.9) otherwise: it shrinks the charging current;
- ``dSOC/dt = -I / (3600 Q)``, ``Q`` in A h;
- limits: the charge current ``I >= I_min(SOC)`` (a linear lookup of ``(V_oc - 16.5 x 25) / R_chg``
  tabulated at the breakpoints) when ``P <= 0``; the discharge power ``P <= P_max(SOC)`` (a lookup
  of ``V_oc^2 / (4 R_dis)`` at the breakpoints) when ``P > 0``. Both are the data's tables, not
  the formulas at the query SOC.

Examples
--------
>>> import casadi as ca
>>> b = TabulatedBattery.from_data()
>>> z, P = ca.SX.sym("z"), ca.SX.sym("P")
>>> f = ca.Function("f", [z, P], [b.voc_V(z), b.current_A(z, P)])
>>> [round(float(v), 9) for v in f(0.6, 0.0)]
[312.0, 0.0]
>>> round(float(f(0.6, -10e3)[1]) / float(ca.Function("g", [z, P], [b.current_A(z, P, coulombic=False)])(0.6, -10e3)), 12)
0.9
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import ParameterError
from .lookup import Table1D

__all__ = ["TabulatedBattery"]


@dataclasses.dataclass(frozen=True)
class TabulatedBattery:
    """A battery pack (see the module docstring); every table over ``soc_breakpoints``.

    Parameters
    ----------
    soc_breakpoints : sequence of float
    voc_table_V, R_discharge_table_ohm, R_charge_table_ohm : sequence of float
        Pack open-circuit voltage and resistances.
    capacity_Ah : float
    coulombic_efficiency : float
        Factor on the current while charging (``P <= 0``), in (0, 1].
    current_min_table_A : sequence of float
        Charge-current limit (< 0) at the breakpoints.
    power_max_table_W : sequence of float
        Discharge-power limit at the breakpoints.
    """

    soc_breakpoints: tuple
    voc_table_V: tuple
    R_discharge_table_ohm: tuple
    R_charge_table_ohm: tuple
    capacity_Ah: float
    coulombic_efficiency: float
    current_min_table_A: tuple
    power_max_table_W: tuple

    def __post_init__(self) -> None:
        fields = {"voc_V": "voc_table_V", "R_discharge_ohm": "R_discharge_table_ohm", "R_charge_ohm": "R_charge_table_ohm",
                  "current_min_A": "current_min_table_A", "power_max_W": "power_max_table_W"}
        tables = {n: Table1D(f"battery_{n}", self.soc_breakpoints, getattr(self, f)) for n, f in fields.items()}
        for n in ("voc_table_V", "R_discharge_table_ohm", "R_charge_table_ohm", "power_max_table_W"):
            if np.any(np.array(getattr(self, n)) <= 0):
                raise ParameterError(f"battery {n}: values must be > 0, got {getattr(self, n)!r}")
        if np.any(np.array(self.current_min_table_A) >= 0):
            raise ParameterError("battery current_min_table_A: the charge-current limit must be < 0, got "
                                 f"{self.current_min_table_A!r}")
        if not self.capacity_Ah > 0:
            raise ParameterError(f"battery capacity_Ah must be > 0, got {self.capacity_Ah!r}")
        if not 0 < self.coulombic_efficiency <= 1:
            raise ParameterError(f"battery coulombic_efficiency must lie in (0, 1], got {self.coulombic_efficiency!r}")
        object.__setattr__(self, "_t", tables)

    @classmethod
    def from_data(cls, data: dict | None = None) -> "TabulatedBattery":
        """The pack of the P2 data (the packaged ``data.json`` by default)."""
        from . import p2_data

        b = (data or p2_data.load())["battery"]
        return cls(tuple(b["soc_breakpoints"]), tuple(b["ocv_V_pack"]), tuple(b["R_discharge_ohm_pack"]),
                   tuple(b["R_charge_ohm_pack"]), float(b["capacity_Ah"]), float(b["coulombic_efficiency"]),
                   tuple(b["min_current_A"]), tuple(b["max_discharge_power_W"]))

    def table(self, name: str) -> Table1D:
        """One of the SOC tables: ``voc_V``, ``R_discharge_ohm``, ``R_charge_ohm``, ``current_min_A``,
        ``power_max_W``."""
        if name not in self._t:
            raise ParameterError(f"battery has no table {name!r}; tables: {', '.join(self._t)}")
        return self._t[name]

    def voc_V(self, soc):
        return self._t["voc_V"](soc)

    def resistance_ohm(self, soc, P_W):
        """``R_dis(SOC)`` when ``P > 0``, else ``R_chg(SOC)`` (SX)."""
        return ca.if_else(P_W > 0, self._t["R_discharge_ohm"](soc), self._t["R_charge_ohm"](soc))

    def current_A(self, soc, P_W, coulombic: bool = True, smooth_W: float | None = None):
        """Current, A (> 0 discharging), the real part of the circuit's root, with the coulombic
        factor on charge (``coulombic=False``: without it) (SX).

        ``smooth_W``: for an NLP, the switch between charge and discharge (resistance, coulombic
        factor) blended over about this power, ``s = (1 + P / sqrt(P^2 + d^2)) / 2`` the weight of
        the discharge branch (both branches are 0 at ``P = 0``; they differ there in slope only,
        by the coulombic factor and the resistances)."""
        V = self.voc_V(soc)
        if smooth_W is None:
            R = self.resistance_ohm(soc, P_W)
            I = (V - ca.sqrt(ca.fmax(V * V - 4 * R * P_W, 0.0))) / (2 * R)
            if not coulombic:
                return I
            return ca.if_else(P_W > 0, 1.0, self.coulombic_efficiency) * I
        d = float(smooth_W)
        s = 0.5 * (1.0 + P_W / ca.sqrt(P_W * P_W + d * d))
        R_d, R_c = self._t["R_discharge_ohm"](soc), self._t["R_charge_ohm"](soc)
        I_d = (V - ca.sqrt(ca.fmax(V * V - 4 * R_d * P_W, 0.0))) / (2 * R_d)
        I_c = (V - ca.sqrt(ca.fmax(V * V - 4 * R_c * P_W, 0.0))) / (2 * R_c)
        return s * I_d + (1 - s) * (self.coulombic_efficiency if coulombic else 1.0) * I_c

    def soc_rate_ps(self, soc, P_W):
        """``dSOC/dt = -I / (3600 Q)``, 1/s (SX)."""
        return -self.current_A(soc, P_W) / (3600.0 * self.capacity_Ah)

    def current_min_A(self, soc):
        """Charge-current limit at ``soc`` (the data's table, linear; SX)."""
        return self._t["current_min_A"](soc)

    def power_max_W(self, soc):
        """Discharge-power limit at ``soc`` (the data's table, linear; SX)."""
        return self._t["power_max_W"](soc)
