"""The co-states of the general dynamic programme, ``lambda_i = dV_k/dx_i`` along the trajectory
(:func:`costates`), and where they are resolved."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...errors import SolverError
from . import kernels as K
from .backward import Tables
from .forward import Path
from .grid import Grid, state_span

__all__ = ["costates", "KINK"]

#: relative spread of the cost-to-go's slopes around a state above which the co-state is a kink
KINK = 0.02


def costates(ocp, grid: Grid, tables: Tables, path: Path):
    """``dV_k/dx`` along the trajectory and where it is resolved (see :mod:`hevoc.ocp.dp`)."""
    N, nx = ocp.n_steps, ocp.functions.nx
    lam = np.full((nx, N + 1), np.nan)
    ok = np.zeros((nx, N + 1), dtype=bool)
    out = np.empty(4)
    scale = max(1.0, float(np.nanmax(np.abs(np.where(tables.V[0] < K.HALF_BIG, tables.V[0], np.nan)))))
    for k in range(N):
        span = np.array([grid.A[i][k][-1] - grid.A[i][k][0] for i in range(2)])
        floor = 1e-9 * scale / np.maximum(span, 1e-300)
        x1 = path.X[1, k] if nx > 1 else 0.0
        K.gradient_at(tables.V[k], tables.S[k], grid.A[0][k], grid.A[1][k], *grid.inv(k),
                      path.X[0, k], x1, KINK, floor, out)
        lam[:, k] = out[:nx]
        ok[:, k] = out[2:2 + nx] > 0.5
    ok[:, _unresolved_near_edges(ocp, grid, path)] = False
    # at t_f: dphi/dx for a free state (exact) inside its window; a fixed state keeps the last value,
    # and so does one within a cell of its window's edge: the grid cannot tell whether the window
    # binds there (the P2's UDDS window: DP ends 2e-6 inside it, a 500th of a cell, where the NLP's
    # final bound is active with a multiplier of -2073 g; taken as dphi/dx = 0, the unresolved stretch
    # before it was interpolated from -2042 g down to 0 over 400 s, where the co-state is constant;
    # ecocar_thermal's 35 C case: the unresolved last 120 s now hold 19.85 g/K beside the NLP's 20-21.5,
    # where the ramp to 0 fell to 0.7)
    xf = ca.SX.sym("xf", nx)
    dphi = np.asarray(ca.Function("dphi", [xf], [ocp.terminal(xf)[1]])(path.X[:, N])).ravel()
    for i, name in enumerate(ocp.state_names):
        cell = float(np.min(np.diff(grid.A[i][N]))) if grid.A[i].shape[1] > 1 else 0.0
        edge = min(path.X[i, N] - ocp.x_final_lo[i], ocp.x_final_hi[i] - path.X[i, N]) <= max(grid.tol[i], cell)
        if ocp.final_kind[name] == "fixed" or edge:
            lam[i, N], ok[i, N] = lam[i, N - 1], False
        else:
            lam[i, N], ok[i, N] = dphi[i], True
    ok &= np.isfinite(lam)
    for i in range(nx):
        # where the slope is not resolved the grid's value is known to mislead (a kink, the bend
        # before a fixed target, the super-fine grid of the first nodes): the resolved ones around
        # it are interpolated instead (held constant beyond the first and last)
        good = np.flatnonzero(ok[i]) if ok[i].any() else np.flatnonzero(np.isfinite(lam[i]))
        if good.size == 0:
            raise SolverError("dynamic programming: the cost-to-go has no finite slope along the trajectory; "
                              "refine the grid", status="no_costate")
        fill = np.setdiff1d(np.arange(N + 1), good)
        lam[i, fill] = np.interp(fill, good, lam[i, good])
    return lam, ok


#: share of a state's span within which a co-state next to an edge of the feasible set (the band
#: a fixed target can still be reached from, a bound's forced approach) is not resolved
_EDGE_SHARE = 0.1


def _unresolved_near_edges(ocp, grid: Grid, path: Path) -> np.ndarray:
    """``(N + 1,)`` True where no co-state is resolved: within a tenth of a state's span of a grid
    edge the feasible set sets (the cost-to-go bends towards it, e.g. over the closing stretch
    before a fixed target; the continuous problem's co-state need not), within two cells of a
    state bound, where an axis is widened beyond a reachable set narrower than a thousandth of the
    bounds (the first nodes from ``x0``), and, before a fixed final state, over the stretch where the gridded controls
    stay on a bound to the end (a kink along the path)."""
    N, nx = ocp.n_steps, ocp.functions.nx
    span = state_span(ocp)
    out = np.zeros(N + 1, dtype=bool)
    for i in range(nx):
        edges = grid.feasible_edges[i]
        x = path.X[i]
        with np.errstate(invalid="ignore"):
            if edges.size:
                out |= np.any(np.abs(edges - x[None, :]) < _EDGE_SHARE * span[i], axis=0)
            # within two cells of a state bound: the stencil reads the bound's nodes
            cell = np.min(np.diff(grid.A[i], axis=1), axis=1)
            out |= (np.abs(x - grid.lo[i]) < 2 * cell) | (np.abs(grid.hi[i] - x) < 2 * cell)
        # an axis widened beyond a reachable set narrower than a thousandth of the bounds (the
        # first nodes from x0): its lower or upper nodes cannot reach the next node's axis, and
        # the penalty those carry bends the cost-to-go through the interpolation
        out |= grid.widened[i]
    if ocp.fixed_final.any() and path.S.size:
        on_bound = np.all(np.minimum(path.S, 1.0 - path.S) <= 1e-3, axis=0)
        on_bound[-1] = True
        free = np.flatnonzero(~on_bound)
        out[(free[-1] + 1 if free.size else 0) + 1:] = True
    return out
