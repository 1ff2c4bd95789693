"""DynaProg's own recursion on a fixed state grid, as one setting of the general DP
(:func:`solve_dynaprog`): "the data's own grid" of the P2 example (issue 16).

The published example's DP (DynaProg 1.7.1, ``../shared/p2/MODEL.md`` section 10; its plain-numpy
restatement ``tools/p2_reference.py``): one state on fixed nodes (the data's 0.4:0.001:0.7), the
terminal cost 0 at the nodes within the final window and ``MY_INF = 1e6`` elsewhere, interpolated
linearly between the nodes like every cost-to-go; an arc that is infeasible (a path constraint,
or an end state off the grid) costs ``MY_INF`` *instead of* its cost plus the cost-to-go; the
forward pass chooses at the actual state against the interpolated cost-to-go (ties: the first
candidate in hevoc's order). No landing on the bounds, no reachable set, no penalty slope: the
"rift" the interpolated ``MY_INF`` makes next to infeasible nodes is DynaProg's, and so is the
optimum it finds (368.065 g on UDDS against the 350.749 g of :func:`~hevoc.ocp.dp.solve_dp` on
the same grids).

The arcs are the general DP's (:class:`~hevoc.ocp.dp.arcs.Arcs`, the model's own Functions;
with the split backend the state-free part once per candidate).
"""

from __future__ import annotations

import time

import numpy as np

from ...errors import ParameterError, SolverError
from ..solution import build_ocp_solution
from . import kernels as K
from .arcs import Arcs

__all__ = ["solve_dynaprog", "MY_INF"]

#: DynaProg's cost of an infeasible arc or final state
MY_INF = 1e6


def solve_dynaprog(ocp, nodes, *, control_points=21, backend: str = "auto"):
    """DynaProg's recursion on the fixed state ``nodes`` (module docstring).

    Parameters
    ----------
    ocp : hevoc.ocp.OCP
        One state, a final window (``mode="window"``).
    nodes : array
        Increasing state nodes, the same at every time node (the data's SOC grid).
    control_points : int
        Candidate values of the gridded control (both bounds included).
    backend : {"auto", "split", "compiled", "numpy"}
        The evaluation of the arcs (:func:`~hevoc.ocp.dp.solve_dp`).

    Returns
    -------
    Solution
        ``method="dp"``, ``diagnostics``: ``recursion`` ("dynaprog"), ``cost_to_go`` (``V_0(x0)``,
        interpolated), ``grid`` (nodes), ``backend``, ``solve_s``.

    Raises
    ------
    ParameterError
        More than one state, a fixed final state, nodes not increasing or not holding ``x0``.
    SolverError
        The forward pass meets a step whose every candidate costs ``MY_INF``.
    """
    t0 = time.perf_counter()
    fn = ocp.functions
    if fn.nx != 1:
        raise ParameterError(f"solve_dynaprog: one state only; this problem has {fn.nx}")
    if ocp.final_kind[ocp.state_names[0]] == "fixed":
        raise ParameterError("solve_dynaprog: DynaProg's example ends in a final window; give mode='window' "
                             "(a fixed final state is solve_dp's landing)")
    grid = np.asarray(nodes, dtype=float).ravel()
    if grid.size < 2 or np.any(np.diff(grid) <= 0) or not grid[0] <= ocp.x0[0] <= grid[-1]:
        raise ParameterError(f"solve_dynaprog: nodes must increase and hold x0 = {ocp.x0[0]}, got {nodes!r}")
    arcs = Arcs(ocp, (int(control_points),) * len(fn.gridded), 1, backend, 1)
    N = ocp.n_steps
    lo, hi = float(ocp.x_final_lo[0]), float(ocp.x_final_hi[0])
    V = np.empty((N + 1, grid.size))
    V[N] = np.where((grid >= lo) & (grid <= hi), 0.0, MY_INF)
    X = grid[:, None]
    for k in range(N - 1, -1, -1):
        DXu, COSTu, cols, _umap = arcs.grid_distinct(k, X)
        if cols.size == 0:
            V[k] = MY_INF
            continue
        V[k] = _scores(grid, grid, DXu[:, :cols.size, 0], COSTu[:, :cols.size], V[k + 1]).min(axis=1)
    x = np.empty(N + 1)
    x[0] = ocp.x0[0]
    U, D = np.empty((fn.nu, N)), np.empty((fn.nd, N))
    for k in range(N):
        DX, COST = arcs.grid(k, x[k:k + 1, None])
        c = _scores(grid, x[k:k + 1], DX[:, :, 0], COST, V[k + 1])[0]
        j = int(np.argmin(c))
        if c[j] >= MY_INF:
            raise SolverError(f"DynaProg's recursion: every candidate of step {k} costs MY_INF from "
                              f"{x[k]:.9f}", status="infeasible_forward")
        dx, _cost, _fuel, u = arcs.rows(k, x[k:k + 1, None], arcs.S[j:j + 1], arcs.D[j:j + 1])
        x[k + 1] = x[k] + dx[0, 0]
        U[:, k], D[:, k] = u[0], arcs.D[j]
    v0 = float(np.interp(ocp.x0[0], grid, V[0]))
    return build_ocp_solution(ocp, "dp", x[None, :], U, D, np.full((1, N + 1), np.nan), status="optimal_on_grid",
                              success=True, iterations=0, solve_s=time.perf_counter() - t0,
                              diagnostics={"recursion": "dynaprog", "cost_to_go": v0, "grid": int(grid.size),
                                           "backend": arcs.backend, "solve_s": time.perf_counter() - t0})


def _scores(grid, x, dx, cost, Vn):
    """``cost + interp(V_{k+1})`` of every arc from the states ``x`` ``(P,)`` (increments ``dx``,
    costs ``cost`` ``(P, C)``), ``MY_INF`` where the arc is infeasible or ends off the grid."""
    xn = x[:, None] + dx
    bad = (cost >= K.HALF_BIG) | (xn > grid[-1]) | (xn < grid[0])
    return np.where(bad, MY_INF, cost + np.interp(xn, grid, Vn))
