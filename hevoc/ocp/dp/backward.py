"""The backward recursion of the general dynamic programme (:func:`backward`): the cost-to-go of
every time node on the state grid (:class:`Tables`), from the exact last step back to ``t0``, with
the local refinement of the best candidates and the penalty on infeasible nodes."""

from __future__ import annotations

import dataclasses

import numpy as np

from ...errors import SolverError
from ...numeric import unique_below
from . import kernels as K
from .arcs import Arcs
from .grid import Grid, bound_targets
from .terminal import final_step

__all__ = ["Tables", "backward", "start_value"]


@dataclasses.dataclass
class Tables:
    """The cost-to-go ``V`` ``(N + 1, n0, n1)`` and the nodes at the edge of the feasible set
    ``S`` (penalised, or their best arc reads a penalised node)."""

    V: np.ndarray
    S: np.ndarray

    @property
    def nbytes(self) -> int:
        """Bytes of the two tables (``diagnostics["cost_to_go_bytes"]``)."""
        return int(self.V.nbytes + self.S.nbytes)


def backward(ocp, arcs: Arcs, grid: Grid, bar=None) -> Tables:
    """The cost-to-go of every time node on ``grid``, backwards from the terminal cost.

    ``V_N`` is the terminal cost at the nodes (infeasible outside the final bounds), ``V_{N-1}``
    the exact last step (:func:`~hevoc.ocp.dp.terminal.final_step`); each earlier step takes the
    best candidate of every node against the interpolated ``V_{k+1}``, the arcs that land on the
    bounds and feasible-set edges of ``k + 1`` between two candidates, and (``arcs.refine > 1``)
    the refined positions around the best; then the infeasible nodes are penalised
    (:func:`~hevoc.ocp.dp.kernels.soften`). ``bar`` (a :func:`hevoc.progress.progress` bar) is
    advanced by one per step.

    Returns
    -------
    Tables
        ``V`` and the edge flags ``S``, ``(N + 1, n0, n1)`` each.
    """
    N, nx = ocp.n_steps, arcs.nx
    n0, n1 = grid.shape
    V = np.empty((N + 1, n0, n1))
    S = np.zeros((N + 1, n0, n1), dtype=np.bool_)
    arg = np.empty((n0, n1), dtype=np.int64)
    Y = np.zeros((n0, n1, 2))  # the best arcs' end states
    kappa = penalty_floor(ocp, arcs)
    XN = grid.nodes(N)[:, :nx]
    V[N] = arcs.phi(XN).reshape(n0, n1)
    S[N] = grid.outside(N)
    V[N][S[N]] = K.BIG
    amap = grid.active_index(arcs.passive)
    act0, act1 = grid.active_flags(arcs.passive)
    DX, COST = arcs.grid(N - 1, grid.active_nodes(N - 1, arcs.passive))
    V[N - 1] = final_step(ocp, arcs, grid, grid.nodes(N - 1)[:, :nx], DX[amap], COST[amap]).total.reshape(n0, n1)
    P = np.zeros((n0, n1), dtype=np.bool_)  # penalised or penalty-derived nodes of the step after
    _close(V, S, P, grid, N - 1, kappa)
    if bar is not None:
        bar.update()
    for k in range(N - 2, -1, -1):
        Xa = grid.active_nodes(k, arcs.passive)
        ts, tv = bound_targets(grid, nx, k + 1)
        nxt = (grid.A[0][k + 1], grid.A[1][k + 1], *grid.inv(k + 1), V[k + 1], grid.lo[:, k + 1],
               grid.hi[:, k + 1], grid.tol)
        if act0 and n1 == 1:  # one state: the arcs of the distinct feasible candidates only
            DXu, COSTu, cols, umap = arcs.grid_distinct(k, Xa)
            K.backward_step_1d(grid.A[0][k], cols, umap, DXu, COSTu, arcs.line, grid.A[0][k + 1], nxt[2], V[k + 1],
                               *nxt[5:], ts, tv, V[k], Y, arg)
        elif act0:
            DX, COST = arcs.grid(k, Xa)
            K.backward_step(grid.A[0][k], grid.A[1][k], act0, act1, DX, COST, arcs.line, *nxt, ts, tv, V[k], Y, arg)
        else:  # the same, loops ordered for a passive first state
            DX, COST = arcs.grid(k, Xa)
            K.backward_step_passive0(grid.A[0][k], grid.A[1][k], act1, DX, COST, arcs.line, *nxt, ts, tv, V[k], Y, arg)
        if arcs.refine > 1 and arcs.refine_minima > 1:  # around the best of each of the best lines
            best = np.empty((n0 * n1, arcs.refine_minima), dtype=np.int64)
            if act0 and n1 == 1:
                K.line_minima(grid.A[0][k], grid.A[1][k], act0, act1, umap, DXu, COSTu, arcs.line, *nxt, best)
            else:
                K.line_minima(grid.A[0][k], grid.A[1][k], act0, act1, arcs.all_columns, DX, COST, arcs.line, *nxt,
                            best)
            # every minimum's segment in one evaluation and one call: 0.1 ms of numpy and Python per
            # step and minimum (the P2's 1,370 UDDS steps x 10 minima: 14.3 s of a 24 s recursion)
            DXr, COSTr = _refined_arcs(arcs, grid, k, Xa, amap, best)
            K.backward_rows(grid.A[0][k], grid.A[1][k], DXr, COSTr, best.shape[1], *nxt, ts, tv, V[k], Y)
        elif arcs.refine > 1:
            DXr, COSTr = _refined_arcs(arcs, grid, k, Xa, amap, arg.reshape(-1, 1))
            K.backward_rows(grid.A[0][k], grid.A[1][k], DXr, COSTr, 1, *nxt, ts, tv, V[k], Y)
        P_k = np.empty_like(P)
        K.edge_weights(Y, V[k], grid.A[0][k + 1], grid.A[1][k + 1], *grid.inv(k + 1), P, S[k + 1], P_k, S[k])
        P = P_k
        _close(V, S, P, grid, k, kappa)
        if bar is not None:
            bar.update()
    return Tables(V, S)


