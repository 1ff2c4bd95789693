"""The SOE grid of the one-state dynamic programme and the penalty on its infeasible nodes."""

from __future__ import annotations

import numpy as np

from .loops import BIG, value_at

__all__ = ["Grid"]


class Grid:
    """``n`` SOE points spanning exactly ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : float
        The SOE bounds.
    n : int
        Grid points (>= 3).

    Attributes
    ----------
    nodes : ndarray
        The ``n`` grid points.
    step : float
        The spacing, ``(hi - lo) / (n - 1)``.

    Examples
    --------
    >>> g = Grid(0.3, 0.4, 11)
    >>> g.n, round(g.step, 12), g.nearest(0.3449)
    (11, 0.01, 4)
    """

    def __init__(self, lo: float, hi: float, n: int) -> None:
        self.lo, self.hi, self.n = lo, hi, int(n)
        self.nodes = np.linspace(lo, hi, self.n)
        self.step = (hi - lo) / (self.n - 1)

    def nearest(self, z: float) -> int:
        """Index of the grid point nearest to ``z``."""
        return int(np.argmin(np.abs(self.nodes - z)))

    def cells(self, zeta: np.ndarray) -> np.ndarray:
        """Index ``j`` of the cell ``[nodes[j], nodes[j + 1]]`` that holds each state of ``zeta``
        (clipped into the grid)."""
        return np.clip(np.floor((zeta - self.lo) / self.step).astype(int), 0, self.n - 2)

    def value(self, V: np.ndarray, z: float) -> float:
        """The grid values ``V`` linearly interpolated at ``z`` (BIG outside the grid or next to
        an infeasible node)."""
        return value_at(V, self.lo, self.step, z)

    def soften(self, Vk: np.ndarray) -> np.ndarray:
        """Replace the infeasible nodes of ``Vk`` (in place) by a steep linear penalty from the
        nearest feasible node.

        On a grid, a feasible set whose edge falls between two nodes loses a node each time an
        arc shifts it by a fraction of a cell, if an interpolation next to an infeasible node is
        infeasible; over a long cycle the feasible band erodes away. Instead the infeasible nodes
        carry ``V_edge + kappa |zeta - zeta_edge|``, with ``kappa`` ten times the steepest slope of
        the feasible cost-to-go: entering that region costs ten times more than any SOE is worth,
        so trajectories avoid it, while the bias of the one cell at the edge stays small;
        interpolation stays defined, and the forward pass still refuses arcs that leave the SOE
        bounds.

        Returns
        -------
        ndarray of bool
            The penalised nodes (excluded from the co-state estimate).

        Examples
        --------
        >>> g = Grid(0.0, 1.0, 5)
        >>> V = np.array([BIG, 1.0, 2.0, BIG, BIG])
        >>> g.soften(V).tolist(), V.tolist()
        ([True, False, False, True, True], [11.0, 1.0, 2.0, 12.0, 22.0])
        """
        zg = self.nodes
        bad = Vk >= BIG / 2
        if not bad.any():
            return bad
        good = np.flatnonzero(~bad)
        if good.size == 0:
            return bad
        dzg = zg[1] - zg[0]
        adjacent = np.flatnonzero(np.diff(good) == 1)
        slope = np.abs(np.diff(Vk[good])[adjacent]) / dzg if adjacent.size else np.zeros(1)
        spread = float(Vk[good].max() - Vk[good].min())
        kappa = 10.0 * max(float(slope.max()), spread / (zg[-1] - zg[0]), 1.0)
        pos = np.searchsorted(good, np.arange(Vk.size))
        left = good[np.clip(pos - 1, 0, good.size - 1)]
        right = good[np.clip(pos, 0, good.size - 1)]
        nearest = np.where(np.abs(zg - zg[left]) <= np.abs(zg - zg[right]), left, right)
        Vk[bad] = Vk[nearest[bad]] + kappa * np.abs(zg[bad] - zg[nearest[bad]])
        return bad
