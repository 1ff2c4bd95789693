"""Dynamic programming on a general :class:`~hevoc.ocp.OCP` of one or two states.

The recursion of the one-state DP (:mod:`hevoc.dp`, seed 4.65-4.71) on a tensor grid of the
states, with the cost-to-go interpolated bilinearly (linearly for one state):

    V_k(x) = min_c  L_k(x, c) + V_{k+1}(x + Delta_k(x, c)),

``(Delta_k, L_k)`` the state increment and running cost of one RK4 step of the model
(:attr:`~hevoc.ocp.model.ModelFunctions.rk4`, the step :meth:`OCP.simulate` integrates) under
the candidate ``c``. The candidates are those of :mod:`hevoc.ocp.candidates`, shared with PMP:
the tensor grid of the gridded controls between their bounds at the state (``control_points``
each, both bounds included), times every combination of the discrete controls; controls with a
rule follow it; a candidate is feasible where :func:`~hevoc.ocp.candidates.step_candidates`
says so (same tolerance). Around each state's best candidate the innermost gridded control is
refined ``refine`` times finer (the gap of a control grid is linear in its spacing where the
optimum sits on a kink of the cost, the genset reaching its minimum as the brakes start). The
arcs that end exactly on a state bound, or on an edge of the feasible set, are taken too (by
interpolation between the two candidates that bracket it backwards, by root-finding on the model
forwards): holding a full storage while the brakes take the rest is no grid candidate, and the
cell lost at every such step adds up.

**State grid.** ``grid={"zeta": 301, "T_K": 25}`` (points) or explicit increasing arrays (the
same nodes at every time node). With points, each state's nodes at time node ``k`` span its
bounds at ``k`` intersected with the set reachable from ``x0`` (a forward sweep of the
candidates from a 3-point sample of each axis) and with the set from which the final condition
can still be reached (a backward sweep): time-varying bounds are grid edges, a pack temperature
that can only rise a few kelvin over a cycle is not spread over the 130 K of its bounds, the
grid of a fixed final state narrows to the band from which the target is reachable, and the
highest temperature from which a later forced heating still fits under a bound is a grid edge.
End states outside the bounds of the next node are infeasible (checked on the state, not on the
grid). Nodes that are infeasible nonetheless carry a steep penalty from the nearest feasible
node (:func:`hevoc.ocp._dp_kernels.soften`: pessimistic within the last cell, not optimistic).

**Passive states.** A state on which neither the dynamics, the cost, the path constraints nor
the control bounds and rules depend (the SOE with a constant V_oc) has increments and costs
independent of its value: the arcs are evaluated on the grid of the other states only and
shared along its axis (exact; ``diagnostics["arc_grid"]`` says which grid the arcs ran on).

**Terminal conditions, without grid bias.** The last step is solved exactly against the
terminal condition, not against a grid: ``V_{N-1}(x) = min L + phi(x_N)`` with ``phi`` the
terminal cost evaluated at the arc's end state and every window checked on it; for a
``'fixed'`` state only the arcs that land on the target count, found by root-finding
(Illinois) along every line of candidates that brackets the target, so ``V_{N-1}`` is exact
where the target is reachable and infeasible elsewhere. One fixed state can be landed on (give
others a window).

**Forward pass on the model.** From ``x0``, each step evaluates the candidates at the actual
state, chooses against ``V_{k+1}`` (cubic Hermite interpolation, C1, where its stencil is
feasible: a choice on the bilinear interpolant is pulled to the grid lines; cells next to the
edge of the feasible set only if nothing else is feasible), refines between the neighbours of
the choice, tries the arcs that land on a bound, and takes the model's step (the last step lands
exactly). **Co-states** ``lambda_i = dV_k/dx_i`` at the trajectory's state (central differences
on the grid, interpolated; ``H = L + lambda^T f``), in cost units per unit of the state,
``lambda_resolved`` False where the stencil reads a node at the edge of the feasible set, where
the cost-to-go has a kink, and next to an edge of the feasible set the grid follows (over the
closing stretch before a fixed target); there the co-state is interpolated between the resolved
nodes around. At ``t_f`` a free state's co-state is ``dphi/dx``.

**Memory**: the cost-to-go of every time node, ``(N + 1) x n0 x n1`` floats and as many flags
(``diagnostics["cost_to_go_bytes"]``), plus one step's arcs.

Examples
--------
>>> import hevoc
>>> from hevoc.ocp import from_problem
>>> from hevoc.ocp.dp import solve_dp
>>> ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(100), mode="cs"))
>>> sol = solve_dp(ocp, grid={"zeta": 101}, backend="numpy")  # numpy: no compile for a short run
>>> round(sol.fuel_g, 2), round(sol.final_state["zeta"], 9), sol.diagnostics["arc_grid"]
(69.66, 0.35, 'none (every state passive)')
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time

import casadi as ca
import numpy as np

from .._checks import nearest
from .._threads import numba_threads
from ..errors import ParameterError, SolverError, UnknownKeyError
from . import _dp_kernels as K
from ..options import OcpDPOptions, takes
from .candidates import PATH_TOL, unit_grid
from .solution import build_ocp_solution

__all__ = ["solve_dp", "DEFAULT_GRID"]

#: default grid points per state, by number of states
DEFAULT_GRID = {1: (601,), 2: (201, 25)}
#: relative tolerance (of each state's span) of the state bounds and terminal conditions
STATE_TOL = 1e-9
#: relative spread of the cost-to-go's slopes around a state above which the co-state is a kink
KINK = 0.02
#: points per axis of the sample the reachable-set sweep starts each step from
_HULL_SAMPLE = 3
#: iterations of the landing root-finder (Illinois: superlinear; 1e-15 in SOE within ~10)
_ROOT_ITERATIONS = 60
_BACKENDS = ("auto", "compiled", "numpy")


# -- options --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Options:
    grid: dict
    control_points: tuple
    refine: int
    backend: str
    threads: int


def _int_option(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) and not (
            isinstance(value, numbers.Real) and float(value).is_integer()):
        raise ParameterError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ParameterError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _grid_option(ocp, grid) -> dict:
    """``{state: points (int) or nodes (array)}`` for every state, defaults filled in."""
    names = ocp.state_names
    if len(names) > 2:
        raise ParameterError(
            f"dynamic programming grids at most two states (its tables grow as the product of the "
            f"grids); this problem has {len(names)}: {', '.join(names)}. Use collocation or PMP")
    out = dict(zip(names, DEFAULT_GRID[len(names)]))
    if grid is None:
        return out
    if not isinstance(grid, dict):
        raise ParameterError(f"grid must be a dict {{state: points or array of nodes}}, got {grid!r}; "
                             f"states: {', '.join(names)}")
    for key, spec in grid.items():
        if key not in names:
            raise UnknownKeyError(f"unknown state '{key}' in grid{nearest(str(key), names)}; "
                                  f"states: {', '.join(names)}")
        if np.ndim(spec) == 0:
            out[key] = _int_option(spec, f"grid['{key}'] (points)", 3)
            continue
        nodes = np.asarray(spec, dtype=float).ravel()
        if nodes.size < 3 or not np.all(np.isfinite(nodes)) or np.any(np.diff(nodes) <= 0):
            raise ParameterError(f"grid['{key}']: give at least 3 finite, strictly increasing nodes, got {spec!r}")
        i = names.index(key)
        if not nodes[0] <= ocp.x0[i] <= nodes[-1]:
            raise ParameterError(f"grid['{key}'] spans [{nodes[0]}, {nodes[-1]}] but the initial value is {ocp.x0[i]}")
        out[key] = nodes
    return out


def _parse_options(ocp, grid, control_points, refine, backend, threads) -> _Options:
    fn = ocp.functions
    ng = len(fn.gridded)
    if np.ndim(control_points) == 0:
        points = (_int_option(control_points, "control_points", 2),) * ng
    else:
        points = tuple(_int_option(p, "control_points[]", 2) for p in control_points)
        if len(points) != ng:
            names = [ocp.model.control_names[j] for j in fn.gridded]
            raise ParameterError(f"control_points: give one number or one per gridded control ({ng}: "
                                 f"{', '.join(names)}), got {len(points)}")
    if backend not in _BACKENDS:
        raise ParameterError(f"unknown backend {backend!r}{nearest(str(backend), _BACKENDS)}; "
                             f"valid: {', '.join(_BACKENDS)}")
    return _Options(grid=_grid_option(ocp, grid), control_points=points,
                    refine=_int_option(refine, "refine", 1), backend=backend,
                    threads=_int_option(threads, "threads", 1))


# -- the arcs: one fused Function of the model ------------------------------------------------------
def _state_span(ocp) -> np.ndarray:
    """Scale of each state: its bounds' span where finite, else max(1, |x0|)."""
    span = np.max(ocp.x_hi, axis=1) - np.min(ocp.x_lo, axis=1)
    return np.where(np.isfinite(span) & (span > 0), span, np.maximum(1.0, np.abs(ocp.x0)))


