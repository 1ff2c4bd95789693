"""Ultracapacitor pack: a capacitance behind its series resistance (ESR), written in CasADi.

Circuit (seed 2.4.9, Fig. 2.16): an ideal capacitor ``C`` charged to ``V`` behind the
equivalent series resistance ``R``. The stored energy is ``C V^2 / 2``, at most
``E = C V_max^2 / 2``, so the state of energy is ``zeta = (V / V_max)^2`` and the
open-circuit voltage is ``V_oc(zeta) = V_max sqrt(zeta)``: unlike a battery's, it moves
with the SOE (by half between full and a quarter full), and so does the
charge-effectiveness (4.57), as in the seed's Fig. 4.3; the co-state is not constant.

With terminal power ``P = V_oc I - R I^2`` (``P > 0`` discharging)::

    I(zeta, P)   = 2 P / (V_oc + sqrt(V_oc^2 - 4 R P))
    eps(zeta, P) = 2 V_oc / (V_oc + sqrt(V_oc^2 - 4 R P))
    d zeta/dt    = -V_oc I / E = -eps P / E                        (4.61)

Limits: the current ``I_min <= I <= I_max`` (``I_min < 0``), the maximum-power point
``I <= V_oc / 2R``, and the terminal voltage ``V_oc - R I`` within
``[terminal_voltage_min_V, terminal_voltage_max_V]``; together they give
``P_min(zeta) = P(I_lo)`` and ``P_max(zeta) = P(I_hi)``. The open-circuit voltage must stay
in ``[voltage_min_V, V_max]`` (the DC-DC converter's input range): the SOE range of a problem
must lie inside ``[(voltage_min_V / V_max)^2, 1]``.
"""

from __future__ import annotations

import dataclasses

import casadi as ca

from .._checks import finite, positive
from ..errors import ParameterError
from . import _circuit

__all__ = ["Ultracapacitor"]