def _refined_arcs(arcs: Arcs, grid: Grid, k: int, Xa, amap, arg):
    """The arcs of the refined positions between the line neighbours of each node's best
    candidates ``arg`` (``(P, M)``, -1: none): ``(DX (P, M W, 2), COST (P, M W))``, the ``M``
    segments of a node one after the other (:func:`~hevoc.ocp.dp.kernels.backward_rows`),
    evaluated once per distinct (active node, candidate): nodes along a passive axis share them."""
    P, M = arg.shape
    key = amap[:, None] * arcs.C + np.maximum(arg, 0)
    pairs, inverse = unique_below(key.ravel(), Xa.shape[0] * arcs.C)  # numpy.unique's, without its sort
    a, c = pairs // arcs.C, pairs % arcs.C
    seg = arcs.segment(c)
    DXr, COSTr = arcs.block(k, Xa[a], seg)
    W = seg.shape[1]
    DXr, COSTr = DXr[inverse].reshape(P, M, W, 2), COSTr[inverse].reshape(P, M, W)
    COSTr[arg < 0] = K.BIG
    return np.ascontiguousarray(DXr.reshape(P, M * W, 2)), np.ascontiguousarray(COSTr.reshape(P, M * W))


#: steps sampled for :func:`penalty_floor`
_FLOOR_STEPS = 60


def penalty_floor(ocp, arcs: Arcs) -> np.ndarray:
    """The least slope of the infeasible nodes' penalty per state axis: ten times the steepest
    exchange rate of cost for state among the candidates at ``x0`` (per sampled step, the
    least-squares slope of the feasible candidates' cost against their increment of the state).

    :func:`~hevoc.ocp.dp.kernels.soften` makes the penalty ten times the cost-to-go's steepest slope
    and spread; where the cost-to-go is flat (an end of the horizon that costs nothing, a car
    driving electrically and braking to rest) that is zero, a penalised node then costs no more
    than a feasible one, the best arcs read them and every node ends flagged as an edge. The
    exchange rate is the slope the cost-to-go takes as soon as it costs anything (a co-state's
    magnitude), so the floor keeps the penalty steep from the first step."""
    n = ocp.n_steps
    out = np.zeros(2)
    for k in np.unique(np.linspace(0, n - 1, min(n, _FLOOR_STEPS)).astype(int)):
        DX, COST = arcs.grid(int(k), ocp.x0[None, :])
        ok = COST[0] < K.HALF_BIG
        if ok.sum() < 3:
            continue
        c = COST[0, ok] - COST[0, ok].mean()
        for i in range(arcs.nx):
            d = DX[0, ok, i] - DX[0, ok, i].mean()
            den = float(np.dot(d, d))
            if den > 0:
                out[i] = max(out[i], 10.0 * abs(float(np.dot(d, c))) / den)
    return out


def _close(V, S, P, grid: Grid, k: int, kappa) -> None:
    """Nodes outside the bounds of time node ``k`` infeasible (explicit grids), then the
    penalty of :func:`~hevoc.ocp.dp.kernels.soften` (penalised nodes flagged in ``S`` and ``P``)."""
    V[k][grid.outside(k)] = K.BIG
    bad = V[k] >= K.HALF_BIG
    K.soften(V[k], P, grid.A[0][k], grid.A[1][k], kappa)
    S[k] |= bad


def start_value(ocp, grid: Grid, tables: Tables) -> float:
    """The cost-to-go at ``x0`` (``V_0``, cost units).

    Raises
    ------
    SolverError
        ``status="infeasible_on_grid"``: it is infeasible there, or reads penalised nodes.
    """
    x1 = float(ocp.x0[1]) if ocp.functions.nx > 1 else 0.0
    v, edge = K.value_start(tables.V[0], tables.S[0], grid.A[0][0], grid.A[1][0], *grid.inv(0), float(ocp.x0[0]), x1)
    if v >= K.HALF_BIG or edge > 0.5:
        raise SolverError(
            f"dynamic programming found no feasible trajectory from {dict(zip(ocp.state_names, ocp.x0.tolist()))} "
            f"on the grid {dict(zip(ocp.state_names, grid.shape))} (the cost-to-go is infeasible or penalised "
            "there); refine the grid or check the bounds and the final condition", status="infeasible_on_grid")
    return float(v)
