"""Problem formulations: what is minimised, independent of the method that minimises it.

A formulation gives a running cost (cost units per second) and a terminal cost
(cost units) as CasADi expressions of named symbols, says whether the final SOE
is fixed, and how many grams of fuel one cost unit is worth (so every method
reports ``cost_g`` and co-states in grams).

- :class:`ChargeSustaining` -- fuel (4.48) with ``zeta(tf) = zeta(t0)``.
- :class:`PlugIn` -- fuel plus the grams-equivalent electricity cost of the
  discharge (4.52)-(4.53), free ``zeta(tf)``.
- :class:`PlugInDollars` -- the same trip cost in US dollars (4.51).
- :class:`SoeCorrected` -- fuel plus the SOE correction (4.62)-(4.64) as a
  terminal cost, free ``zeta(tf)``.
- :class:`CustomCost` -- your own running and terminal cost.

Examples
--------
A battery-wear term on top of fuel (``s`` carries the symbols listed in
:func:`hevoc.powertrain.signals`):

>>> wear = CustomCost(lambda s: s.fuel_rate_gps + 1e-5 * s.current_A**2, final_soe="fixed")
>>> wear.mode
'custom'
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from ._checks import check_choice, positive

__all__ = [
    "Formulation",
    "ChargeSustaining",
    "PlugIn",
    "PlugInDollars",
    "SoeCorrected",
    "CustomCost",
    "Prices",
]


@dataclasses.dataclass(frozen=True)
class Prices:
    """Energy prices for plug-in costs.

    Parameters
    ----------
    electricity_usd_per_kWh : float
        Price of grid electricity, $/kWh.
    fuel_usd_per_L : float
        Price of fuel, $/L.
    """

    electricity_usd_per_kWh: float
    fuel_usd_per_L: float

    def __post_init__(self) -> None:
        positive(self.electricity_usd_per_kWh, "prices.electricity_usd_per_kWh")
        positive(self.fuel_usd_per_L, "prices.fuel_usd_per_L")

    def fuel_usd_per_g(self, fuel_density_kgpL: float) -> float:
        """Price of one gram of fuel, $."""
        return self.fuel_usd_per_L / (fuel_density_kgpL * 1000.0)

    def grams_per_full_battery(self, energy_J: float, fuel_density_kgpL: float) -> float:
        """``E C_elec / (Q_lhv C_fuel)``: grams of fuel that cost as much as ``energy_J`` of
        electricity (the magnitude of the plug-in terminal co-state (4.78))."""
        usd = energy_J / 3.6e6 * self.electricity_usd_per_kWh
        return usd / self.fuel_usd_per_g(fuel_density_kgpL)


class Formulation:
    """Base class. Subclasses set ``mode``, ``final_soe`` and the two cost methods."""

    mode: str = "custom"
    final_soe: str = "free"  # "fixed" (zeta(tf) = zeta(t0)) or "free"
    cost_unit: str = "g"

    def running_cost(self, s, problem):
        """Running cost in cost units per second, from the symbols ``s``."""
        raise NotImplementedError

    def terminal_cost(self, zeta_final, problem):
        """Terminal cost in cost units at final SOE ``zeta_final`` (0 by default)."""
        return 0 * zeta_final

    def grams_per_unit(self, problem) -> float:
        """Grams of fuel one cost unit is worth (1 for gram costs)."""
        return 1.0


class ChargeSustaining(Formulation):
    """Fuel (4.48) with the final SOE equal to the initial one."""

    mode = "cs"
    final_soe = "fixed"

    def running_cost(self, s, problem):
        return s.fuel_rate_gps

    def __repr__(self) -> str:
        return "ChargeSustaining()"


@dataclasses.dataclass(frozen=True, repr=True)
class PlugIn(Formulation):
    """Plug-in trip cost in grams of fuel of equal price (4.52)-(4.53), free final SOE.

    ``phi = (zeta_full - zeta(tf)) E C_elec / (Q_lhv C_fuel)``, ``zeta_full`` the SOE after
    recharging from the grid (the problem's ``zeta_max`` unless given).
    """

    prices: Prices
    zeta_full: float | None = None
    mode = "cd"
    final_soe = "free"

    def running_cost(self, s, problem):
        return s.fuel_rate_gps

    def _full(self, problem) -> float:
        return problem.zeta_max if self.zeta_full is None else self.zeta_full

    def terminal_cost(self, zeta_final, problem):
        k = self.prices.grams_per_full_battery(problem.model.energy_J, problem.model.fuel_density_kgpL)
        return (self._full(problem) - zeta_final) * k


@dataclasses.dataclass(frozen=True, repr=True)
class PlugInDollars(Formulation):
    """Plug-in trip cost in US dollars (4.51): fuel at its price plus the grid electricity
    needed to recharge to ``zeta_full``. Same optimum as :class:`PlugIn`."""

    prices: Prices
    zeta_full: float | None = None
    mode = "cd"
    final_soe = "free"
    cost_unit = "usd"

    def running_cost(self, s, problem):
        return s.fuel_rate_gps * self.prices.fuel_usd_per_g(problem.model.fuel_density_kgpL)

    def terminal_cost(self, zeta_final, problem):
        full = problem.zeta_max if self.zeta_full is None else self.zeta_full
        return (full - zeta_final) * problem.model.energy_J / 3.6e6 * self.prices.electricity_usd_per_kWh

    def grams_per_unit(self, problem) -> float:
        return 1.0 / self.prices.fuel_usd_per_g(problem.model.fuel_density_kgpL)


class SoeCorrected(Formulation):
    """Fuel corrected for the SOE change (4.62)-(4.64) as a terminal cost, free final SOE:
    ``phi = (zeta(t0) - zeta(tf)) E m1 / eps_bar`` (``eps_bar``: the problem's
    ``soe_correction_eps``)."""

    mode = "free"
    final_soe = "free"

    def running_cost(self, s, problem):
        return s.fuel_rate_gps

    def terminal_cost(self, zeta_final, problem):
        return problem.soe_correction_g(zeta_final)

    def __repr__(self) -> str:
        return "SoeCorrected()"


class CustomCost(Formulation):
    """A user-defined cost.

    Parameters
    ----------
    running : callable
        ``running(s)`` returns the running cost (cost units per s) as a CasADi expression of
        the symbols in ``s`` (see :func:`hevoc.powertrain.signals`: ``s.zeta``,
        ``s.P_ress_W``, ``s.fuel_rate_gps``, ``s.current_A``, ``s.P_req_W``, ``s.t_s``, ...).
    terminal : callable, optional
        ``terminal(zeta_final, problem)`` returns the terminal cost (cost units);
        ``problem`` gives ``zeta_initial``, ``zeta_min``, ``zeta_max`` and ``model``.
    final_soe : {"free", "fixed"}
        Whether ``zeta(tf) = zeta(t0)`` is imposed.
    grams_per_unit : float
        Grams of fuel one cost unit is worth (1 if the cost is in grams).
    name : str
        A label for reports.
    """

    mode = "custom"

    def __init__(
        self,
        running: Callable,
        terminal: Callable | None = None,
        final_soe: str = "free",
        grams_per_unit: float = 1.0,
        name: str = "custom",
    ) -> None:
        if not callable(running):
            raise TypeError(f"running must be callable, got {running!r}")
        if terminal is not None and not callable(terminal):
            raise TypeError(f"terminal must be callable or None, got {terminal!r}")
        self.final_soe = check_choice(final_soe, ["free", "fixed"], "final_soe")
        self._running = running
        self._terminal = terminal
        self._grams = positive(grams_per_unit, "grams_per_unit")
        self.name = name

    def running_cost(self, s, problem):
        return self._running(s)

    def terminal_cost(self, zeta_final, problem):
        if self._terminal is None:
            return 0 * zeta_final
        return self._terminal(zeta_final, problem)

    def grams_per_unit(self, problem) -> float:
        return self._grams

    def __repr__(self) -> str:
        return f"CustomCost(name={self.name!r}, final_soe={self.final_soe!r})"
