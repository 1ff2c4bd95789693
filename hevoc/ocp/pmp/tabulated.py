"""The tabulated rollout: PMP's minimisation over the candidate grid with the state-free part of
every candidate's step evaluated once (:class:`TabulatedRollout`).

One step of a rollout minimises the step Hamiltonian ``cost + lam^T dx`` (the one the compiled
kernel of :mod:`hevoc.ocp.pmp.kernels` refines on) over the shared candidates of
:mod:`hevoc.ocp.candidates` at the current state, then advances the co-state by
``costate_step``. Both are the model's own CasADi Functions (:class:`~hevoc.ocp.pmp.kernels.PMPFunctions`),
joined into one Function of ``z = [x, lam, ug, d, w, h, act_lo, act_hi]`` and cut by
:class:`hevoc.ocp.tables.StateSplit` with ``(x, lam)`` as the state: the state-free part
(``Q``: for the P2, wheel, gearbox, engine fuel, machine and the battery power request) of every
candidate of every step is computed once per solve, and a rollout step evaluates only the small
rest (the battery at the current SOC, a few dozen operations) for each *distinct* candidate
(:func:`hevoc.ocp.tables.distinct_steps`: equal state-free values and parameters, equal arcs;
the first in candidate order stands for them, as it wins a tie of the full scan).

Each rollout also reports its *plateau* (:class:`~hevoc.ocp.pmp.rollouts.Plateaus`): along the
fixed trajectory the co-states are affine in the shot co-state (the co-state step is affine in the
co-states; its derivative is carried along by a second evaluation of the step), so each step's
Hamiltonian gaps to its other candidates say how far the shot co-state may move before that step
switches; the tightest over the steps bounds the plateau (:mod:`hevoc.ocp.pmp.staircase` shoots on
them). The tables are built once per distinct step (equal signals and step length: a standstill,
a cruise).

This is the exact minimum over the grid: no refinement between the grid points
(``refine_iterations`` must be 0; the compiled rollout refines). It needs bounds of the gridded
controls that do not depend on the state and no sink states.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ...errors import ParameterError
from ...numeric import compiled_scalar
from ..candidates import PATH_TOL, unit_grid
from ..tables import StateSplit, group_candidates, repeated_rows
from .kernels import reduced

__all__ = ["TabulatedRollout", "tabulated_available"]


def tabulated_available(ocp, pf, structure) -> str | None:
    """Why the tabulated rollout cannot run on this problem (None: it can)."""
    fn = ocp.functions
    if structure.sinks.any():
        return "the problem has sink states"
    if pf.ng and ca.depends_on(ca.vertcat(*pf.bounds_g.call([fn.x, fn.d, fn.w])), fn.x):
        return "the gridded controls' bounds depend on the state"
    return None


class TabulatedRollout:
    """Rollouts over the candidate grid with the state-free part tabulated (module docstring).

    Parameters
    ----------
    ocp, pf, structure, opts
        As :class:`~hevoc.ocp.pmp.rollouts.CompiledRollout`.

    Raises
    ------
    ParameterError
        ``refine_iterations`` is not 0, or :func:`tabulated_available` says no.
    """

    name = "tabulated"
    integrates_sinks = True
    #: each rollout reports its plateau (:class:`~hevoc.ocp.pmp.rollouts.Plateaus`)
    plateaus = True

    def __init__(self, ocp, pf, structure, opts) -> None:
        if int(opts.refine_iterations) != 0:
            raise ParameterError("rollout='tabulated' minimises over the candidate grid only: give refine_iterations=0 "
                                 f"(got {opts.refine_iterations}), or rollout='compiled' to refine")
        why = tabulated_available(ocp, pf, structure)
        if why:
            raise ParameterError(f"rollout='tabulated' is not available: {why}; use 'auto' or 'compiled'")
        self.ocp, self.pf = ocp, pf
        #: the state whose co-state at the rollout's start the plateaus are of
        self.primary = structure.primary if structure.primary is not None else 0
        fn = ocp.functions
        nx, ng, nd, nw, nu = fn.nx, pf.ng, fn.nd, fn.nw, fn.nu
        self.nx, self.ng, self.nd, self.nu = nx, ng, nd, nu
        x, lam = ca.SX.sym("x", nx), ca.SX.sym("lam", nx)
        ug, d, w, h = ca.SX.sym("ug", ng), ca.SX.sym("d", nd), ca.SX.sym("w", nw), ca.SX.sym("h")
        alo, ahi = ca.SX.sym("act_lo", ng), ca.SX.sym("act_hi", ng)
        dx, cost, fuel, feas, u = pf.arc.call([x, ug, d, w, h])
        lam1 = pf.costate_step.call([x, x + dx, ug, d, w, h, lam, alo, ahi])[0]
        # the bounds of every control and the path values, each on its own (feasible is their AND):
        # the candidates that fail one no state enters are dropped once, not tested at every state
        r = reduced(fn)
        checks = ca.substitute(ca.vertcat(r.lo, r.hi, r.g), ca.vertcat(fn.x, r.ug, fn.d, fn.w), ca.vertcat(x, ug, d, w))
        outs = ([dx[i] for i in range(nx)] + [cost, fuel, feas] + [u[j] for j in range(nu)]
                + [lam1[i] for i in range(nx)] + [checks[i] for i in range(checks.numel())])
        self._n_paths = r.g.numel()
        z = ca.vertcat(x, lam, ug, d, w, h, alo, ahi)
        self.split = sp = StateSplit(ca.Function("pmp_step", [z], outs), 2 * nx)
        n_arc = nx + 3  # dx, cost, fuel, feasible: what the minimisation reads
        h_in = sp.H.sx_in()
        h_out = sp.H.call(h_in)
        arc_dep = [j for j, i in enumerate(sp.dep) if i < n_arc]
        H_arc = ca.Function("pmp_step_arc", h_in, [h_out[j] for j in arc_dep] or [ca.SX(0.0)])
        pos = {i: (0, sp.nqe + j) for j, i in enumerate(sp.free)}
        pos_all = {**pos, **{i: (1, j) for j, i in enumerate(sp.dep)}}
        pos_arc = {**pos, **{sp.dep[j]: (1, q) for q, j in enumerate(arc_dep)}}
        self._src_all = np.array([pos_all[i] for i in range(len(outs))], dtype=np.int64)
        self._src_arc = np.array([pos_arc[i] for i in range(n_arc)], dtype=np.int64)
        p = ca.SX.sym("p", sp.np_)
        used_expr = ca.vertcat(*sp.H.call([h_in[0], h_in[1], h_in[2], p]))
        # the parameters H reads that differ between the candidates of a step (the signals and the
        # step length, the same for all of them, do not tell candidates apart)
        per_step = range(ng + nd, ng + nd + nw + 1)
        self._used = np.array([j for j in range(sp.np_) if j not in per_step and ca.depends_on(used_expr, p[j])],
                              dtype=np.int64)
        # the minimisation's part inlined (it runs per candidate); S and the whole H (co-state step
        # included: hundreds of operations, once per step) called, their machine code kept on disk
        Sc = sp.compiled[0]
        Hc = compiled_scalar(sp.H, scalar_inputs=(), cache=True)
        Harc = compiled_scalar(H_arc, scalar_inputs=(), inline=True)
        self._k = _kernels(Sc, Hc, Harc, nx, ng, nd, nu, max(sp.ns, 1), self._src_all,
                           self._src_arc)
        pts = [opts.control_points] * ng if np.isscalar(opts.control_points) else list(opts.control_points)
        self._tables(unit_grid(ng, pts if ng else 1).T, ocp.model.discrete_combinations())

    def _tables(self, grid, combos) -> None:
        """The state-free values of every candidate of every step and the distinct ones, once per
        distinct step: steps of equal signals and length (a standstill, a cruise) have the same
        candidates, bounds and state-free values (``step_table`` maps each step to its row)."""
        ocp, pf = self.ocp, self.pf
        ng, nd = self.ng, self.nd
        G, nc = grid.shape[0], combos.shape[0]
        C = G * nc
        sig = np.ascontiguousarray(np.vstack([ocp.W, ocp.h_s[None, :]]).T)
        # equal by their bytes (a -0.0 is not a 0.0: a model may tell them apart)
        rows = sig.view(np.dtype((np.void, sig.dtype.itemsize * sig.shape[1]))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        #: the row of the tables of each step
        self.step_table = np.ascontiguousarray(np.asarray(inverse, dtype=np.int64).ravel())
        W, h_s = ocp.W[:, first], ocp.h_s[first]
        N = first.size
        lo, hi = pf.numpy("bounds_g")(ocp.x0[:, None, None], combos.T[:, None, :], W[:, :, None])
        lo = np.broadcast_to(np.asarray(lo, dtype=float), (ng, N, nc))
        hi = np.broadcast_to(np.asarray(hi, dtype=float), (ng, N, nc))
        gpos = np.tile(grid.T, (1, nc))  # (ng, C): the combination slowest, as the kernel scans
        lo_c = np.repeat(lo, G, axis=2)  # (ng, N, C)
        hi_c = np.repeat(hi, G, axis=2)
        # the kernel's grid point: the upper end exactly on the bound, else lo + g (hi - lo)
        ugc = np.where(gpos[:, None, :] == 1.0, hi_c, lo_c + gpos[:, None, :] * (hi_c - lo_c))
        alo = ((ugc == lo_c) & (lo_c != hi_c)).astype(float)
        ahi = ((ugc == hi_c) & (lo_c != hi_c)).astype(float)
        npar = self.split.np_
        PM = np.empty((N, C, npar))
        PM[:, :, :ng] = np.moveaxis(ugc, 0, -1)
        PM[:, :, ng:ng + nd] = np.repeat(combos, G, axis=0)[None]
        PM[:, :, ng + nd:ng + nd + W.shape[0]] = W.T[:, None, :]
        PM[:, :, -1 - 2 * ng] = h_s[:, None]
        PM[:, :, npar - 2 * ng:npar - ng] = np.moveaxis(alo, 0, -1)
        PM[:, :, npar - ng:] = np.moveaxis(ahi, 0, -1)
        PMf = PM.reshape(N * C, npar)
        # the candidates of a line that the bounds pin to one value (the P2's split at 1 with the
        # engine off) have equal parameters: their state-free values are evaluated once
        rep = repeated_rows(PMf)
        # the tests of the bounds and paths first, by the part of Q they read (the P2: 479 of its
        # 4670 operations), and the rest of Q only where they pass (the P2's UDDS: 38 % of the
        # rows left fail them); the other rows are never read (infeasible whatever the state)
        checks = self._check_columns()
        if checks:
            CT = self.split.q_table(PMf, repeat=rep, columns=checks)
            at = {j: q for q, j in enumerate(checks)}
            with np.errstate(invalid="ignore"):
                ok = self._free_checks(lambda j: CT[:, at[j]], PMf.shape[0])
            QT = self.split.q_table(PMf, repeat=rep, rows=ok)
        else:
            ok = np.ones(N * C, dtype=bool)
            QT = self.split.q_table(PMf, repeat=rep)
        with np.errstate(invalid="ignore"):
            for i in range(self.nx + 1):  # dx, cost: finite
                if self._src_arc[i, 0] == 0:
                    ok &= np.isfinite(QT[:, self._src_arc[i, 1]])
            if self._src_arc[self.nx + 2, 0] == 0:  # the feasibility flag, where no state enters it
                ok &= QT[:, self._src_arc[self.nx + 2, 1]] > 0.5
        ok = ok.reshape(N, C)
        umap, cols, ncols = group_candidates(np.hstack([QT, PMf[:, self._used]]) if self._used.size else QT, ok)
        self.PM, self.QT = PM, QT.reshape(N, C, -1)
        self.cols, self.ncols = cols, ncols
        self._umap = umap
        self.distinct_per_step = float(np.mean(ncols[self.step_table]))

    def _free_tests(self):
        """The feasibility tests on outputs no state enters, as columns of the state-free table:
        ``(controls, paths)``, ``controls`` a list of ``(u, lo, hi)`` (a control and its bounds),
        ``paths`` of ``(q, g)`` (path value ``q``); outputs a state enters are left out."""
        nx, nu, src = self.nx, self.nu, self._src_all
        base = nx + 3 + nu + nx  # dx, cost, fuel, feasible, u, lam1; then lo, hi, paths
        controls = []
        for j in range(nu):
            ins = (nx + 3 + j, base + j, base + nu + j)
            if all(src[i, 0] == 0 for i in ins):
                controls.append(tuple(int(src[i, 1]) for i in ins))
        paths = [(q, int(src[base + 2 * nu + q, 1])) for q in range(self._n_paths) if src[base + 2 * nu + q, 0] == 0]
        return controls, paths

    def _check_columns(self) -> list:
        """The columns of the state-free table :meth:`_free_checks` reads (:meth:`_free_tests`)."""
        controls, paths = self._free_tests()
        return sorted({c for test in controls for c in test} | {g for _q, g in paths})

    def _free_checks(self, column, rows: int):
        """False where a test of the candidate feasibility (:func:`~hevoc.ocp.pmp.kernels._feasibility`'s,
        to ``PATH_TOL``) fails on outputs no state enters (:meth:`_free_tests`): a control outside
        its bounds, a path value outside its own. ``column(j)``: column ``j`` of the state-free
        table (``rows`` entries; the columns of :meth:`_check_columns` are read)."""
        fn = self.ocp.functions
        controls, paths = self._free_tests()
        ok = np.ones(rows, dtype=bool)
        for iu, ilo, ihi in controls:
            u, lo, hi = column(iu), column(ilo), column(ihi)
            tl, th = PATH_TOL * np.maximum(1.0, np.abs(lo)), PATH_TOL * np.maximum(1.0, np.abs(hi))
            ok &= (lo <= hi + th) & (u >= lo - tl) & (u <= hi + th)
        for q, ig in paths:
            g = column(ig)
            glo, ghi = float(fn.path_lower[q]), float(fn.path_upper[q])
            if np.isfinite(glo):
                ok &= g >= glo - PATH_TOL * max(1.0, abs(glo))
            if np.isfinite(ghi):
                ok &= g <= ghi + PATH_TOL * max(1.0, abs(ghi))
        return ok

    def arcs_at(self, x, steps):
        """The step increments ``dx`` ``(nx, S, C)``, costs ``(S, C)`` and feasibility ``(S, C)`` of
        every candidate (in the candidates' order, :func:`hevoc.ocp.candidates.step_candidates`'s)
        of the steps ``steps`` from the state ``x``: the distinct ones evaluated, each standing for
        the equal ones."""
        steps = np.asarray(steps, dtype=np.int64)
        dx, cost, ok, _ = self._along(np.repeat(np.asarray(x, dtype=float)[:, None], steps.size, axis=1), steps)
        return dx, cost, ok

    def candidates_along(self, X):
        """Every candidate of every step at the step's own state ``X[:, k]`` (``(nx, >= n)``):
        ``(Ug (ng, n, C), D (nd, n, C), dx (nx, n, C), cost (n, C), feasible (n, C), u (nu, n, C))``,
        the gridded controls and discrete values the tabulated kernel takes (a grid's upper end
        exactly on its bound), their arcs and full control vectors (for breaking the ties of the
        Hamiltonian at a jump, :func:`hevoc.ocp.pmp.ties.break_ties`)."""
        n = self.step_table.size
        steps = np.arange(n)
        dx, cost, ok, u = self._along(np.asarray(X, dtype=float)[:, :n], steps)
        PM = self.PM[self.step_table]
        Ug = np.moveaxis(PM[:, :, :self.ng], 2, 0)
        D = np.moveaxis(PM[:, :, self.ng:self.ng + self.nd], 2, 0)
        return Ug, D, dx, cost, ok, u

    def _along(self, X, steps):
        """``dx (nx, S, C), cost (S, C), feasible (S, C), u (nu, S, C)`` of every candidate of the
        steps ``steps`` at the states ``X`` ``(nx, S)`` (each distinct candidate evaluated once,
        standing for the equal ones)."""
        rows = self.step_table[steps]
        S, C = steps.size, self.QT.shape[1]
        dx, cost = np.zeros((S, C, self.nx)), np.zeros((S, C))
        ok = np.zeros((S, C), dtype=np.bool_)
        u = np.zeros((S, C, self.nu))
        self._k["arcs_along"](np.ascontiguousarray(X.T), rows, self.QT, self.PM, self.cols, self.ncols, dx, cost, ok, u)
        g = self._umap[rows]
        q = np.maximum(g, 0)
        r = np.arange(S)[:, None]
        feasible = (g >= 0) & ok[r, q]
        return np.moveaxis(dx[r, q], 2, 0), np.where(feasible, cost[r, q], np.inf), feasible, np.moveaxis(u[r, q], 2, 0)

    def __call__(self, k0, x0, lam0):
        from .rollouts import Batch, Plateaus

        lam0 = np.ascontiguousarray(np.atleast_2d(np.asarray(lam0, dtype=float)))
        B, n = lam0.shape[0], self.ocp.n_steps - k0
        nx, nu, nd = self.nx, self.nu, self.nd
        X, L = np.empty((B, n + 1, nx)), np.empty((B, n + 1, nx))
        U, D = np.empty((B, n, nu)), np.empty((B, n, nd))
        fail = np.empty(B, dtype=np.int64)
        lo, hi, dl = np.empty(B), np.empty(B), np.empty((B, nx))
        self._k["rollout"](lam0, np.array(x0, dtype=float), int(k0), self.step_table, self.QT, self.PM, self.cols,
                           self.ncols, int(self.primary), X, U, D, L, fail, lo, hi, dl)
        t = (0, 2, 1)
        return Batch(X.transpose(t), U.transpose(t), D.transpose(t), L.transpose(t), fail,
                     plateaus=Plateaus(lo, hi, dl))


_KERNELS: dict = {}


def _kernels(Sc, Hc, Harc, nx, ng, nd, nu, nse, src_all, src_arc):
    key = (Sc, Hc, Harc)
    if key not in _KERNELS:
        _KERNELS[key] = _make(Sc, Hc, Harc, nx, ng, nd, nu, nse, src_all, src_arc)
    return _KERNELS[key]


def _make(Sc, Hc, Harc, nx, ng, nd, nu, nse, src_all, src_arc):
    """The numba rollout around the compiled ``S`` and the inlined ``H`` (closures over the
    layout: output ``i`` is column ``src[i, 1]`` of the ``Q`` table where ``src[i, 0] == 0``,
    else entry ``src[i, 1]`` of ``H``'s outputs)."""
    from ..._numba_cache import njit  # kept on disk (found again by what it captures)

    inf = math.inf
    i_cost, i_fuel, i_feas, i_u, i_lam = nx, nx + 1, nx + 2, nx + 3, nx + 3 + nu

    @njit(cache=True)
    def rollout(par, x0, k0, step_table, QT, PM, cols, ncols, primary, out_x, out_u, out_d, out_l, out_fail, out_lo,
                out_hi, out_dl):
        B = par.shape[0]
        n = step_table.size - k0
        xl = np.empty(2 * nx)
        xp = np.empty(2 * nx)
        sv = np.empty(nse)
        C = QT.shape[1]
        hs = np.empty(C)
        dxs = np.empty((C, nx))
        alpha = np.empty(nx)
        for b in range(B):
            for i in range(nx):
                xl[i] = x0[i]
                xl[nx + i] = par[b, i]
                out_x[b, 0, i] = x0[i]
                out_l[b, 0, i] = par[b, i]
                alpha[i] = 0.0
            alpha[primary] = 1.0
            t_lo, t_hi = -inf, inf
            out_fail[b] = n
            for j in range(n):
                k = step_table[k0 + j]
                s = Sc(xl)
                for q in range(nse):
                    sv[q] = s[q]
                best = inf
                bq = -1
                for q in range(ncols[k]):
                    c = cols[k, q]
                    qt = QT[k, c]
                    r = Harc(xl, sv, qt, PM[k, c])
                    hs[q] = inf
                    f = r[src_arc[i_feas, 1]] if src_arc[i_feas, 0] == 1 else qt[src_arc[i_feas, 1]]
                    if f < 0.5:
                        continue
                    H = r[src_arc[i_cost, 1]] if src_arc[i_cost, 0] == 1 else qt[src_arc[i_cost, 1]]
                    for i in range(nx):
                        dxs[q, i] = r[src_arc[i, 1]] if src_arc[i, 0] == 1 else qt[src_arc[i, 1]]
                        H += xl[nx + i] * dxs[q, i]
                    if math.isfinite(H):
                        hs[q] = H
                        if H < best:
                            best = H
                            bq = q
                if bq < 0:
                    out_fail[b] = j
                    for m in range(j, n):
                        for i in range(nx):
                            out_x[b, m + 1, i] = math.nan
                            out_l[b, m + 1, i] = math.nan
                        for i in range(nu):
                            out_u[b, m, i] = math.nan
                        for i in range(nd):
                            out_d[b, m, i] = math.nan
                    break
                # the co-states t0's primary entry may move by (its plateau) with this choice kept:
                # H_c - H_best = dH + t g, the co-states affine in it along the fixed trajectory
                for q in range(ncols[k]):
                    if q == bq or not hs[q] < inf:
                        continue
                    g = 0.0
                    for i in range(nx):
                        g += alpha[i] * (dxs[q, i] - dxs[bq, i])
                    dH = hs[q] - best
                    if g < 0.0:
                        t_hi = min(t_hi, dH / -g)
                    elif g > 0.0:
                        t_lo = max(t_lo, -dH / g)
                bc = cols[k, bq]
                qt = QT[k, bc]
                r = Hc(xl, sv, qt, PM[k, bc])
                for i in range(nu):
                    out_u[b, j, i] = r[src_all[i_u + i, 1]] if src_all[i_u + i, 0] == 1 else qt[src_all[i_u + i, 1]]
                for i in range(nd):
                    out_d[b, j, i] = PM[k, bc, ng + i]
                # the co-state step is affine in the co-states: its derivative along alpha by one
                # step of size of the co-states (exact to rounding)
                amax, lmax = 0.0, 1.0
                for i in range(nx):
                    amax = max(amax, abs(alpha[i]))
                    lmax = max(lmax, abs(xl[nx + i]))
                delta = lmax / amax if amax > 0.0 else 1.0
                for i in range(nx):
                    xp[i] = xl[i]
                    xp[nx + i] = xl[nx + i] + delta * alpha[i]
                sp = Sc(xp)
                for q in range(nse):
                    sv[q] = sp[q]
                rp = Hc(xp, sv, qt, PM[k, bc])
                for i in range(nx):
                    dx = r[src_all[i, 1]] if src_all[i, 0] == 1 else qt[src_all[i, 1]]
                    l1 = r[src_all[i_lam + i, 1]] if src_all[i_lam + i, 0] == 1 else qt[src_all[i_lam + i, 1]]
                    lp = rp[src_all[i_lam + i, 1]] if src_all[i_lam + i, 0] == 1 else qt[src_all[i_lam + i, 1]]
                    alpha[i] = (lp - l1) / delta
                    xl[i] = xl[i] + dx
                    xl[nx + i] = l1
                    out_x[b, j + 1, i] = xl[i]
                    out_l[b, j + 1, i] = l1
            out_lo[b] = par[b, primary] + t_lo if out_fail[b] == n else par[b, primary]
            out_hi[b] = par[b, primary] + t_hi if out_fail[b] == n else par[b, primary]
            for i in range(nx):
                out_dl[b, i] = alpha[i]
        return 0

    u_free = all(src_all[i_u + i, 0] == 0 for i in range(nu))

    @njit(cache=True)
    def arcs_along(X, steps, QT, PM, cols, ncols, out_dx, out_cost, out_ok, out_u):
        xl = np.zeros(2 * nx)
        sv = np.empty(nse)
        for j in range(steps.size):
            k = steps[j]
            for i in range(nx):
                xl[i] = X[j, i]
            s = Sc(xl)
            for q in range(nse):
                sv[q] = s[q]
            for q in range(ncols[k]):
                c = cols[k, q]
                qt = QT[k, c]
                r = Harc(xl, sv, qt, PM[k, c])
                f = r[src_arc[i_feas, 1]] if src_arc[i_feas, 0] == 1 else qt[src_arc[i_feas, 1]]
                H = r[src_arc[i_cost, 1]] if src_arc[i_cost, 0] == 1 else qt[src_arc[i_cost, 1]]
                fin = math.isfinite(H)
                for i in range(nx):
                    out_dx[j, q, i] = r[src_arc[i, 1]] if src_arc[i, 0] == 1 else qt[src_arc[i, 1]]
                    fin = fin and math.isfinite(out_dx[j, q, i])
                out_cost[j, q] = H
                out_ok[j, q] = f >= 0.5 and fin
                if u_free:
                    for i in range(nu):
                        out_u[j, q, i] = qt[src_all[i_u + i, 1]]
                else:
                    ra = Hc(xl, sv, qt, PM[k, c])
                    for i in range(nu):
                        out_u[j, q, i] = ra[src_all[i_u + i, 1]] if src_all[i_u + i, 0] == 1 else qt[src_all[i_u + i, 1]]
        return 0

    return {"rollout": rollout, "arcs_along": arcs_along}