class _Arcs:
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
        from ..numeric import numpy_function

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
        from ..numeric import numpy_function

        self._np = numpy_function(self.F)
        if backend == "numpy":
            return "numpy"
        try:
            from ..numeric import compiled_scalar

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


# -- the state grid ---------------------------------------------------------------------------------
class _Grid:
    """The nodes of each state at every time node: ``A[i]`` ``(N + 1, n_i)`` (a second axis of
    one node for a one-state problem), ``uniform[i]``, ``varying`` (nodes follow the bounds and
    the reachable set per time node)."""

    def __init__(self, ocp, arcs: _Arcs, spec: dict):
        N = ocp.n_steps
        names = ocp.state_names
        self.names = names
        self.tol = np.zeros(2)
        self.tol[:ocp.functions.nx] = STATE_TOL * _state_span(ocp)
        self.lo = np.full((2, N + 1), -np.inf)
        self.hi = np.full((2, N + 1), np.inf)
        self.lo[:len(names)], self.hi[:len(names)] = ocp.x_lo, ocp.x_hi
        self.lo[:len(names), N] = ocp.x_final_lo
        self.hi[:len(names), N] = ocp.x_final_hi
        counts = [spec[n] if np.ndim(spec[n]) == 0 else None for n in names]
        #: per state, the grid edges (per time node) set by the feasible set, not the reachable one:
        #: with the state bounds, the values arcs land on (:func:`_bound_targets`)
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

    def _reachable(self, ocp, arcs: _Arcs):
        """Per time node, the box of states reachable from ``x0`` within the bounds: a forward sweep
        of every candidate from a sample of the previous box (3 points per axis, corners
        included), the end states clipped into the bounds (not discarded: from the edge of the box
        an arc may leave the bounds while the same arc from inside does not). An estimate, exact
        for dynamics monotone in the state; the DP never leaves it, so it is the grid's range."""
        N, nx = ocp.n_steps, ocp.functions.nx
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

    def _feasible(self, ocp, arcs: _Arcs, lo, hi):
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
        """``(n0, n1)`` mask of the nodes outside the state bounds of time node ``k``."""
        a0, a1 = self.A[0][k][:, None], self.A[1][k][None, :]
        t = self.tol
        return ((a0 < self.lo[0, k] - t[0]) | (a0 > self.hi[0, k] + t[0])
                | (a1 < self.lo[1, k] - t[1]) | (a1 > self.hi[1, k] + t[1]))


