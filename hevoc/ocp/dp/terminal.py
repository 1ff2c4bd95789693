"""The end of the horizon in the general dynamic programme, without grid bias: the last step
solved exactly against the terminal condition (:func:`final_step`), and the arcs that land
exactly on a value (a fixed final state, a state bound, an edge of the feasible set): the pairs of
candidates that bracket it (:func:`brackets`) and the roots between them (:func:`land`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from ...errors import ParameterError
from . import kernels as K
from .arcs import Arcs
from .grid import Grid

__all__ = ["Choice", "brackets", "land", "terminal_targets", "final_step", "check_terminal"]

#: iterations of the landing root-finder (Illinois: superlinear; 1e-15 in SOE within ~10)
_ROOT_ITERATIONS = 60


# -- landing on a value: brackets along the lines of candidates, then roots ------------------------
def brackets(arcs: Arcs, X, DX, COST, targets, include_exact: bool):
    """The pairs of consecutive candidates of a line whose end states bracket a target value.

    ``X`` ``(P, nx)`` states, ``DX``/``COST`` their candidates; ``targets``: ``[(state, value)]``.
    Returns arrays ``(point, candidate, state, value, r0, r1)``, ``r`` the end state minus the
    value at the two candidates. ``include_exact``: a candidate that ends on the value within
    round-off counts as a bracket of itself (for a fixed target, where only landings count).
    """
    empty = (np.array([], dtype=np.int64), np.array([], dtype=np.int64), np.array([], dtype=np.int64),
             np.array([]), np.array([]), np.array([]))
    if not targets or (arcs.line < 2 and not include_exact):
        return empty
    # one compiled scan (the forward pass's, at every step; the last step's with a fixed final state)
    ts = np.array([t[0] for t in targets], dtype=np.int64)
    tv = np.array([t[1] for t in targets], dtype=float)
    m = COST.shape[0] * max(2 * COST.shape[1] - 1, 0) * ts.size
    p, c, q = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    r0, r1 = np.empty(m), np.empty(m)
    n = K.bracket_pairs(np.ascontiguousarray(X, dtype=float), DX, COST, int(arcs.line), ts, tv, bool(include_exact),
                        p, c, r0, r1, q)
    return p[:n], c[:n], ts[q[:n]], tv[q[:n]], r0[:n], r1[:n]


def land(arcs: Arcs, grid: Grid, k: int, X, br):
    """The arcs of step ``k`` that end exactly on the bracketed values (Illinois regula falsi on
    the position of the innermost gridded control between the two candidates). Returns
    ``(point, S, D, DX, COST, FUEL, U)`` of the landing arcs (``COST`` BIG where the arc at the
    root is infeasible or the root was not found to the state tolerance)."""
    p, c, s, b, fa, fb = br
    p, c, s = p.astype(int), c.astype(int), s.astype(int)
    Xp = X[p]
    S0, S1 = arcs.S[c], arcs.S[np.minimum(c + 1, arcs.C - 1)]
    D = arcs.D[c]
    ftol = 1e-3 * grid.tol[s]
    lo, hi = np.zeros(p.size), np.ones(p.size)
    fa, fb = fa.astype(float).copy(), fb.astype(float).copy()
    side = np.zeros(p.size, dtype=int)
    t = np.where(fa == 0.0, 0.0, np.where(fb == 0.0, 1.0, 0.5))
    todo = (fa != 0.0) & (fb != 0.0)
    rows = arcs.rows(k, Xp, S0 + t[:, None] * (S1 - S0), D)
    for _ in range(_ROOT_ITERATIONS):
        if not todo.any():
            break
        idx = np.flatnonzero(todo)
        ti = (lo[idx] * fb[idx] - hi[idx] * fa[idx]) / (fb[idx] - fa[idx])
        t[idx] = ti
        sub = arcs.rows(k, Xp[idx], S0[idx] + ti[:, None] * (S1[idx] - S0[idx]), D[idx])
        for full, part in zip(rows, sub):
            full[idx] = part
        f = Xp[idx, s[idx]] + sub[0][idx * 0 + np.arange(idx.size), s[idx]] - b[idx]
        done = ~np.isfinite(f) | (np.abs(f) <= ftol[idx]) | (hi[idx] - lo[idx] <= 1e-15)
        same = np.sign(f) == np.sign(fa[idx])
        lo[idx] = np.where(same, ti, lo[idx])
        hi[idx] = np.where(same, hi[idx], ti)
        new_fa = np.where(same, f, np.where(side[idx] == 1, fa[idx] / 2, fa[idx]))
        new_fb = np.where(same, np.where(side[idx] == -1, fb[idx] / 2, fb[idx]), f)
        fa[idx], fb[idx] = new_fa, new_fb
        side[idx] = np.where(same, -1, 1)
        todo[idx[done]] = False
    DX, COST, FUEL, U = rows
    miss = np.abs(Xp[np.arange(p.size), s] + DX[np.arange(p.size), s] - b) > grid.tol[s]
    COST = np.where(miss, K.BIG, COST)
    DX[np.arange(p.size), s] = np.where(miss, DX[np.arange(p.size), s], b - Xp[np.arange(p.size), s])
    return p, S0 + t[:, None] * (S1 - S0), D, DX, COST, FUEL, U


# -- the last step, exactly against the terminal condition ------------------------------------------
@dataclasses.dataclass
class Choice:
    """The best arc of each point: total cost, positions ``S``, discrete values ``D``."""

    total: np.ndarray
    S: np.ndarray
    D: np.ndarray


def terminal_targets(ocp):
    """``(fixed state or None, [(state, value)])``: the values the last step lands on."""
    fixed = [i for i, k in enumerate(ocp.state_names) if ocp.final_kind[k] == "fixed"]
    if fixed:
        return fixed[0], [(fixed[0], float(ocp.x_final_lo[fixed[0]]))]
    targets = []
    for i in range(ocp.functions.nx):
        for v in (ocp.x_final_lo[i], ocp.x_final_hi[i]):
            if np.isfinite(v):
                targets.append((i, float(v)))
    return None, targets


def final_step(ocp, arcs: Arcs, grid: Grid, X, DX, COST) -> Choice:
    """``min L + phi(x_N)`` over the arcs of the last step from the states ``X`` ``(P, nx)``
    (``DX``, ``COST``: their candidates), every final window checked on the end state; with a
    fixed final state only the arcs that land on it (roots) count."""
    k, nx = ocp.n_steps - 1, arcs.nx
    lo, hi, tol = ocp.x_final_lo, ocp.x_final_hi, grid.tol[:nx]
    fixed, targets = terminal_targets(ocp)
    P = X.shape[0]

    def totals(XN, cost):
        inside = np.all((XN >= lo - tol) & (XN <= hi + tol), axis=-1) & (cost < K.HALF_BIG)
        flat = XN.reshape(-1, nx)
        val = np.full(flat.shape[0], K.BIG)
        ok = inside.reshape(-1)
        if ok.any():
            val[ok] = cost.reshape(-1)[ok] + arcs.phi(flat[ok])
        return val.reshape(cost.shape)

    best = np.full(P, K.BIG)
    S = np.tile(arcs.S[:1], (P, 1))
    D = np.tile(arcs.D[:1], (P, 1))
    if fixed is None:
        tot = totals(X[:, None, :] + DX[:, :, :nx], COST)
        c = np.argmin(tot, axis=1)
        best, S, D = tot[np.arange(P), c], arcs.S[c], arcs.D[c]
    br = brackets(arcs, X, DX, COST, targets, include_exact=fixed is not None)
    if br[0].size:
        p, Sr, Dr, DXr, COSTr, _f, _u = land(arcs, grid, k, X, br)
        tot = totals(X[p] + DXr[:, :nx], COSTr)
        order = np.lexsort((tot, p))  # per point, its best landing first
        first = np.ones(order.size, dtype=bool)
        first[1:] = p[order][1:] != p[order][:-1]
        sel = order[first]
        better = tot[sel] < best[p[sel]]
        q = p[sel][better]
        best[q], S[q], D[q] = tot[sel][better], Sr[sel][better], Dr[sel][better]
    return Choice(best, S, D)


def check_terminal(ocp) -> None:
    """Check that the final conditions can be landed on.

    Raises
    ------
    ParameterError
        More than one fixed final state, or a fixed final state and no gridded control.
    """
    fixed = [k for k in ocp.state_names if ocp.final_kind[k] == "fixed"]
    if len(fixed) > 1:
        raise ParameterError(
            f"dynamic programming lands exactly on one fixed final state; {', '.join(fixed)} are all fixed. Give the "
            f"others a window, e.g. final={{'{fixed[1]}': (lo, hi)}}")
    if fixed and not ocp.functions.gridded:
        raise ParameterError(f"dynamic programming lands on the fixed final {fixed[0]} with a gridded control; this "
                             "model has none (only discrete or ruled controls): give the state a window (lo, hi)")
