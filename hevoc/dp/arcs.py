"""The arc evaluators of the one-state dynamic programme: one strategy per way of evaluating the
arcs ``(d_k, c_k)`` (SOE increment and running cost of a step), behind one interface.

- :class:`SeparableArcs` ("separable"): the arcs do not depend on the SOE; each (step, control)
  is evaluated once, ``grid_control`` evaluations per step instead of ``grid_soe x grid_control``.
- :class:`TabulatedArcs` ("tabulated"): the increment depends on the SOE and the power only,
  the cost not on the SOE, the step is uniform: one increment table over (SOE x power) serves
  every step.
- :class:`CompiledArcs` ("compiled"): the model compiled into the numba loop
  (:func:`hevoc.numeric.compiled_scalar`), for problems above ``hevoc.settings.dp_compile_above``
  arc evaluations, where the compilation (a few seconds per model) pays off.
- :class:`NumpyArcs` ("numpy"): the model evaluated in numpy on whole (grid x controls) arrays.

Compiled and numpy are one discretisation evaluated two ways: the same arcs, the same storage-limit
test (:meth:`_StateDependent.within_limits`, the model's limits at both ends of an arc), the same
forward choice (the candidates and the local refinement, by the criterion of the backward step,
4.70), so they agree to rounding. The tabulated path also offers the storage's own limits and the
controls that land on an SOE bound, in both of its passes.

:func:`arc_evaluator` chooses among them from ``problem.structure`` and the settings.
"""

from __future__ import annotations

import numpy as np

from ..errors import SolverError
from ..candidates import BRAKE_POINTS
from ..numeric import compiled_map, compiled_scalar
from ..problem import row
from ..settings import settings
from . import loops
from .loops import BIG
from .model import arc_costs, arcs, mark, step

__all__ = ["ArcEvaluator", "SeparableArcs", "TabulatedArcs", "CompiledArcs", "NumpyArcs", "arc_evaluator",
           "CHUNK_STEPS", "REFINE_POINTS"]

#: steps per chunk of arcs evaluated at once (bounds the memory of the backward pass)
CHUNK_STEPS = 2000
#: points of the forward pass's local refinement between the neighbours of a chosen candidate
REFINE_POINTS = 17
#: the tabulated path's walk (:func:`hevoc.dp.walk.backward_table_walk`): relative tolerances of
#: its certificates (the cost-to-go not increasing, the table's rows concave; the costs' slopes,
#: against the largest) and its band (candidates within 1e-9 of the least total are all evaluated)
WALK_TOL = 1e-12
WALK_SLOPE_TOL = 1e-9
WALK_BAND = 1e-9
#: a step whose candidates fall into more convex runs than this is searched in full (the walk's
#: cost grows with the runs)
MAX_RUNS = 16
#: power points of the increment table of the tabulated path (linear interpolation in the power
#: between them: an error below 1e-9 in SOE for a 2 MJ ultracapacitor at 100 W spacing)
TABLE_POWER_POINTS = 4001


def _kernels():
    """The numba kernels of the state-dependent paths (imported when one runs: the separable path
    needs only the C loops of :mod:`hevoc.dp.loops`, and a solve on it never imports numba)."""
    from . import kernels

    return kernels


def _walk():
    """The tabulated path's backward step (:mod:`hevoc.dp.walk`, numba), imported when it runs."""
    from . import walk

    return walk


def _blocks() -> int:
    """The blocks of grid states a tabulated backward step cuts its states into, one per thread of
    the walk: the user's threads where they chose them (``hevoc.settings.threads`` or
    ``HEVOC_THREADS``; :func:`hevoc._threads.kernel_threads`, within numba's pool), else one. One per step's parallel region costs ~28 us against ~150 us of
    the walk's work, and on a 2-core machine the walk on two threads was no faster than on one
    (the truck's shift, idle, alternating: 10.1 and 8.5 s wall against 9.4 and 8.4 s, 11.8 and
    9.4 s of CPU against 9.4 and 8.4)."""
    from .._threads import kernel_threads, threads_chosen

    return kernel_threads() if threads_chosen() else 1


