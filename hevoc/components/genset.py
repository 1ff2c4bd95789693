"""Engine-generator sets: fuel affine in electric power (4.60), or an engine with shaft loads (4.45).

Both give ``fuel_rate_gps(P_gen_W, P_mech_W)``, the fuel rate at genset electric power
``P_gen_W`` with mechanical loads ``P_mech_W`` (PTO and accessories) on the engine shaft,
``marginal_gpJ`` (fuel per unit of extra electric energy: what the SOE correction (4.64)
prices a unit of stored energy at) and ``electric_max_W(P_mech_W)``, the electric power
the genset can give beside the shaft loads.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._checks import finite, nonnegative, positive
from ..errors import ParameterError

__all__ = ["AffineGenset", "ShaftGenset"]


def _check_fuel_and_limits(genset) -> float:
    """Check the fields both gensets have (m0, m1, the electric power limits); returns the minimum."""
    nonnegative(genset.m0_gps, "genset.m0_gps")
    positive(genset.m1_gpJ, "genset.m1_gpJ")
    lo = finite(genset.power_min_W, "genset.power_min_W")
    hi = finite(genset.power_max_W, "genset.power_max_W")
    if lo < 0:
        raise ParameterError(f"genset.power_min_W must be >= 0, got {genset.power_min_W!r}")
    if hi <= lo:
        raise ParameterError(
            f"genset.power_max_W ({genset.power_max_W!r}) must exceed genset.power_min_W ({genset.power_min_W!r})"
        )
    return lo


@dataclasses.dataclass(frozen=True)
class AffineGenset:
    """Genset run on its optimal operating line: ``m_f = m0 + m1 * P_gen`` (4.60).

    The engine is taken to run all the time (the idle term ``m0`` is always
    burned), as in the seed's EcoCAR formulation.

    Parameters
    ----------
    m0_gps : float
        Fuel rate at zero electric power, g/s (>= 0).
    m1_gpJ : float
        Marginal fuel per unit of electric energy, g/J (> 0).
    power_min_W, power_max_W : float
        Electric power limits of the genset, W (``0 <= min < max``).

    Examples
    --------
    >>> g = AffineGenset(0.15, 1.0e-4, 0.0, 95e3)
    >>> g.fuel_rate_gps(10e3)
    1.15
    """

    m0_gps: float
    m1_gpJ: float
    power_min_W: float
    power_max_W: float

    def __post_init__(self) -> None:
        _check_fuel_and_limits(self)

    #: this genset has no shaft loads: a cycle that carries PTO or accessory loads is refused
    takes_shaft_loads = False

    def fuel_rate_gps(self, P_gen_W, P_mech_W=0.0):
        """Fuel mass rate, g/s, at electric power ``P_gen_W`` (CasADi expression or number)."""
        return self.m0_gps + self.m1_gpJ * P_gen_W + 0 * P_mech_W

    @property
    def marginal_gpJ(self) -> float:
        """Fuel per unit of electric energy, g/J (``m1``)."""
        return self.m1_gpJ

    def electric_max_W(self, P_mech_W):
        """Electric power limit beside the shaft loads (none here): ``power_max_W``."""
        return np.full(np.shape(P_mech_W), self.power_max_W)


@dataclasses.dataclass(frozen=True)
class ShaftGenset:
    """Engine on its optimal operating line driving a generator and the shaft loads (seed 4.45).

    ``m_f = m0 + m1 P_ice`` with ``P_ice = P_pto + P_acc + g00 + g10 P_gen`` (the generator's
    Willans line, Table 4.3, turns electric into shaft power). The engine runs all the time,
    so ``m0 + m1 (P_mech + g00)`` is burned whatever the storage does.

    Parameters
    ----------
    m0_gps : float
        Fuel rate at zero engine power on the optimal operating line, g/s (seed Table 4.4).
    m1_gpJ : float
        Marginal fuel per unit of engine (shaft) energy, g/J (seed Table 4.4).
    g00_W : float
        Generator no-load loss, W (Willans offset, seed Table 4.3).
    g10 : float
        Generator shaft power per electric power (Willans slope, >= 1, seed Table 4.3).
    power_min_W, power_max_W : float
        Generator electric power limits, W.
    engine_power_max_W : float
        Maximum engine power, W: the generator gets what the shaft loads leave.

    Examples
    --------
    >>> g = ShaftGenset(0.43, 5.7e-5, 3537.0, 1.0318, 0.0, 200e3, 250e3)
    >>> round(g.fuel_rate_gps(100e3, 20e3), 4), round(g.marginal_gpJ * 1e5, 4)
    (7.6529, 5.8813)
    >>> round(float(g.electric_max_W(60e3)) / 1e3, 2)   # the engine limit binds
    180.72
    """

    m0_gps: float
    m1_gpJ: float
    g00_W: float
    g10: float
    power_min_W: float
    power_max_W: float
    engine_power_max_W: float

    takes_shaft_loads = True

    def __post_init__(self) -> None:
        lo = _check_fuel_and_limits(self)
        nonnegative(self.g00_W, "genset.g00_W")
        if positive(self.g10, "genset.g10") < 1:
            raise ParameterError(
                f"genset.g10 (shaft power per electric power) must be >= 1 (a generator has losses), "
                f"got {self.g10!r}"
            )
        top = positive(self.engine_power_max_W, "genset.engine_power_max_W")
        if top < self.g00_W + self.g10 * lo:
            raise ParameterError(
                f"genset.engine_power_max_W ({top!r}) cannot even drive the generator at its minimum "
                f"({self.g00_W + self.g10 * lo:.1f} W of shaft power)"
            )

    @classmethod
    def from_engine(cls, engine, g00_W, g10, power_min_W, power_max_W, fit_power_min_W=0.0):
        """A genset whose ``m0, m1`` are the affine fit along ``engine``'s optimal operating line
        (:func:`hevoc.components.engine.affine_fit`); returns ``(genset, fit)``."""
        from .engine import affine_fit

        fit = affine_fit(engine, fit_power_min_W)
        return cls(fit.m0_gps, fit.m1_gpJ, g00_W, g10, power_min_W, power_max_W, engine.power_max_W), fit

    def engine_power_W(self, P_gen_W, P_mech_W=0.0):
        """Engine shaft power ``P_mech + g00 + g10 P_gen``, W."""
        return P_mech_W + self.g00_W + self.g10 * P_gen_W

    def fuel_rate_gps(self, P_gen_W, P_mech_W=0.0):
        """Fuel mass rate (4.45), g/s."""
        return self.m0_gps + self.m1_gpJ * self.engine_power_W(P_gen_W, P_mech_W)

    @property
    def marginal_gpJ(self) -> float:
        """Fuel per unit of electric energy, ``m1 g10``, g/J."""
        return self.m1_gpJ * self.g10

    def electric_max_W(self, P_mech_W):
        """``min(power_max_W, (engine_power_max - P_mech - g00) / g10)``, W."""
        room = (self.engine_power_max_W - np.asarray(P_mech_W, dtype=float) - self.g00_W) / self.g10
        return np.minimum(self.power_max_W, room)
