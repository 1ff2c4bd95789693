"""Battery pack: open-circuit voltage behind a resistance, written in CasADi.

Circuit (seed 4.3.2, eq. 4.56-4.58): terminal power ``P = V_oc I - R I^2`` with
``P > 0`` when discharging. Solving for the current on the stable branch,

    I(zeta, P) = (V_oc - sqrt(V_oc^2 - 4 R P)) / (2 R)
               = 2 P / (V_oc + sqrt(V_oc^2 - 4 R P))          (no cancellation, R = 0 allowed)

and the charge-effectiveness (4.57) ``eps = 1 + R I^2 / P = V_oc I / P`` is

    eps(zeta, P) = 2 V_oc / (V_oc + sqrt(V_oc^2 - 4 R P)),

finite at ``P = 0`` (``eps = 1``), ``> 1`` discharging, ``< 1`` charging. The
internal (chemical) power is ``eps P = V_oc I`` and the state of energy obeys
(4.61) ``d zeta/dt = -eps P / E``.

The current limits ``I_min < 0 < I_max`` give the power limits
``P_max(zeta) = V_oc I_max - R I_max^2`` (capped at the maximum-power point
``V_oc^2 / 4R`` if ``I_max`` lies beyond ``V_oc / 2R``) and
``P_min(zeta) = V_oc I_min - R I_min^2``.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from .._checks import finite, positive, positive_int
from ..errors import ParameterError
from . import _circuit

__all__ = ["Battery"]


@dataclasses.dataclass(frozen=True)
class Battery:
    """A battery pack of identical cells, ``cells_series`` in series, ``strings_parallel`` strings.

    Parameters
    ----------
    cells_series : int
        Cells in series per string.
    strings_parallel : int
        Strings in parallel.
    cell_voltage_V : float
        Nominal open-circuit voltage of one cell, V; used when no ``voc_table`` is given.
    cell_capacity_Ah : float
        Capacity of one cell, Ah.
    cell_resistance_ohm : float
        Internal resistance of one cell, ohm (>= 0).
    current_max_A : float
        Pack discharge current limit, A (> 0).
    current_min_A : float
        Pack charge current limit, A (< 0).
    energy_J : float, optional
        Energy the pack holds when full, J (``E_batt``). If omitted, the nominal
        ``cells * cell_voltage_V * cell_capacity_Ah * 3600``.
    voc_table_soe, voc_table_cell_V : sequence of float, optional
        Open-circuit voltage of one cell against the state of energy (strictly
        increasing SOE), linearly interpolated (as CasADi arithmetic). Gives
        ``eps`` a dependence on ``zeta``. The SOE range of a problem must lie
        inside the table.

    Examples
    --------
    >>> b = Battery(110, 1, 3.3, 19.6, 0.01, 150.0, -120.0, energy_J=24.8e6)
    >>> round(b.voc_nominal_V, 1), round(b.resistance_ohm, 3)
    (363.0, 1.1)
    >>> round(float(b.power_bounds_W(0.5)[1]), 1)   # P_max at 150 A
    29700.0
    """

    cells_series: int
    strings_parallel: int
    cell_voltage_V: float
    cell_capacity_Ah: float
    cell_resistance_ohm: float
    current_max_A: float
    current_min_A: float
    energy_J: float | None = None
    voc_table_soe: tuple | None = None
    voc_table_cell_V: tuple | None = None

    def __post_init__(self) -> None:
        positive_int(self.cells_series, "battery.cells_series")
        positive_int(self.strings_parallel, "battery.strings_parallel")
        positive(self.cell_voltage_V, "battery.cell_voltage_V")
        positive(self.cell_capacity_Ah, "battery.cell_capacity_Ah")
        if finite(self.cell_resistance_ohm, "battery.cell_resistance_ohm") < 0:
            raise ParameterError(
                f"battery.cell_resistance_ohm must be >= 0, got {self.cell_resistance_ohm!r}"
            )
        if finite(self.current_max_A, "battery.current_max_A") <= 0:
            raise ParameterError(
                f"battery.current_max_A is the discharge limit and must be > 0, "
                f"got {self.current_max_A!r}"
            )
        if finite(self.current_min_A, "battery.current_min_A") >= 0:
            raise ParameterError(
                f"battery.current_min_A is the charge limit and must be < 0 (currents are "
                f"positive when discharging), got {self.current_min_A!r}"
            )
        if self.energy_J is not None:
            positive(self.energy_J, "battery.energy_J")
        if (self.voc_table_soe is None) != (self.voc_table_cell_V is None):
            raise ParameterError("battery: give both voc_table_soe and voc_table_cell_V, or neither")
        if self.voc_table_soe is not None:
            z = np.asarray(self.voc_table_soe, dtype=float)
            v = np.asarray(self.voc_table_cell_V, dtype=float)
            if z.ndim != 1 or z.shape != v.shape or z.size < 2:
                raise ParameterError(
                    "battery: voc_table_soe and voc_table_cell_V must be equal-length lists of "
                    f"at least 2 values, got {z.size} and {v.size}"
                )
            if not (np.all(np.isfinite(z)) and np.all(np.isfinite(v))):
                raise ParameterError("battery: the V_oc table holds a non-finite value")
            if np.any(np.diff(z) <= 0):
                k = int(np.flatnonzero(np.diff(z) <= 0)[0]) + 1
                raise ParameterError(
                    f"battery.voc_table_soe must increase strictly; entry {k} ({z[k]!r}) "
                    f"follows {z[k - 1]!r}"
                )
            if np.any(v <= 0):
                raise ParameterError("battery.voc_table_cell_V must be > 0 everywhere")
            object.__setattr__(self, "voc_table_soe", tuple(z.tolist()))
            object.__setattr__(self, "voc_table_cell_V", tuple(v.tolist()))
            # linear interpolation written as a sum of hinges, v0 + s0 (x - z0) + sum ds_i max(0, x - z_i):
            # plain SX arithmetic, so the model stays inlinable (a CasADi interpolant node is not)
            slopes = np.diff(v) / np.diff(z)
            object.__setattr__(self, "_voc_hinges", (float(z[0]), float(v[0]), float(slopes[0]),
                                                     tuple(zip(z[1:-1].tolist(), np.diff(slopes).tolist()))))

    # -- pack figures --------------------------------------------------------------------
    @property
    def voc_nominal_V(self) -> float:
        """Nominal pack open-circuit voltage, V."""
        return self.cells_series * self.cell_voltage_V

    @property
    def resistance_ohm(self) -> float:
        """Pack resistance, ohm."""
        return self.cells_series * self.cell_resistance_ohm / self.strings_parallel

    @property
    def capacity_Ah(self) -> float:
        """Pack capacity, Ah."""
        return self.strings_parallel * self.cell_capacity_Ah

    @property
    def energy_capacity_J(self) -> float:
        """Energy when full, J (``energy_J`` if given, else the nominal figure)."""
        if self.energy_J is not None:
            return float(self.energy_J)
        return self.voc_nominal_V * self.capacity_Ah * 3600.0

    @property
    def voc_depends_on_soe(self) -> bool:
        """True when a V_oc(zeta) table is given (then eps depends on zeta)."""
        return self.voc_table_soe is not None

    # -- symbolic model ------------------------------------------------------------------
    def voc_V(self, zeta):
        """Pack open-circuit voltage at SOE ``zeta`` (CasADi expression or number)."""
        if self.voc_table_soe is None:
            return self.voc_nominal_V + 0 * zeta
        z0, v0, s0, hinges = self._voc_hinges
        cell = v0 + s0 * (zeta - z0)
        for zi, dsi in hinges:
            cell = cell + dsi * ca.fmax(0, zeta - zi)
        return self.cells_series * cell

    def current_A(self, zeta, P_W, resistance_ohm=None):
        """Pack current delivering terminal power ``P_W`` (positive discharging), A.

        ``resistance_ohm`` (here and below): the pack resistance as a number or an expression
        (e.g. of the pack temperature, :class:`~hevoc.components.thermal.PackThermal`);
        the pack's own :attr:`resistance_ohm` if omitted."""
        return _circuit.current_A(self.voc_V(zeta), self._R(resistance_ohm), P_W)

    def effectiveness(self, zeta, P_W, resistance_ohm=None):
        """Charge-effectiveness eps(zeta, P) = V_oc I / P (4.57), 1 at P = 0."""
        return _circuit.effectiveness(self.voc_V(zeta), self._R(resistance_ohm), P_W)

    def soe_rate(self, zeta, P_W, resistance_ohm=None):
        """d zeta / dt = -V_oc I / E (4.61), 1/s."""
        return _circuit.soe_rate(self.voc_V(zeta), self._R(resistance_ohm), P_W, self.energy_capacity_J)

    def power_bounds_W(self, zeta, resistance_ohm=None):
        """(P_min, P_max) at SOE ``zeta`` from the current limits, W."""
        voc = self.voc_V(zeta)
        R = self._R(resistance_ohm)
        if isinstance(R, (ca.SX, ca.MX)) or R > 0:
            i_max = ca.fmin(self.current_max_A, voc / (2 * R))
        else:
            i_max = self.current_max_A + 0 * voc
        p_max = _circuit.terminal_power_W(voc, R, i_max)
        p_min = _circuit.terminal_power_W(voc, R, self.current_min_A)
        return p_min, p_max

    def _R(self, resistance_ohm):
        return self.resistance_ohm if resistance_ohm is None else resistance_ohm

    def check_soe_range(self, zeta_min: float, zeta_max: float) -> None:
        """Raise if the SOE range leaves the V_oc table."""
        if self.voc_table_soe is not None:
            lo, hi = self.voc_table_soe[0], self.voc_table_soe[-1]
            if zeta_min < lo or zeta_max > hi:
                raise ParameterError(
                    f"SOE range [{zeta_min}, {zeta_max}] leaves the battery V_oc table "
                    f"[{lo}, {hi}]; extend voc_table_soe"
                )
