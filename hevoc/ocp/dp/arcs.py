"""The candidates of the general dynamic programme and their arcs, ``(Delta x, L)`` of one RK4
step of the model (:class:`Arcs`): one fused CasADi Function, evaluated compiled (numba) or by
numpy, with the feasibility test of :func:`~hevoc.ocp.candidates.step_candidates`."""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from ..._threads import numba_threads
from ..candidates import PATH_TOL, unit_grid
from . import kernels as K

__all__ = ["Arcs"]


class Arcs:
    """The candidates and their arcs: ``(Delta x, L)`` of one RK4 step of the model.

    One SX Function of a packed input ``z = [x, s, d, w, h]`` (``s`` the normalised positions of
    the gridded controls between their bounds, as :mod:`~hevoc.ocp.candidates` places them)
    returns the state increments, cost, fuel, controls (rules applied), control bounds and path
    values; it is evaluated compiled (numba, :func:`hevoc.numeric.compiled_scalar`) or by numpy
    (:func:`hevoc.numeric.numpy_function`), with the feasibility test of
    :func:`~hevoc.ocp.candidates.step_candidates`.
    """

    def __init__(self, ocp, points, refine: int, backend: str, threads: int):
        fn = ocp.functions
        self.ocp = ocp
        self.nx, self.nu, self.nd, self.nw = fn.nx, fn.nu, fn.nd, fn.nw
        self.ng = len(fn.gridded)
        unit = unit_grid(self.ng, points)  # (ng, G), the last gridded control fastest
        combos = ocp.model.discrete_combinations()
        G = unit.shape[1]
        self.S = np.ascontiguousarray(np.tile(unit, (1, combos.shape[0])).T)  # (C, ng)
        self.D = np.ascontiguousarray(np.repeat(combos, G, axis=0))  # (C, nd)
        self.points = tuple(points)
        self.line = int(points[-1]) if self.ng else 1
        self.strides = [int(np.prod(points[j + 1:])) for j in range(self.ng)]
        self.C = self.S.shape[0]
        # the refinement: the innermost gridded control ``refine`` times finer (coarse positions kept)
        self.refine = int(refine) if self.line > 1 else 1
        if self.refine > 1:
            fine = list(points[:-1]) + [(self.line - 1) * self.refine + 1]
            unit_f = unit_grid(self.ng, fine)
            self.S_fine = np.ascontiguousarray(np.tile(unit_f, (1, combos.shape[0])).T)
            self.D_fine = np.ascontiguousarray(np.repeat(combos, unit_f.shape[1], axis=0))
            self.line_fine = fine[-1]
        self.nin = self.nx + self.ng + self.nd + self.nw + 1
        self.F = self._fused(fn)
        deps = ca.vertcat(fn.f_expr, fn.L_expr, fn.g_expr, *ca.vertsplit(fn.control_bounds(fn.x, fn.d, fn.w)[0]),
                          fn.control_bounds(fn.x, fn.d, fn.w)[1], fn.rules(fn.x, fn.u, fn.d, fn.w))
        self.passive = [not bool(ca.depends_on(deps, fn.x[i])) for i in range(self.nx)]
        self.glo = np.where(np.isfinite(fn.path_lower),
                            fn.path_lower - PATH_TOL * np.maximum(1.0, np.abs(np.nan_to_num(fn.path_lower))), -np.inf)
        self.ghi = np.where(np.isfinite(fn.path_upper),
                            fn.path_upper + PATH_TOL * np.maximum(1.0, np.abs(np.nan_to_num(fn.path_upper))), np.inf)
        self.threads = threads
        self.evaluations = 0
        t0 = time.perf_counter()
        self.backend = self._build(backend)
        self.compile_s = time.perf_counter() - t0
        xf = ca.SX.sym("xf", self.nx)
        from ...numeric import numpy_function

        self._phi = numpy_function(ca.Function("phi", [xf], [ocp.terminal(xf)[0]]))

    def _fused(self, fn) -> ca.Function:
        nx, ng, nd, nw = self.nx, self.ng, self.nd, self.nw
        z = ca.SX.sym("z", self.nin)
        x, s = z[0:nx], z[nx:nx + ng]
        d, w, h = z[nx + ng:nx + ng + nd], z[nx + ng + nd:nx + ng + nd + nw], z[self.nin - 1]
        lo, hi = fn.control_bounds(x, d, w)
        u_in = [lo[j] for j in range(self.nu)]
        for q, j in enumerate(fn.gridded):
            u_in[j] = lo[j] + s[q] * (hi[j] - lo[j])
        u = fn.rules(x, ca.vertcat(*u_in) if u_in else ca.SX(0, 1), d, w)
        g = fn.path(x, u, d, w)
        delta, cost, fuel = fn.rk4_increment(x, u, d, w, h)
        outs = ([delta[i] for i in range(nx)] + [cost, fuel] + [u[j] for j in range(self.nu)]
                + [lo[j] for j in range(self.nu)] + [hi[j] for j in range(self.nu)] + [g[q] for q in range(g.numel())])
        # one evaluation of every subexpression the dynamics, cost, bounds and paths share (the
        # model's Functions are inlined here separately): structurally equal nodes merged, values unchanged
        outs = ca.vertsplit(ca.cse(ca.vertcat(*outs)))
        return ca.Function("dp_arc", [z], outs)

    def _build(self, backend: str) -> str:
        from ...numeric import numpy_function

        self._np = numpy_function(self.F)
        if backend == "numpy":
            return "numpy"
        try:
            from ...numeric import compiled_scalar

            arc = compiled_scalar(self.F)
        except NotImplementedError:
            if backend == "compiled":
                raise
            return "numpy (the model uses an operation the compiler does not translate)"
        self._grid_c, self._rows_c = _compiled_kernels(arc, self.nx, self.nu, self.ng, self.nd, self.nw,
                                                       self.glo, self.ghi, self.threads > 1)
        self.backend = "compiled"
        x0 = self.ocp.x0[None, :]
        self.grid(0, x0)  # compile now (numba compiles on the first call), so compile_s says what it costs
        self.rows(0, x0, self.S[:1], self.D[:1])
        self.evaluations = 0
        return "compiled"

    # -- evaluation ---------------------------------------------------------------------------------
    def grid(self, k: int, X, fine: bool = False):
        """Every candidate (``fine``: of the refined grid) at the states ``X`` ``(P, nx)``: ``DX``
        ``(P, C, 2)`` (second column 0 for one state) and ``COST`` ``(P, C)`` (``BIG`` where
        infeasible)."""
        X = np.ascontiguousarray(X, dtype=float).reshape(-1, self.nx)
        S, D = (self.S_fine, self.D_fine) if fine else (self.S, self.D)
        P, C = X.shape[0], S.shape[0]
        w = np.ascontiguousarray(self.ocp.W[:, k])
        h = float(self.ocp.h_s[k])
        self.evaluations += P * C
        DX = np.zeros((P, C, 2))
        if self.backend == "compiled":
            COST = np.empty((P, C))
            with numba_threads(self.threads):
                self._grid_c(X, S, D, w, h, DX, COST)
            return DX, COST
        Z = np.empty((P, C, self.nin))
        Z[:, :, :self.nx] = X[:, None, :]
        Z[:, :, self.nx:self.nx + self.ng] = S[None]
        Z[:, :, self.nx + self.ng:self.nx + self.ng + self.nd] = D[None]
        Z[:, :, self.nx + self.ng + self.nd:-1] = w
        Z[:, :, -1] = h
        dx, cost, _fuel, _u, ok = self._rows_numpy(Z.reshape(P * C, self.nin))
        DX[:, :, :self.nx] = np.where(ok[:, None], dx, 0.0).reshape(P, C, self.nx)
        return DX, np.where(ok, cost, K.BIG).reshape(P, C)

    def segment(self, c):
        """Indices into the refined grid of the positions between the line neighbours of the
        candidates ``c`` (any shape), ``(..., 2 refine + 1)`` (clipped at the line's ends)."""
        c = np.asarray(c)
        block, q = c // self.line, c % self.line
        j = np.clip(q[..., None] * self.refine + np.arange(-self.refine, self.refine + 1), 0, self.line_fine - 1)
        return block[..., None] * self.line_fine + j

    def rows(self, k: int, X, S, D):
        """Arcs of arbitrary candidates: states ``X`` ``(R, nx)``, positions ``S`` ``(R, ng)``,
        discrete values ``D`` ``(R, nd)``. Returns ``DX`` ``(R, 2)``, ``COST`` (``BIG`` where
        infeasible), ``FUEL``, ``U`` ``(R, nu)``."""
        R = X.shape[0]
        Z = np.empty((R, self.nin))
        Z[:, :self.nx] = X
        Z[:, self.nx:self.nx + self.ng] = S
        Z[:, self.nx + self.ng:self.nx + self.ng + self.nd] = D
        Z[:, self.nx + self.ng + self.nd:-1] = self.ocp.W[:, k]
        Z[:, -1] = self.ocp.h_s[k]
        self.evaluations += R
        DX = np.zeros((R, 2))
        if self.backend == "compiled":
            COST, FUEL, U = np.empty(R), np.empty(R), np.empty((R, max(self.nu, 1)))
            self._rows_c(Z, DX, COST, FUEL, U)
            return DX, COST, FUEL, U[:, :self.nu]
        dx, cost, fuel, u, ok = self._rows_numpy(Z)
        DX[:, :self.nx] = np.where(ok[:, None], dx, 0.0)
        return DX, np.where(ok, cost, K.BIG), np.array(fuel), np.array(u)

    def _rows_numpy(self, Z):
        """The fused Function by numpy on rows ``Z`` and the feasibility test of the candidates."""
        out = [np.broadcast_to(np.asarray(o, dtype=float).reshape(-1), (Z.shape[0],)) for o in self._np(Z.T)]
        nx, nu = self.nx, self.nu
        dx = np.stack(out[:nx], axis=1)
        cost, fuel = out[nx], out[nx + 1]
        u = np.stack(out[nx + 2:nx + 2 + nu], axis=1) if nu else np.zeros((Z.shape[0], 0))
        lo = np.stack(out[nx + 2 + nu:nx + 2 + 2 * nu], axis=1) if nu else u
        hi = np.stack(out[nx + 2 + 2 * nu:nx + 2 + 3 * nu], axis=1) if nu else u
        with np.errstate(invalid="ignore"):
            tl, th = PATH_TOL * np.maximum(1.0, np.abs(lo)), PATH_TOL * np.maximum(1.0, np.abs(hi))
            ok = np.all((lo <= hi + th) & (u >= lo - tl) & (u <= hi + th) & np.isfinite(u), axis=1)
            for q in range(self.glo.size):
                g = out[nx + 2 + 3 * nu + q]
                ok &= (g >= self.glo[q]) & (g <= self.ghi[q])
        ok &= np.isfinite(cost) & np.all(np.isfinite(dx), axis=1)
        return dx, cost, fuel, u, ok

    def phi(self, XN):
        """Terminal cost at the end states ``XN`` ``(R, nx)``."""
        v = self._phi(np.asarray(XN, dtype=float).T.reshape(self.nx, -1) if self.nx > 1 else XN[:, 0])[0]
        return np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), (XN.shape[0],))


