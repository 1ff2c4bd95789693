"""The state grid of the general dynamic programme (:class:`Grid`): the nodes of each state at
every time node, within its bounds, the set reachable from ``x0`` and the set from which the final
condition can still be reached; and the values arcs land on (:func:`bound_targets`)."""

from __future__ import annotations

import math

import numpy as np

from ...errors import ParameterError, SolverError
from . import kernels as K
from .arcs import Arcs

__all__ = ["Grid", "bound_targets", "state_span", "STATE_TOL"]

#: relative tolerance (of each state's span) of the state bounds and terminal conditions
STATE_TOL = 1e-9
#: points per axis of the sample the reachable-set sweep starts each step from
_HULL_SAMPLE = 3


def state_span(ocp) -> np.ndarray:
    """Scale of each state: its bounds' span where finite, else max(1, |x0|)."""
    span = np.max(ocp.x_hi, axis=1) - np.min(ocp.x_lo, axis=1)
    return np.where(np.isfinite(span) & (span > 0), span, np.maximum(1.0, np.abs(ocp.x0)))


class Grid:
    """The nodes of each state at every time node: ``A[i]`` ``(N + 1, n_i)`` (a second axis of
    one node for a one-state problem), ``uniform[i]``, ``varying`` (nodes follow the bounds and
    the reachable set per time node)."""

    def __init__(self, ocp, arcs: Arcs, spec: dict):
        N = ocp.n_steps
        names = ocp.state_names
        self.names = names
        self.tol = np.zeros(2)
        self.tol[:ocp.functions.nx] = STATE_TOL * state_span(ocp)
        self.lo = np.full((2, N + 1), -np.inf)
        self.hi = np.full((2, N + 1), np.inf)
        self.lo[:len(names)], self.hi[:len(names)] = ocp.x_lo, ocp.x_hi
        self.lo[:len(names), N] = ocp.x_final_lo
        self.hi[:len(names), N] = ocp.x_final_hi
        counts = [spec[n] if np.ndim(spec[n]) == 0 else None for n in names]
        #: per state, the grid edges (per time node) set by the feasible set, not the reachable one:
        #: with the state bounds, the values arcs land on (:func:`bound_targets`)
        self.feasible_edges = [np.zeros((0, N + 1))] * 2
        hull = None
        if any(c is not None for c in counts):
            reach = self._reachable(ocp, arcs)
            hull = self._feasible(ocp, arcs, *reach)
            self.feasible_edges = [np.stack([np.where(hull[0][i] > reach[0][i], hull[0][i], np.nan),
                                             np.where(hull[1][i] < reach[1][i], hull[1][i], np.nan)])
                                   for i in range(len(names))] + [np.zeros((0, N + 1))] * (2 - len(names))
        self.A, self.uniform = [], []
        #: per state, the time nodes whose axis was widened beyond the reachable set (see _axes)
        self.widened = np.zeros((2, N + 1), dtype=bool)
        for i, name in enumerate(names):
            if counts[i] is None:
                nodes = np.asarray(spec[name], dtype=float)
                d = np.diff(nodes)
                self.A.append(np.ascontiguousarray(np.broadcast_to(nodes, (N + 1, nodes.size))))
                self.uniform.append(bool(np.allclose(d, d[0], rtol=1e-9, atol=0.0)))
            else:
                self.A.append(self._axes(ocp, i, hull, counts[i]))
                self.uniform.append(True)
        if len(names) == 1:
            self.A.append(np.zeros((N + 1, 1)))
            self.uniform.append(True)
        self.varying = any(c is not None for c in counts)
        self.shape = (self.A[0].shape[1], self.A[1].shape[1])
        self._inv = [1.0 / (a[:, 1] - a[:, 0]) if u and a.shape[1] > 1 else np.zeros(N + 1)
                     for a, u in zip(self.A, self.uniform)]
        #: the values arcs land on per time node (:func:`bound_targets`), once each
        self._targets: dict = {}
        self._outside = None

    def inv(self, k: int):
        """(inverse spacing of each axis at time node ``k``, 0 where not uniform): the kernels'
        axis descriptors with the nodes."""
        return float(self._inv[0][k]), float(self._inv[1][k])

    def _axes(self, ocp, i, hull, n):
        lo = np.maximum(ocp.x_lo[i], hull[0][i])
        hi = np.minimum(ocp.x_hi[i], hull[1][i])
        lo[-1], hi[-1] = max(lo[-1], ocp.x_final_lo[i]), min(hi[-1], ocp.x_final_hi[i])
        if not np.all(np.isfinite(lo) & np.isfinite(hi)):
            name = ocp.state_names[i]
            raise ParameterError(f"state '{name}' has no finite bounds and its reachable set is unbounded; "
                                 f"give bounds or explicit grid nodes (grid={{'{name}': array}})")
        # a set narrower than a thousandth of the bounds (x0 at t0, a fixed final value) gets that
        # width, taken where the next node's set lies (a temperature that starts at the ambient can
        # only rise: nodes below it would be unreachable and bias the co-state at t0)
        span = ocp.x_hi[i] - ocp.x_lo[i]
        wmin = 1e-3 * np.where(np.isfinite(span), span, max(1.0, abs(ocp.x0[i])))
        narrow = np.flatnonzero(hi - lo < wmin)
        self.widened[i, narrow] = True
        for k in narrow:
            nk = min(k + 1, lo.size - 1)
            room_lo = max(ocp.x_lo[i, k], min(lo[k], lo[nk]) if nk != k else ocp.x_lo[i, k])
            room_hi = min(ocp.x_hi[i, k], max(hi[k], hi[nk]) if nk != k else ocp.x_hi[i, k])
            mid = 0.5 * (lo[k] + hi[k])
            a = min(max(mid - wmin[k] / 2, room_lo), max(room_hi - wmin[k], room_lo))
            lo[k], hi[k] = a, min(a + wmin[k], ocp.x_hi[i, k])
            if hi[k] - lo[k] < wmin[k]:
                lo[k] = max(ocp.x_lo[i, k], hi[k] - wmin[k])
        return np.ascontiguousarray(lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, n)[None, :])

    def _reachable(self, ocp, arcs: Arcs):
        """Per time node, the box of states reachable from ``x0`` within the bounds: a forward sweep
        of every candidate from a sample of the previous box (3 points per axis, corners
        included), the end states clipped into the bounds (not discarded: from the edge of the box
        an arc may leave the bounds while the same arc from inside does not). An estimate, exact
        for dynamics monotone in the state; the DP never leaves it, so it is the grid's range."""
        N, nx = ocp.n_steps, ocp.functions.nx
        if nx == 1:
            return self._reachable_1d(ocp, arcs)
        lo = np.empty((nx, N + 1))
        hi = np.empty((nx, N + 1))
        lo[:, 0] = hi[:, 0] = ocp.x0
        t = np.linspace(0.0, 1.0, _HULL_SAMPLE)
        for k in range(N):
            axes = [lo[i, k] + (hi[i, k] - lo[i, k]) * t for i in range(nx)]
            X = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
            DX, COST = arcs.grid(k, X)
            ok = COST < K.HALF_BIG
            if not ok.any():
                raise SolverError(f"dynamic programming: no feasible candidate at step {k} (t = {ocp.t_s[k]:g} s) from "
                                  "the reachable set; the problem looks infeasible", status="infeasible_reachable_set")
            XN = X[:, None, :] + DX[:, :, :nx]
            xlo, xhi = ocp.x_lo[:, k + 1], ocp.x_hi[:, k + 1]
            for i in range(nx):
                v = np.where(ok, XN[:, :, i], np.nan)
                lo[i, k + 1] = np.clip(_extreme(arcs, k, X, v, ok, i, np.nanargmin, X[:, i]), xlo[i], xhi[i])
                hi[i, k + 1] = np.clip(_extreme(arcs, k, X, v, ok, i, np.nanargmax, X[:, i]), xlo[i], xhi[i])
        return lo, hi

    def _reachable_1d(self, ocp, arcs: Arcs):
        """:meth:`_reachable` for one state: the same arithmetic with fewer array operations."""
        N = ocp.n_steps
        lo = np.empty((1, N + 1))
        hi = np.empty((1, N + 1))
        lo[:, 0] = hi[:, 0] = ocp.x0
        t = np.linspace(0.0, 1.0, _HULL_SAMPLE)
        xlo, xhi = ocp.x_lo[0], ocp.x_hi[0]
        if arcs.sweeps:  # the same sweep, every step in one compiled call
            fail = arcs.reachable_1d(lo[0], hi[0], t, np.ascontiguousarray(xlo, dtype=float),
                                     np.ascontiguousarray(xhi, dtype=float))
            if fail >= 0:
                raise SolverError(f"dynamic programming: no feasible candidate at step {fail} (t = {ocp.t_s[fail]:g} s) "
                                  "from the reachable set; the problem looks infeasible", status="infeasible_reachable_set")
            return lo, hi
        for k in range(N):
            X = (lo[0, k] + (hi[0, k] - lo[0, k]) * t)[:, None]
            DX, COST = arcs.grid(k, X)
            ok = COST < K.HALF_BIG
            if not ok.any():
                raise SolverError(f"dynamic programming: no feasible candidate at step {k} (t = {ocp.t_s[k]:g} s) from "
                                  "the reachable set; the problem looks infeasible", status="infeasible_reachable_set")
            v = np.where(ok, X + DX[:, :, 0], np.nan)
            lo[0, k + 1] = min(max(_extreme(arcs, k, X, v, ok, 0, np.nanargmin, X[:, 0]), xlo[k + 1]), xhi[k + 1])
            hi[0, k + 1] = min(max(_extreme(arcs, k, X, v, ok, 0, np.nanargmax, X[:, 0]), xlo[k + 1]), xhi[k + 1])
        return lo, hi

    def _feasible_1d(self, ocp, arcs: Arcs, lo, hi):
        """:meth:`_feasible` for one state: the same fixed-point iteration with fewer array
        operations (no other state to keep within its box)."""
        N = ocp.n_steps
        lo, hi = lo.copy(), hi.copy()
        lo[0, N] = max(lo[0, N], ocp.x_final_lo[0])
        hi[0, N] = min(hi[0, N], ocp.x_final_hi[0])
        iterations = 1 if arcs.passive[0] else 2
        if arcs.sweeps:  # the same iteration, every step in one compiled call
            arcs.feasible_1d(lo[0], hi[0], iterations)
            return lo, hi
        for k in range(N - 1, -1, -1):
            edge = (hi[0, k + 1], lo[0, k + 1])
            x = [min(max(e, lo[0, k]), hi[0, k]) for e in edge]
            found = [False, False]
            for it in range(iterations):
                todo = [q for q in (0, 1) if it == 0 or found[q]]
                if not todo:
                    break
                X = np.array([[x[q]] for q in todo])
                DX, COST = arcs.grid(k, X)
                for row, q in enumerate(todo):
                    ok = COST[row:row + 1] < K.HALF_BIG
                    found[q] = bool(ok.any())
                    if found[q]:
                        v = np.where(ok, DX[row:row + 1, :, 0], np.nan)
                        d = _extreme(arcs, k, X[row:row + 1], v, ok, 0, np.nanargmin if q == 0 else np.nanargmax, 0.0,
                                     others=(lo[:, k + 1] - self.tol[:1], hi[:, k + 1] + self.tol[:1]))
                        x[q] = min(max(edge[q] - d, lo[0, k]), hi[0, k])
            new_hi = x[0] if found[0] else hi[0, k]
            new_lo = x[1] if found[1] else lo[0, k]
            if not new_lo > new_hi:
                lo[0, k], hi[0, k] = new_lo, new_hi
        return lo, hi

    def _feasible(self, ocp, arcs: Arcs, lo, hi):
        """The reachable boxes shrunk, backwards from the final condition, to the states from which
        the next box can be reached: the upper edge of state ``i`` at node ``k`` is the largest
        ``x_i`` whose smallest increment ``min_c Delta_i`` (over the candidates that keep the other
        states in their next box, at 3 samples of them) ends within the next box, by a fixed-point
        iteration on ``x_i`` (exact in one for a passive state); likewise the lower edge.

        Near a fixed final state the grid then spans the band from which the target is reachable,
        and below an upper temperature bound the temperatures from which the future forced heating
        (power beyond the genset's) still fits: the feasible edge is a grid edge, not a boundary
        between two nodes of which one is penalised (the DP would lose up to a cell there, at every
        step the bound binds). An estimate like the reachable set; where it is empty the reachable
        box is kept.
        """
        N, nx = ocp.n_steps, arcs.nx
        if nx == 1:
            return self._feasible_1d(ocp, arcs, lo, hi)
        lo, hi = lo.copy(), hi.copy()
        lo[:, N] = np.maximum(lo[:, N], ocp.x_final_lo)
        hi[:, N] = np.minimum(hi[:, N], ocp.x_final_hi)
        tol = self.tol[:nx]
        t = np.linspace(0.0, 1.0, _HULL_SAMPLE)
        sides = [(i, upper) for i in range(nx) for upper in (True, False)]
        iterations = 1 if all(arcs.passive) else 2
        for k in range(N - 1, -1, -1):
            edge = np.array([hi[i, k + 1] if upper else lo[i, k + 1] for i, upper in sides])
            x = np.array([min(max(e, lo[i, k]), hi[i, k]) for e, (i, _u) in zip(edge, sides)])
            found = np.zeros(len(sides), dtype=bool)
            for it in range(iterations):
                # one evaluation for every side (the second only for the non-passive states' sides):
                # its state at the edge, the others at 3 samples
                todo = [q for q, (i, _u) in enumerate(sides) if it == 0 or (found[q] and not arcs.passive[i])]
                if not todo:
                    break
                blocks = []
                for q in todo:
                    i = sides[q][0]
                    axes = [np.array([x[q]]) if j == i else lo[j, k] + (hi[j, k] - lo[j, k]) * t for j in range(nx)]
                    blocks.append(np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1))
                DX, COST = arcs.grid(k, np.vstack(blocks))
                row = 0
                for q, X in zip(todo, blocks):
                    i, upper = sides[q]
                    dx, cost = DX[row:row + X.shape[0], :, :nx], COST[row:row + X.shape[0]]
                    row += X.shape[0]
                    XN = X[:, None, :] + dx
                    inside = (XN >= lo[:, k + 1] - tol) & (XN <= hi[:, k + 1] + tol)
                    ok = (cost < K.HALF_BIG) & np.all(inside[:, :, np.arange(nx) != i], axis=2)
                    found[q] = ok.any()
                    if found[q]:
                        v = np.where(ok, dx[:, :, i], np.nan)
                        d = _extreme(arcs, k, X, v, ok, i, np.nanargmin if upper else np.nanargmax, 0.0,
                                     others=(lo[:, k + 1] - tol, hi[:, k + 1] + tol))
                        x[q] = min(max(edge[q] - d, lo[i, k]), hi[i, k])
            new_lo, new_hi = lo[:, k].copy(), hi[:, k].copy()
            for q, (i, upper) in enumerate(sides):
                if found[q]:
                    (new_hi if upper else new_lo)[i] = x[q]
            keep = new_lo > new_hi
            lo[:, k] = np.where(keep, lo[:, k], new_lo)
            hi[:, k] = np.where(keep, hi[:, k], new_hi)
        return lo, hi

    def nodes(self, k: int):
        """The grid's states at time node ``k``, ``(n0 * n1, nx)`` (second axis fastest)."""
        g0, g1 = np.meshgrid(self.A[0][k], self.A[1][k], indexing="ij")
        return np.stack([g0.ravel(), g1.ravel()], axis=1)

    def active_nodes(self, k: int, passive):
        """The states at which the arcs are evaluated: each passive axis collapsed to one node at 0
        (nothing depends on it), ``(Pa, nx)``."""
        if len(passive) == 1:
            return np.zeros((1, 1)) if passive[0] else self.A[0][k][:, None].copy()
        axes = [np.zeros(1) if passive[i] else self.A[i][k] for i in range(len(passive))]
        return np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)

    def active_index(self, passive) -> np.ndarray:
        """For every grid node (second axis fastest), the row of :meth:`active_nodes` it reads."""
        act0, act1 = self.active_flags(passive)
        n0, n1 = self.shape
        i0, i1 = np.meshgrid(np.arange(n0), np.arange(n1), indexing="ij")
        return ((i0 if act0 else 0) * (n1 if act1 else 1) + (i1 if act1 else 0)).ravel()

    @staticmethod
    def active_flags(passive):
        """(first axis active, second axis active); the absent second axis of one state counts as
        active (it has one node)."""
        return (not passive[0]), (len(passive) < 2 or not passive[1])

    def outside(self, k: int) -> np.ndarray:
        """``(n0, n1)`` mask of the nodes outside the state bounds of time node ``k`` (those of
        every time node found at the first call)."""
        if self._outside is None:
            a0, a1 = self.A[0][:, :, None], self.A[1][:, None, :]
            t = self.tol
            lo, hi = self.lo[:, :, None, None], self.hi[:, :, None, None]
            self._outside = ((a0 < lo[0] - t[0]) | (a0 > hi[0] + t[0]) | (a1 < lo[1] - t[1]) | (a1 > hi[1] + t[1]))
        return self._outside[k].copy()