def _extreme(arcs: _Arcs, k: int, X, values, ok, i: int, arg, offset, others=None) -> float:
    """The extreme (``arg``: ``np.nanargmin`` or ``np.nanargmax``) of ``values`` ``(P, C)`` (state
    ``i``'s end state or increment of the candidates at the states ``X``, NaN where not ``ok``),
    including the refined positions around the extreme candidate, which the DP also takes (the
    least heating is near zero current, between two candidates): ``offset`` is added to their
    increments (``X[p, i]`` for end states, 0 for increments); ``others``: (lo, hi) the other
    states' end states must keep to."""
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


# -- landing on a value: brackets along the lines of candidates, then roots ------------------------
def _brackets(arcs: _Arcs, X, DX, COST, targets, include_exact: bool):
    """The pairs of consecutive candidates of a line whose end states bracket a target value.

    ``X`` ``(P, nx)`` states, ``DX``/``COST`` their candidates; ``targets``: ``[(state, value)]``.
    Returns arrays ``(point, candidate, state, value, r0, r1)``, ``r`` the end state minus the
    value at the two candidates. ``include_exact``: a candidate that ends on the value within
    round-off counts as a bracket of itself (for a fixed target, where only landings count).
    """
    out = [[] for _ in range(6)]
    if arcs.line < 2 and not include_exact:
        return tuple(np.array(o) for o in out)
    same_line = (np.arange(arcs.C - 1) + 1) % arcs.line != 0
    feas = COST < K.HALF_BIG
    for s, b in targets:
        R = X[:, s][:, None] + DX[:, :, s] - b
        r0, r1 = R[:, :-1], R[:, 1:]
        hit = same_line[None, :] & feas[:, :-1] & feas[:, 1:] & (r0 * r1 < 0)
        p, c = np.nonzero(hit)
        items = [p, c, np.full(p.size, s), np.full(p.size, b), r0[p, c], r1[p, c]]
        if include_exact:
            pe, ce = np.nonzero(feas & (R == 0.0))
            ce_lo = np.minimum(ce, arcs.C - 2)
            items = [np.concatenate([items[0], pe]), np.concatenate([items[1], ce_lo]),
                     np.concatenate([items[2], np.full(pe.size, s)]), np.concatenate([items[3], np.full(pe.size, b)]),
                     np.concatenate([items[4], np.where(ce == ce_lo, 0.0, R[pe, ce_lo])]),
                     np.concatenate([items[5], np.where(ce == ce_lo, R[pe, np.minimum(ce + 1, arcs.C - 1)], 0.0)])]
        for o, v in zip(out, items):
            o.append(np.asarray(v))
    return tuple(np.concatenate(o) if o else np.array([]) for o in out)


