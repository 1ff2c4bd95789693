"""An engine described by a fuel-rate map over (speed, torque), with its torque curve.

The data's conventions (``hevoc/data/p2/data.json`` block ``engine``, ADVISOR FC_SI41, as
DynaProg's ``hev.m`` uses it):

- fuel rate ``mdot(w, T)``, g/s: bilinear in the speed x torque map, the query **clamped** to
  the breakpoint range (MATLAB's ``nearest`` extrapolation), and exactly 0 wherever ``T == 0``:
  the engine is off exactly when its torque is zero; no idle fuel, no fuel cut-off, no start
  penalty;
- maximum torque ``T_max(w)``: linear in speed, linear extrapolation;
- fuelled speed range ``[104.5, 596.9]`` rad/s; no lower torque limit and no speed limit while
  unfuelled; the closed-throttle (motoring) torque curve is in the data but unused by the model.

The smooth variant (:meth:`TorqueMapEngine.fuel_rate_smooth_gps`) rounds the kinks of the map
for an NLP (:mod:`hevoc.components.lookup`); :meth:`TorqueMapEngine.smooth_deviation_gps` reports
its largest departure from the linear map.

Examples
--------
>>> import casadi as ca
>>> eng = TorqueMapEngine.from_data()
>>> w, T = ca.SX.sym("w"), ca.SX.sym("T")
>>> f = ca.Function("f", [w, T], [eng.fuel_rate_gps(w, T)])
>>> round(float(f(104.5, 6.8)), 9), float(f(300.0, 0.0))  # a map node; zero torque burns nothing
(0.125480117, 0.0)
>>> round(float(ca.Function("t", [w], [eng.torque_max_Nm(w)])(149.2)), 9)
67.6
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import ParameterError
from .lookup import Table1D, Table2D

__all__ = ["TorqueMapEngine"]


@dataclasses.dataclass(frozen=True)
class TorqueMapEngine:
    """A spark-ignition engine from its fuel-rate map (see the module docstring).

    Parameters
    ----------
    speed_breakpoints_radps : sequence of float
        Speed axis of the maps, rad/s.
    torque_breakpoints_Nm : sequence of float
        Torque axis of the fuel map, N m.
    fuel_map_gps : nested sequence
        Fuel rate, g/s, ``[i][j]`` at (speed i, torque j).
    torque_max_table_Nm : sequence of float
        Maximum torque at each speed breakpoint, N m.
    speed_min_fuelled_radps, speed_max_fuelled_radps : float
        The speed range in which the engine may be fuelled, rad/s.
    inertia_kgm2 : float
        Rotational inertia, kg m^2.
    closed_throttle_torque_Nm : sequence of float, optional
        Motoring torque at each speed breakpoint (carried from the data; the P2 model ignores it).
    """

    speed_breakpoints_radps: tuple
    torque_breakpoints_Nm: tuple
    fuel_map_gps: tuple
    torque_max_table_Nm: tuple
    speed_min_fuelled_radps: float
    speed_max_fuelled_radps: float
    inertia_kgm2: float = 0.0
    closed_throttle_torque_Nm: tuple | None = None

    def __post_init__(self) -> None:
        fuel = Table2D("engine_fuel_map", self.speed_breakpoints_radps, self.torque_breakpoints_Nm,
                       self.fuel_map_gps, extrapolation="clamp")
        tmax = Table1D("engine_torque_max", self.speed_breakpoints_radps, self.torque_max_table_Nm)
        if np.any(fuel.array < 0):
            raise ParameterError("engine fuel map: fuel rates must be >= 0 g/s")
        if not 0 <= self.speed_min_fuelled_radps < self.speed_max_fuelled_radps:
            raise ParameterError(f"engine: need 0 <= speed_min_fuelled_radps < speed_max_fuelled_radps, got "
                                 f"{self.speed_min_fuelled_radps}, {self.speed_max_fuelled_radps}")
        if self.inertia_kgm2 < 0:
            raise ParameterError(f"engine inertia_kgm2 must be >= 0, got {self.inertia_kgm2}")
        object.__setattr__(self, "_fuel", fuel)
        object.__setattr__(self, "_tmax", tmax)

    @classmethod
    def from_data(cls, data: dict | None = None) -> "TorqueMapEngine":
        """The engine of the P2 data (``data``: a parsed ``data.json``; the packaged one by default)."""
        from . import p2_data

        e = (data or p2_data.load())["engine"]
        lo, hi = e["speed_feasible_range_when_fueled_rad_s"]
        return cls(tuple(e["speed_breakpoints_rad_s"]), tuple(e["torque_breakpoints_Nm"]),
                   tuple(map(tuple, e["fuel_map_g_per_s"])), tuple(e["max_torque_Nm"]), float(lo), float(hi),
                   float(e["inertia_kg_m2"]), tuple(e["closed_throttle_torque_Nm_unused"]))

    @property
    def fuel_table(self) -> Table2D:
        """The fuel map as a :class:`~hevoc.components.lookup.Table2D` (clamped)."""
        return self._fuel

    def fuel_rate_gps(self, w_radps, T_Nm):
        """Fuel rate, g/s: the clamped bilinear map, exactly 0 where ``T_Nm == 0`` (SX)."""
        return ca.if_else(T_Nm == 0, 0.0, self._fuel(w_radps, T_Nm))

    def fuel_rate_smooth_gps(self, w_radps, T_Nm, smoothing: float = 0.1):
        """The fuel rate with the map's kinks rounded (``smoothing``: a fraction of the smallest
        breakpoint spacing of each axis), 0 where ``T_Nm == 0`` (SX)."""
        return ca.if_else(T_Nm == 0, 0.0, self._fuel.smooth(w_radps, T_Nm, smoothing))

    def smooth_deviation_gps(self, smoothing: float = 0.1) -> float:
        """Largest ``|smooth - linear|`` of the fuel map, g/s, over the map and one cell beyond."""
        return self._fuel.deviation(smoothing)

    def fuel_interpolant(self) -> ca.Function:
        """The fuel map as a CasADi ``linear`` interpolant of clamped inputs (without the
        zero-torque rule): the same data for checks and MX models."""
        return self._fuel.interpolant()

    def torque_max_Nm(self, w_radps):
        """Maximum torque at ``w_radps``, N m: linear, linear extrapolation (SX)."""
        return self._tmax(w_radps)