def arc_evaluator(problem, grid, n_controls: int) -> "ArcEvaluator":
    """The arc evaluator for ``problem`` on ``grid`` with ``n_controls`` candidates per step (plus
    the braking ones): separable, else tabulated, else compiled above
    ``hevoc.settings.dp_compile_above`` arc evaluations, else numpy.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.dp.grid import Grid
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> arc_evaluator(p, Grid(p.zeta_min, p.zeta_max, 601), 201).name
    'separable'
    """
    if problem.structure.arcs_separable and not problem.soe_dependent_bounds:
        return SeparableArcs(problem, grid)
    if problem.structure.arcs_tabulable:
        return TabulatedArcs(problem, grid)
    if grid.n * (n_controls + BRAKE_POINTS - 1) * problem.n_steps > settings.dp_compile_above:
        return CompiledArcs(problem, grid)
    return NumpyArcs(problem, grid)


def _row_ok(row) -> bool:
    """The finite part of an increment table's row is contiguous, decreasing and concave in the
    power (within ``WALK_TOL`` of its scale): a walk may search the row."""
    fin = np.flatnonzero(np.isfinite(row))
    if fin.size < 3 or fin[-1] - fin[0] + 1 != fin.size:
        return False
    r = row[fin[0]:fin[-1] + 1]
    return bool(np.all(np.diff(r) < 0) and np.all(np.diff(r, 2) <= WALK_TOL * float(np.abs(r).max())))


def convex_runs(U, c):
    """The runs of one step's candidates ``U`` along which the powers increase and the costs ``c``
    are finite and convex in the power: their starts, then ``U.size`` (int64;
    :func:`hevoc.dp.kernels.convex_runs`). A run grows while the power does not decrease, the next
    slope is not below the last (within ``WALK_SLOPE_TOL`` of the step's largest slope: the costs'
    rounding), equal powers keep equal costs and the cost is finite; a candidate of infinite cost
    (``>= BIG / 2``) is a run of its own.

    Examples
    --------
    >>> convex_runs(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]), np.array([4.0, 2.0, 1.0, 3.0, 2.5, 2.0])).tolist()
    [0, 3, 6]
    >>> convex_runs(np.array([0.0, 1.0, 2.0, 1.5, 1.0]), np.array([3.0, 2.0, 1.5, 1.6, 1.7])).tolist()
    [0, 3, 4, 5]
    """
    U = np.ascontiguousarray(U, dtype=float)
    c = np.ascontiguousarray(c, dtype=float)
    out = np.empty(U.size + 1, dtype=np.int64)
    n = _kernels().convex_runs(U, c, WALK_SLOPE_TOL, BIG / 2, out)
    return out[:n].copy()


def _no_control(problem, k, nz, where="on the forward pass"):
    return SolverError(
        f"dynamic programming: no feasible control at step {k} (t = {problem.t_s[k]:g} s) "
        f"{where}; the SOE grid is too coarse for this problem (grid_soe={nz})",
        status="infeasible_forward",
    )


class ArcEvaluator:
    """The interface of an arc evaluator.

    The backward recursion calls :meth:`begin_chunk` with the candidates of steps ``k0 .. k1 - 1``,
    then :meth:`backward_step` for ``k = k1 - 1`` down to ``k0``; the forward pass calls
    :meth:`forward` on chunks of ``forward_steps`` steps; the exact landing of a fixed final SOE
    reads :meth:`landing_arcs`. ``arc_count`` adds up the arc evaluations.

    Attributes
    ----------
    name : str
        The path, as the Solution's ``arc_path`` diagnostic reports it.
    state_independent : bool
        The arcs are the same from every state (:meth:`landing_arcs` returns one row for all).
    forward_steps : int
        Steps per :meth:`forward` call.
    """

    name = ""
    state_independent = False
    forward_steps = CHUNK_STEPS

    def __init__(self, problem, grid) -> None:
        self.problem, self.grid = problem, grid
        self.arc_count = 0

    def landing_arcs(self, k: int, U: np.ndarray):
        """``(d, c)`` of the controls ``U`` on step ``k``: shape ``(U.size,)`` if
        ``state_independent``, else ``(grid.n, U.size)`` from every grid state."""
        raise NotImplementedError

    def begin_chunk(self, k0: int, U: np.ndarray) -> None:
        """Prepare the backward steps ``k0 .. k0 + len(U) - 1``; ``U``: their candidates."""
        self.k0, self.U = k0, U

    def backward_step(self, Vn: np.ndarray, k: int, out: np.ndarray) -> None:
        """``out[i] = min_u c_k(z_i, u) + V_{k+1}(z_i + d_k(z_i, u))`` over the candidates of
        step ``k`` (``Vn``: ``V_{k+1}`` on the grid)."""
        raise NotImplementedError

    def backward_chunk(self, V: np.ndarray, soft: np.ndarray, k0: int, k1: int, progress=None) -> None:
        """The backward steps ``k1 - 1`` down to ``k0`` of the chunk prepared by :meth:`begin_chunk`:
        ``V[k]`` from ``V[k + 1]`` by :meth:`backward_step`, then softened (:meth:`hevoc.dp.grid.Grid.soften`,
        its mask in ``soft[k]``); ``progress(k)`` after each step."""
        out = np.empty(self.grid.n)
        for k in range(k1 - 1, k0 - 1, -1):
            self.backward_step(V[k + 1], k, out)
            V[k] = out
            soft[k] = self.grid.soften(V[k])
            if progress is not None:
                progress(k)

    def diagnostics(self) -> dict:
        """How this path's backward steps ran, for the Solution's diagnostics (none by default)."""
        return {}

    def forward(self, V: np.ndarray, k0: int, U: np.ndarray, zeta0: float):
        """Controls and states of steps ``k0 .. k0 + len(U) - 1`` from the state ``zeta0``, chosen
        against the stored cost-to-go ``V`` on the continuous model: ``(P, zeta)``, ``zeta`` the
        states after each step. Raises :class:`hevoc.SolverError` if a step has no feasible
        control."""
        raise NotImplementedError