def _land(arcs: _Arcs, grid: _Grid, k: int, X, br):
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
class _Choice:
    """The best arc of each point: total cost, positions ``S``, discrete values ``D``."""

    total: np.ndarray
    S: np.ndarray
    D: np.ndarray


def _terminal_targets(ocp):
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


def _final_step(ocp, arcs: _Arcs, grid: _Grid, X, DX, COST) -> _Choice:
    """``min L + phi(x_N)`` over the arcs of the last step from the states ``X`` ``(P, nx)``
    (``DX``, ``COST``: their candidates), every final window checked on the end state; with a
    fixed final state only the arcs that land on it (roots) count."""
    k, nx = ocp.n_steps - 1, arcs.nx
    lo, hi, tol = ocp.x_final_lo, ocp.x_final_hi, grid.tol[:nx]
    fixed, targets = _terminal_targets(ocp)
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
    br = _brackets(arcs, X, DX, COST, targets, include_exact=fixed is not None)
    if br[0].size:
        p, Sr, Dr, DXr, COSTr, _f, _u = _land(arcs, grid, k, X, br)
        tot = totals(X[p] + DXr[:, :nx], COSTr)
        order = np.lexsort((tot, p))  # per point, its best landing first
        first = np.ones(order.size, dtype=bool)
        first[1:] = p[order][1:] != p[order][:-1]
        sel = order[first]
        better = tot[sel] < best[p[sel]]
        q = p[sel][better]
        best[q], S[q], D[q] = tot[sel][better], Sr[sel][better], Dr[sel][better]
    return _Choice(best, S, D)


# -- backward recursion -----------------------------------------------------------------------------
@dataclasses.dataclass
class _Tables:
    """The cost-to-go ``V`` ``(N + 1, n0, n1)`` and the nodes at the edge of the feasible set
    ``S`` (penalised, or their best arc reads a penalised node)."""

    V: np.ndarray
    S: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.V.nbytes + self.S.nbytes)


