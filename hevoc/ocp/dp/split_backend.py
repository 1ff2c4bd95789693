"""The arcs of the general dynamic programme with the state-free part shared: :class:`SplitBackend`.

The fused arc Function of :class:`~hevoc.ocp.dp.arcs.Arcs` is cut by
:class:`hevoc.ocp.tables.StateSplit` into what depends on the candidate and the stage only
(``Q``), on the state only (``S``) and the small rest (``H``). At each step ``Q`` is evaluated
once per candidate (cached per step: the grid's sweeps, the backward recursion and the forward
pass share it), which also decides, once for every state, the candidates whose state-free
outputs already fail (a control out of its bounds, an engine torque beyond its curve, a
non-finite value): those never reach the grid. Candidates whose ``Q`` values (and the parameters
``H`` reads) are equal have equal arcs at every state (the P2's engine-off positions of the
split, every gear at standstill): ``H`` runs once for each distinct one and the result is copied
to the others, so every candidate keeps its place (the lines of the split that landings and the
refinement walk). The feasibility test is that of
:class:`~hevoc.ocp.dp.backends.CompiledBackend`, output for output, so the costs and increments
are those of the plain evaluation.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ...numeric import unique_below
from ..candidates import PATH_TOL
from ..tables import StateSplit, distinct_rows, group_candidates
from . import kernels as K

__all__ = ["SplitBackend"]


class SplitBackend:
    """The fused Function ``F`` evaluated through its :class:`~hevoc.ocp.tables.StateSplit`.

    Parameters
    ----------
    F, nx, nu, ng, nd, nw, glo, ghi
        As :class:`~hevoc.ocp.dp.backends.NumpyBackend`.
    split : StateSplit, optional
        The split of ``F`` (built here if not given).

    Raises
    ------
    NotImplementedError
        A control, or its bounds, depends on the state (the state-free test of the candidates
        would not hold), or ``F`` uses an operation the compiler does not translate.
    """

    def __init__(self, F, nx: int, nu: int, ng: int, nd: int, nw: int, glo, ghi, split: StateSplit | None = None):
        sp = split or StateSplit(F, nx)
        self.split = sp
        self.nx, self.nu, self.ng, self.nd, self.nw = nx, nu, ng, nd, nw
        nout = nx + 2 + 3 * nu + glo.size
        if sp.nout != nout:
            raise ValueError(f"SplitBackend: the fused Function has {sp.nout} outputs, expected {nout}")
        ctrl = set(range(nx + 2, nx + 2 + 3 * nu))
        if ctrl & set(sp.dep):
            raise NotImplementedError("a control or its bounds depend on the state: no state-free candidate test")
        self.glo, self.ghi = np.asarray(glo, dtype=float), np.asarray(ghi, dtype=float)
        self.nqe = sp.nqe
        pos = {i: ("free", sp.nqe + j) for j, i in enumerate(sp.free)}
        pos.update({i: ("dep", j) for j, i in enumerate(sp.dep)})
        self._pos = pos
        self._qcols = sp.nqe + len(sp.free)
        # the parameters H reads (two candidates equal in Q and in these have equal arcs)
        p = ca.SX.sym("p", sp.np_)
        h_out = ca.vertcat(*sp.H.call([sp.H.sx_in(0), sp.H.sx_in(1), sp.H.sx_in(2), p]))
        self._used = np.array([j for j in range(sp.np_) if ca.depends_on(h_out, p[j])], dtype=np.int64)
        # per dep output: 0 nothing to check, 1 finite, 2 within [glo, ghi] of path q
        kind = np.zeros(max(len(sp.dep), 1), dtype=np.int64)
        dlo = np.full(kind.size, -np.inf)
        dhi = np.full(kind.size, np.inf)
        for j, i in enumerate(sp.dep):
            if i < nx + 1:
                kind[j] = 1
            elif i >= nx + 2 + 3 * nu:
                kind[j] = 2
                dlo[j], dhi[j] = self.glo[i - nx - 2 - 3 * nu], self.ghi[i - nx - 2 - 3 * nu]
        src = np.array([[0 if pos[i][0] == "free" else 1, pos[i][1]] for i in range(nout)], dtype=np.int64)
        Sc, Hc = sp.compiled
        self._k = _kernels(Sc, Hc, nx, nu, sp.np_, self._qcols, self.nqe, max(sp.ns, 1), len(sp.dep), nout,
                           src, kind, dlo, dhi, self.glo, self.ghi)
        self._tables: dict = {}
        self._stack = None

    # -- the candidates' state-free table of a step ------------------------------------------------
    def _params(self, S, D, w, h):
        C = S.shape[0]
        PM = np.empty((C, self.split.np_))
        ng, nd = self.ng, self.nd
        PM[:, :ng] = S
        PM[:, ng:ng + nd] = D
        PM[:, ng + nd:ng + nd + self.nw] = w
        PM[:, -1] = h
        return PM

    def _free_ok(self, QT):
        """The state-free test of every candidate (the tests of the free outputs)."""
        nx, nu = self.nx, self.nu
        ok = np.ones(QT.shape[0], dtype=bool)
        pos = self._pos

        def col(i):
            return QT[:, pos[i][1]]

        with np.errstate(invalid="ignore"):
            for i in range(nx + 1):
                if pos[i][0] == "free":
                    ok &= np.isfinite(col(i))
            for j in range(nu):
                u, lo, hi = col(nx + 2 + j), col(nx + 2 + nu + j), col(nx + 2 + 2 * nu + j)
                tl, th = PATH_TOL * np.maximum(1.0, np.abs(lo)), PATH_TOL * np.maximum(1.0, np.abs(hi))
                ok &= (lo <= hi + th) & (u >= lo - tl) & (u <= hi + th) & np.isfinite(u)
            for q in range(self.glo.size):
                i = nx + 2 + 3 * nu + q
                if pos[i][0] == "free":
                    g = col(i)
                    ok &= (g >= self.glo[q]) & (g <= self.ghi[q])
        return ok

    def table(self, key, S, D, w, h):
        """``(PM, QT, cols, umap)`` of the candidates ``(S, D)`` under ``(w, h)``: parameters,
        ``Q`` values, the first candidate of each distinct feasible arc and every candidate's
        index among them (-1: infeasible whatever the state). Cached by ``key`` (None: not cached)."""
        if key is not None and key in self._tables:
            return self._tables[key]
        PM = self._params(S, D, w, h)
        QT = self.split.q_table(PM)
        ok = self._free_ok(QT)
        idx = np.flatnonzero(ok)
        umap = np.full(PM.shape[0], -1, dtype=np.int64)
        if idx.size:
            first, inverse = distinct_rows(np.hstack([QT[idx], PM[idx][:, self._used]]))
            cols = idx[first]
            umap[idx] = inverse
        else:
            cols = np.zeros(0, dtype=np.int64)
        out = (PM, QT, np.ascontiguousarray(cols, dtype=np.int64), umap)
        if key is not None:
            self._tables[key] = out
        return out

    def prepare(self, S, D, W, h) -> None:
        """The tables of every step at once (signals ``W`` ``(nw, N)``, steps ``h`` ``(N,)``),
        cached under the keys ``(k, False)`` (:meth:`table`): one call of ``Q`` over all steps'
        candidates, one state-free test, the distinct arcs of every step found by one compiled
        sort (each grouping checked entry by entry; a step where a check fails is grouped again
        exactly by :func:`~hevoc.ocp.tables.distinct_rows`)."""
        C, npar = S.shape[0], self.split.np_
        ng, nd = self.ng, self.nd
        # steps of equal signals and length (a standstill, a cruise) have equal tables: one each
        sig = np.ascontiguousarray(np.vstack([W, np.asarray(h, dtype=float)[None, :]]).T)
        rows = sig.view(np.dtype((np.void, sig.dtype.itemsize * sig.shape[1]))).ravel()  # equal by their bytes
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        step_table = np.asarray(inverse, dtype=np.int64).ravel()
        N = first.size
        PM = np.empty((N, C, npar))
        PM[:, :, :ng] = S[None]
        PM[:, :, ng:ng + nd] = D[None]
        PM[:, :, ng + nd:ng + nd + self.nw] = sig[first, None, :self.nw]
        PM[:, :, -1] = sig[first, None, self.nw]
        PMf = PM.reshape(N * C, npar)
        QT = self.split.q_table(PMf)
        ok = self._free_ok(QT).reshape(N, C)
        umap, cols, ncols = group_candidates(np.hstack([QT, PMf[:, self._used]]), ok)
        QT = QT.reshape(N, C, -1)
        tables = [(PM[r], QT[r], np.ascontiguousarray(cols[r, :ncols[r]]), umap[r]) for r in range(N)]
        for k, r in enumerate(step_table.tolist()):
            self._tables[(k, False)] = tables[r]
        #: every step's table at once (the sweeps of :meth:`reachable_1d` and :meth:`feasible_1d`)
        self._stack = (step_table, PM, np.ascontiguousarray(QT), cols, ncols)

    def _s(self, X):
        SX = np.empty((X.shape[0], max(self.split.ns, 1)))
        self._k["s_rows"](np.ascontiguousarray(X), SX)
        return SX

    # -- the backend interface -------------------------------------------------------------------
    def grid(self, X, S, D, w, h: float, DX, key=None):
        """As :meth:`~hevoc.ocp.dp.backends.NumpyBackend.grid`; ``key`` caches the step's table."""
        PM, QT, cols, umap = self.table(key, S, D, w, h)
        COST = np.empty((X.shape[0], S.shape[0]))
        self._k["grid"](X, self._s(X), QT, PM, cols, umap, DX, COST)
        return COST

    def grid_distinct(self, X, S, D, w, h: float, key=None):
        """The arcs of the distinct feasible candidates only: ``(DX (P, U, 2), COST (P, U), cols,
        umap)`` (:meth:`table`)."""
        PM, QT, cols, umap = self.table(key, S, D, w, h)
        DX = np.zeros((X.shape[0], max(cols.size, 1), 2))
        COST = np.empty((X.shape[0], max(cols.size, 1)))
        self._k["grid_distinct"](X, self._s(X), QT, PM, cols, DX, COST)
        return DX, COST, cols, umap

    def block(self, X, S, D, w, h: float, idx):
        """Arcs of the candidates ``idx`` ``(P, W)`` (rows of ``S``, ``D``) at the states ``X``
        ``(P, nx)``: ``DX`` ``(P, W, 2)``, ``COST`` ``(P, W)``."""
        uniq, inv = unique_below(idx, S.shape[0])  # numpy.unique's arrays, without its sort
        PM = self._params(S[uniq], D[uniq], w, h)
        QT = self.split.q_table(PM)
        ok = self._free_ok(QT)
        P, W = idx.shape
        DX = np.zeros((P, W, 2))
        COST = np.empty((P, W))
        self._k["block"](X, self._s(X), QT, PM, ok, np.asarray(inv, dtype=np.int64).reshape(P, W), DX, COST)
        return DX, COST

    # -- the grid's sweeps of one state, every step in one call ---------------------------------------
    @property
    def prepared(self) -> bool:
        """Whether :meth:`prepare` has tabulated every step (the sweeps need it)."""
        return self._stack is not None

    def reachable_1d(self, lo, hi, t, xlo, xhi) -> int:
        """The reachable interval of one state at every time node, in place (``lo``, ``hi``
        ``(N + 1,)``, the first entries ``x0``): from ``len(t)`` points ``lo_k + (hi_k - lo_k) t``
        of each interval, the least and greatest end states of the feasible candidates, within
        ``[xlo, xhi]`` of the next node (the arithmetic of the reachable-set sweep of
        :class:`~hevoc.ocp.dp.grid.Grid` with ``refine=1``). Returns the first step without a feasible
        candidate, or -1. Needs :meth:`prepare`."""
        st, PM, QT, cols, ncols = self._stack
        return int(self._k["reach_1d"](lo, hi, np.ascontiguousarray(t, dtype=float), xlo, xhi, st, QT, PM, cols,
                                       ncols))

    def feasible_1d(self, lo, hi, iterations: int) -> int:
        """The reachable intervals ``lo``, ``hi`` ``(N + 1,)`` shrunk in place, backwards, to the
        states from which the next one can be reached (the fixed-point iteration of
        :class:`~hevoc.ocp.dp.grid.Grid` with ``refine=1``: ``iterations`` per edge). Returns the
        points evaluated. Needs :meth:`prepare`."""
        st, PM, QT, cols, ncols = self._stack
        return int(self._k["feasible_1d"](lo, hi, int(iterations), st, QT, PM, cols, ncols))

    def rows(self, Z, DX):
        """As :meth:`~hevoc.ocp.dp.backends.NumpyBackend.rows`."""
        R = Z.shape[0]
        COST, FUEL, U = np.empty(R), np.empty(R), np.empty((R, max(self.nu, 1)))
        Z = np.ascontiguousarray(Z)
        self._k["rows"](Z, self.split.q_table(Z[:, self.nx:]), DX, COST, FUEL, U)
        return COST, FUEL, U[:, :self.nu]


