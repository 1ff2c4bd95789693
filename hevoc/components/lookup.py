"""Lookup tables as plain CasADi SX arithmetic: 1-D and 2-D (multi)linear, and a smooth variant.

The component maps of the parallel hybrid (engine fuel, machine efficiency, torque curves,
battery tables) are MATLAB ``griddedInterpolant`` lookups in the data's source: linear
interpolation, and linear extrapolation beyond the breakpoints unless the data says
``nearest`` (the query clamped to the breakpoint range). :class:`Table1D` and
:class:`Table2D` write them as SX expressions of the query:

- :meth:`Table1D.__call__` / :meth:`Table2D.__call__` are **exact**: the hat weights of the grid
  cell that holds the query (the end cell beyond either end), ``(1 - t) v_c + t v_{c+1}`` per
  axis, the formula ``griddedInterpolant`` evaluates (equal to round-off);
- :meth:`Table1D.smooth` / :meth:`Table2D.smooth` are the same piecewise-linear function in the
  ReLU basis ``1, x - x_0, max(0, x - x_1), ..., max(0, x - x_{n-2})`` (linear extrapolation is
  built in) with every kink rounded, ``max(0, z) -> (z + sqrt(z^2 + delta^2)) / 2``: twice
  differentiable, for an NLP; it departs from the linear map by at most ``delta / 2`` times the
  change of slope at a kink, and :meth:`Table1D.deviation` / :meth:`Table2D.deviation` measure it.

Why not a CasADi ``interpolant``: an interpolant is a call node, which the numpy and numba
translations of a model's Functions (:mod:`hevoc.numeric`, used by DP, PMP and ECMS) do not
evaluate; the SX form keeps one model for every method. :meth:`Table1D.interpolant` and
:meth:`Table2D.interpolant` give the CasADi interpolant of the same data (``linear``, which
extrapolates linearly; the clamp applied before it where the table says so) to check against.

Examples
--------
>>> import casadi as ca
>>> t = Table1D("demo", [0.0, 1.0, 3.0], [0.0, 2.0, 3.0])
>>> x = ca.SX.sym("x")
>>> f = ca.Function("f", [x], [t(x)])
>>> [float(f(v)) for v in (-1.0, 0.5, 2.0, 5.0)]  # linear extrapolation at both ends
[-2.0, 1.0, 2.5, 4.0]
>>> c = Table1D("demo", [0.0, 1.0, 3.0], [0.0, 2.0, 3.0], extrapolation="clamp")
>>> [float(ca.Function("g", [x], [c(x)])(v)) for v in (-1.0, 5.0)]
[0.0, 3.0]
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import ParameterError

__all__ = ["Table1D", "Table2D", "EXTRAPOLATIONS"]

#: how a table continues beyond its breakpoints: the end cell's linear formula, or the end value
EXTRAPOLATIONS = ("linear", "clamp")


def _axis(values, what: str) -> np.ndarray:
    a = np.asarray(values, dtype=float).ravel()
    if a.size < 2 or not np.all(np.isfinite(a)) or np.any(np.diff(a) <= 0):
        raise ParameterError(f"{what}: need at least 2 finite, strictly increasing breakpoints, got {values!r}")
    return a


def _extrapolation(value, what: str) -> str:
    if value not in EXTRAPOLATIONS:
        raise ParameterError(f"{what}: extrapolation {value!r} is not one of {', '.join(EXTRAPOLATIONS)}")
    return value


def _clamp(x, bp: np.ndarray):
    return ca.fmin(ca.fmax(x, float(bp[0])), float(bp[-1]))


def _hat_weights(x, bp: np.ndarray) -> list:
    """Weights of every breakpoint at ``x`` (SX): ``1 - t`` and ``t`` on the two nodes of the cell
    holding ``x`` (the first cell below ``bp[1]``, the last from ``bp[-2]`` on), 0 elsewhere."""
    n = bp.size
    w = [ca.SX(0.0) for _ in range(n)]
    for c in range(n - 1):
        ind = ca.SX(1.0)
        if c > 0:
            ind = ind * (x >= float(bp[c]))
        if c < n - 2:
            ind = ind * (x < float(bp[c + 1]))
        t = (x - float(bp[c])) / float(bp[c + 1] - bp[c])
        w[c] = w[c] + ind * (1.0 - t)
        w[c + 1] = w[c + 1] + ind * t
    return w


def _soft_relu(z, delta: float):
    if delta == 0.0:
        return ca.fmax(z, 0.0)
    return 0.5 * (z + ca.sqrt(z * z + delta * delta))


def _relu_basis(x, bp: np.ndarray, delta: float) -> list:
    """``[1, x - bp[0], r(x - bp[1]), ..., r(x - bp[-2])]``, ``r`` the (rounded) ReLU."""
    return [ca.SX(1.0), x - float(bp[0])] + [_soft_relu(x - float(b), delta) for b in bp[1:-1]]


def _relu_coefficients(bp: np.ndarray) -> np.ndarray:
    """The matrix ``D`` (n x n) with ``D @ v`` the ReLU-basis coefficients of the piecewise-linear
    interpolant of the values ``v`` at ``bp``: value at ``bp[0]``, first slope, changes of slope."""
    n = bp.size
    D = np.zeros((n, n))
    d = np.diff(bp)
    slope = np.zeros((n - 1, n))
    for k in range(n - 1):
        slope[k, k], slope[k, k + 1] = -1.0 / d[k], 1.0 / d[k]
    D[0, 0] = 1.0
    D[1] = slope[0]
    for k in range(1, n - 1):
        D[k + 1] = slope[k] - slope[k - 1]
    return D


def _smooth_clamp(x, bp: np.ndarray, delta: float):
    return float(bp[0]) + _soft_relu(x - float(bp[0]), delta) - _soft_relu(x - float(bp[-1]), delta)


def _width(value, axis: np.ndarray, what: str) -> float:
    """Rounding width of an axis: ``value`` as a fraction of its smallest breakpoint spacing."""
    f = float(value)
    if not 0.0 <= f <= 0.5:
        raise ParameterError(f"{what}: the smoothing is a fraction of the smallest breakpoint spacing in "
                             f"[0, 0.5], got {value!r}")
    return f * float(np.min(np.diff(axis)))


@dataclasses.dataclass(frozen=True)
class Table1D:
    """A 1-D table ``v(x)``, linear between breakpoints.

    Parameters
    ----------
    name : str
        Label (of the CasADi interpolant, and in error messages).
    breakpoints : sequence of float
        Strictly increasing.
    values : sequence of float
        One per breakpoint.
    extrapolation : {"linear", "clamp"}
        Beyond the ends: the end cell's line (``linear``), or the end value (``clamp``, MATLAB's
        ``nearest``).
    """

    name: str
    breakpoints: tuple
    values: tuple
    extrapolation: str = "linear"

    def __post_init__(self) -> None:
        bp = _axis(self.breakpoints, f"table '{self.name}' breakpoints")
        v = np.asarray(self.values, dtype=float).ravel()
        if v.shape != bp.shape or not np.all(np.isfinite(v)):
            raise ParameterError(f"table '{self.name}': need {bp.size} finite values (one per breakpoint), got {v.size}")
        object.__setattr__(self, "breakpoints", tuple(bp.tolist()))
        object.__setattr__(self, "values", tuple(v.tolist()))
        _extrapolation(self.extrapolation, f"table '{self.name}'")

    @property
    def bp(self) -> np.ndarray:
        return np.array(self.breakpoints)

    def __call__(self, x):
        """The exact lookup at ``x`` (an SX expression or a number; returns SX)."""
        bp, v = self.bp, np.array(self.values)
        x = _clamp(x, bp) if self.extrapolation == "clamp" else x
        return sum((float(vi) * wi for vi, wi in zip(v, _hat_weights(x, bp))), ca.SX(0.0))

    def smooth(self, x, smoothing: float = 0.1):
        """The lookup with every kink rounded over ``smoothing`` times the smallest spacing (SX)."""
        bp = self.bp
        delta = _width(smoothing, bp, f"table '{self.name}'")
        x = _smooth_clamp(x, bp, delta) if self.extrapolation == "clamp" else x
        a = _relu_coefficients(bp) @ np.array(self.values)
        return sum((float(ai) * phi for ai, phi in zip(a, _relu_basis(x, bp, delta))), ca.SX(0.0))

    def interpolant(self) -> ca.Function:
        """The CasADi ``linear`` interpolant of the same data (the clamp applied before it)."""
        f = ca.interpolant(self.name, "linear", [list(self.breakpoints)], list(self.values))
        if self.extrapolation == "linear":
            return f
        x = ca.MX.sym("x")
        return ca.Function(self.name + "_clamped", [x], [f(ca.fmin(ca.fmax(x, self.breakpoints[0]),
                                                                   self.breakpoints[-1]))])

    def deviation(self, smoothing: float = 0.1, samples: int = 2001) -> float:
        """Largest ``|smooth - exact|`` on ``samples`` points over the breakpoints and one cell
        beyond each end."""
        memo = self.__dict__.setdefault("_deviations", {})  # a table is immutable: computed once per setting
        if (smoothing, samples) not in memo:
            memo[(smoothing, samples)] = self._deviation(smoothing, samples)
        return memo[(smoothing, samples)]

    def _deviation(self, smoothing: float, samples: int) -> float:
        bp = self.bp
        x = ca.SX.sym("x")
        f = ca.Function("dev", [x], [self.smooth(x, smoothing) - self(x)])
        pts = np.linspace(bp[0] - (bp[1] - bp[0]), bp[-1] + (bp[-1] - bp[-2]), samples)
        return float(np.max(np.abs(np.asarray(f.map(samples)(pts.reshape(1, -1))))))


@dataclasses.dataclass(frozen=True)
class Table2D:
    """A 2-D table ``v(x, y)``, bilinear in each grid cell (``values[i][j]`` at ``(x_i, y_j)``).

    Parameters
    ----------
    name : str
    x_breakpoints, y_breakpoints : sequence of float
        Strictly increasing.
    values : nested sequence, shape (nx, ny)
    extrapolation : {"linear", "clamp"}
        For both axes.
    """

    name: str
    x_breakpoints: tuple
    y_breakpoints: tuple
    values: tuple
    extrapolation: str = "linear"

    def __post_init__(self) -> None:
        bx = _axis(self.x_breakpoints, f"table '{self.name}' first-axis breakpoints")
        by = _axis(self.y_breakpoints, f"table '{self.name}' second-axis breakpoints")
        v = np.asarray(self.values, dtype=float)
        if v.shape != (bx.size, by.size) or not np.all(np.isfinite(v)):
            raise ParameterError(f"table '{self.name}': need finite values of shape ({bx.size}, {by.size}), "
                                 f"got shape {v.shape}")
        object.__setattr__(self, "x_breakpoints", tuple(bx.tolist()))
        object.__setattr__(self, "y_breakpoints", tuple(by.tolist()))
        object.__setattr__(self, "values", tuple(tuple(r) for r in v.tolist()))
        _extrapolation(self.extrapolation, f"table '{self.name}'")

    @property
    def array(self) -> np.ndarray:
        return np.array(self.values)

    def __call__(self, x, y):
        """The exact bilinear lookup at ``(x, y)`` (SX)."""
        bx, by, V = np.array(self.x_breakpoints), np.array(self.y_breakpoints), self.array
        if self.extrapolation == "clamp":
            x, y = _clamp(x, bx), _clamp(y, by)
        wx, wy = _hat_weights(x, bx), _hat_weights(y, by)
        out = ca.SX(0.0)
        for i in range(bx.size):
            row = sum((float(V[i, j]) * wy[j] for j in range(by.size) if V[i, j] != 0.0), ca.SX(0.0))
            out = out + wx[i] * row
        return out

    def smooth(self, x, y, smoothing: float = 0.1):
        """The lookup with the kinks of both axes rounded (see :meth:`Table1D.smooth`; SX)."""
        bx, by = np.array(self.x_breakpoints), np.array(self.y_breakpoints)
        dx = _width(smoothing, bx, f"table '{self.name}'")
        dy = _width(smoothing, by, f"table '{self.name}'")
        if self.extrapolation == "clamp":
            x, y = _smooth_clamp(x, bx, dx), _smooth_clamp(y, by, dy)
        A = _relu_coefficients(bx) @ self.array @ _relu_coefficients(by).T
        px, py = _relu_basis(x, bx, dx), _relu_basis(y, by, dy)
        out = ca.SX(0.0)
        for i in range(bx.size):
            out = out + px[i] * sum((float(A[i, j]) * py[j] for j in range(by.size)), ca.SX(0.0))
        return out

    def interpolant(self) -> ca.Function:
        """The CasADi ``linear`` interpolant of the same data (the clamp applied before it)."""
        f = ca.interpolant(self.name, "linear", [list(self.x_breakpoints), list(self.y_breakpoints)],
                           self.array.ravel(order="F").tolist())
        if self.extrapolation == "linear":
            return f
        x, y = ca.MX.sym("x"), ca.MX.sym("y")
        bx, by = self.x_breakpoints, self.y_breakpoints
        return ca.Function(self.name + "_clamped", [x, y],
                           [f(ca.vertcat(ca.fmin(ca.fmax(x, bx[0]), bx[-1]), ca.fmin(ca.fmax(y, by[0]), by[-1])))])

    def deviation(self, smoothing: float = 0.1, samples: int = 201) -> float:
        """Largest ``|smooth - exact|`` on a ``samples`` x ``samples`` grid over the breakpoints and
        one cell beyond each end."""
        memo = self.__dict__.setdefault("_deviations", {})  # a table is immutable: computed once per setting
        if (smoothing, samples) not in memo:
            memo[(smoothing, samples)] = self._deviation(smoothing, samples)
        return memo[(smoothing, samples)]

    def _deviation(self, smoothing: float, samples: int) -> float:
        bx, by = np.array(self.x_breakpoints), np.array(self.y_breakpoints)
        x, y = ca.SX.sym("x"), ca.SX.sym("y")
        f = ca.Function("dev", [x, y], [self.smooth(x, y, smoothing) - self(x, y)])
        gx = np.linspace(bx[0] - (bx[1] - bx[0]), bx[-1] + (bx[-1] - bx[-2]), samples)
        gy = np.linspace(by[0] - (by[1] - by[0]), by[-1] + (by[-1] - by[-2]), samples)
        X, Y = np.meshgrid(gx, gy, indexing="ij")
        vals = f.map(X.size)(X.reshape(1, -1), Y.reshape(1, -1))
        return float(np.max(np.abs(np.asarray(vals))))