def _bound_targets(grid: _Grid, nx: int, k: int):
    """The values of time node ``k`` arcs land on (candidates between two of the grid): the state
    bounds that lie on its grid, and the grid's edges where the feasible set sets them (not where
    the reachable set does: only the extreme candidates reach those)."""
    ts, tv = [], []
    for i in range(nx):
        a = grid.A[i][k]
        values = [grid.lo[i, k], grid.hi[i, k]] + list(grid.feasible_edges[i][:, k])
        for v in sorted(set(float(v) for v in values if np.isfinite(v))):
            if a[0] - grid.tol[i] <= v <= a[-1] + grid.tol[i]:
                ts.append(i)
                tv.append(v)
    return np.array(ts, dtype=np.int64), np.array(tv, dtype=float)


def _backward(ocp, arcs: _Arcs, grid: _Grid) -> _Tables:
    N, nx = ocp.n_steps, arcs.nx
    n0, n1 = grid.shape
    V = np.empty((N + 1, n0, n1))
    S = np.zeros((N + 1, n0, n1), dtype=np.bool_)
    arg = np.empty((n0, n1), dtype=np.int64)
    Y = np.zeros((n0, n1, 2))  # the best arcs' end states
    kappa = np.zeros(2)
    XN = grid.nodes(N)[:, :nx]
    V[N] = arcs.phi(XN).reshape(n0, n1)
    S[N] = grid.outside(N)
    V[N][S[N]] = K.BIG
    amap = grid.active_index(arcs.passive)
    act0, act1 = grid.active_flags(arcs.passive)
    DX, COST = arcs.grid(N - 1, grid.active_nodes(N - 1, arcs.passive))
    V[N - 1] = _final_step(ocp, arcs, grid, grid.nodes(N - 1)[:, :nx], DX[amap], COST[amap]).total.reshape(n0, n1)
    P = np.zeros((n0, n1), dtype=np.bool_)  # penalised or penalty-derived nodes of the step after
    _close(V, S, P, grid, N - 1, kappa)
    for k in range(N - 2, -1, -1):
        Xa = grid.active_nodes(k, arcs.passive)
        DX, COST = arcs.grid(k, Xa)
        ts, tv = _bound_targets(grid, nx, k + 1)
        nxt = (grid.A[0][k + 1], grid.A[1][k + 1], *grid.inv(k + 1), V[k + 1], grid.lo[:, k + 1],
               grid.hi[:, k + 1], grid.tol)
        if act0:
            K.backward_step(grid.A[0][k], grid.A[1][k], act0, act1, DX, COST, arcs.line, *nxt, ts, tv, V[k], Y, arg)
        else:  # the same, loops ordered for a passive first state
            K.backward_step_passive0(grid.A[0][k], grid.A[1][k], act1, DX, COST, arcs.line, *nxt, ts, tv, V[k], Y, arg)
        if arcs.refine > 1:
            DXr, COSTr = _refined_arcs(arcs, grid, k, Xa, amap, arg.ravel())
            K.backward_rows(grid.A[0][k], grid.A[1][k], DXr, COSTr, *nxt, ts, tv, V[k], Y)
        P_k = np.empty_like(P)
        K.edge_weights(Y, V[k], grid.A[0][k + 1], grid.A[1][k + 1], *grid.inv(k + 1), P, S[k + 1], P_k, S[k])
        P = P_k
        _close(V, S, P, grid, k, kappa)
    return _Tables(V, S)


def _refined_arcs(arcs: _Arcs, grid: _Grid, k: int, Xa, amap, arg):
    """The arcs of the refined positions between the line neighbours of each node's best
    candidate ``arg`` (``(P,)``, -1: none): ``(DX (P, W, 2), COST (P, W))``, evaluated once per
    distinct (active node, best candidate): nodes along a passive axis share them."""
    key = amap * arcs.C + np.maximum(arg, 0)
    pairs, inverse = np.unique(key, return_inverse=True)
    a, c = pairs // arcs.C, pairs % arcs.C
    seg = arcs.segment(c)
    U, W = seg.shape
    DXr, COSTr, _f, _u = arcs.rows(k, np.repeat(Xa[a], W, axis=0), arcs.S_fine[seg.ravel()], arcs.D_fine[seg.ravel()])
    DXr, COSTr = DXr.reshape(U, W, 2)[inverse], COSTr.reshape(U, W)[inverse]
    COSTr[arg < 0] = K.BIG
    return np.ascontiguousarray(DXr), np.ascontiguousarray(COSTr)


