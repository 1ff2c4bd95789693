"""The candidates of the general dynamic programme and their arcs, ``(Delta x, L)`` of one RK4
step of the model (:class:`Arcs`): one fused CasADi Function, evaluated compiled (numba) or by
numpy (:mod:`~hevoc.ocp.dp.backends`), with the feasibility test of
:func:`~hevoc.ocp.candidates.step_candidates`."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ...numeric import numpy_function
from ..candidates import PATH_TOL, unit_grid
from ..tables import StateSplit
from .backends import CompiledBackend, NumpyBackend
from .split_backend import SplitBackend

__all__ = ["Arcs", "SPLIT_GAIN", "LIMIT_OFFSET", "fine_axis"]

#: the least :attr:`~hevoc.ocp.tables.StateSplit.gain` at which ``backend="auto"`` takes the split
SPLIT_GAIN = 4.0
#: ``refine_limits``: the one-sided limits of each coarse position are taken this far from it (in
#: normalised position, a fraction of the control's span): far enough that a model's test of the
#: exact value (the P2's ``split != 1``) sees another control, near enough that the cost differs from
#: the limit by rounding only (P2: 2e-9 of the split is 1e-10 g of a stage)
LIMIT_OFFSET = 1e-9


def fine_axis(line: int, refine: int, limits: bool) -> np.ndarray:
    """The refined positions in [0, 1] of a line of ``line`` uniform coarse ones: ``refine`` per
    coarse interval (the coarse ones kept), and with ``limits`` each interval's ends approached from
    inside as well (:data:`LIMIT_OFFSET`), so ``refine + 2`` per interval: the position just
    after a coarse one and the one just before the next.

    >>> fine_axis(3, 2, False).tolist()
    [0.0, 0.25, 0.5, 0.75, 1.0]
    >>> [round(float(v), 12) for v in fine_axis(2, 2, True)]
    [0.0, 1e-09, 0.5, 0.999999999, 1.0]
    """
    if not limits:  # the uniform grid, as np.linspace places it
        return np.linspace(0.0, 1.0, (line - 1) * refine + 1)
    coarse = np.linspace(0.0, 1.0, line)
    h = 1.0 / (line - 1)
    out = []
    for p in coarse[:-1]:
        out.extend([p, p + LIMIT_OFFSET])
        out.extend(p + h * np.arange(1, refine) / refine)
        out.append(p + h - LIMIT_OFFSET)
    out.append(1.0)
    return np.array(out, dtype=float)


class Arcs:
    """The candidates and their arcs: ``(Delta x, L)`` of one RK4 step of the model.

    One SX Function of a packed input ``z = [x, s, d, w, h]`` (``s`` the normalised positions of
    the gridded controls between their bounds, as :mod:`~hevoc.ocp.candidates` places them)
    returns the state increments, cost, fuel, controls (rules applied), control bounds and path
    values; it is evaluated compiled (numba, :class:`~hevoc.ocp.dp.backends.CompiledBackend`) or
    by numpy (:class:`~hevoc.ocp.dp.backends.NumpyBackend`), with the feasibility test of
    :func:`~hevoc.ocp.candidates.step_candidates`.

    Parameters
    ----------
    ocp : hevoc.ocp.OCP
    points : sequence of int
        Candidate points of each gridded control (both bounds included).
    refine : int
        The innermost gridded control's refinement (1: none; see :func:`~hevoc.ocp.dp.solve_dp`).
    backend : {"auto", "split", "compiled", "numpy"}
        The evaluation; "auto": split where it pays (:meth:`_build`), else compiled unless the
        model uses an operation the compiler does not translate.
    threads : int
        Threads of the compiled candidate evaluation.
    refine_minima : int
        Local minima along the lines whose candidate is refined (1: the best candidate alone; see
        :func:`~hevoc.ocp.dp.solve_dp`).
    refine_limits : bool
        The refined positions include each coarse position's one-sided limits (:func:`fine_axis`).

    Attributes
    ----------
    C : int
        Candidates per state (``S`` ``(C, ng)`` positions, ``D`` ``(C, nd)`` discrete values); the
        innermost gridded control varies fastest, along lines of ``line`` candidates.
    passive : list of bool
        Per state, True where nothing depends on it (its arcs are shared along its axis).
    backend : str
        The evaluation chosen, as ``diagnostics["backend"]`` reports it.
    evaluations : int
        Arcs evaluated so far.

    Examples
    --------
    The candidates of the first step of US06 from two states of the pack-temperature problem:

    >>> import hevoc, numpy as np
    >>> from hevoc.ocp.dp import Arcs
    >>> ocp = hevoc.load_problem("ecocar_thermal", cycle=hevoc.cycles.load("us06").head(20), mode="cs")
    >>> arcs = Arcs(ocp, (21,), 1, "numpy", 1)
    >>> DX, COST = arcs.grid(0, np.array([[0.35, 298.15], [0.33, 299.0]]))
    >>> DX.shape, COST.shape, arcs.passive
    ((2, 21, 2), (2, 21), [True, False])
    """

    def __init__(self, ocp, points, refine: int, backend: str, threads: int, refine_minima: int = 1,
                 refine_limits: bool = False):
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
        self._all = np.arange(self.C, dtype=np.int64)
        #: every candidate's own column (the column map of a full table, :meth:`grid`)
        self.all_columns = self._all
        #: lines (``C / line``: a combination of the discrete and outer gridded controls each)
        self.lines = self.C // self.line
        # the refinement: the innermost gridded control ``refine`` times finer (coarse positions kept)
        self.refine = int(refine) if self.line > 1 else 1
        self.refine_minima = max(1, min(int(refine_minima), self.C)) if self.refine > 1 else 1
        self.refine_limits = bool(refine_limits) and self.refine > 1
        #: refined positions per coarse interval (:func:`fine_axis`)
        self.stride = self.refine + (2 if self.refine_limits else 0)
        if self.refine > 1:
            axis = fine_axis(self.line, self.refine, self.refine_limits)
            outer = unit_grid(self.ng - 1, list(points[:-1])) if self.ng > 1 else np.zeros((0, 1))
            unit_f = np.vstack([np.repeat(outer, axis.size, axis=1), np.tile(axis, outer.shape[1])])
            fine = list(points[:-1]) + [axis.size]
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
        """Choose the evaluation of the fused Function: ``split`` (its state-free part once per
        candidate, :class:`~hevoc.ocp.dp.split_backend.SplitBackend`) where ``backend`` is "split",
        or "auto", some output depends on a state and the split saves at least :data:`SPLIT_GAIN`
        of the work per state on one thread; else compiled unless ``backend`` is "numpy" or the model uses an operation the
        compiler does not translate (then numpy, unless ``backend`` is "compiled" or "split"); its
        name, as ``diagnostics["backend"]`` reports it."""
        shape = (self.nx, self.nu, self.ng, self.nd, self.nw)
        if backend == "numpy":
            self._eval = NumpyBackend(self.F, *shape, self.glo, self.ghi)
            return "numpy"
        name = "compiled"
        try:
            if backend in ("split", "auto"):
                split = StateSplit(self.F, self.nx)
                pays = bool(split.dep) and split.gain >= SPLIT_GAIN  # passive states share their arcs already
                if backend == "split" or (pays and self.threads == 1):
                    try:
                        self._eval = SplitBackend(self.F, *shape, self.glo, self.ghi, split=split)
                        self._eval.prepare(self.S, self.D, self.ocp.W, self.ocp.h_s)
                        name = f"split (state-free part once per candidate; {split.gain:.0f}x less work per state)"
                    except NotImplementedError:
                        if backend == "split":
                            raise
            if name == "compiled":
                self._eval = CompiledBackend(self.F, *shape, self.glo, self.ghi, self.threads)
        except NotImplementedError:
            if backend in ("compiled", "split"):
                raise
            self._eval = NumpyBackend(self.F, *shape, self.glo, self.ghi)
            return "numpy (the model uses an operation the compiler does not translate)"
        x0 = self.ocp.x0[None, :]
        self.grid(0, x0)  # compile now (numba compiles on the first call), so compile_s says what it costs
        self.rows(0, x0, self.S[:1], self.D[:1])
        if self.refine > 1:
            self.block(0, x0, self.segment(np.zeros((1, 1), dtype=np.int64)).reshape(1, -1))
        if isinstance(self._eval, SplitBackend):
            self.grid_distinct(0, x0)
        self.evaluations = 0
        return name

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
        if isinstance(self._eval, SplitBackend):  # its table of the step's candidates is cached per (step, grid)
            return DX, self._eval.grid(X, S, D, w, h, DX, key=(k, bool(fine)))
        return DX, self._eval.grid(X, S, D, w, h, DX)

    def grid_distinct(self, k: int, X):
        """:meth:`grid` on the distinct candidates: ``(DX (P, U, 2), COST (P, U), cols (U,), umap
        (C,))``, the arcs of the candidates ``cols`` (ascending) and every candidate's column among
        them (-1: infeasible at every state). With the split evaluation the candidates left out
        are infeasible whatever the state or equal at every state to an earlier one; otherwise
        every candidate is kept."""
        if not isinstance(self._eval, SplitBackend):
            DX, COST = self.grid(k, X)
            return DX, COST, self._all, self._all
        X = np.ascontiguousarray(X, dtype=float).reshape(-1, self.nx)
        w = np.ascontiguousarray(self.ocp.W[:, k])
        self.evaluations += X.shape[0] * self.C
        return self._eval.grid_distinct(X, self.S, self.D, w, float(self.ocp.h_s[k]), key=(k, False))

    def block(self, k: int, X, idx):
        """Arcs of the refined candidates ``idx`` ``(P, W)`` (indices into ``S_fine``, ``D_fine``)
        at the states ``X`` ``(P, nx)``: ``DX`` ``(P, W, 2)``, ``COST`` ``(P, W)``."""
        X = np.ascontiguousarray(X, dtype=float).reshape(-1, self.nx)
        P, W = idx.shape
        if isinstance(self._eval, SplitBackend):
            self.evaluations += P * W
            return self._eval.block(X, self.S_fine, self.D_fine, np.ascontiguousarray(self.ocp.W[:, k]),
                                    float(self.ocp.h_s[k]), idx)
        DX, COST, _f, _u = self.rows(k, np.repeat(X, W, axis=0), self.S_fine[idx.ravel()], self.D_fine[idx.ravel()])
        return DX.reshape(P, W, 2), COST.reshape(P, W)

    # -- the grid's sweeps of one state (:class:`~hevoc.ocp.dp.grid.Grid`), in one compiled call ------
    @property
    def sweeps(self) -> bool:
        """Whether :meth:`reachable_1d` and :meth:`feasible_1d` run: one state, no refinement
        (the extremes are the candidates' own), the split evaluation with every step tabulated."""
        return self.nx == 1 and self.refine == 1 and isinstance(self._eval, SplitBackend) and self._eval.prepared

    def reachable_1d(self, lo, hi, t, xlo, xhi) -> int:
        """:meth:`~hevoc.ocp.dp.split_backend.SplitBackend.reachable_1d` (``lo``, ``hi`` ``(N + 1,)``
        in place; the first step without a feasible candidate, or -1), every arc it evaluates
        counted as :meth:`grid` counts them."""
        fail = self._eval.reachable_1d(lo, hi, t, xlo, xhi)
        self.evaluations += (fail if fail >= 0 else self.ocp.n_steps) * len(t) * self.C
        return fail

    def feasible_1d(self, lo, hi, iterations: int) -> None:
        """:meth:`~hevoc.ocp.dp.split_backend.SplitBackend.feasible_1d` (in place), its arcs counted."""
        self.evaluations += self._eval.feasible_1d(lo, hi, iterations) * self.C

    def segment(self, c):
        """Indices into the refined grid of the positions between the line neighbours of the
        candidates ``c`` (any shape), ``(..., 2 stride + 1)`` (clipped at the line's ends)."""
        c = np.asarray(c)
        block, q = c // self.line, c % self.line
        j = np.clip(q[..., None] * self.stride + np.arange(-self.stride, self.stride + 1), 0, self.line_fine - 1)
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
        COST, FUEL, U = self._eval.rows(Z, DX)
        return DX, COST, FUEL, U

    def phi(self, XN):
        """Terminal cost at the end states ``XN`` ``(R, nx)``."""
        v = self._phi(np.asarray(XN, dtype=float).T.reshape(self.nx, -1) if self.nx > 1 else XN[:, 0])[0]
        return np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), (XN.shape[0],))