def _extreme(arcs: Arcs, k: int, X, values, ok, i: int, arg, offset, others=None) -> float:
    """The extreme (``arg``: ``np.nanargmin`` or ``np.nanargmax``) of ``values`` ``(P, C)`` (state
    ``i``'s end state or increment of the candidates at the states ``X``, NaN where not ``ok``),
    including the refined positions around the extreme candidate, which the DP also takes (the
    least heating is near zero current, between two candidates): ``offset`` is added to their
    increments (``X[p, i]`` for end states, 0 for increments); ``others``: (lo, hi) the other
    states' end states must keep to."""
    if arcs.refine == 1:  # the extreme candidate alone (its value; NaN exactly where not ok)
        feasible = values[ok]
        return float(feasible.min() if arg is np.nanargmin else feasible.max())
    p, c = divmod(int(arg(values)), values.shape[1])
    best = values[p, c]
    if arcs.refine > 1:
        seg = arcs.segment(c)
        DXr, COSTr, _f, _u = arcs.rows(k, np.repeat(X[p:p + 1], seg.size, axis=0), arcs.S_fine[seg], arcs.D_fine[seg])
        good = COSTr < K.HALF_BIG
        if others is not None:
            XN = X[p] + DXr[:, :arcs.nx]
            inside = (XN >= others[0]) & (XN <= others[1])
            good &= np.all(inside[:, np.arange(arcs.nx) != i], axis=1)
        if good.any():
            r = DXr[good, i] + (offset[p] if np.ndim(offset) else offset)
            best = min(best, r.min()) if arg is np.nanargmin else max(best, r.max())
    return float(best)