def _close(V, S, P, grid: _Grid, k: int, kappa) -> None:
    """Nodes outside the bounds of time node ``k`` infeasible (explicit grids), then the
    penalty of :func:`_dp_kernels.soften` (penalised nodes flagged in ``S`` and ``P``)."""
    V[k][grid.outside(k)] = K.BIG
    bad = V[k] >= K.HALF_BIG
    K.soften(V[k], P, grid.A[0][k], grid.A[1][k], kappa)
    S[k] |= bad


# -- forward pass -----------------------------------------------------------------------------------
@dataclasses.dataclass
class _Path:
    X: np.ndarray
    U: np.ndarray
    D: np.ndarray
    S: np.ndarray
    fuel: np.ndarray


def _forward_step(ocp, arcs: _Arcs, grid: _Grid, tables: _Tables, k: int, x):
    """The best arc of step ``k`` from the actual state ``x`` against ``V_{k+1}``: candidates,
    a refinement between the neighbours of the best, and the arcs that land on a bound."""
    nx = arcs.nx
    X = x[None, :]
    DX, COST = arcs.grid(k, X)
    x1 = float(x[1]) if nx > 1 else 0.0
    args = (tables.V[k + 1], tables.S[k + 1], grid.A[0][k + 1], grid.A[1][k + 1], *grid.inv(k + 1), grid.lo[:, k + 1],
            grid.hi[:, k + 1], grid.tol, float(x[0]), x1)
    tot = np.empty(arcs.C)
    strict = True  # away from the edge of the feasible set where possible: penalised values there are guesses
    K.totals(*args, DX[0], COST[0], strict, tot)
    if np.min(tot) >= K.HALF_BIG:
        strict = False
        K.totals(*args, DX[0], COST[0], strict, tot)
    c = int(np.argmin(tot))
    if tot[c] >= K.HALF_BIG:
        return None
    if arcs.refine > 1:
        seg = arcs.segment(c)
        S_r, D_r = arcs.S_fine[seg], arcs.D_fine[seg]
    else:
        S_r, D_r = np.zeros((0, arcs.ng)), np.zeros((0, arcs.nd))
    ts, tv = _bound_targets(grid, nx, k + 1)
    br = _brackets(arcs, X, DX, COST, list(zip(ts.tolist(), tv.tolist())), include_exact=False)
    near = (br[1] == c) | (br[1] == c - 1)  # a landing beats the best candidate only next to it
    br = tuple(b[near] for b in br)
    if br[0].size:
        _p, S_l, D_l, _dx, _c, _f, _u = _land(arcs, grid, k, X, br)
        S_r, D_r = np.vstack([S_r, S_l]), np.vstack([D_r, D_l])
    best, s_best, d_best = tot[c], arcs.S[c], arcs.D[c]
    if S_r.shape[0]:
        DXr, COSTr, _f, _u = arcs.rows(k, np.repeat(X, S_r.shape[0], axis=0), S_r, D_r)
        tr = np.empty(S_r.shape[0])
        K.totals(*args, DXr, COSTr, strict, tr)
        j = int(np.argmin(tr))
        if tr[j] < best:
            best, s_best, d_best = tr[j], S_r[j], D_r[j]
    return s_best, d_best


def _forward(ocp, arcs: _Arcs, grid: _Grid, tables: _Tables) -> _Path:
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
            ch = _final_step(ocp, arcs, grid, x[None, :], DX, COST)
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
    return _Path(X, U, D, S, fuel)