_KERNELS: dict = {}


def _compiled_kernels(arc, nx, nu, ng, nd, nw, glo, ghi, parallel: bool):
    """The model-specific loops (one per compiled fused Function, cached in the process): the
    grid of candidates at a set of states, and arbitrary rows."""
    key = (arc, bool(parallel))
    if key not in _KERNELS:
        _KERNELS[key] = _make_kernels(arc, nx, nu, ng, nd, nw, np.array(glo, dtype=float), np.array(ghi, dtype=float),
                                      parallel)
    return _KERNELS[key]


def _make_kernels(arc, nx, nu, ng, nd, nw, glo, ghi, parallel):
    from numba import njit, prange

    nin = nx + ng + nd + nw + 1
    npath = glo.size
    nub = max(nu, 1)
    TOL = PATH_TOL
    BIG = K.BIG

    @njit(inline="always")
    def evaluate(z, dx, u):
        r = arc(z)
        ok = True
        for i in range(nx):
            dx[i] = r[i]
            if not math.isfinite(r[i]):
                ok = False
        cost = r[nx]
        fuel = r[nx + 1]
        if not math.isfinite(cost):
            ok = False
        for j in range(nu):
            uj = r[nx + 2 + j]
            lo = r[nx + 2 + nu + j]
            hi = r[nx + 2 + 2 * nu + j]
            u[j] = uj
            th = TOL * max(1.0, abs(hi))
            if not (lo <= hi + th and uj >= lo - TOL * max(1.0, abs(lo)) and uj <= hi + th and math.isfinite(uj)):
                ok = False
        for q in range(npath):
            g = r[nx + 2 + 3 * nu + q]
            if not (g >= glo[q] and g <= ghi[q]):
                ok = False
        return ok, cost, fuel

    @njit(parallel=parallel)
    def grid(X, S, DD, w, h, DX, COST):
        P = X.shape[0]
        C = S.shape[0]
        for p in prange(P):
            z = np.empty(nin)
            dx = np.empty(nx)
            u = np.empty(nub)
            for i in range(nx):
                z[i] = X[p, i]
            for q in range(nw):
                z[nx + ng + nd + q] = w[q]
            z[nin - 1] = h
            for c in range(C):
                for j in range(ng):
                    z[nx + j] = S[c, j]
                for j in range(nd):
                    z[nx + ng + j] = DD[c, j]
                ok, cost, _fuel = evaluate(z, dx, u)
                COST[p, c] = cost if ok else BIG
                for i in range(nx):
                    DX[p, c, i] = dx[i] if ok else 0.0

    @njit
    def rows(Z, DX, COST, FUEL, U):
        dx = np.empty(nx)
        u = np.empty(nub)
        for r in range(Z.shape[0]):
            ok, cost, fuel = evaluate(Z[r], dx, u)
            COST[r] = cost if ok else BIG
            FUEL[r] = fuel
            for i in range(nx):
                DX[r, i] = dx[i] if ok else 0.0
            for j in range(nub):
                U[r, j] = u[j] if nu else 0.0

    return grid, rows