class SeparableArcs(ArcEvaluator):
    """Arcs independent of the SOE: evaluated once per (step, control), at any state (the
    initial SOE)."""

    name = "separable"
    state_independent = True

    def __init__(self, problem, grid):
        super().__init__(problem, grid)
        #: backward rows computed, and those searched in full (not by the monotone search)
        self.rows = self.full_rows = 0

    def _at(self, U, steps):
        p = self.problem
        return mark(*arcs(p, np.full(U.shape, p.zeta_initial), U, steps))

    def landing_arcs(self, k, U):
        self.arc_count += U.size
        return self._at(U, np.full(U.size, k))

    def begin_chunk(self, k0, U):
        super().begin_chunk(k0, U)
        self.d, self.c = self._at(U, np.arange(k0, k0 + U.shape[0])[:, None])
        self.arc_count += self.d.size

    def backward_step(self, Vn, k, out):
        g = self.grid
        self.full_rows += loops.backward_separable(Vn, g.lo, g.step, self.d[k - self.k0], self.c[k - self.k0], out,
                                                   monotone=settings.dp_monotone)
        self.rows += Vn.size

    def backward_chunk(self, V, soft, k0, k1, progress=None):
        # the whole chunk in one call of C (hevoc.dp.loops): no Python between the steps
        g = self.grid
        full = loops.backward_chunk(V, soft, g.nodes, g.lo, g.step, self.d, self.c, self.k0, k0, k1,
                                    monotone=settings.dp_monotone)
        if full is None:  # the numba kernels, step by step
            return super().backward_chunk(V, soft, k0, k1, progress)
        self.full_rows += full
        self.rows += (k1 - k0) * g.n
        if progress is not None:
            progress(k0)

    def forward(self, V, k0, U, zeta0):
        # the arcs do not depend on the state: choose along the whole chunk in compiled code,
        # then again among the candidates plus a local refinement around each first choice
        g, n = self.grid, U.shape[0]
        steps = np.arange(k0, k0 + n)[:, None]
        d, c = self._at(U, steps)
        m = np.empty(n, dtype=np.int64)
        zs = np.empty(n)
        fail = loops.forward_separable(V, k0, g.lo, g.step, zeta0, d, c, m, zs)
        if fail < 0:
            rows = np.arange(n)
            a_ = U[rows, np.maximum(m - 1, 0)]
            b_ = U[rows, np.minimum(m + 1, U.shape[1] - 1)]
            Ur = a_[:, None] + (b_ - a_)[:, None] * np.linspace(0.0, 1.0, REFINE_POINTS)[None, :]
            dr, cr = self._at(Ur, steps)
            U = np.hstack([U, Ur])
            d, c = np.hstack([d, dr]), np.hstack([c, cr])
            self.arc_count += Ur.size
            fail = loops.forward_separable(V, k0, g.lo, g.step, zeta0, d, c, m, zs)
        if fail >= 0:
            raise _no_control(self.problem, fail, g.n)
        self.arc_count += n
        return U[np.arange(n), m], zs


