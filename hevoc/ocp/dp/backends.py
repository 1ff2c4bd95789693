"""The evaluations of the fused arc Function of :class:`~hevoc.ocp.dp.arcs.Arcs`, one strategy each
behind one interface: :class:`NumpyBackend` (the Function translated to numpy, on whole arrays)
and :class:`CompiledBackend` (the Function compiled into numba loops generated for the model).

The Function maps a packed input ``z = [x, s, d, w, h]`` to the state increments, cost, fuel,
controls, control bounds and path values (see :class:`~hevoc.ocp.dp.arcs.Arcs`); both backends
apply the same feasibility test as :func:`~hevoc.ocp.candidates.step_candidates`: controls within
their bounds and path values within theirs (tolerance :data:`~hevoc.ocp.candidates.PATH_TOL`),
every output finite. An infeasible candidate has the cost ``BIG`` and a zero increment.
"""

from __future__ import annotations


import numpy as np

from ..._threads import numba_threads
from ...numeric import compiled_scalar, numpy_function
from ..candidates import PATH_TOL
from . import kernels as K

__all__ = ["NumpyBackend", "CompiledBackend"]


class NumpyBackend:
    """The fused Function ``F`` by numpy on whole arrays (no compile).

    Parameters
    ----------
    F : casadi.Function
        The fused arc Function of one packed input of ``nx + ng + nd + nw + 1`` entries.
    nx, nu, ng, nd, nw : int
        States, controls, gridded controls, discrete controls and signals.
    glo, ghi : ndarray
        The path values' bounds, tolerances included (``-inf``/``inf`` where none).

    Raises
    ------
    NotImplementedError
        ``F`` uses an operation the numpy translation does not know.
    """

    def __init__(self, F, nx: int, nu: int, ng: int, nd: int, nw: int, glo, ghi):
        self.nx, self.nu, self.ng, self.nd = nx, nu, ng, nd
        self.nin = nx + ng + nd + nw + 1
        self.glo, self.ghi = glo, ghi
        self._np = numpy_function(F)

    def grid(self, X, S, D, w, h: float, DX):
        """Every candidate (positions ``S`` ``(C, ng)``, discrete values ``D`` ``(C, nd)``) at the
        states ``X`` ``(P, nx)`` under the signals ``w`` and step ``h``: the increments into ``DX``
        ``(P, C, 2)`` (zero where infeasible), returns ``COST`` ``(P, C)``."""
        nx, ng, nd, nin = self.nx, self.ng, self.nd, self.nin
        P, C = X.shape[0], S.shape[0]
        Z = np.empty((P, C, nin))
        Z[:, :, :nx] = X[:, None, :]
        Z[:, :, nx:nx + ng] = S[None]
        Z[:, :, nx + ng:nx + ng + nd] = D[None]
        Z[:, :, nx + ng + nd:-1] = w
        Z[:, :, -1] = h
        dx, cost, _fuel, _u, ok = self._evaluate(Z.reshape(P * C, nin))
        DX[:, :, :nx] = np.where(ok[:, None], dx, 0.0).reshape(P, C, nx)
        return np.where(ok, cost, K.BIG).reshape(P, C)

    def rows(self, Z, DX):
        """The packed inputs ``Z`` ``(R, nin)``: the increments into ``DX`` ``(R, 2)`` (zero where
        infeasible), returns ``(COST, FUEL, U)``, ``U`` ``(R, nu)``."""
        dx, cost, fuel, u, ok = self._evaluate(Z)
        DX[:, :self.nx] = np.where(ok[:, None], dx, 0.0)
        return np.where(ok, cost, K.BIG), np.array(fuel), np.array(u)

    def _evaluate(self, Z):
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


class CompiledBackend:
    """The fused Function ``F`` compiled with numba (:func:`hevoc.numeric.compiled_scalar`) into
    loops generated for the model (:func:`_compiled_kernels`).

    Parameters
    ----------
    F, nx, nu, ng, nd, nw, glo, ghi
        As :class:`NumpyBackend`.
    threads : int
        Threads of :meth:`grid` (1: single-threaded).

    Raises
    ------
    NotImplementedError
        ``F`` uses an operation the compiler does not translate.
    """

    def __init__(self, F, nx: int, nu: int, ng: int, nd: int, nw: int, glo, ghi, threads: int):
        self.nu, self.threads = nu, threads
        arc = compiled_scalar(F)
        self._grid, self._rows = _compiled_kernels(arc, nx, nu, ng, nd, nw, glo, ghi, threads > 1)

    def grid(self, X, S, D, w, h: float, DX):
        """As :meth:`NumpyBackend.grid`."""
        COST = np.empty((X.shape[0], S.shape[0]))
        with numba_threads(self.threads):
            self._grid(X, S, D, w, h, DX, COST)
        return COST

    def rows(self, Z, DX):
        """As :meth:`NumpyBackend.rows`."""
        R = Z.shape[0]
        COST, FUEL, U = np.empty(R), np.empty(R), np.empty((R, max(self.nu, 1)))
        self._rows(Z, DX, COST, FUEL, U)
        return COST, FUEL, U[:, :self.nu]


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
    """numba loops around the compiled scalar ``arc`` (closures over the model's sizes, cached on
    disk by the fingerprint of what they capture, :func:`hevoc._numba_cache.fingerprint`):
    ``grid(X, S, DD, w, h, DX, COST)`` and ``rows(Z, DX, COST, FUEL, U)``."""
    from numba import prange

    from ..._numba_cache import njit

    nin = nx + ng + nd + nw + 1
    nub = max(nu, 1)
    TOL = PATH_TOL
    BIG = K.BIG

    @njit(inline="always")
    def evaluate(z, dx, u):
        r = arc(z)
        for i in range(nx):
            dx[i] = r[i]
        for j in range(nu):
            u[j] = r[nx + 2 + j]
        ok = K.arc_within_bounds(r, nx, nu, glo, ghi, TOL)
        cost = r[nx]
        fuel = r[nx + 1]
        return ok, cost, fuel

    @njit(parallel=parallel, cache=True)  # found again by the next process (closure cells by fingerprint)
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

    @njit(cache=True)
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
