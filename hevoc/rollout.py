"""The one-state arc model and the causal rollout the grid methods share (PMP, the ECMS family,
the co-state report).

:class:`ArcModel` holds the problem's step arcs (the CasADi ``arc_increment``: SOE increment
``d_k(zeta, u)`` and running cost ``c_k(zeta, u)`` of one step), vectorised with numpy over
states, controls and steps, the candidate control grid of each step (:mod:`hevoc.candidates`),
the minimisation of the step Hamiltonian ``c + lambda d`` over that grid (then refined by
golden-section search between the grid neighbours of the best point) and the forward rollouts
of co-states: tabulated once per (step, candidate) when the arcs do not depend on the SOE
(:attr:`hevoc.problem.ProblemStructure.separable`), in compiled code
(:mod:`hevoc._rollout_kernels`) otherwise.

:class:`CausalRollout` runs batches of causal strategies on that model: at each step, from the
current SOE only, the candidate that minimises the running cost plus a price on the SOE
increment, among those whose step stays within the SOE bounds.
"""

from __future__ import annotations

import numpy as np

from . import _causal_loops
from ._threads import kernel_threads_block
from .candidates import candidate_spacing, control_candidates
from .errors import ParameterError, SolverError
from .numeric import golden_section

__all__ = ["ArcModel", "CausalRollout", "REFINE_ITERATIONS", "FINE_GRID"]

#: candidate values evaluated at once in the Hamiltonian minimisation (about 40 MB per array)
_CHUNK_ELEMENTS = 5_000_000
#: candidate values per block of steps where whole tables are built or searched (the tabulation,
#: the grid search of a batch of co-states): 16384 doubles, 128 KB per temporary array, which the
#: allocator keeps and reuses instead of mapping fresh pages for each (a command-line solve's
#: tabulation of 1369 x 206 arcs: 33 ms of first-touch page faults in one piece, 10-13 ms in blocks)
_BLOCK_ELEMENTS = 16384
#: golden-section steps of the causal rollout after the grid: the bracket shrinks to
#: 0.618**16 ~ 5e-4 of one grid spacing
REFINE_ITERATIONS = 16
#: candidates per step of the causal rollout when the arcs are tabulated (state-independent
#: model): 2001 points put the control within 0.05 % of the admissible range of the step, no
#: search needed
FINE_GRID = 2001
#: Newton steps of the Hamiltonian minimisation on a separable model, each to within NEWTON_TOL of
#: the grid spacing (a convex smooth Hamiltonian takes three to five); the golden-section steps of
#: the entries that do not converge in them (0.618**36 ~ 3e-8 of the bracket)
NEWTON_STEPS = 12
NEWTON_TOL = 1e-9
GOLDEN_ITERATIONS = 36


