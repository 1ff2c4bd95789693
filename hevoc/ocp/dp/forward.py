"""The forward pass of the general dynamic programme on the model (:func:`forward`): from ``x0``,
each step's candidates at the actual state chosen against the stored cost-to-go, refined between
the neighbours of the choice, with the arcs that land on a bound; the last step lands exactly."""

from __future__ import annotations

import dataclasses

import numpy as np

from ...errors import SolverError
from . import kernels as K
from .arcs import Arcs
from .backward import Tables
from .grid import Grid, bound_targets
from .terminal import brackets, final_step, land

__all__ = ["Path", "forward"]


@dataclasses.dataclass
class Path:
    """The forward pass's trajectory: states ``X`` ``(nx, N + 1)``, controls ``U`` ``(nu, N)``,
    discrete controls ``D`` ``(nd, N)``, the gridded controls' positions ``S`` ``(ng, N)`` and the
    fuel of each step."""

    X: np.ndarray
    U: np.ndarray
    D: np.ndarray
    S: np.ndarray
    fuel: np.ndarray


def _forward_step(ocp, arcs: Arcs, grid: Grid, tables: Tables, k: int, x):
    """The best arc of step ``k`` from the actual state ``x`` against ``V_{k+1}``: candidates,
    a refinement between the neighbours of the best, and the arcs that land on a bound."""
    nx = arcs.nx
    X = x[None, :]
    DX, COST = arcs.grid(k, X)
    x1 = float(x[1]) if nx > 1 else 0.0
    args = (tables.V[k + 1], grid.A[0][k + 1], grid.A[1][k + 1], *grid.inv(k + 1), grid.lo[:, k + 1],
            grid.hi[:, k + 1], grid.tol, float(x[0]), x1)
    # every candidate against V_{k+1}, end states at the edge of the feasible set (tables.S) included:
    # a penalised node's value lies above its feasible neighbour's (kernels.soften), so an edge cell
    # never makes a candidate look better than it is, and the edge flags also cover interior bands
    # of genuine values (nodes whose best arc leads to the edge). Preferring the candidates away from
    # the edge, as before, took the P2 (UDDS cs, 301 x 81 refined) to 368.222 g against V_0 337.265 g.
    tot = np.empty(arcs.C)
    K.totals(*args, DX[0], COST[0], tot)
    c = int(np.argmin(tot))
    if tot[c] >= K.HALF_BIG:
        return None
    if arcs.refine > 1:
        seg = arcs.segment(np.array(least_minima(tot, arcs.line, arcs.refine_minima)) if arcs.refine_minima > 1 else c)
        seg = seg.ravel()
        S_r, D_r = arcs.S_fine[seg], arcs.D_fine[seg]
    else:
        S_r, D_r = np.zeros((0, arcs.ng)), np.zeros((0, arcs.nd))
    ts, tv = bound_targets(grid, nx, k + 1)
    br = brackets(arcs, X, DX, COST, list(zip(ts.tolist(), tv.tolist())), include_exact=False)
    near = (br[1] == c) | (br[1] == c - 1)  # a landing beats the best candidate only next to it
    br = tuple(b[near] for b in br)
    if br[0].size:
        _p, S_l, D_l, _dx, _c, _f, _u = land(arcs, grid, k, X, br)
        S_r, D_r = np.vstack([S_r, S_l]), np.vstack([D_r, D_l])
    best, s_best, d_best = tot[c], arcs.S[c], arcs.D[c]
    if S_r.shape[0]:
        DXr, COSTr, _f, _u = arcs.rows(k, np.repeat(X, S_r.shape[0], axis=0), S_r, D_r)
        tr = np.empty(S_r.shape[0])
        K.totals(*args, DXr, COSTr, tr)
        j = int(np.argmin(tr))
        if tr[j] < best:
            best, s_best, d_best = tr[j], S_r[j], D_r[j]
    return s_best, d_best


def least_minima(tot, line: int, m: int) -> list:
    """The ``m`` least local minima of ``tot`` ``(C,)`` along its lines of ``line`` consecutive
    candidates (a plateau counts at its first candidate; ties: the first), feasible ones only: the
    candidates the forward pass refines around (``refine_minima``; as
    :func:`~hevoc.ocp.dp.kernels.line_minima` in the backward recursion)."""
    t = np.asarray(tot, dtype=float)
    pos = np.arange(t.size) % line
    prev = np.where(pos > 0, np.roll(t, 1), np.inf)
    nxt = np.where(pos < line - 1, np.roll(t, -1), np.inf)
    minima = np.flatnonzero((t < K.HALF_BIG) & (t < prev) & (t <= nxt))
    order = minima[np.argsort(t[minima], kind="stable")[:m]]
    return [int(c) for c in order]


def forward(ocp, arcs: Arcs, grid: Grid, tables: Tables, bar=None) -> Path:
    """The trajectory from ``x0`` on the model, each step chosen against the stored cost-to-go
    (the last one landing exactly, :func:`~hevoc.ocp.dp.terminal.final_step`); ``bar`` (a
    :func:`hevoc.progress.progress` bar) is advanced by one per step.

    Raises
    ------
    SolverError
        ``status="infeasible_forward"``: a step has no feasible candidate.
    """
    N, nx, nu, nd = ocp.n_steps, arcs.nx, arcs.nu, arcs.nd
    X = np.empty((nx, N + 1))
    X[:, 0] = ocp.x0
    U, D = np.empty((nu, N)), np.empty((nd, N))
    S = np.empty((arcs.ng, N))
    fuel = np.empty(N)
    for k in range(N):
        x = X[:, k]
        if k == N - 1:
            DX, COST = arcs.grid(k, x[None, :])
            ch = final_step(ocp, arcs, grid, x[None, :], DX, COST)
            found = (ch.S[0], ch.D[0]) if ch.total[0] < K.HALF_BIG else None
        else:
            found = _forward_step(ocp, arcs, grid, tables, k, x)
        if found is None:
            where = "lands on the final condition" if k == N - 1 else "stays feasible"
            raise SolverError(
                f"dynamic programming: no candidate of step {k} (t = {ocp.t_s[k]:g} s) from "
                f"{dict(zip(ocp.state_names, np.round(x, 9).tolist()))} {where} on the forward pass; refine the grid "
                f"(grid={dict(zip(ocp.state_names, grid.shape))}) or control_points", status="infeasible_forward")
        s, d = found
        DXr, COSTr, FUELr, Ur = arcs.rows(k, x[None, :], s[None, :], d[None, :])
        X[:, k + 1] = x + DXr[0, :nx]
        U[:, k], D[:, k], S[:, k], fuel[k] = Ur[0], d, s, FUELr[0]
        if bar is not None:
            bar.update()
    return Path(X, U, D, S, fuel)