# -- co-states --------------------------------------------------------------------------------------
def _costates(ocp, grid: _Grid, tables: _Tables, path: _Path):
    """``dV_k/dx`` along the trajectory and where it is resolved (see the module docstring)."""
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
    # at t_f: dphi/dx for a free state (exact) inside its window; a fixed state keeps the last value
    xf = ca.SX.sym("xf", nx)
    dphi = np.asarray(ca.Function("dphi", [xf], [ocp.terminal(xf)[1]])(path.X[:, N])).ravel()
    for i, name in enumerate(ocp.state_names):
        edge = min(path.X[i, N] - ocp.x_final_lo[i], ocp.x_final_hi[i] - path.X[i, N]) <= grid.tol[i]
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


def _unresolved_near_edges(ocp, grid: _Grid, path: _Path) -> np.ndarray:
    """``(N + 1,)`` True where no co-state is resolved: within a tenth of a state's span of a grid
    edge the feasible set sets (the cost-to-go bends towards it, e.g. over the closing stretch
    before a fixed target; the continuous problem's co-state need not), within two cells of a
    state bound, where an axis is widened beyond a reachable set narrower than a thousandth of the
    bounds (the first nodes from ``x0``), and, before a fixed final state, over the stretch where the gridded controls
    stay on a bound to the end (a kink along the path)."""
    N, nx = ocp.n_steps, ocp.functions.nx
    span = _state_span(ocp)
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


# -- the method -------------------------------------------------------------------------------------
@takes(OcpDPOptions)
def solve_dp(ocp, *, grid=None, control_points=101, refine: int = 8, backend: str = "auto", threads: int = 1):
    """Solve the general ``ocp`` (one or two states) by dynamic programming.

    Parameters
    ----------
    ocp : hevoc.ocp.OCP
    grid : dict, optional
        ``{state: points or array of nodes}``; defaults :data:`DEFAULT_GRID` (601 points for one
        state, 201 x 25 for two). Points span, at every time node, the state's bounds within the
        set reachable from ``x0``; arrays are the same nodes at every time node (increasing,
        possibly non-uniform), nodes outside the bounds infeasible.
    control_points : int or sequence of int
        Candidate values of each gridded control per step, both bounds included (>= 2): one
        number, or one per gridded control. Discrete controls are enumerated, ruled controls
        follow their rule.
    refine : int
        Local refinement of the innermost gridded control (>= 1; 1: none): between the two
        neighbours of each state's best candidate, positions ``refine`` times finer are tried,
        backwards and forwards. The DP's error from the control grid is linear in its spacing
        where the optimum sits on a kink of the cost (the genset reaching its minimum as the
        brakes start, a bound of another control), so this pays: UDDS charge-sustaining, 101
        candidates, ``V_0`` 1.1 g above the optimum without it, 0.1 g with 8.
    backend : {"auto", "compiled", "numpy"}
        Evaluation of the model's arcs: compiled with numba (``auto``, unless the model uses an
        operation the compiler does not translate) or numpy on whole arrays (slower, no compile).
    threads : int
        Threads of the compiled candidate evaluation (1: single-threaded, which suits a busy
        machine; the recursion itself is single-threaded).

    Returns
    -------
    Solution
        ``method="dp"``, built by :func:`~hevoc.ocp.solution.build_ocp_solution` (fuel and cost
        re-evaluated on the continuous model); ``diagnostics``: ``grid`` (points per state),
        ``grid_varying``, ``control_points``, ``candidates_per_step``, ``backend``, ``threads``,
        ``passive_states``, ``arc_grid`` (the states the arcs are evaluated on), ``landing``
        (the fixed final state landed on), ``arc_evaluations``, ``cost_to_go_bytes``,
        ``cost_to_go_shape``, ``edge_node_fraction``, ``cost_to_go`` (``V_0(x0)``, cost units),
        ``compile_s``, ``grid_s``, ``backward_s``, ``forward_s``.

    Raises
    ------
    ParameterError
        More than two states, bad options, more than one fixed final state, a fixed final state
        without a gridded control to land with.
    SolverError
        No feasible trajectory on the grid (``status``: ``infeasible_on_grid``,
        ``infeasible_forward``, ``infeasible_reachable_set``).
    """
    t0 = time.perf_counter()
    opts = _parse_options(ocp, grid, control_points, refine, backend, threads)
    _check_terminal(ocp)
    K.warm_up()
    arcs = _Arcs(ocp, opts.control_points, opts.refine, opts.backend, opts.threads)
    t_compile = time.perf_counter()
    state_grid = _Grid(ocp, arcs, opts.grid)
    t_grid = time.perf_counter()
    tables = _backward(ocp, arcs, state_grid)
    t_back = time.perf_counter()
    v0 = _value_at_start(ocp, state_grid, tables)
    path = _forward(ocp, arcs, state_grid, tables)
    lam, resolved = _costates(ocp, state_grid, tables, path)
    t_fwd = time.perf_counter()
    diagnostics = _diagnostics(ocp, opts, arcs, state_grid, tables, v0, (t0, t_compile, t_grid, t_back, t_fwd))
    return build_ocp_solution(ocp, "dp", path.X, path.U, path.D, lam, status="optimal_on_grid", success=True,
                              iterations=0, solve_s=t_fwd - t0, lambda_resolved=np.all(resolved, axis=0),
                              diagnostics=diagnostics)


