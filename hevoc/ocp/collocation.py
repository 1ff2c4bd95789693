"""Direct collocation of a general OCP (vector states and controls, path constraints), with Ipopt.

The controls are piecewise constant over each cycle step (the signals are too); the states live at
the cycle nodes (trapezoidal, rk4) or at the Radau points of each step (radau).

``trapezoidal``
    ``x_{k+1} - x_k - h/2 (f(x_k, u_k) + f(x_{k+1}, u_k)) = 0``, the cost by the same rule.
``rk4``
    ``x_{k+1} - x_k - F(x_k, u_k) = 0`` with ``F`` the model's RK4 increment over the step
    (:attr:`ModelFunctions.substeps` substeps: the arc the grid methods and the re-evaluation use).
``radau``
    Radau IIA collocation of degree ``d`` in each step (``sum_r C_{r,j} x_r - h f(x_j, u) = 0``
    at the ``d`` points), the cost by the Radau quadrature.
``auto`` (default)
    ``trapezoidal`` when no rate or cost depends on a state (then it is exact for a piecewise
    constant control), ``rk4`` otherwise.

Control bounds that depend on the state and path constraints that do are imposed at both ends of
each step (trapezoidal, rk4) or at every collocation point (radau); those that do not, once per
step (bounds that depend on the signals only become variable bounds).

Co-states (the mapping of ``hevoc.collocation``, state by state)
-----------------------------------------------------------------
With CasADi's Lagrangian ``J + nu^T g``, the objective divided by ``J_s`` and the defect of state
``i`` multiplied by ``D_i = 1 / s_i`` (its scale), the co-state of ``H = L + lambda^T f`` in cost
units per unit of state ``i`` is ``lambda_i = -nu_i D_i J_s``: at the midpoint of each step for
the trapezoidal rule (node values by the half-step correction ``lambda(t) = lambda_mid - (t -
t_mid) H_x``), at the step's end node for the one-step RK4 defect (node values by its exact
discrete adjoint ``lambda_k = C_x + (I + F_x)^T lambda_{k+1}``), and divided by the quadrature
weight ``w_j`` at the Radau points (node values extrapolated from the ``d`` points). The
multipliers of the path constraints are reported per step as a rate (``mu_<name>``, cost units
per constraint unit and second, CasADi's sign: positive where the upper bound binds, negative
where the lower one does).

Examples
--------
>>> import hevoc
>>> from hevoc.ocp import from_problem
>>> ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs"))
>>> sol = solve_collocation(ocp)
>>> round(sol.fuel_g, 1), round(sol.lambda0["zeta"], 1)
(845.4, -2385.6)
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np


from ..errors import ParameterError, SolverError
from ..collocation import IPOPT_DEFAULTS, ipopt_settings, radau_coefficients
from ..solution import Solution
from .solution import build_ocp_solution
from ..options import OcpCollocationOptions, takes

__all__ = ["solve_collocation", "TRANSCRIPTIONS", "CollocationNLP", "solution_guess"]

TRANSCRIPTIONS = ("auto", "trapezoidal", "rk4", "radau")

#: the one-state collocation's Ipopt options, with fixed variables (the initial state, a brake with
#: no regenerative power) kept in the KKT system: removed as parameters they left it singular on
#: Radau meshes (US06, thermal)
_IPOPT = dict(IPOPT_DEFAULTS, fixed_variable_treatment="relax_bounds")


class _Scaling:
    """Scales of the states, controls and objective (so Ipopt sees O(1) numbers)."""

    def __init__(self, problem, X_guess, U_guess, D, cost_per_step) -> None:
        fn = problem.functions
        # states as x = x_ref + s x~: the offset is the initial state, the scale the span of the
        # bounds (or the magnitude where a bound is infinite), so a temperature near 300 K that
        # moves by a few kelvin is as well conditioned as an SOE in [0.32, 0.38]
        self.x_ref = problem.x0.copy()
        span = np.max(problem.x_hi, axis=1) - np.min(problem.x_lo, axis=1)
        mag = np.maximum(np.abs(problem.x0), np.max(np.abs(X_guess), axis=1))
        self.x = np.where(np.isfinite(span) & (span > 0), span, np.maximum(mag, 1.0))
        blo, bhi = fn.numpy("control_bounds")(X_guess[:, :-1], D, problem.W)
        bmag = np.vstack([np.abs(np.broadcast_to(blo, (fn.nu, problem.n_steps))),
                          np.abs(np.broadcast_to(bhi, (fn.nu, problem.n_steps)))])
        bmag = np.where(np.isfinite(bmag), bmag, 0.0).reshape(2, fn.nu, -1).max(axis=(0, 2)) if fn.nu else np.ones(0)
        self.u = np.maximum(np.maximum(bmag, np.max(np.abs(U_guess), axis=1) if fn.nu else 0.0), 1e-9)
        c = np.abs(cost_per_step[np.isfinite(cost_per_step)])
        self.J = float(np.median(c)) if c.size and np.median(c) > 0 else 1.0


class _Transcription:
    """One transcription: builds the NLP (an SX Function of one step, mapped) and maps back."""

    def __init__(self, problem, kind: str, degree: int, scaling: _Scaling) -> None:
        self.p, self.kind, self.sc = problem, kind, scaling
        self.d = degree if kind == "radau" else 1
        fn = problem.functions
        self.x_rows = fn.bounds_depend_on_state
        self.path_x = fn.path_depends_on_state
        self.n_pts = self.d if kind == "radau" else 1  # state points per step besides the start

    # -- the equations of one step -------------------------------------------------------------
    def _rows(self, fn, x, u, d, w):
        """Control-bound rows (state-dependent bounds) and path rows at one point, scaled."""
        rows, lo_r, hi_r = [], [], []
        if self.x_rows:
            lo, hi = fn.control_bounds(x, d, w)
            for i in fn.state_dependent_controls:
                rows += [(u[i] - lo[i]) / self.sc.u[i], (hi[i] - u[i]) / self.sc.u[i]]
                lo_r += [0.0, 0.0]
                hi_r += [np.inf, np.inf]
        return rows, lo_r, hi_r

    def step_function(self) -> ca.Function:
        """``(x_start, z (nx x d), u_scaled, d, w, h) -> (defect, cost, rows)``; for the nodal
        transcriptions ``z`` is the end node (d = 1)."""
        p, fn, sc = self.p, self.p.functions, self.sc
        nx, nu = fn.nx, fn.nu
        xs = ca.SX.sym("xs", nx)
        Z = ca.SX.sym("z", nx, self.n_pts)
        us = ca.SX.sym("u", nu)
        dd = ca.SX.sym("d", fn.nd)
        w = ca.SX.sym("w", fn.nw)
        h = ca.SX.sym("h")
        Dx = ca.DM(1.0 / sc.x)
        x0 = ca.DM(sc.x_ref) + xs * ca.DM(sc.x)
        zs = [ca.DM(sc.x_ref) + Z[:, j] * ca.DM(sc.x) for j in range(self.n_pts)]
        u = us * ca.DM(sc.u)
        ext = []
        if self.kind == "trapezoidal":
            fl, fr = fn.rates(x0, u, dd, w), fn.rates(zs[0], u, dd, w)
            Ll, Lr = fn.running(x0, u, dd, w)[0], fn.running(zs[0], u, dd, w)[0]
            defect = Dx * (zs[0] - x0 - h / 2 * (fl + fr))
            cost = h / 2 * (Ll + Lr)
            points = [x0, zs[0]]
        elif self.kind == "rk4":
            xn, cost, _ = fn.rk4(x0, u, dd, w, h)
            defect = Dx * (zs[0] - xn)
            points = [x0, zs[0]]
        else:
            _, C, wq, _ = radau_coefficients(self.d)
            allx = [x0] + zs
            defs, cost = [], 0
            for j in range(1, self.d + 1):
                fj = fn.rates(allx[j], u, dd, w)
                defs.append(Dx * (sum(C[r, j] * allx[r] for r in range(self.d + 1)) - h * fj))
                cost = cost + h * wq[j - 1] * fn.running(allx[j], u, dd, w)[0]
            defect = ca.vertcat(*defs)
            points = zs
        rows, lo_r, hi_r = [], [], []
        pts_rows = points if self.x_rows else points[:1]
        for x in pts_rows:
            r, lo, hi = self._rows(fn, x, u, dd, w)
            rows += r
            lo_r += lo
            hi_r += hi
        path_pts = points if self.path_x else points[:1]
        if p.model.paths:
            for x in path_pts:
                g = fn.path(x, u, dd, w)
                rows.append(g / ca.DM(self.g_scale))
                lo_r += list(fn.path_lower / self.g_scale)
                hi_r += list(fn.path_upper / self.g_scale)
            ext = path_pts
        self.n_path_pts = len(ext)
        self.row_lo, self.row_hi = np.array(lo_r, dtype=float), np.array(hi_r, dtype=float)
        self.n_rows = len(lo_r)
        self.n_bound_rows = self.n_rows - (len(ext) * len(p.model.paths))
        return ca.Function("step", [xs, Z, us, dd, w, h], [defect, cost, ca.vertcat(*rows) if rows else ca.SX(0, 1)])

    # -- the NLP ---------------------------------------------------------------------------------
    def build(self, D):
        p, fn, sc = self.p, self.p.functions, self.sc
        N, nx, nu = p.n_steps, fn.nx, fn.nu
        F = self.step_function()
        Fm = F.map(N)
        Fc = ca.Function("step_cost", F.sx_in(), [F(*F.sx_in())[1]]).map(N)
        npt = self.n_pts
        X0 = ca.MX.sym("X", nx, 1 + N * npt)
        U = ca.MX.sym("U", nu, N)
        starts = X0[:, [k * npt for k in range(N)]]
        Z = ca.horzcat(*[X0[:, 1 + k * npt:1 + (k + 1) * npt] for k in range(N)]) if N else X0
        args = [starts, Z, U, ca.DM(D), ca.DM(p.W), ca.DM(p.h_s.reshape(1, -1))]
        defect, _, rows = Fm(*args)
        cost = Fc(*args)
        xf = ca.DM(sc.x_ref) + X0[:, -1] * ca.DM(sc.x)
        J = (ca.sum2(cost) + p.terminal(xf)[0]) / sc.J
        g = [ca.vec(defect)]
        lbg = [np.zeros(nx * npt * N)]
        ubg = [np.zeros(nx * npt * N)]
        if self.n_rows:
            g.append(ca.vec(rows))
            lbg.append(np.tile(self.row_lo, N))
            ubg.append(np.tile(self.row_hi, N))
        self.n_defects = nx * npt * N
        nlp = {"x": ca.vertcat(ca.vec(X0), ca.vec(U)), "f": J, "g": ca.vertcat(*g)}
        lbx, ubx = self._variable_bounds(D)
        return nlp, lbx, ubx, np.concatenate(lbg), np.concatenate(ubg)

    def _variable_bounds(self, D):
        p, fn, sc = self.p, self.p.functions, self.sc
        N, npt = p.n_steps, self.n_pts
        # state bounds at every point: the node bounds of the step's end (radau: of the step)
        k_of_point = np.concatenate([[0], np.repeat(np.arange(1, N + 1), npt)])
        xlo, xhi = p.x_lo[:, k_of_point].copy(), p.x_hi[:, k_of_point].copy()
        xlo[:, 0] = xhi[:, 0] = p.x0
        xlo[:, -1], xhi[:, -1] = p.x_final_lo, p.x_final_hi
        xlo, xhi = (xlo - sc.x_ref[:, None]) / sc.x[:, None], (xhi - sc.x_ref[:, None]) / sc.x[:, None]
        # controls whose bounds do not depend on the state: numeric per step
        lo, hi = fn.numpy("control_bounds")(np.broadcast_to(p.x0[:, None], (fn.nx, N)), D, p.W)
        lo = np.array(np.broadcast_to(lo, (fn.nu, N)), dtype=float)
        hi = np.array(np.broadcast_to(hi, (fn.nu, N)), dtype=float)
        for i in fn.state_dependent_controls:
            lo[i], hi[i] = -np.inf, np.inf
        bad = np.flatnonzero(np.any(lo > hi, axis=0))
        if bad.size:
            i = int(np.flatnonzero(lo[:, bad[0]] > hi[:, bad[0]])[0])
            raise ParameterError(
                f"control '{p.model.control_names[i]}' has lower bound {lo[i, bad[0]]:g} above its upper bound "
                f"{hi[i, bad[0]]:g} at step {bad[0]} (t = {p.t_s[bad[0]]:g} s): the problem is infeasible there")
        lo, hi = lo / sc.u[:, None], hi / sc.u[:, None]
        return (np.concatenate([xlo.ravel(order="F"), lo.ravel(order="F")]),
                np.concatenate([xhi.ravel(order="F"), hi.ravel(order="F")]))

    def pack(self, X_nodes, U):
        """The NLP vector of node states and step controls (radau: points at the linear interpolation)."""
        p, sc = self.p, self.sc
        N, npt = p.n_steps, self.n_pts
        if npt == 1:
            Xp = X_nodes
        else:
            tau = radau_coefficients(self.d)[0][1:]
            cols = [X_nodes[:, :1]]
            for k in range(N):
                cols.append(X_nodes[:, k:k + 1] + np.outer(X_nodes[:, k + 1] - X_nodes[:, k], tau))
            Xp = np.hstack(cols)
        return np.concatenate([((Xp - sc.x_ref[:, None]) / sc.x[:, None]).ravel(order="F"),
                               (U / sc.u[:, None]).ravel(order="F")])

    def unpack(self, w, lam_g, D):
        """Node states, step controls, node co-states (cost units), path multipliers per step."""
        p, fn, sc = self.p, self.p.functions, self.sc
        N, nx, nu, npt = p.n_steps, fn.nx, fn.nu, self.n_pts
        nX = nx * (1 + N * npt)
        Xp = sc.x_ref[:, None] + w[:nX].reshape(nx, 1 + N * npt, order="F") * sc.x[:, None]
        U = w[nX:].reshape(nu, N, order="F") * sc.u[:, None]
        X = Xp[:, np.concatenate([[0], np.arange(1, N + 1) * npt])]
        nu_def = lam_g[:self.n_defects].reshape(nx * npt, N, order="F")
        lam_pts = -nu_def * np.tile(1.0 / sc.x, npt)[:, None] * sc.J  # (nx * npt, N)
        if self.kind == "trapezoidal":
            j = np.minimum(np.arange(N + 1), N - 1)
            t_mid = 0.5 * (p.t_s[:-1] + p.t_s[1:])[j]
            lam_j = lam_pts[:, j]
            Hx = fn.numpy("hamiltonian")(X, U[:, j], D[:, j], p.W[:, j], lam_j)[1]
            Lam = lam_j - (p.t_s - t_mid)[None, :] * Hx
        elif self.kind == "rk4":
            Lam = np.empty((nx, N + 1))
            Lam[:, 1:] = lam_pts
            Lam[:, :N] = self._rk4_adjoint(X, U, D, lam_pts)
        else:
            _, _, wq, extrap = radau_coefficients(self.d)
            lp = lam_pts.reshape(npt, nx, N) / wq[:, None, None]  # rows of a step: point-major
            Lam = np.empty((nx, N + 1))
            Lam[:, :N] = np.einsum("j,jik->ik", extrap, lp)
            Lam[:, N] = lp[-1, :, -1]
        mu = None
        if p.model.paths and self.n_rows:
            rows = lam_g[self.n_defects:].reshape(self.n_rows, N, order="F")
            ng = len(p.model.paths)
            path = rows[self.n_bound_rows:].reshape(self.n_path_pts, ng, N).sum(axis=0)
            mu = path / self.g_scale[:, None] * sc.J / p.h_s[None, :]
        return X, U, Lam, mu

    def _rk4_adjoint(self, X, U, D, lam_end):
        """``lambda_k = C_x + (I + F_x)^T lambda_{k+1}`` at every step start."""
        p, fn = self.p, self.p.functions
        if not hasattr(self, "_adj"):
            x, u, d, w, h = fn.x, fn.u, fn.d, fn.w, ca.SX.sym("h")
            lam = ca.SX.sym("lam", fn.nx)
            xn, c, _ = fn.rk4(x, u, d, w, h)
            self._adj = ca.Function("rk4_adjoint", [x, u, d, w, h, lam],
                                    [ca.densify(ca.gradient(c + ca.dot(lam, xn), x))]).map(p.n_steps)
        return np.asarray(self._adj(X[:, :-1], U, D, p.W, p.h_s.reshape(1, -1), lam_end))


def _schedule(problem, schedule) -> np.ndarray:
    """The discrete controls per step: from a dict of arrays, a Solution, or none for a model without."""
    model, n = problem.model, problem.n_steps
    names = model.discrete_names
    if not names:
        if schedule is not None:
            raise ParameterError(f"model '{model.name}' has no discrete control; schedule must be None")
        return np.zeros((0, n))
    if schedule is None:
        raise ParameterError(
            f"collocation cannot optimise the discrete control(s) {', '.join(names)} of model '{model.name}': "
            "pass schedule={name: one value per step} or schedule=<Solution of DP or PMP> (the fixed-schedule "
            "variant), or solve with method='dp' or 'pmp', which enumerate them")
    if isinstance(schedule, Solution):
        schedule = {k: schedule.table[k].to_numpy()[:-1] for k in names}
    D = np.zeros((len(names), n))
    for i, spec in enumerate(model.discrete):
        if spec.name not in schedule:
            raise ParameterError(f"schedule: missing discrete control '{spec.name}'")
        v = np.asarray(schedule[spec.name], dtype=float).ravel()
        if v.size != n:
            raise ParameterError(f"schedule['{spec.name}']: need one value per step ({n}), got {v.size}")
        bad = ~np.isin(v, spec.values)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ParameterError(f"schedule['{spec.name}'] = {v[k]!r} at step {k} is not one of {list(spec.values)}")
        D[i] = v
    return D


def _initial_guess(problem, D):
    """Gridded controls at the admissible value nearest zero (clipped to the bounds at ``x0``),
    ruled ones by their rule; the states simulated under them and kept inside their bounds."""
    fn = problem.functions
    n = problem.n_steps
    x = np.broadcast_to(problem.x0[:, None], (fn.nx, n))
    lo, hi = fn.numpy("control_bounds")(x, D, problem.W)
    lo = np.broadcast_to(lo, (fn.nu, n))
    hi = np.broadcast_to(hi, (fn.nu, n))
    U = np.clip(np.zeros((fn.nu, n)), np.minimum(lo, hi), hi)
    U = np.where(np.isfinite(U), U, 0.0)
    if fn.ruled:
        U[fn.ruled] = fn.numpy("rules")(x, U, D, problem.W)[0][fn.ruled]
    sim = problem.simulate(U, D)
    X = sim.x
    span = problem.x_hi - problem.x_lo
    margin = np.where(np.isfinite(span), 1e-3 * span, 0.0)
    X = np.clip(X, problem.x_lo + margin, problem.x_hi - margin)
    X = np.where(np.isfinite(X), X, problem.x0[:, None])
    X[:, 0] = problem.x0
    return X, U, sim.cost


def solution_guess(problem, solution: Solution):
    """The node states ``(nx, n + 1)`` and step controls ``(nu, n)`` of ``solution``'s table, for a
    problem on the same model and horizon."""
    tab = solution.table
    names = problem.state_names + problem.model.control_names
    missing = [k for k in names if k not in tab.columns]
    if missing or len(tab) != problem.n_steps + 1:
        raise ParameterError(f"warm_start does not match this problem (missing {missing} or "
                             f"{len(tab) - 1} steps for {problem.n_steps})")
    X = tab[problem.state_names].to_numpy().T.copy()
    U = tab[problem.model.control_names].to_numpy()[:-1].T.copy()
    return X, U


class CollocationNLP:
    """The NLP :func:`solve_collocation` builds for ``problem``: its transcription, scalings,
    variables, rows and bounds, and the starting point.

    Parameters
    ----------
    problem : OCP
    transcription, degree, schedule
        As :func:`solve_collocation` takes them.
    guess : (X, U), optional
        Node states and step controls to start from (and to scale by); the initial guess otherwise.
    like : CollocationNLP, optional
        Take this NLP's scalings (states, controls, objective, path rows) instead of computing them:
        the NLP of a problem with changed parameters then differs from ``like``'s only where the
        problem does (:func:`hevoc.sensitivity`).

    Attributes
    ----------
    nlp : dict
        ``x``, ``f``, ``g`` (MX).
    lbx, ubx, lbg, ubg : ndarray
    x0 : ndarray
        The starting point packed and clipped to the bounds.
    J_scale : float
        The objective's divisor (cost units).
    final_index : ndarray (nx,)
        Where each state's final value is in ``x``; its scale in ``final_scale`` and offset in
        ``final_offset`` (``x_f = offset + scale * x[index]``).
    """

    def __init__(self, problem, transcription: str = "auto", degree: int = 3, schedule=None, *, guess=None,
                 like: "CollocationNLP | None" = None) -> None:
        fn = problem.functions
        if transcription == "auto":
            transcription = "rk4" if any(fn.rates_depend_on_state) else "trapezoidal"
        self.transcription = transcription
        self.D = D = _schedule(problem, schedule)
        X, U, cost = _initial_guess(problem, D)
        if guess is not None:
            X, U = guess
        self.X, self.U = X, U
        sc = _Scaling(problem, X, U, D, cost) if like is None else like.sc
        tr = _Transcription(problem, transcription, degree, sc)
        if like is not None:
            tr.g_scale = like.tr.g_scale
        elif problem.model.paths:
            g0 = fn.numpy("path")(X[:, :-1], U, D, problem.W)[0]
            bnd = np.abs(np.concatenate([fn.path_lower[:, None], fn.path_upper[:, None]], axis=1))
            bnd = np.where(np.isfinite(bnd), bnd, 0.0).max(axis=1)
            tr.g_scale = np.maximum(np.maximum(np.max(np.abs(g0), axis=1), bnd), 1e-9)
        else:
            tr.g_scale = np.ones(0)
        self.sc, self.tr = sc, tr
        self.nlp, self.lbx, self.ubx, self.lbg, self.ubg = tr.build(D)
        self.x0 = np.clip(tr.pack(X, U), self.lbx, self.ubx)
        self.J_scale = float(sc.J)
        nx = fn.nx
        nX = nx * (1 + problem.n_steps * tr.n_pts)
        self.final_index = np.arange(nX - nx, nX)
        self.final_scale = np.asarray(sc.x, dtype=float)
        self.final_offset = np.asarray(sc.x_ref, dtype=float)

    #: Ipopt's options of the solve (the one-state defaults, fixed variables kept in the KKT system)
    ipopt = _IPOPT


@takes(OcpCollocationOptions)
def solve_collocation(problem, *, transcription: str = "auto", degree: int = 3, schedule=None,
                      warm_start: Solution | None = None, tol: float = 1e-10, max_iter: int = 1000,
                      ipopt_options: dict | None = None, verbose: bool = False) -> Solution:
    """Solve a general :class:`~hevoc.ocp.OCP` by direct collocation with Ipopt.

    Parameters
    ----------
    problem : OCP
    transcription : {"auto", "trapezoidal", "rk4", "radau"}
    degree : int
        Radau degree, 1 to 5.
    schedule : dict or Solution, optional
        The discrete controls per step, for a model that has them (collocation does not choose
        them: take them from a DP or PMP Solution, or give ``{name: values}``).
    warm_start : Solution, optional
        An earlier solution of a problem on the same model and horizon: its states and controls
        start Ipopt.
    tol, max_iter : Ipopt's tolerance and iteration limit.
    ipopt_options : dict, optional
        Further Ipopt options.
    verbose : bool
        Print Ipopt's log.

    Returns
    -------
    Solution
        ``method="collocation"``; the co-state of every state; the path multipliers ``mu_<name>``.

    Raises
    ------
    SolverError
        If Ipopt does not converge (``status``, ``iterations``, ``last_iterate``).
    """
    t0 = time.perf_counter()
    guess = None  # the options are validated by OcpCollocationOptions (hevoc.options)
    if warm_start is not None:
        if not isinstance(warm_start, Solution):
            raise ParameterError(f"warm_start must be a hevoc Solution, got {type(warm_start).__name__}")
        guess = solution_guess(problem, warm_start)
    built = CollocationNLP(problem, transcription, degree, schedule, guess=guess)
    transcription, tr, D = built.transcription, built.tr, built.D
    nlp, lbx, ubx, lbg, ubg = built.nlp, built.lbx, built.ubx, built.lbg, built.ubg
    opts = ipopt_settings(_IPOPT, tol, max_iter, verbose, ipopt_options)
    try:
        solver = ca.nlpsol("collocation", "ipopt", nlp, {"ipopt": opts, "print_time": False})
    except RuntimeError as exc:  # e.g. an unknown Ipopt option
        raise ParameterError(f"Ipopt would not start with these options: {str(exc).splitlines()[-1]}") from None
    t1 = time.perf_counter()
    res = solver(x0=built.x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    t2 = time.perf_counter()
    stats = solver.stats()
    status = stats.get("return_status", "unknown")
    ok = bool(stats.get("success", False))
    Xs, Us, Lam, mu = tr.unpack(np.asarray(res["x"]).ravel(), np.asarray(res["lam_g"]).ravel(), D)
    sol = build_ocp_solution(problem, "collocation", Xs, Us, D, Lam, status=status, success=ok,
                             iterations=int(stats.get("iter_count", 0)), solve_s=time.perf_counter() - t0,
                             path_multipliers=mu,
                             diagnostics={"transcription": transcription, "degree": tr.d,
                                          "transcription_s": t1 - t0, "ipopt_s": t2 - t1,
                                          "n_variables": int(lbx.size), "n_constraints": int(lbg.size)})
    if not ok:
        raise SolverError(f"Ipopt did not converge on '{problem.name}': {status} after "
                          f"{sol.iterations} iterations", status=status, iterations=sol.iterations, last_iterate=sol)
    return sol