_KERNELS: dict = {}


def _kernels(Sc, Hc, nx, nu, npar, nqcols, nqe, nse, ndep, nout, src, kind, dlo, dhi, glo, ghi):
    key = (Sc, Hc)
    if key not in _KERNELS:
        _KERNELS[key] = _make(Sc, Hc, nx, nu, npar, nqcols, nqe, nse, ndep, nout, src, kind, dlo, dhi, glo, ghi)
    return _KERNELS[key]


def _make(Sc, Hc, nx, nu, npar, nqcols, nqe, nse, ndep, nout, src, kind, dlo, dhi, glo, ghi):
    """numba loops around the compiled ``S`` and ``H`` (closures over the layout), on tables of
    ``Q`` values (:meth:`hevoc.ocp.tables.StateSplit.q_table`)."""
    from ..._numba_cache import njit  # each loop kept on disk (found again by what it captures)

    BIG = K.BIG
    TOL = PATH_TOL
    nd_ = max(ndep, 1)
    # where dx_i and the cost come from: (1, j) output j of H, (0, j) column j of the Q table
    dsrc = np.ascontiguousarray(src[:nx + 1])

    @njit(cache=True)
    def s_rows(X, SX):
        for p in range(X.shape[0]):
            r = Sc(X[p])
            for j in range(nse):
                SX[p, j] = r[j]

    @njit(inline="always")
    def mixed(x, s, qt, pm, dx):
        """The state-dependent test and (dx, cost) of one arc whose state-free test passed."""
        r = Hc(x, s, qt, pm)  # H reads the first nqe entries of qt
        for j in range(ndep):
            v = r[j]
            if kind[j] == 1:
                if not math.isfinite(v):
                    return False, 0.0
            elif kind[j] == 2:
                if not (v >= dlo[j] and v <= dhi[j]):
                    return False, 0.0
        for i in range(nx):
            dx[i] = r[dsrc[i, 1]] if dsrc[i, 0] == 1 else qt[dsrc[i, 1]]
        cost = r[dsrc[nx, 1]] if dsrc[nx, 0] == 1 else qt[dsrc[nx, 1]]
        return True, cost

    @njit(cache=True)
    def grid(X, SX, QT, PM, cols, umap, DX, COST):
        P = X.shape[0]
        C = umap.size
        U = cols.size
        cu = np.empty(max(U, 1))
        du = np.zeros((max(U, 1), nx))
        dx = np.empty(nx)
        for p in range(P):
            for u in range(U):
                c = cols[u]
                ok, cost = mixed(X[p], SX[p], QT[c], PM[c], dx)
                cu[u] = cost if ok else BIG
                for i in range(nx):
                    du[u, i] = dx[i] if ok else 0.0
            for c in range(C):
                m = umap[c]
                if m < 0:
                    COST[p, c] = BIG
                    for i in range(nx):
                        DX[p, c, i] = 0.0
                else:
                    COST[p, c] = cu[m]
                    for i in range(nx):
                        DX[p, c, i] = du[m, i]

    @njit(cache=True)
    def grid_distinct(X, SX, QT, PM, cols, DX, COST):
        dx = np.empty(nx)
        for p in range(X.shape[0]):
            for u in range(cols.size):
                c = cols[u]
                ok, cost = mixed(X[p], SX[p], QT[c], PM[c], dx)
                COST[p, u] = cost if ok else BIG
                for i in range(nx):
                    DX[p, u, i] = dx[i] if ok else 0.0

    @njit(cache=True)
    def block(X, SX, QT, PM, okc, inv, DX, COST):
        dx = np.empty(nx)
        for p in range(inv.shape[0]):
            for w in range(inv.shape[1]):
                j = inv[p, w]
                if not okc[j]:
                    COST[p, w] = BIG
                    continue
                ok, cost = mixed(X[p], SX[p], QT[j], PM[j], dx)
                COST[p, w] = cost if ok else BIG
                for i in range(nx):
                    DX[p, w, i] = dx[i] if ok else 0.0

    @njit(cache=True)
    def rows(Z, QT, DX, COST, FUEL, U):
        o = np.empty(nout)
        for r in range(Z.shape[0]):
            x = Z[r, :nx]
            pm = Z[r, nx:]
            qt = QT[r]
            s = Sc(x)
            sv = np.empty(nse)
            for j in range(nse):
                sv[j] = s[j]
            h = Hc(x, sv, qt[:nqe], pm)
            for i in range(nout):
                o[i] = h[src[i, 1]] if src[i, 0] == 1 else qt[src[i, 1]]
            ok = K.arc_within_bounds(o, nx, nu, glo, ghi, TOL)
            cost = o[nx]
            COST[r] = cost if ok else BIG
            FUEL[r] = o[nx + 1]
            for i in range(nx):
                DX[r, i] = o[i] if ok else 0.0
            for j in range(U.shape[1]):
                U[r, j] = o[nx + 2 + j] if nu else 0.0

    @njit(inline="always")
    def extremes(x, sv, r, QT, PM, cols, ncols, dx):
        """(any feasible, least, greatest increment of the first state) over the distinct
        candidates of table ``r`` at the state ``x``."""
        lo, hi, found = math.inf, -math.inf, False
        for u in range(ncols[r]):
            c = cols[r, u]
            ok, cost = mixed(x, sv, QT[r, c], PM[r, c], dx)
            if ok and cost < K.HALF_BIG:
                found = True
                lo = min(lo, dx[0])
                hi = max(hi, dx[0])
        return found, lo, hi

    @njit(cache=True)
    def reach_1d(lo, hi, t, xlo, xhi, step_table, QT, PM, cols, ncols):
        x = np.empty(nx)
        dx = np.empty(nx)
        sv = np.empty(nse)
        for k in range(step_table.size):
            r = step_table[k]
            vlo, vhi, any_ok = math.inf, -math.inf, False
            for j in range(t.size):
                x[0] = lo[k] + (hi[k] - lo[k]) * t[j]
                s = Sc(x)
                for q in range(nse):
                    sv[q] = s[q]
                found, a, b = extremes(x, sv, r, QT, PM, cols, ncols, dx)
                if found:
                    any_ok = True
                    vlo = min(vlo, x[0] + a)
                    vhi = max(vhi, x[0] + b)
            if not any_ok:
                return k
            lo[k + 1] = min(max(vlo, xlo[k + 1]), xhi[k + 1])
            hi[k + 1] = min(max(vhi, xlo[k + 1]), xhi[k + 1])
        return -1

    @njit(cache=True)
    def feasible_1d(lo, hi, iterations, step_table, QT, PM, cols, ncols):
        x = np.empty(nx)
        dx = np.empty(nx)
        sv = np.empty(nse)
        points = 0
        for k in range(step_table.size - 1, -1, -1):
            r = step_table[k]
            edge_hi, edge_lo = hi[k + 1], lo[k + 1]
            x_hi = min(max(edge_hi, lo[k]), hi[k])
            x_lo = min(max(edge_lo, lo[k]), hi[k])
            f_hi, f_lo = False, False
            for it in range(iterations):
                do_hi = it == 0 or f_hi
                do_lo = it == 0 or f_lo
                if not (do_hi or do_lo):
                    break
                if do_hi:  # the largest state whose least increment ends within the next interval
                    points += 1
                    x[0] = x_hi
                    s = Sc(x)
                    for q in range(nse):
                        sv[q] = s[q]
                    f_hi, a, _b = extremes(x, sv, r, QT, PM, cols, ncols, dx)
                    if f_hi:
                        x_hi = min(max(edge_hi - a, lo[k]), hi[k])
                if do_lo:
                    points += 1
                    x[0] = x_lo
                    s = Sc(x)
                    for q in range(nse):
                        sv[q] = s[q]
                    f_lo, _a, b = extremes(x, sv, r, QT, PM, cols, ncols, dx)
                    if f_lo:
                        x_lo = min(max(edge_lo - b, lo[k]), hi[k])
            new_hi = x_hi if f_hi else hi[k]
            new_lo = x_lo if f_lo else lo[k]
            if not new_lo > new_hi:
                lo[k], hi[k] = new_lo, new_hi
        return points

    return {"s_rows": s_rows, "grid": grid, "grid_distinct": grid_distinct, "block": block,
            "rows": rows, "reach_1d": reach_1d, "feasible_1d": feasible_1d}
