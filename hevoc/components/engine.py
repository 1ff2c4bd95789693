"""Engine models a user can bring, reduced to the affine fuel law the methods use.

The seed (4.2.5, Figs 4.7-4.9) runs the engine on its optimal operating line (OOL): for each
shaft power, the speed of least fuel. Along that line the fuel rate is nearly affine in the
power, ``m_f = m0 + m1 P_ice`` (4.44), which is what :class:`~hevoc.components.ShaftGenset`
takes. Two engine descriptions give that line:

- :class:`WillansEngine`: fuel power quadratic in speed at each power (seed 4.39-4.42),
  ``P_fuel = (e00 + e01 w + e02 w^2) + (e10 + e11 w + e12 w^2) P_ice``; the optimal speed
  has the closed form ``w* = -(e01 + e11 P) / (2 (e02 + e12 P))`` (4.42), clipped to the
  speed range.
- :class:`FuelMapEngine`: a fuel-rate map over (speed, power), held as a CasADi
  interpolant; the optimal speed at each power is found on a fine speed grid.

:func:`affine_fit` fits ``m0 + m1 P`` along the line by least squares and reports the
residual (the seed's Fig. 4.9 step).

Examples
--------
>>> eng = WillansEngine(e00=8e3, e01=0.0, e02=0.05, e10=2.4, e11=0.0, e12=0.0,
...                     speed_min_radps=80.0, speed_max_radps=230.0, power_max_W=250e3,
...                     fuel_lhv_Jpkg=42.8e6)
>>> fit = affine_fit(eng, 10e3, 250e3)
>>> round(fit.m0_gps, 4), round(fit.m1_gpJ * 1e5, 4), fit.residual_max_gps < 1e-12
(0.1944, 5.6075, True)
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .._checks import positive
from ..errors import ParameterError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["WillansEngine", "FuelMapEngine", "AffineFit", "affine_fit"]


def _speed_range(lo, hi, where):
    positive(lo, f"{where}.speed_min_radps")
    if positive(hi, f"{where}.speed_max_radps") <= lo:
        raise ParameterError(f"{where}: speed_max_radps ({hi!r}) must exceed speed_min_radps ({lo!r})")


@dataclasses.dataclass(frozen=True)
class WillansEngine:
    """Willans-line engine: fuel power affine in shaft power, with speed-quadratic coefficients.

    Parameters
    ----------
    e00, e01, e02 : float
        ``P_fuel`` at zero power: ``e00 + e01 w + e02 w^2`` (W, W s, W s^2; ``w`` in rad/s).
    e10, e11, e12 : float
        Marginal fuel power per shaft power: ``e10 + e11 w + e12 w^2`` (1, s, s^2).
    speed_min_radps, speed_max_radps : float
        Operating speed range, rad/s.
    power_max_W : float
        Maximum shaft power, W.
    fuel_lhv_Jpkg : float
        Lower heating value of the fuel, J/kg (turns fuel power into g/s).
    """

    e00: float
    e01: float
    e02: float
    e10: float
    e11: float
    e12: float
    speed_min_radps: float
    speed_max_radps: float
    power_max_W: float
    fuel_lhv_Jpkg: float

    def __post_init__(self) -> None:
        _speed_range(self.speed_min_radps, self.speed_max_radps, "engine")
        positive(self.power_max_W, "engine.power_max_W")
        positive(self.fuel_lhv_Jpkg, "engine.fuel_lhv_Jpkg")

    def fuel_rate_gps(self, speed_radps, P_W):
        """Fuel rate at (speed, shaft power), g/s (numbers, arrays or CasADi expressions)."""
        w = speed_radps
        p_fuel = (self.e00 + self.e01 * w + self.e02 * w**2) + (self.e10 + self.e11 * w + self.e12 * w**2) * P_W
        return p_fuel / self.fuel_lhv_Jpkg * 1e3

    def optimal_speed_radps(self, P_W) -> np.ndarray:
        """The fuel-minimising speed at each power (4.42), clipped to the speed range; where the
        fuel is not convex in speed the cheaper end of the range."""
        P = np.asarray(P_W, dtype=float)
        curv = self.e02 + self.e12 * P
        with np.errstate(divide="ignore", invalid="ignore"):
            w = -(self.e01 + self.e11 * P) / (2 * curv)
        lo, hi = self.speed_min_radps, self.speed_max_radps
        ends = np.where(self.fuel_rate_gps(lo, P) <= self.fuel_rate_gps(hi, P), lo, hi)
        return np.where(curv > 0, np.clip(w, lo, hi), ends)


@dataclasses.dataclass(frozen=True)
class FuelMapEngine:
    """Engine described by a fuel-rate map over (speed, shaft power), as a CasADi interpolant.

    Parameters
    ----------
    speed_radps : sequence of float
        Speed breakpoints, rad/s (strictly increasing).
    power_W : sequence of float
        Shaft-power breakpoints, W (strictly increasing).
    fuel_gps : 2-D array, shape (len(speed_radps), len(power_W))
        Fuel rate at each (speed, power), g/s; NaN where the engine cannot run.
    power_max_W : float, optional
        Maximum shaft power (default: the last power breakpoint).
    """

    speed_radps: tuple
    power_W: tuple
    fuel_gps: tuple
    power_max_W: float | None = None

    def __post_init__(self) -> None:
        w = np.asarray(self.speed_radps, dtype=float)
        p = np.asarray(self.power_W, dtype=float)
        f = np.asarray(self.fuel_gps, dtype=float)
        for label, arr in (("speed_radps", w), ("power_W", p)):
            if arr.ndim != 1 or arr.size < 2 or np.any(np.diff(arr) <= 0):
                raise ParameterError(f"engine.{label} must be at least 2 strictly increasing values")
        if f.shape != (w.size, p.size):
            raise ParameterError(
                f"engine.fuel_gps must have shape (len(speed_radps), len(power_W)) = {(w.size, p.size)}, "
                f"got {f.shape}"
            )
        if np.any(f[np.isfinite(f)] < 0):
            raise ParameterError("engine.fuel_gps must be >= 0")
        object.__setattr__(self, "speed_radps", tuple(w.tolist()))
        object.__setattr__(self, "power_W", tuple(p.tolist()))
        object.__setattr__(self, "fuel_gps", tuple(map(tuple, f.tolist())))
        if self.power_max_W is None:
            object.__setattr__(self, "power_max_W", float(p[-1]))
        # NaN (not runnable) cells become a large fuel rate so that the optimiser avoids them
        big = np.where(np.isfinite(f), f, 1e6)
        object.__setattr__(
            self, "_interp",
            ca.interpolant("engine_fuel_map", "linear", [w, p], big.ravel(order="F").tolist()),
        )

    @property
    def speed_min_radps(self) -> float:
        return self.speed_radps[0]

    @property
    def speed_max_radps(self) -> float:
        return self.speed_radps[-1]

    def fuel_rate_gps(self, speed_radps, P_W):
        """Interpolated fuel rate, g/s (arrays broadcast; the CasADi interpolant underneath)."""
        w, P = np.broadcast_arrays(np.asarray(speed_radps, float), np.asarray(P_W, float))
        out = self._interp(np.vstack([w.ravel(), P.ravel()]))
        return np.asarray(out).reshape(w.shape)

    def optimal_speed_radps(self, P_W, n_speeds: int = 2001) -> np.ndarray:
        """The fuel-minimising speed at each power, on ``n_speeds`` points of the speed range."""
        P = np.atleast_1d(np.asarray(P_W, dtype=float))
        ws = np.linspace(self.speed_min_radps, self.speed_max_radps, n_speeds)
        fuel = self.fuel_rate_gps(ws[:, None], P[None, :])
        return ws[np.argmin(fuel, axis=0)].reshape(np.shape(P_W))


@dataclasses.dataclass(frozen=True)
class AffineFit:
    """Least-squares ``m0 + m1 P`` along an engine's optimal operating line."""

    m0_gps: float
    m1_gpJ: float
    residual_rms_gps: float
    residual_max_gps: float
    line: pd.DataFrame  # P_W, speed_radps, fuel_gps, fit_gps along the line

    def __repr__(self) -> str:
        return (f"AffineFit(m0_gps={self.m0_gps:.4g}, m1_gpJ={self.m1_gpJ:.4g}, "
                f"residual rms {self.residual_rms_gps:.3g} g/s, max {self.residual_max_gps:.3g} g/s)")