class _StateDependent(ArcEvaluator):
    """Arcs that depend on the SOE, with the storage power limits at the grid states when they
    depend on the SOE; the landing's arcs in numpy from every grid state."""

    def __init__(self, problem, grid):
        super().__init__(problem, grid)
        self.check_bounds = bool(problem.soe_dependent_bounds)
        if self.check_bounds:
            bounds = problem.mapped("power_bounds", grid.n)(row(grid.nodes))
            self.lo_z, self.hi_z = (np.asarray(v).ravel() for v in bounds)

    def within_limits(self, z, u, d, c):
        """The costs ``c`` of the arcs ``(d, c)`` of controls ``u`` from states ``z`` (arrays of
        one shape), ``BIG`` where ``u`` leaves the storage power limits (4.59) of the start state
        or of the end state (clipped into the grid), both from the model's ``power_bounds``: the
        test of the compiled steps (:func:`kernels.make_general_backward`,
        :func:`kernels.make_general_forward`)."""
        if not self.check_bounds:
            return c
        g, pb = self.grid, self.problem.numpy("power_bounds")
        lo_i, hi_i = pb(z)
        lo_n, hi_n = pb(np.clip(z + d, g.lo, g.hi))
        ok = (u >= np.maximum(lo_i, lo_n) - 1e-6) & (u <= np.minimum(hi_i, hi_n) + 1e-6)
        return np.where(ok, c, BIG)

    def grid_arcs(self, k, U):
        """(grid.n, U.size) increments and costs at every grid state, SOE-dependent limits applied
        (at the arc's start and end states, :meth:`within_limits`)."""
        p, g = self.problem, self.grid
        Z = np.repeat(g.nodes[:, None], U.size, axis=1)
        UU = np.repeat(U[None, :], g.n, axis=0)
        d, c = arcs(p, Z, UU, np.full(Z.shape, k))
        return mark(d, self.within_limits(Z, UU, d, c))

    def landing_arcs(self, k, U):
        d, c = self.grid_arcs(k, U)
        self.arc_count += d.size
        return d, c


class _CompiledForward(_StateDependent):
    """The forward pass with the model compiled into the loop (:func:`kernels.make_general_forward`):
    candidates and local refinement from the actual (off-grid) state, chosen by the backward step's
    own criterion; with ``forward_extras`` (a path whose backward step offers them) also the
    storage's limits and the controls landing on an SOE bound."""

    _fwd = None
    forward_extras = False

    def forward(self, V, k0, U, zeta0):
        p, g, n = self.problem, self.grid, U.shape[0]
        if self._fwd is None:
            f = p.functions()
            self._fwd = _kernels().make_general_forward(
                compiled_scalar(f["arc_increment"]), compiled_map(f["arc_increment"], outputs=(0, 1), cache=True),
                compiled_scalar(f["power_bounds"]), compiled_scalar(f["brake"]), self.check_bounds,
                self.forward_extras)
            self._exo = np.ascontiguousarray(p.exogenous().T)
        U = np.ascontiguousarray(U)
        sl = slice(k0, k0 + n)
        us = np.empty(n)
        zs = np.empty(n)
        fail = self._fwd(V, k0, g.lo, g.step, zeta0, U, p.P_req_W[sl], p.P_regen_W[sl], p.t_s[sl], p.h_s[sl],
                         self._exo[sl], REFINE_POINTS, g.lo, g.hi, us, zs)
        if fail >= 0:
            raise _no_control(p, fail, g.n)
        self.arc_count += n * (U.shape[1] + REFINE_POINTS + 1)
        return us, zs


