"""Lumped thermal model of a battery pack, written in CasADi.

One thermal mass ``C_th`` at temperature ``T``, heated by the resistive loss ``R(T) I^2`` and
cooled by convection ``hA (T - T_amb)`` to the ambient:

    C_th dT/dt = R(T) I^2 - hA (T - T_amb).

The resistance follows an Arrhenius-like law around its value ``R_ref`` at ``T_ref``:
``R(T) = R_ref exp(B (1/T - 1/T_ref))`` (``B = 0``: independent of temperature). The default
values of ``../shared/DESIGN.md`` section 5b are assumptions (a ~200 kg pack of cells at about
1000 J/(kg K), forced-air convection, an activation temperature typical of Li-ion cells).

Examples
--------
>>> th = PackThermal(2.0e5, 20.0, 298.15, 3500.0)
>>> round(float(th.resistance_factor(298.15)), 12), round(float(th.resistance_factor(308.15)), 4)
(1.0, 0.6832)
>>> float(th.temperature_rate(298.15, 2000.0))   # 2 kW of heat at ambient: 0.01 K/s
0.01
"""

from __future__ import annotations

import dataclasses

import casadi as ca

from .._checks import finite, nonnegative, positive

__all__ = ["PackThermal"]


@dataclasses.dataclass(frozen=True)
class PackThermal:
    """Lumped pack thermal model.

    Parameters
    ----------
    heat_capacity_JpK : float
        Thermal mass ``C_th``, J/K.
    conductance_WpK : float
        Convective conductance ``hA`` to the ambient, W/K (>= 0).
    ambient_K : float
        Ambient temperature, K.
    activation_K : float
        ``B`` of ``R(T) = R_ref exp(B (1/T - 1/T_ref))``, K (0: R independent of T).
    reference_K : float
        ``T_ref``, where the resistance is the pack's nominal one, K.
    """

    heat_capacity_JpK: float
    conductance_WpK: float
    ambient_K: float
    activation_K: float = 0.0
    reference_K: float = 298.15

    def __post_init__(self) -> None:
        positive(self.heat_capacity_JpK, "thermal.heat_capacity_JpK")
        nonnegative(self.conductance_WpK, "thermal.conductance_WpK")
        positive(self.ambient_K, "thermal.ambient_K")
        finite(self.activation_K, "thermal.activation_K")
        positive(self.reference_K, "thermal.reference_K")

    @property
    def resistance_depends_on_temperature(self) -> bool:
        return self.activation_K != 0.0

    def resistance_factor(self, T_K):
        """``R(T) / R_ref`` (CasADi expression or number)."""
        if self.activation_K == 0.0:
            return 1.0 + 0 * T_K
        return ca.exp(self.activation_K * (1.0 / T_K - 1.0 / self.reference_K))

    def temperature_rate(self, T_K, heat_W):
        """``dT/dt = (heat - hA (T - T_amb)) / C_th``, K/s."""
        return (heat_W - self.conductance_WpK * (T_K - self.ambient_K)) / self.heat_capacity_JpK