def _check_terminal(ocp) -> None:
    fixed = [k for k in ocp.state_names if ocp.final_kind[k] == "fixed"]
    if len(fixed) > 1:
        raise ParameterError(
            f"dynamic programming lands exactly on one fixed final state; {', '.join(fixed)} are all fixed. Give the "
            f"others a window, e.g. final={{'{fixed[1]}': (lo, hi)}}")
    if fixed and not ocp.functions.gridded:
        raise ParameterError(f"dynamic programming lands on the fixed final {fixed[0]} with a gridded control; this "
                             "model has none (only discrete or ruled controls): give the state a window (lo, hi)")


def _value_at_start(ocp, grid: _Grid, tables: _Tables) -> float:
    x1 = float(ocp.x0[1]) if ocp.functions.nx > 1 else 0.0
    v, edge = K.value_start(tables.V[0], tables.S[0], grid.A[0][0], grid.A[1][0], *grid.inv(0), float(ocp.x0[0]), x1)
    if v >= K.HALF_BIG or edge > 0.5:
        raise SolverError(
            f"dynamic programming found no feasible trajectory from {dict(zip(ocp.state_names, ocp.x0.tolist()))} "
            f"on the grid {dict(zip(ocp.state_names, grid.shape))} (the cost-to-go is infeasible or penalised "
            "there); refine the grid or check the bounds and the final condition", status="infeasible_on_grid")
    return float(v)


def _diagnostics(ocp, opts, arcs: _Arcs, grid: _Grid, tables: _Tables, v0: float, times) -> dict:
    t0, t_compile, t_grid, t_back, t_fwd = times
    names = ocp.state_names
    passive = [n for n, p in zip(names, arcs.passive) if p]
    active = [n for n, p in zip(names, arcs.passive) if not p]
    fixed, _ = _terminal_targets(ocp)
    return {
        "grid": dict(zip(names, grid.shape)),
        "grid_varying": bool(grid.varying),
        "control_points": list(opts.control_points),
        "candidates_per_step": int(arcs.C),
        "refine": arcs.refine,
        "backend": arcs.backend,
        "threads": opts.threads,
        "passive_states": passive,
        "arc_grid": ", ".join(active) if passive and active else ("none (every state passive)" if passive else "full"),
        "landing": names[fixed] if fixed is not None else None,
        "arc_evaluations": int(arcs.evaluations),
        "cost_to_go_bytes": tables.nbytes,
        "cost_to_go_shape": list(tables.V.shape),
        "edge_node_fraction": float(tables.S.mean()),
        "cost_to_go": v0,
        "compile_s": t_compile - t0,
        "grid_s": t_grid - t_compile,
        "backward_s": t_back - t_grid,
        "forward_s": t_fwd - t_back,
    }