class TabulatedArcs(_CompiledForward):
    """One table of SOE increments over (grid state x power) for every step (the increment depends
    on the state and the power only, the step is uniform); the costs, independent of the state,
    evaluated once per (step, control)."""

    name = "tabulated"
    forward_extras = True  # walk.backward_table offers the storage's limits and the SOE-bound landings

    def __init__(self, problem, grid):
        super().__init__(problem, grid)
        nz = grid.n
        # the forward pass's map (increment and cost): one compilation of the four lanes serves both
        arc = compiled_map(problem.functions()["arc_increment"], outputs=(0, 1), cache=True)
        P_table = np.linspace(float(problem.P_lo_W.min()), float(problem.P_hi_W.max()), TABLE_POWER_POINTS)
        self.P0, self.dP = P_table[0], P_table[1] - P_table[0]
        self.D = np.empty((nz, P_table.size))
        _kernels().make_table_builder(arc)(grid.nodes, P_table, float(problem.h_s[0]), np.zeros(problem.exogenous().shape[0]),
                                  self.D)
        self.arc_count += self.D.size
        if self.check_bounds:
            self.lo_t = np.ascontiguousarray(self.lo_z, dtype=float)
            self.hi_t = np.ascontiguousarray(self.hi_z, dtype=float)
            self.lo_s, self.hi_s = np.empty(nz), np.empty(nz)
            _kernels().safe_limits(self.D, grid.lo, grid.step, self.lo_t, self.hi_t, self.lo_s, self.hi_s)
        else:
            self.lo_t = self.hi_t = self.lo_s = self.hi_s = np.zeros(nz)
        # the extras' parts that do not depend on the step (the SOE-bound landings inverted on the
        # table's rows, the increments at the storage's limits), read by every backward step
        self.land, self.lim_u, self.lim_dm = np.empty((nz, 2)), np.zeros((nz, 3)), np.zeros((nz, 3))
        _kernels().table_extras_prepare(self.D, grid.lo, grid.step, self.P0, self.dP, self.lo_t, self.hi_t,
                                        self.check_bounds, self.land, self.lim_u, self.lim_dm)

        # the table transposed (power x state) for the walk, which takes the states one after the
        # other at the same candidates' columns
        self.DT = np.ascontiguousarray(self.D.T)
        # the rows of the table a walk may search (finite, decreasing and concave in the power)
        self.row_ok = np.array([_row_ok(row) for row in self.D], dtype=np.bool_)
        # the walk's argument needs the storage's limits monotone in the SOE (an interval of admissible
        # candidates); without SOE-dependent limits there is nothing to check
        self.walk = bool(settings.dp_monotone) and (not self.check_bounds or problem.structure.limits_bind_at_step_ends)
        self.Vc = np.empty(nz)
        #: backward steps, those that walked (:func:`walk.backward_table_walk`), candidates evaluated there
        self.steps = self.walk_steps = self.walk_evaluations = 0
        #: the most threads a chunk's walk ran on (:func:`_blocks`)
        self.walk_threads = 1

    def begin_chunk(self, k0, U):
        super().begin_chunk(k0, U)
        p = self.problem
        c = arc_costs(p, np.full(U.shape, p.zeta_initial), U, np.arange(k0, k0 + U.shape[0])[:, None])
        self.c = np.where(np.isfinite(c), c, BIG)
        self._runs = None

    @property
    def runs(self):
        """Each step's convex runs of the chunk (:func:`convex_runs`; None without the walk), found
        when a step is taken alone (:meth:`backward_step`): :meth:`backward_chunk` finds them itself."""
        if self._runs is None:
            self._runs = [convex_runs(self.U[j], self.c[j]) if self.walk else None for j in range(self.U.shape[0])]
        return self._runs

    def backward_step(self, Vn, k, out):
        g, j = self.grid, k - self.k0
        K, W = _kernels(), _walk()
        U, c = np.ascontiguousarray(self.U[j]), np.ascontiguousarray(self.c[j])
        self.steps += 1
        runs = self.runs[j]
        blocks = _blocks()
        self.walk_threads = max(self.walk_threads, blocks)
        if runs is not None and runs.size - 1 <= MAX_RUNS and K.convex_minorant(Vn, WALK_TOL, self.Vc):
            self.walk_evaluations += W.backward_table_walk(Vn, self.Vc, g.lo, g.step, U, c, self.D, self.DT, self.P0,
                                                           self.dP, self.lo_t, self.hi_t, self.lo_s, self.hi_s,
                                                           self.check_bounds, self.land, self.lim_u, self.lim_dm,
                                                           self.row_ok, runs, WALK_BAND, out, blocks)
            self.walk_steps += 1
        else:
            W.backward_table(Vn, g.lo, g.step, U, c, self.D, self.DT, self.P0, self.dP, self.lo_t, self.hi_t,
                             self.lo_s, self.hi_s, self.check_bounds, self.land, self.lim_u, self.lim_dm, out, blocks)
        self.arc_count += g.n * self.U.shape[1]

    def backward_chunk(self, V, soft, k0, k1, progress=None):
        # the whole chunk in one call (walk.backward_table_chunk): the floats of backward_step and
        # Grid.soften step by step, without Python between the steps
        g = self.grid
        counts = np.zeros(3, dtype=np.int64)
        blocks = _blocks()
        self.walk_threads = max(self.walk_threads, blocks)
        _walk().backward_table_chunk(V, soft, g.nodes, g.lo, g.step, self.k0, k0, k1, self.U, self.c, self.Vc,
                                     self.D, self.DT, self.P0, self.dP, self.lo_t, self.hi_t, self.lo_s, self.hi_s,
                                     self.check_bounds, self.land, self.lim_u, self.lim_dm, self.row_ok, self.walk,
                                     WALK_TOL, WALK_SLOPE_TOL, MAX_RUNS, WALK_BAND, counts, blocks)
        self.steps += int(counts[0])
        self.walk_steps += int(counts[1])
        self.walk_evaluations += int(counts[2])
        self.arc_count += (k1 - k0) * g.n * self.U.shape[1]
        if progress is not None:
            progress(k0)

    def diagnostics(self) -> dict:
        """How the backward steps ran: ``backward_search`` ("walk" where any step walked
        (:func:`hevoc.dp.walk.backward_table_walk`), else "full"), ``walk_steps`` of
        ``backward_steps``, and the candidates the walking steps evaluated per grid state
        (``walk_candidates_per_state``; a full step evaluates every candidate), and the most threads a
        step ran on (``walk_threads``: one unless the user chose the threads)."""
        per = self.walk_evaluations / max(1, self.walk_steps * self.grid.n)
        return {"backward_search": "walk" if self.walk_steps else "full", "backward_steps": int(self.steps),
                "walk_steps": int(self.walk_steps), "walk_candidates_per_state": float(per),
                "walk_threads": int(self.walk_threads)}