@dataclasses.dataclass(frozen=True)
class Ultracapacitor:
    """An ultracapacitor pack (the refuse truck's storage, seed 1.6.1 and 2.5.2).

    Parameters
    ----------
    capacitance_F : float
        Pack capacitance, F (> 0).
    voltage_max_V : float
        Rated (full) open-circuit voltage, V (> 0): ``zeta = 1``.
    voltage_min_V : float
        Lowest usable open-circuit voltage, V (``0 <= voltage_min_V < voltage_max_V``).
    resistance_ohm : float
        Equivalent series resistance, ohm (>= 0).
    current_max_A : float
        Discharge current limit, A (> 0).
    current_min_A : float
        Charge current limit, A (< 0).
    terminal_voltage_min_V, terminal_voltage_max_V : float, optional
        Terminal voltage window while discharging / charging, V; unlimited if omitted.

    Examples
    --------
    >>> uc = Ultracapacitor(15.75, 500.0, 250.0, 0.072, 400.0, -400.0)
    >>> round(uc.energy_capacity_J / 1e6, 4), round(float(uc.voc_V(0.25)), 1)
    (1.9688, 250.0)
    >>> lo, hi = uc.power_bounds_W(1.0)
    >>> round(float(hi) / 1e3, 2), round(float(lo) / 1e3, 2)   # at full voltage
    (188.48, -211.52)
    """

    capacitance_F: float
    voltage_max_V: float
    voltage_min_V: float
    resistance_ohm: float
    current_max_A: float
    current_min_A: float
    terminal_voltage_min_V: float | None = None
    terminal_voltage_max_V: float | None = None

    def __post_init__(self) -> None:
        positive(self.capacitance_F, "ultracapacitor.capacitance_F")
        vmax = positive(self.voltage_max_V, "ultracapacitor.voltage_max_V")
        vmin = finite(self.voltage_min_V, "ultracapacitor.voltage_min_V")
        if not 0 <= vmin < vmax:
            raise ParameterError(
                f"ultracapacitor.voltage_min_V must lie in [0, voltage_max_V = {vmax!r}), got {vmin!r}"
            )
        if finite(self.resistance_ohm, "ultracapacitor.resistance_ohm") < 0:
            raise ParameterError(f"ultracapacitor.resistance_ohm must be >= 0, got {self.resistance_ohm!r}")
        if finite(self.current_max_A, "ultracapacitor.current_max_A") <= 0:
            raise ParameterError(
                f"ultracapacitor.current_max_A is the discharge limit and must be > 0, got {self.current_max_A!r}"
            )
        if finite(self.current_min_A, "ultracapacitor.current_min_A") >= 0:
            raise ParameterError(
                f"ultracapacitor.current_min_A is the charge limit and must be < 0 (currents are positive "
                f"when discharging), got {self.current_min_A!r}"
            )
        lo, hi = self.terminal_voltage_min_V, self.terminal_voltage_max_V
        if lo is not None and not 0 <= finite(lo, "ultracapacitor.terminal_voltage_min_V") < vmax:
            raise ParameterError(
                f"ultracapacitor.terminal_voltage_min_V must lie in [0, {vmax!r}), got {lo!r}"
            )
        if hi is not None and finite(hi, "ultracapacitor.terminal_voltage_max_V") < vmax:
            raise ParameterError(
                f"ultracapacitor.terminal_voltage_max_V ({hi!r}) must be >= voltage_max_V ({vmax!r}), "
                "or the pack could never be charged full"
            )
        if self.resistance_ohm == 0 and (lo is not None or hi is not None):
            raise ParameterError("ultracapacitor: terminal voltage limits need a resistance_ohm > 0")

    # -- pack figures --------------------------------------------------------------------
    @property
    def energy_capacity_J(self) -> float:
        """Energy when full, ``C V_max^2 / 2``, J."""
        return 0.5 * self.capacitance_F * self.voltage_max_V**2

    @property
    def voc_depends_on_soe(self) -> bool:
        """Always True: ``V_oc = V_max sqrt(zeta)``."""
        return True

    @property
    def soe_min_allowed(self) -> float:
        """The lowest SOE the voltage window allows, ``(voltage_min_V / V_max)^2``."""
        return (self.voltage_min_V / self.voltage_max_V) ** 2

    # -- symbolic model ------------------------------------------------------------------
    def voc_V(self, zeta):
        """Open-circuit (capacitor) voltage ``V_max sqrt(zeta)``, V."""
        return self.voltage_max_V * ca.sqrt(zeta)

    def current_A(self, zeta, P_W):
        """Current delivering terminal power ``P_W`` (positive discharging), A."""
        return _circuit.current_A(self.voc_V(zeta), self.resistance_ohm, P_W)

    def effectiveness(self, zeta, P_W):
        """Charge-effectiveness eps(zeta, P) = V_oc I / P (4.57), 1 at P = 0."""
        return _circuit.effectiveness(self.voc_V(zeta), self.resistance_ohm, P_W)

    def soe_rate(self, zeta, P_W):
        """d zeta / dt = -V_oc I / E (4.61), 1/s."""
        return _circuit.soe_rate(self.voc_V(zeta), self.resistance_ohm, P_W, self.energy_capacity_J)

    def power_bounds_W(self, zeta):
        """(P_min, P_max) at SOE ``zeta`` from the current and terminal-voltage limits, W."""
        voc = self.voc_V(zeta)
        R = self.resistance_ohm
        i_hi = self.current_max_A + 0 * voc
        i_lo = self.current_min_A + 0 * voc
        if R > 0:
            i_hi = ca.fmin(i_hi, voc / (2 * R))
            if self.terminal_voltage_min_V is not None:
                i_hi = ca.fmin(i_hi, (voc - self.terminal_voltage_min_V) / R)
            if self.terminal_voltage_max_V is not None:
                i_lo = ca.fmax(i_lo, (voc - self.terminal_voltage_max_V) / R)
        return _circuit.terminal_power_W(voc, R, i_lo), _circuit.terminal_power_W(voc, R, i_hi)

    def check_soe_range(self, zeta_min: float, zeta_max: float) -> None:
        """Raise if the SOE range leaves the pack's voltage window."""
        lo = self.soe_min_allowed
        if zeta_min < lo - 1e-12 or zeta_max > 1:
            raise ParameterError(
                f"SOE range [{zeta_min}, {zeta_max}] leaves the ultracapacitor's voltage window "
                f"[{self.voltage_min_V} V, {self.voltage_max_V} V], i.e. zeta in [{lo:.4g}, 1]"
            )
