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
import math
import numbers
import types
from collections.abc import Callable

import casadi as ca
import numpy as np

from ._checks import check_choice, nearest, positive
from .errors import CustomCostError, HevocError, UnknownSymbolError

__all__ = [
    "Symbols",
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


class Symbols(types.SimpleNamespace):
    """The named symbols a cost receives (:func:`hevoc.powertrain.signals`): a namespace whose
    unknown names raise :class:`~hevoc.errors.UnknownSymbolError` (a ``HevocError`` and an
    ``AttributeError``) naming the symbol, the nearest valid one and every valid one.

    >>> s = Symbols(fuel_rate_gps=1.0, current_A=2.0)
    >>> s.fuel_rate
    Traceback (most recent call last):
    ...
    hevoc.errors.UnknownSymbolError: unknown symbol s.fuel_rate (did you mean 'fuel_rate_gps'?); valid symbols: current_A, fuel_rate_gps
    """

    def __getattr__(self, name):
        if name.startswith("__"):  # Python's and numpy's protocols (copy, pickle, __array__...)
            raise AttributeError(name)
        valid = sorted(vars(self))
        raise UnknownSymbolError(f"unknown symbol s.{name}{nearest(name, valid)}; valid symbols: {', '.join(valid)}")


def _symbols_in(values) -> dict:
    """``{element hash: symbol}`` of the CasADi SX symbols the expressions ``values`` are built on."""
    out = {}
    for v in values:
        if isinstance(v, ca.SX):
            for x in ca.symvar(v):
                out[x.element_hash()] = x
    return out


def _reason(exc: BaseException) -> str:
    """One line of what an exception says (CasADi's messages: the lines that are not its source
    locations; the first line of an overload list)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    if isinstance(exc, NotImplementedError) and lines:  # CasADi's "Wrong number or type of arguments"
        return lines[0]
    kept = [ln for ln in lines if ".../casadi/" not in ln and not ln.startswith("Error in Function")]
    text = " ".join(kept or lines) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def checked_cost(fn, args, where: str, allowed: dict, constant_ok: bool, given: str) -> ca.SX:
    """Call a user's cost function ``fn(*args)`` and return its value as one scalar SX expression
    of the symbols ``allowed`` (:func:`_symbols_in`); every mistake is a one-line
    :class:`~hevoc.errors.CustomCostError` that names ``where`` (the cost and its function), what
    came back and what is expected. ``constant_ok``: a Python number is a valid (constant) value
    (a terminal cost), else it is refused (a running cost that reads no symbol is a slip); ``given``
    names the symbols for the messages."""
    try:
        value = fn(*args)
    except HevocError as exc:  # an unknown symbol: say which cost read it
        raise type(exc)(f"{where}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 -- anything the user's function raises becomes one line
        raise CustomCostError(f"{where} raised {type(exc).__name__}: {_reason(exc)}") from exc
    expected = "one scalar CasADi expression of the symbols it is given"
    if isinstance(value, np.ndarray):
        if value.size != 1:
            raise CustomCostError(f"{where} returned a numpy array of shape {value.shape}; expected {expected}")
        value = value.reshape(()).item()
    if value is None:
        raise CustomCostError(f"{where} returned None (a missing return?); expected {expected}, e.g. "
                              "s.fuel_rate_gps + 1e-4 * s.current_A**2")
    if isinstance(value, (bool, np.bool_)) or isinstance(value, (str, bytes)):
        raise CustomCostError(f"{where} returned {value!r} ({type(value).__name__}); expected {expected}")
    if isinstance(value, ca.MX):
        raise CustomCostError(f"{where} returned a CasADi MX expression; expected {expected} (SX: build it from "
                              "the symbols given, create no symbols of your own)")
    if isinstance(value, (numbers.Real, np.number, ca.DM)):
        dm = ca.DM(value) if not isinstance(value, ca.DM) else value
        if dm.numel() != 1:
            raise CustomCostError(f"{where} returned a CasADi DM of shape {dm.shape}; expected {expected}")
        x = float(dm)
        if not math.isfinite(x):
            raise CustomCostError(f"{where} returned the number {x}; a cost must be finite")
        if not constant_ok:
            raise CustomCostError(
                f"{where} returned the constant {x!r} ({type(value).__name__}), which reads none of the symbols (every "
                f"control would cost the same); return an expression of them, e.g. s.fuel_rate_gps, or, for a constant "
                f"on purpose, 0 * s.zeta + {x!r}")
        return ca.SX(x)
    if not isinstance(value, ca.SX):
        raise CustomCostError(f"{where} returned a {type(value).__name__} ({str(value)[:60]!r}); expected {expected}")
    if value.numel() != 1:
        raise CustomCostError(f"{where} returned an expression of shape {value.shape}; expected {expected} (sum the "
                              "terms, e.g. with casadi.sum1)")
    free = [x.name() for h, x in _symbols_in([value]).items() if h not in allowed]
    if free:
        raise CustomCostError(
            f"{where} returned an expression of symbol(s) {', '.join(sorted(set(free)))} that it was not given (a "
            f"casadi.SX.sym of its own?); write it with the symbols it is given ({given})")
    return value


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
        """``running(s)`` checked (:func:`checked_cost`): one scalar SX expression of the symbols."""
        if not isinstance(s, Symbols):
            s = Symbols(**vars(s))
        allowed = _symbols_in(vars(s).values())
        return checked_cost(self._running, (s,), f"custom cost {self.name!r}: running(s)", allowed, False,
                            "s." + ", s.".join(sorted(vars(s))))

    def terminal_cost(self, zeta_final, problem):
        """``terminal(zeta_final, problem)`` checked (:func:`checked_cost`); 0 without one."""
        if self._terminal is None:
            return 0 * zeta_final
        return checked_cost(self._terminal, (zeta_final, problem),
                            f"custom cost {self.name!r}: terminal(zeta_final, problem)",
                            _symbols_in([zeta_final]), True, "zeta_final, and numbers from problem")

    def grams_per_unit(self, problem) -> float:
        return self._grams

    def __repr__(self) -> str:
        return f"CustomCost(name={self.name!r}, final_soe={self.final_soe!r})"