def affine_fit(engine, power_min_W: float, power_max_W: float | None = None, n: int = 101) -> AffineFit:
    """Fit ``m_f = m0 + m1 P_ice`` (4.44) to the fuel along the engine's optimal operating line.

    Parameters
    ----------
    engine : WillansEngine or FuelMapEngine
    power_min_W, power_max_W : float
        Power range of the fit, W (default upper end: the engine's maximum power).
    n : int
        Points along the line.
    """
    import pandas as pd

    hi = engine.power_max_W if power_max_W is None else float(power_max_W)
    if not 0 <= power_min_W < hi <= engine.power_max_W + 1e-9:
        raise ParameterError(
            f"fit range [{power_min_W!r}, {power_max_W!r}] W must satisfy 0 <= min < max <= the engine's "
            f"maximum power {engine.power_max_W!r} W"
        )
    P = np.linspace(power_min_W, hi, int(n))
    w = engine.optimal_speed_radps(P)
    fuel = np.asarray(engine.fuel_rate_gps(w, P), dtype=float)
    A = np.vstack([np.ones_like(P), P]).T
    (m0, m1), *_ = np.linalg.lstsq(A, fuel, rcond=None)
    fit = m0 + m1 * P
    res = fuel - fit
    line = pd.DataFrame({"P_W": P, "speed_radps": w, "fuel_gps": fuel, "fit_gps": fit})
    return AffineFit(float(m0), float(m1), float(np.sqrt(np.mean(res**2))), float(np.max(np.abs(res))), line)
