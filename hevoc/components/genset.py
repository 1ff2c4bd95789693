"""Engine-generator set with fuel affine in electric power (seed eq. 4.60)."""

from __future__ import annotations

import dataclasses

from .._checks import finite, nonnegative, positive
from ..errors import ParameterError

__all__ = ["AffineGenset"]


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
        nonnegative(self.m0_gps, "genset.m0_gps")
        positive(self.m1_gpJ, "genset.m1_gpJ")
        lo = finite(self.power_min_W, "genset.power_min_W")
        hi = finite(self.power_max_W, "genset.power_max_W")
        if lo < 0:
            raise ParameterError(f"genset.power_min_W must be >= 0, got {self.power_min_W!r}")
        if hi <= lo:
            raise ParameterError(
                f"genset.power_max_W ({self.power_max_W!r}) must exceed "
                f"genset.power_min_W ({self.power_min_W!r})"
            )

    def fuel_rate_gps(self, P_gen_W):
        """Fuel mass rate, g/s, at electric power ``P_gen_W`` (CasADi expression or number)."""
        return self.m0_gps + self.m1_gpJ * P_gen_W