def bound_targets(grid: Grid, nx: int, k: int):
    """The values of time node ``k`` arcs land on (candidates between two of the grid): the state
    bounds that lie on its grid, and the grid's edges where the feasible set sets them (not where
    the reachable set does: only the extreme candidates reach those). Found for every time node at
    the first call (the backward recursion and the forward pass ask for each)."""
    if nx not in grid._targets:
        grid._targets[nx] = _all_targets(grid, nx)
    return grid._targets[nx][k]


def _all_targets(grid: Grid, nx: int) -> list:
    """:func:`bound_targets` of every time node, in plain floats (its comparisons as numpy's)."""
    n = grid.A[0].shape[0]
    per_state = []
    for i in range(nx):
        cols = [grid.lo[i].tolist(), grid.hi[i].tolist()] + [e.tolist() for e in grid.feasible_edges[i]]
        first, last = grid.A[i][:, 0].tolist(), grid.A[i][:, -1].tolist()
        per_state.append((cols, first, last, float(grid.tol[i])))
    out = []
    for k in range(n):
        ts, tv = [], []
        for i, (cols, first, last, tol) in enumerate(per_state):
            for v in sorted(set(c[k] for c in cols if math.isfinite(c[k]))):
                if first[k] - tol <= v <= last[k] + tol:
                    ts.append(i)
                    tv.append(v)
        out.append((np.array(ts, dtype=np.int64), np.array(tv, dtype=float)))
    return out
