"""The end of the horizon: the terminal cost-to-go, and for a fixed final SOE the exact landing
(the last backward step, and the last control of the forward pass)."""

from __future__ import annotations

import numpy as np

from ..errors import SolverError
from ..numeric import illinois
from ..problem import row
from .loops import BIG
from .model import step

__all__ = ["terminal_cost_to_go", "final_step", "LANDING_POINTS"]

#: points of the fine control grid the separable landing inverts the SOE increment on
LANDING_POINTS = 4001


def terminal_cost_to_go(problem, grid, arcs, n_controls: int, V: np.ndarray, soft: np.ndarray) -> int:
    """Fill the last rows of the cost-to-go ``V`` and of its penalty mask ``soft``
    (:meth:`Grid.soften <hevoc.dp.grid.Grid.soften>`); return the step the backward recursion
    starts from (``V[k]`` for ``k`` below it is still to be computed).

    Free final SOE: ``V[N] = phi`` on the grid. Fixed final SOE: ``V[N]`` is zero at the grid point
    nearest the target and infeasible elsewhere, and ``V[N - 1]`` is the exact landing: from every
    grid state, the control that ends exactly on the target, found by inverting the (monotone)
    SOE increment of the last step on a fine control grid (``arcs``, the problem's
    :class:`~hevoc.dp.arcs.ArcEvaluator`, evaluates it), so ``V[N - 1]`` is exact where the target
    is reachable and infeasible elsewhere.
    """
    N = problem.n_steps
    if problem.formulation.final_soe != "fixed":
        V[N] = np.asarray(problem.mapped("terminal", grid.n)(row(grid.nodes))).ravel()
        V[N] = np.where(np.isfinite(V[N]), V[N], BIG)
        soft[N] = grid.soften(V[N])
        return N
    target, last, zg = problem.zeta_initial, N - 1, grid.nodes
    V[N] = BIG
    V[N][grid.nearest(target)] = 0.0
    lo = problem.P_lo_W[last]
    if arcs.state_independent:  # one set of arcs for every state: a fine control grid is cheap
        # np.union1d (sorted distinct values) as np.unique computes it, without its import of numpy.ma
        Uf = np.sort(np.concatenate([np.linspace(lo, problem.P_hi_W[last], LANDING_POINTS),
                                     np.linspace(lo, problem.P_hi_nobrake_W[last], LANDING_POINTS)]))
        Uf = Uf[np.concatenate([[True], Uf[1:] != Uf[:-1]])]
        d, c = arcs.landing_arcs(last, Uf)
        good = c < BIG / 2
        d, c = d[good], c[good]
        need = target - zg
        order = np.argsort(d)
        ok = (need >= d.min() - 1e-15) & (need <= d.max() + 1e-15)
        V[last] = np.where(ok, np.interp(need, d[order], c[order]), BIG)
    else:
        d, c = arcs.landing_arcs(last, np.linspace(lo, problem.P_hi_W[last], 4 * n_controls))
        V[last] = BIG
        for i in range(grid.n):
            good = c[i] < BIG / 2
            if good.sum() >= 2:
                di, ci = d[i][good], c[i][good]
                order = np.argsort(di)
                need = target - zg[i]
                if di.min() - 1e-15 <= need <= di.max() + 1e-15:
                    V[last, i] = np.interp(need, di[order], ci[order])
    soft[last] = grid.soften(V[last])
    soft[N] = True
    soft[N][grid.nearest(target)] = False
    return last


def final_step(problem, z: float):
    """The last step of a fixed final SOE from the state ``z``: the control that ends exactly on
    the target (regula falsi on the model) and the final SOE it reaches, ``(P, zeta_N)``."""
    k = problem.n_steps - 1
    P = _land(problem, z, problem.zeta_initial, k)
    return P, step(problem, k, z, P)


def _land(problem, z, target, k):
    """The control of step k that ends exactly on ``target`` from ``z`` (regula falsi on the model)."""
    lo, hi = problem.P_lo_W[k], problem.P_hi_W[k]
    e_lo, e_hi = step(problem, k, z, lo), step(problem, k, z, hi)  # the SOE falls as P rises: e_lo >= e_hi
    if not e_hi - 1e-12 <= target <= e_lo + 1e-12:
        raise SolverError(
            f"dynamic programming: the final SOE target {target} is out of reach in the last step "
            f"from zeta = {z:.6f} (reachable [{e_hi:.6f}, {e_lo:.6f}]); refine grid_soe",
            status="infeasible_landing",
        )
    if e_lo <= target:  # at the top of the reach (within its tolerance): the lowest power
        return float(lo)
    if e_hi >= target:
        return float(hi)
    # Illinois regula falsi on the SOE reached (smooth and monotone in P): about eight model steps
    # where sixty bisections took 20 ms of a command-line solve; to a residual of 1e-15 in SOE or a
    # bracket of 1e-9 W, as exact as the bisection's 2**-60 of the interval for the landing
    P, _, _ = illinois(lambda x: step(problem, k, z, x) - target, float(lo), float(hi), e_lo - target, e_hi - target,
                       1e-15, 1e-9, budget=80)
    return P