class ArcModel:
    """The problem's step arcs and Hamiltonian, vectorised, with the candidate control grid.

    Parameters
    ----------
    problem : hevoc.Problem
    M : int
        Grid points spanning each step's admissible interval up to the highest power without
        extra braking (:func:`hevoc.candidates.control_candidates`), >= 3.

    Attributes
    ----------
    U : ndarray (N, C)
        The candidate controls of each step, W.
    lo, hi : ndarray (N,)
        Each step's control bounds without the SOE-dependent storage limits, W.
    spacing : ndarray (N,)
        The widest gap between neighbouring candidates of each step, W.
    costate_constant : bool
        Nothing in the Hamiltonian depends on the SOE.
    separable : bool
        Every arc is the same from any state: ``d`` and ``c`` (N, C) tabulate the arcs of the
        candidates once (from the initial SOE).
    compiled : bool
        The rollouts run in compiled code (every model that is not separable).

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.rollout import ArcModel
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> m = ArcModel(p, 11)
    >>> m.U.shape, m.separable, m.compiled
    ((1369, 16), True, False)
    >>> zeta, u, lam = m.rollout(0, 100, p.zeta_initial, [-2500.0, -2300.0])  # cost units per unit SOE
    >>> zeta.shape, u.shape, bool(zeta[0, -1] > zeta[1, -1])  # the more negative co-state stores more
    ((2, 101), (2, 100), True)
    """

    def __init__(self, problem, M):
        self.problem = problem
        self.M = M
        self.arc = problem.numpy("arc_increment")
        self.costate_constant = problem.structure.costate_constant
        self.separable = problem.structure.separable
        if not self.costate_constant or problem.soe_dependent_bounds:
            self.pb = problem.numpy("power_bounds")
        self.U = control_candidates(problem, M)  # (N, M + 5)
        self.lo, self.hi = problem.P_lo_W, problem.P_hi_W
        self.spacing = candidate_spacing(problem, M)
        self.exo = problem.exogenous()
        self._derivative_fn = None
        #: state-dependent models run their rollouts in compiled code (the model's CasADi Functions
        #: translated to numba); a per-step Python loop takes minutes on a 1,000-step cycle
        self.compiled = not self.separable
        if self.separable:  # tabulated once per problem and grid (read-only: append_candidates stacks anew)
            self.d, self.c = problem.model_functions.table(("separable arcs", M), self._tabulate)

    def _tabulate(self):
        p = self.problem
        # the steps as a column: each step's data gathered once and broadcast over its candidates
        # (the same floats as a full (N, C) gather, in half the time), in blocks of steps
        N, C = self.U.shape
        d, c = np.empty((N, C)), np.empty((N, C))
        rows = max(1, _BLOCK_ELEMENTS // max(C, 1))
        for j in range(0, N, rows):
            k = min(rows, N - j)
            d[j:j + k], c[j:j + k] = self.arcs(np.full((k, C), p.zeta_initial), self.U[j:j + k],
                                               np.arange(j, j + k)[:, None])
        d.flags.writeable = c.flags.writeable = False
        return d, c

    def append_candidates(self, U, key=None):
        """Add the candidate controls ``U`` (N, 1) to each step's grid (and to the tabulated arcs
        of a separable model); the spacing of the grid is unchanged. ``key``: a name of ``U`` under
        which the extended tables of a separable model are kept with the problem's tables
        (:meth:`hevoc.problem.ProblemFunctions.table`, read-only), built once for every rollout
        that adds the same candidates (ECMS, i-ECMS, adaptive ECMS and the sweep add ``u = 0``)."""
        p = self.problem

        def extend():
            Ux = np.hstack([self.U, U])
            if not self.separable:
                return Ux, None, None
            d0, c0 = self.arcs(np.full(U.shape, p.zeta_initial), U, np.arange(p.n_steps)[:, None])
            out = Ux, np.hstack([self.d, d0]), np.hstack([self.c, c0])
            for a in out:
                a.flags.writeable = False
            return out

        if key is not None and self.separable:
            self.U, self.d, self.c = p.model_functions.table(("separable arcs", self.M, key), extend)
            return
        Ux, d, c = extend()
        self.U = Ux
        if self.separable:
            self.d, self.c = d, c

    def compiled_rollout(self, k0, k1, z0, par, kind=0, clamp=False, ref_k=None, iterations=24, stop_after=0,
                         zeta_floor=None):
        """Rollouts over steps ``k0 .. k1 - 1`` in compiled code for the strategies in the rows of ``par``.

        Parameters
        ----------
        k0, k1 : int
            The first step and one past the last.
        z0 : float
            The SOE at node ``k0``.
        par : array_like (B, P)
            One row per strategy; ``kind`` and the columns as in :mod:`hevoc._rollout_kernels`.
        kind : int
            0 co-state (PMP, i-ECMS), 1 ECMS, 2 adaptive ECMS.
        clamp : bool
            Candidates whose step leaves the SOE bounds are inadmissible.
        ref_k : ndarray (N,), optional
            The penalty's reference per step (whole problem).
        iterations : int
            Golden-section steps after the grid.
        stop_after : int
            0 never, 1 after the first clamped step, 2 after the first stretch on a bound.
        zeta_floor : ndarray (N+1,), optional
            A lower SOE bound per node of the whole problem (default ``zeta_min``).

        Returns
        -------
        zeta : ndarray (B, n+1)
        u : ndarray (B, n)
        lam : ndarray (B, n+1)
        clamped : ndarray of bool (B, n)
            Where the unconstrained choice would have left the bounds. ``last_cost``,
            ``last_first``, ``last_side`` and ``last_stop`` (B,) are set on the model (see the
            kernel's notes).
        """
        from ._rollout_kernels import cached_rollout

        p = self.problem
        roll = cached_rollout(p)
        par = np.ascontiguousarray(np.atleast_2d(np.asarray(par, dtype=float)))
        B, n = par.shape[0], k1 - k0
        sl = slice(k0, k1)
        out_z = np.empty((B, n + 1))
        out_u = np.empty((B, n))
        out_l = np.empty((B, n + 1))
        out_c = np.zeros((B, n), dtype=np.bool_)
        self.last_cost = np.empty(B)
        self.last_first = np.empty(B, dtype=np.int64)
        self.last_side = np.empty(B, dtype=np.int64)
        self.last_stop = np.empty(B, dtype=np.int64)
        ref = np.zeros(n) if ref_k is None else np.ascontiguousarray(ref_k[sl], dtype=float)
        if zeta_floor is not None and np.shape(zeta_floor) != (p.n_steps + 1,):
            raise ParameterError(f"zeta_floor has shape {np.shape(zeta_floor)}; it is a lower SOE bound per node, "
                                 f"shape ({p.n_steps + 1},)")
        zlo = np.full(n + 1, float(p.zeta_min)) if zeta_floor is None else \
            np.ascontiguousarray(np.maximum(p.zeta_min, zeta_floor[k0:k1 + 1]), dtype=float)
        with kernel_threads_block():
            roll(int(kind), par, float(z0), np.ascontiguousarray(self.U[sl]), p.P_req_W[sl], p.P_regen_W[sl], p.t_s[sl],
                 p.h_s[sl], np.ascontiguousarray(self.exo[:, sl].T), float(p.zeta_min), float(p.zeta_max),
                 np.ascontiguousarray(self.spacing[sl]), np.ascontiguousarray(self.lo[sl]),
                 np.ascontiguousarray(self.hi[sl]), int(iterations), ref, zlo, bool(clamp), out_z, out_u, out_l,
                 out_c, self.last_cost, int(stop_after), self.last_first, self.last_side, self.last_stop)
        return out_z, out_u, out_l, out_c

    def _step_data(self, steps):
        """The step data gathered at ``steps`` (request, regenerative power, time, step, exogenous
        signals), kept for the last ``steps`` array: a golden-section search gathers once, not once
        per iteration."""
        last = getattr(self, "_gathered", None)
        if last is not None and last[0] is steps:
            return last[1]
        p, d = self.problem, self.problem.steps
        data = (p.P_req_W[steps], d.P_req_W[steps], d.P_regen_W[steps], p.t_s[steps], p.h_s[steps],
                self.exo[:, steps])
        if isinstance(steps, np.ndarray) and not steps.flags.writeable:  # a read-only view cannot change
            self._gathered = (steps, data)
        return data

    def arcs(self, z, u, steps):
        """SOE increment ``d`` and running cost ``c`` of controls ``u`` at steps ``steps`` from
        states ``z`` (arrays of one shape). Non-finite arcs, and controls outside the
        SOE-dependent storage limits, cost ``inf`` (``d = 0`` where the arc is not finite)."""
        p = self.problem
        req, breq, bregen, t, h, exo = self._step_data(steps)
        # p.brake_W(u, steps), on the gathered data
        (brake,) = p.numpy("brake")(u, breq, bregen)
        bus = req + (brake[()] if brake.ndim == 0 else brake)
        d, c, _ = self.arc(z, u, bus, t, h, exo)
        d = np.broadcast_to(d, np.shape(u))
        c = np.broadcast_to(c, np.shape(u))
        bad = ~(np.isfinite(d) & np.isfinite(c))
        if bad.any():
            c = np.where(bad, np.inf, c)
            d = np.where(bad, 0.0, d)
        if p.soe_dependent_bounds:
            lo, hi = self.pb(z)
            c = np.where((u < lo - 1e-6) | (u > hi + 1e-6), np.inf, c)
        return d, c

    def minimise(self, k, z, lam):
        """Argmin of H over step(s) ``k`` (array) from states ``z`` with co-states ``lam`` (same shape).

        Large batches (co-states x steps x candidates) are taken in chunks of steps, which bounds
        the memory of the candidate arrays on long horizons.
        """
        k = np.asarray(k)
        z = np.broadcast_to(z, k.shape)
        lam = np.broadcast_to(lam, k.shape)
        if k.ndim == 2 and k.size * self.U.shape[1] > _CHUNK_ELEMENTS:
            step = max(1, _CHUNK_ELEMENTS // (k.shape[0] * self.U.shape[1]))
            return np.concatenate([self._minimise(k[:, j:j + step], z[:, j:j + step], lam[:, j:j + step])
                                   for j in range(0, k.shape[1], step)], axis=1)
        return self._minimise(k, z, lam)

    def _minimise(self, k, z, lam):
        # the same steps in every row (a rollout of a batch of co-states): the tables' rows taken once
        # (a slice where the steps follow each other: views, no (B, n, C) copies)
        same = k.ndim == 2 and (k.shape[0] == 1 or k.strides[0] == 0)
        sel = _steps_index(k[0]) if same else k
        if self.separable:
            d, c = (self.d[sel][None], self.c[sel][None]) if same else (self.d[k], self.c[k])
        else:
            Z = np.repeat(np.asarray(z)[..., None], self.U.shape[1], axis=-1)
            K = np.repeat(k[..., None], self.U.shape[1], axis=-1)
            d, c = self.arcs(Z, self.U[k], K)
        m = _grid_argmin(np.asarray(lam), d, c)
        U = self.U[sel][None] if same else self.U[k]
        best = np.take_along_axis(U, m[..., None], -1)[..., 0]
        # bracket: one candidate spacing either side of the best point, within the step's bounds
        # (the convex Hamiltonian's minimum lies there; duplicates in the grid cannot collapse it)
        a = np.maximum(self.lo[sel], best - self.spacing[sel])
        b = np.minimum(self.hi[sel], best + self.spacing[sel])
        kk = k[0] if same else np.broadcast_to(k, best.shape)
        zz = np.broadcast_to(z, best.shape)
        ll = np.broadcast_to(lam, best.shape)

        def H_at(u):
            d_, c_ = self.arcs(zz, u, kk)
            return c_ + ll * d_

        if self.separable:  # safeguarded Newton steps on dH/du, golden sections where they stall
            u, stalled = self._newton(kk, zz, ll, best, a, b, np.broadcast_to(self.spacing[sel], best.shape))
            if stalled.any():
                sub = np.flatnonzero(stalled.ravel())
                flat = [np.broadcast_to(x, best.shape).ravel()[sub] for x in (kk, zz, ll, a, b)]
                fk, fz, fl, fa, fb = flat

                def H_sub(x):
                    d_, c_ = self.arcs(fz, x, fk)
                    return c_ + fl * d_

                u = u.copy()
                u.ravel()[sub] = golden_section(H_sub, fa, fb, GOLDEN_ITERATIONS)
        else:
            # golden-section search between the grid neighbours of the best point, to ~1e-4 of a
            # grid spacing, step by step (each iteration is a Python-level call)
            u = golden_section(H_at, a, b, 20)
        # keep the grid point if the search ended worse (a non-convex H, a kink at the grid point)
        return np.where(H_at(u) <= H_at(best), u, best)

    def _derivatives(self):
        """``(z, u, P_req, P_req_brake, P_regen, t, h, exo) -> (d_u, c_u, d_uu, c_uu)``: the first two
        derivatives in the control of the step's SOE increment and running cost, with the friction
        brakes of :meth:`arcs` (CasADi's derivatives of ``arc_increment`` and ``brake``, evaluated by
        numpy; built once per problem, kept with its tables)."""
        if self._derivative_fn is None:
            self._derivative_fn = self.problem.model_functions.table(("arc control derivatives",),
                                                                     self._build_derivatives)
        return self._derivative_fn

    def _build_derivatives(self):
        import casadi as ca

        from .numeric import numpy_function

        f = self.problem.functions()
        arc, brake = f["arc_increment"], f["brake"]
        z, u, req, breq, regen, t, h = (ca.SX.sym(n) for n in ("z", "u", "req", "breq", "regen", "t", "h"))
        exo = ca.SX.sym("exo", arc.size1_in(5))
        d, c, _ = arc(z, u, req + brake(u, breq, regen), t, h, exo)
        du, cu = ca.gradient(d, u), ca.gradient(c, u)
        return numpy_function(ca.Function(
            "arc_control_derivatives", [z, u, req, breq, regen, t, h, exo],
            [du, cu, ca.gradient(du, u), ca.gradient(cu, u)]))

    def _newton(self, k, z, lam, best, a, b, spacing):
        """The minimum of the step Hamiltonian ``H = c + lam d`` in ``[a, b]`` around the grid's best
        point ``best`` (arrays of one shape; ``k`` the steps, broadcasting to it): Newton steps on
        ``dH/du = 0`` with ``d^2H/du^2`` from CasADi's derivatives, kept inside a bracket that each
        slope's sign shrinks (a step leaving it bisects instead), to ``NEWTON_TOL`` of the grid
        spacing.

        A convex smooth H is minimised in three to five steps, where golden sections need 36 for the
        same width. ``best`` is the minimum when the slopes just either side of it point away from it
        (a kink at a grid point: the onset of the friction brakes, a bound). Returns the controls and
        the entries whose steps did not converge in ``NEWTON_STEPS`` (the caller searches those by
        golden sections)."""
        der = self._derivatives()
        req, breq, bregen, t, h, exo = self._step_data(k)

        def slopes(u):
            du, cu, duu, cuu = der(z, u, req, breq, bregen, t, h, exo)
            return cu + lam * du, cuu + lam * duu

        tol = NEWTON_TOL * spacing
        # the one-sided slopes next to the grid point
        uL, uR = np.maximum(a, best - tol), np.minimum(b, best + tol)
        gL, sL = slopes(uL)
        gR, sR = slopes(uR)
        done = ((gL <= 0) | (uL <= a)) & ((gR >= 0) | (uR >= b))
        at_grid = done.copy()
        right = ~done & (gR < 0)  # the minimum lies right of the grid point
        a = np.where(right, best, a)
        b = np.where(~done & ~right, best, b)
        u = np.where(right, uR, uL)
        g, s = np.where(right, gR, gL), np.where(right, sR, sL)
        for _ in range(NEWTON_STEPS):
            with np.errstate(divide="ignore", invalid="ignore"):
                nxt = u - g / s
            nxt = np.where((s > 0) & (nxt > a) & (nxt < b), nxt, 0.5 * (a + b))
            done |= (np.abs(nxt - u) <= tol) | (b - a <= tol)
            u = np.where(done, u, nxt)
            if done.all():
                break
            g, s = slopes(u)
            a = np.where(~done & (g < 0), u, a)
            b = np.where(~done & (g > 0), u, b)
            done |= g == 0
        return np.where(done & ~at_grid, np.clip(u, a, b), best), ~done

    def rollout(self, k0, k1, z0, lam0):
        """Trajectories over steps ``k0 .. k1 - 1`` from SOE ``z0`` for co-states ``lam0`` (array of B,
        cost units per unit SOE): zeta (B, n+1), u (B, n), lambda (B, n+1). The co-state follows
        ``lambda' = -dH/dzeta`` (constant on a separable model)."""
        lam0 = np.atleast_1d(np.asarray(lam0, dtype=float))
        B, n = lam0.size, k1 - k0
        if self.costate_constant and not self.problem.soe_dependent_bounds:
            ks = np.broadcast_to(np.arange(k0, k1), (B, n))
            lam = np.broadcast_to(lam0[:, None], (B, n))
            u = self.minimise(ks, np.full((B, n), z0), lam)
            d, _ = self.arcs(np.full((B, n), z0), u, ks)
            zeta = z0 + np.concatenate([np.zeros((B, 1)), np.cumsum(d, axis=1)], axis=1)
            return zeta, u, np.broadcast_to(lam0[:, None], (B, n + 1)).copy()
        # every other model is compiled (``self.compiled``: not separable)
        par = np.column_stack([lam0, np.ones(B)])
        zeta, u, lam, _ = self.compiled_rollout(k0, k1, z0, par)
        return zeta, u, lam


def _grid_argmin(lam, d, c):
    """The candidate of least ``H = lam d + c`` on the last axis (``lam`` broadcasting to the arcs'
    leading axes), computed in blocks of steps (:data:`_BLOCK_ELEMENTS`) along the second last axis;
    raises :class:`hevoc.SolverError` where the least is not finite."""
    shape = np.broadcast_shapes(lam.shape + (1,), d.shape, c.shape)
    m = np.empty(shape[:-1], dtype=np.intp)
    n = shape[-2] if len(shape) >= 2 else 1
    rows = max(1, _BLOCK_ELEMENTS // max(1, int(np.prod(shape)) // max(n, 1)))
    if len(shape) < 2 or n <= rows:
        blocks = [slice(None)]
    else:
        blocks = [slice(j, j + rows) for j in range(0, n, rows)]
    for blk in blocks:
        sel = (Ellipsis, blk) if len(shape) >= 2 else (Ellipsis,)
        lb = np.broadcast_to(lam, shape[:-1])[sel]
        db = np.broadcast_to(d, shape)[sel + (slice(None),)]
        cb = np.broadcast_to(c, shape)[sel + (slice(None),)]
        H = lb[..., None] * db
        H += cb
        mb = np.argmin(H, axis=-1)
        if not np.all(np.isfinite(np.take_along_axis(H, mb[..., None], -1))):
            raise SolverError(
                "PMP: no admissible control with a finite Hamiltonian at some step", status="no_admissible_control"
            )
        m[sel] = mb
    return m


def _steps_index(steps):
    """``steps`` (one row of step indices) as a slice where they follow each other (rows of the
    tables are then views), else as they are."""
    n = steps.size
    if n and steps[-1] - steps[0] == n - 1 and (n < 2 or bool(np.all(np.diff(steps) == 1))):
        return slice(int(steps[0]), int(steps[0]) + n)
    return steps


def linear_price(coefficient):
    """The price ``K * d`` of :meth:`CausalRollout.run`, ``K = coefficient(k, z)`` (a number, or one
    per strategy of the batch) for either sign of the control: run's C step (hevoc._causal_loops)
    takes its coefficients (``price.coefficients``)."""

    def price(k, z, U, d):
        K = coefficient(k, z)
        return (K[:, None] if np.ndim(K) else K) * d

    def coefficients(k, z):
        K = coefficient(k, z)
        return K, K

    price.coefficients = coefficients
    return price


class CausalRollout:
    """Step-by-step rollout of a batch of causal strategies on the continuous model.

    Each strategy, at each step and from its current SOE only, takes the candidate control that
    minimises the running cost plus a price on the step's SOE increment, among the candidates
    whose step stays within the SOE bounds (then refined by golden-section search on a model
    whose arcs depend on the SOE). The grid is the :class:`ArcModel`'s with ``u = 0`` added (the
    kink of ECMS's equivalent cost); separable arcs are tabulated once on a fine grid
    (``FINE_GRID`` points) that replaces the search.

    Parameters
    ----------
    problem : hevoc.Problem
    grid_control : int
        Candidate controls per step before refinement (at least ``FINE_GRID`` on a separable
        model, as far as 2e7 tabulated arcs allow).

    Attributes
    ----------
    model : ArcModel
        The arcs and the candidate grid.
    q_lhv_Jpg : float
        The fuel's lower heating value, J/g.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.rollout import CausalRollout
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> eng = CausalRollout(p, 201)
    >>> zeta, u, lam = eng.run(lambda k, z, U, d: -2385.6 * d, 1)  # a constant co-state (cost units)
    >>> zeta.shape, round(float(zeta[0, -1]), 4), round(float(lam[0, 0]), 1)
    ((1, 1370), 0.35, -2385.6)
    """

    def __init__(self, problem, grid_control):
        self.problem = problem
        separable = problem.structure.separable
        # separable arcs are tabulated once: a fine grid then replaces the golden search
        M = grid_control if not separable else max(grid_control, min(FINE_GRID, int(2e7 // max(problem.n_steps, 1))))
        self.model = ArcModel(problem, M)
        # u = 0 as an extra candidate (the ECMS kink), clipped into each step's bounds
        self.model.append_candidates(np.clip(0.0, problem.P_lo_W, problem.P_hi_W)[:, None], key="u = 0")
        self.q_lhv_Jpg = problem.model.fuel_lhv_Jpkg / 1000.0

    def step_arcs(self, k, z, U):
        """Arcs of candidates ``U`` (B, C) at step ``k`` from states ``z`` (B,)."""
        if self.model.separable:
            return self.model.d[k][None, :], self.model.c[k][None, :]
        Z = np.repeat(z[:, None], U.shape[1], axis=1)
        return self.model.arcs(Z, U, np.full(U.shape, k))

    def run_compiled(self, kind, par, ref_k=None, floor=None):
        """The rollouts of :meth:`run` in compiled code for a state-dependent model: ``kind`` and
        ``par`` as in :mod:`hevoc._rollout_kernels` (one row per strategy), ``ref_k`` the penalty's
        reference per step; ``floor`` as :meth:`run`. Returns zeta (B, N+1), u (B, N) and the
        co-state (B, N+1)."""
        zeta, u, lam, _ = self.model.compiled_rollout(0, self.problem.n_steps, self.problem.zeta_initial, par,
                                                      kind=kind, clamp=True, ref_k=ref_k,
                                                      iterations=REFINE_ITERATIONS, zeta_floor=floor)
        return zeta, u, lam

    def run(self, price, n_batch, floor=None):
        """Roll ``n_batch`` strategies forward over the whole horizon.

        Parameters
        ----------
        price : callable
            ``price(k, z (B,), u (B, C), d (B, C)) -> (B, C)``: the term added to the running cost.
        n_batch : int
            Strategies in the batch (B).
        floor : ndarray (N+1,), optional
            A lower SOE bound per node tighter than ``zeta_min`` (a reserve).

        Returns
        -------
        zeta : ndarray (B, N+1)
        u : ndarray (B, N)
        lam : ndarray (B, N+1)
            The equivalent co-state each step used: the price per unit SOE increment at the chosen
            control (``price`` with ``d = 1``; every price is linear in ``d``), cost units per unit
            SOE, also where the chosen control leaves the SOE unchanged (the last node repeats the
            last step's).
        """
        p = self.problem
        mdl = self.model
        N = p.n_steps
        B = n_batch
        zeta = np.empty((B, N + 1))
        u = np.empty((B, N))
        lam = np.full((B, N + 1), np.nan)
        zeta[:, 0] = p.zeta_initial
        hi_z = p.zeta_max
        lo_nodes = np.full(N + 1, p.zeta_min) if floor is None else np.maximum(p.zeta_min, floor)
        linear = getattr(price, "coefficients", None) if mdl.separable else None
        chooser = _causal_loops.Chooser(mdl.U, mdl.d, mdl.c) if linear is not None else None
        if chooser is not None and not chooser.available:
            chooser = None
        for k in range(N):
            lo_z = lo_nodes[k + 1]
            z = zeta[:, k]
            if chooser is not None:  # the choice in C (hevoc._causal_loops), numpy's to the bit
                Kd, Kc = linear(k, z)
                m = chooser.choose(k, z, Kd, Kc, lo_z - 1e-12, hi_z + 1e-12)
                if m is not None:
                    best = mdl.U[k][m]
                    # the price per unit increment at the chosen control: price = K d with K the
                    # coefficient of the control's sign (what price(k, z, best, 1) computes)
                    lam[:, k] = np.where(best >= 0, Kd, Kc)
                    u[:, k] = best
                    zeta[:, k + 1] = z + mdl.d[k][m]
                    continue
            U = np.broadcast_to(mdl.U[k], (B, mdl.U.shape[1]))
            d, c = self.step_arcs(k, z, U)
            d = np.broadcast_to(d, U.shape)
            c = np.broadcast_to(c, U.shape)
            nxt = z[:, None] + d
            ok = (nxt >= lo_z - 1e-12) & (nxt <= hi_z + 1e-12) & np.isfinite(c)
            # if nothing is admissible (the storage cannot stay within bounds), take the candidate
            # that leaves them least; the solution reports the violation
            none = ~ok.any(axis=1)
            if none.any():
                # inside [zeta_min, zeta_max] first (a reserve above zeta_min yields), then the least miss
                outside = (nxt < p.zeta_min - 1e-12) | (nxt > hi_z + 1e-12) | ~np.isfinite(c)
                miss = np.maximum(lo_z - nxt, nxt - hi_z) + np.where(outside, 10.0, 0.0)
                ok[none] = miss[none] == miss[none].min(axis=1, keepdims=True)
            H = np.where(ok, c + price(k, z, U, d), np.inf)
            m = np.argmin(H, axis=1)
            best = U[np.arange(B), m]
            if mdl.separable:
                dk = d[np.arange(B), m]
                lam[:, k] = price(k, z, best[:, None], np.ones((B, 1)))[:, 0]
                u[:, k] = best
                zeta[:, k + 1] = z + dk
                continue
            sp = mdl.spacing[k]
            a = np.maximum(mdl.lo[k], best - sp)
            b = np.minimum(mdl.hi[k], best + sp)

            def H_at(x):
                dd, cc = mdl.arcs(z, x, np.full(B, k))
                nx = z + dd
                bad = (nx < lo_z - 1e-12) | (nx > hi_z + 1e-12)
                return np.where(bad, np.inf, cc + price(k, z, x[:, None], dd[:, None])[:, 0])

            ur = golden_section(H_at, a, b, REFINE_ITERATIONS)
            uk = np.where(H_at(ur) <= H[np.arange(B), m], ur, best)
            dk, _ = mdl.arcs(z, uk, np.full(B, k))
            lam[:, k] = price(k, z, uk[:, None], np.ones((B, 1)))[:, 0]
            u[:, k] = uk
            zeta[:, k + 1] = z + dk
        lam[:, N] = lam[:, N - 1]  # the last node: the co-state of the last step
        return zeta, u, lam