class CompiledArcs(_CompiledForward):
    """The model compiled into the backward loop (:func:`kernels.make_general_backward`): the arcs
    evaluated inside it, no (grid x controls) arrays."""

    name = "compiled"

    def __init__(self, problem, grid):
        super().__init__(problem, grid)
        f = problem.functions()
        self.step_fn = _kernels().make_general_backward(compiled_scalar(f["arc_increment"]), compiled_scalar(f["power_bounds"]),
                                               self.check_bounds)
        self.exo = np.ascontiguousarray(problem.exogenous().T)

    def backward_step(self, Vn, k, out):
        p, g = self.problem, self.grid
        Uk = np.ascontiguousarray(self.U[k - self.k0])
        bus = p.P_req_W[k] + p.brake_W(Uk, k)
        self.step_fn(Vn, g.lo, g.step, Uk, bus, p.t_s[k], p.h_s[k], self.exo[k], out)
        self.arc_count += g.n * Uk.size


class NumpyArcs(_StateDependent):
    """The model in numpy on whole (grid x controls) arrays; the forward pass step by step."""

    name = "numpy"
    forward_steps = 1

    def backward_step(self, Vn, k, out):
        g = self.grid
        d, c = self.grid_arcs(k, self.U[k - self.k0])
        self.arc_count += d.size
        _kernels().backward_general(Vn, g.lo, g.step, d, c, out)

    def _from(self, k, z, U):
        """The arcs of the controls ``U`` on step ``k`` from the state ``z``, the storage limits
        applied as in the backward step."""
        zz = np.full(U.size, z)
        d, c = arcs(self.problem, zz, U, np.full(U.size, k))
        return mark(d, self.within_limits(zz, U, d, c))

    def forward(self, V, k0, U, zeta0):
        p, g, k, U = self.problem, self.grid, k0, U[0]
        d, c = self._from(k, zeta0, U)
        m, best = _kernels().choose(V[k + 1], g.lo, g.step, zeta0, d, c)
        if m < 0:
            raise _no_control(p, k, g.n, f"from zeta = {zeta0:.6f}")
        a_, b_ = U[max(m - 1, 0)], U[min(m + 1, U.size - 1)]
        Ur = np.linspace(a_, b_, REFINE_POINTS)
        dr, cr = self._from(k, zeta0, Ur)
        mr, best_r = _kernels().choose(V[k + 1], g.lo, g.step, zeta0, dr, cr)
        Pk = Ur[mr] if (mr >= 0 and best_r <= best) else U[m]
        self.arc_count += U.size + REFINE_POINTS
        return np.array([Pk]), np.array([step(p, k, zeta0, Pk)])
