"""Direct collocation of the optimal control problem, solved with Ipopt.

Two transcriptions of ``d zeta/dt = f(zeta, u)`` with the control ``u`` (the
storage power) piecewise constant over each cycle step:

``trapezoidal``
    Defect per mesh interval ``x_{j+1} - x_j - sum_s h_s/2 (f(x_s, u_s) + f(x_{s+1}, u_s))``
    and the same rule for the running cost. By default one mesh interval per cycle
    step; ``intervals_per_step=n`` splits each step in ``n`` (finer);
    ``steps_per_interval=m`` spans ``m`` steps per interval (coarser): the rates inside an
    interval are evaluated at the linear interpolation of its end nodes, and the SOE bounds
    are imposed at every cycle node on the states the step increments accumulate to.
``rk4``
    One-step defect ``x_{j+1} - x_j - F(x_j, u_j)`` with ``F`` the RK4 increment of the step
    (4 substeps: exactly the arc DP uses and the continuous-model re-evaluation integrates),
    the cost by the same RK4 quadrature; states at the nodes, as trapezoidal. For models whose
    rates depend on the SOE (an ultracapacitor's ``V_oc = V_max sqrt(zeta)``) the trapezoidal
    rule is only second order: over a 30,000-step shift its SOE drifts far from the
    re-evaluated one, while this transcription has no model error at all.
``auto`` (default)
    ``trapezoidal`` when the rates do not depend on the SOE (then the trapezoidal rule is
    exact for a piecewise-constant control), ``rk4`` otherwise.
``radau``
    Radau IIA collocation of degree ``d`` (1 to 5, order ``2d - 1``) in each mesh interval
    (one per step, or ``intervals_per_step`` per step): ``sum_r C_{r,j} x_r - h f(x_j, u) = 0``
    at the ``d`` Radau points (``tau_d = 1``), the cost by the Radau quadrature. State
    bounds hold at every collocation point.

The NLP and its derivatives
---------------------------
Variables: the SOE at the mesh nodes, the storage power per step (kW), the friction-brake
power of each braking step (kW). Rows: the defects, the genset limits of the braking steps, and
(when the storage limits depend on the SOE) the path rows ``P - P_min(x) >= 0``,
``P_max(x) - P >= 0``. The limits at both ends of a step bound all of it (they are monotone in
the SOE, which is monotone over a step of constant power); where the charge limit falls and the
discharge limit rises with the SOE (an ultracapacitor's or battery's current limits), only the
step's start binds a charge and only its end a discharge, so two rows per step remain, and a row
is dropped where the step's own power bound is already tighter than the storage limit at its
tightest (``zeta_min``). For the nodal transcriptions on the cycle steps (or finer) the
gradient, Jacobian and Hessian come from per-interval kernels (:mod:`hevoc._nlp_kernel`, compiled
to C when the machine has a compiler, for meshes of 2,000 intervals or more); the coarse mesh
and Radau use CasADi's derivatives of the mapped interval Function. Both give the same NLP (the
tests compare them).

Co-state from the multipliers (the derivation)
----------------------------------------------
CasADi/Ipopt use the Lagrangian ``J + nu^T g``. Take the trapezoidal defect
``g_j = x_{j+1} - x_j - h/2 (f_j + f_{j+1})`` and ``J = sum h/2 (L_j + L_{j+1}) + phi``.
Stationarity in an interior node ``x_j`` reads

    h/2 (L_x(j-) + L_x(j+)) + nu_{j-1} (1 - h/2 f_x(j-)) - nu_j (1 + h/2 f_x(j+)) = 0.

With ``lambda = -nu`` this is ``(lambda_j - lambda_{j-1}) / h = -(L_x + lambda f_x)``
averaged over the node, the discrete ``lambda' = -dH/dzeta`` of ``H = L + lambda f``;
at the last node it gives ``lambda(tf) = dphi/dzeta`` (plus the multiplier of an
active bound, which is the jump). So the multiplier of interval ``j`` is
``lambda`` at its midpoint; values at the nodes follow by the half-step
correction ``lambda(t) = lambda_mid - (t - t_mid) dH/dzeta``. For Radau with the
cost ``h sum_j w_j L_j``, stationarity in ``x_{j}`` gives
``h w_j H_x(j) = sum_i w_i lambda_i C_{j,i}`` when ``lambda_i = -nu_i / w_i``, the
collocation form of ``lambda' = -H_x``; node values are extrapolated from the
``d`` collocation values. Finally the NLP is scaled: the objective is divided by
``J_scale`` and each defect multiplied by ``D``, so the NLP multiplier is
``nu / (D J_scale)`` and ``lambda = -nu_NLP D J_scale`` (divided by ``w_i`` for
Radau), in cost units, then converted to grams. Writing a defect the other way
round flips the sign; the tests check the mapping on problems with a known
analytic co-state (constant for a constant V_oc, ``dphi/dzeta`` at ``tf``).
"""

from __future__ import annotations

import hashlib
import time

import casadi as ca
import numpy as np


from .errors import ParameterError, SolverError
from .guess import constant_power_guess
from .problem import row
from .settings import settings
from .solution import Solution, WarmStart, build_solution
from .options import CollocationOptions, takes

__all__ = ["solve_collocation", "TRANSCRIPTIONS", "radau_coefficients"]

TRANSCRIPTIONS = ("trapezoidal", "radau", "rk4", "auto")
_KW = 1000.0


def _sparse(rows, cols, values, shape) -> ca.DM:
    """A sparse DM from triplets (never a dense intermediate: sizes grow with the horizon)."""
    rows = np.asarray(rows, dtype=np.int64).ravel()
    cols = np.asarray(cols, dtype=np.int64).ravel()
    values = np.broadcast_to(np.asarray(values, dtype=float), rows.shape).ravel()
    if rows.size == 0:
        return ca.DM(int(shape[0]), int(shape[1]))
    # DM.triplet sums duplicate entries, as the interpolation weights need
    return ca.DM.triplet(rows.tolist(), cols.tolist(), ca.DM(values.tolist()), int(shape[0]), int(shape[1]))


def radau_coefficients(degree: int):
    """Radau IIA points, derivative matrix and quadrature weights on [0, 1].

    Returns
    -------
    tau : (d + 1,) array, ``tau[0] = 0`` then the Radau points (``tau[d] = 1``)
    C : (d + 1, d + 1) array, ``C[r, j]`` = derivative of the r-th Lagrange basis at ``tau[j]``
    w : (d,) array, quadrature weights of the Radau points (sum 1)
    extrap : (d,) array, weights giving the value at ``tau = 0`` of the degree ``d - 1``
        polynomial through values at the Radau points

    Examples
    --------
    >>> tau, C, w, e = radau_coefficients(1)
    >>> tau.tolist(), w.tolist()
    ([0.0, 1.0], [1.0])
    >>> tau, C, w, e = radau_coefficients(2)   # Radau IIA: b = (3/4, 1/4)
    >>> [round(float(x), 12) for x in w]
    [0.75, 0.25]
    """
    d = int(degree)
    tau = np.array([0.0] + list(ca.collocation_points(d, "radau")))
    C = np.zeros((d + 1, d + 1))
    w = np.zeros(d)
    for r in range(d + 1):
        basis = np.poly1d([1.0])
        for s in range(d + 1):
            if s != r:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        C[r, :] = np.polyder(basis)(tau)
    # quadrature weights: integrals of the Lagrange basis through the d Radau points alone
    # (the integrand is evaluated there only); they sum to 1 and integrate degree 2d - 2 exactly
    pts = tau[1:]
    for j in range(d):
        basis = np.poly1d([1.0])
        for s in range(d):
            if s != j:
                basis *= np.poly1d([1.0, -pts[s]]) / (pts[j] - pts[s])
        w[j] = np.polyint(basis)(1.0)
    extrap = np.zeros(d)
    for j in range(d):
        basis = np.poly1d([1.0])
        for s in range(d):
            if s != j:
                basis *= np.poly1d([1.0, -pts[s]]) / (pts[j] - pts[s])
        extrap[j] = basis(0.0)
    return tau, C, w, extrap


def genset_rows(problem, U_kW, B_kW):
    """The genset power of the braking steps in kW, ``P_bus + b - u`` (rows bounded by the
    genset's limits), from the MX storage powers ``U_kW`` (all steps) and brake powers ``B_kW``."""
    kb = problem.brake_steps
    return ca.DM(problem.P_bus_W[kb] / _KW) + B_kW - U_kW[kb.tolist()]


class _Transcription:
    """Builds the NLP of one transcription and maps its solution back to the cycle nodes."""

    def __init__(self, problem, transcription, degree, intervals_per_step, steps_per_interval):
        self.p = problem
        self.kind = transcription
        self.nodal = transcription != "radau"  # states at the mesh nodes only
        self.rk4_substeps = _RK4_SUBSTEPS
        self.d = degree if transcription == "radau" else 1
        self.n = intervals_per_step
        self.m = steps_per_interval
        N = problem.n_steps
        h, t = problem.h_s, problem.t_s
        if self.m > 1:
            if transcription != "trapezoidal":
                raise ParameterError(
                    "steps_per_interval > 1 (a mesh coarser than the cycle steps) is available "
                    f"for the trapezoidal transcription only (got '{transcription}'): a Radau "
                    "polynomial or an RK4 step cannot span a control switch. Use "
                    "transcription='trapezoidal' or steps_per_interval=1"
                )
            if self.n > 1:
                raise ParameterError("give intervals_per_step or steps_per_interval, not both > 1")
            nodes = np.unique(np.concatenate([np.arange(0, N, self.m), [N]]))
            # sub-steps are the cycle steps; node states interpolate the mesh nodes linearly
            self.sub_step = np.arange(N)
            self.sub_h = h.copy()
            self.sub_t = t[:-1].copy()
            self.M = nodes.size  # mesh nodes
            interval_of_step = np.searchsorted(nodes, np.arange(N), side="right") - 1
            self.interval_of_sub = interval_of_step
            ks = np.arange(N + 1)
            j = np.minimum(np.searchsorted(nodes, ks, side="right") - 1, self.M - 2)
            a = (t[ks] - t[nodes[j]]) / (t[nodes[j + 1]] - t[nodes[j]])
            self.A = _sparse(np.r_[ks, ks], np.r_[j, j + 1], np.r_[1 - a, a], (N + 1, self.M))
            # cumulative-increment states at every cycle node (see build)
            js = np.minimum(np.searchsorted(nodes, ks, side="right") - 1, self.M - 1)
            self.start_pick = _sparse(ks, js, 1.0, (N + 1, self.M))
            rr = np.concatenate([np.full(k - nodes[jj], k) for k, jj in zip(ks, js)])
            cc = np.concatenate([np.arange(nodes[jj], k) for k, jj in zip(ks, js)])
            self.cumulate = _sparse(rr, cc, 1.0, (N + 1, N))
            self.inner_nodes = np.setdiff1d(np.arange(N + 1), nodes)
            self.row_interval = np.minimum(interval_of_step.tolist() + [self.M - 2], self.M - 2)
            self.interval_t0 = t[nodes[:-1]]
            self.interval_t1 = t[nodes[1:]]
        else:
            n = self.n
            self.sub_step = np.repeat(np.arange(N), n)
            self.sub_h = np.repeat(h / n, n)
            self.sub_t = (np.repeat(t[:-1], n) + np.tile(np.arange(n), N) * self.sub_h)
            self.M = N * n + 1
            self.interval_of_sub = np.arange(N * n)
            self.A = None
            self.row_interval = np.concatenate([np.arange(N) * n, [N * n - 1]])
            self.interval_t0 = self.sub_t
            self.interval_t1 = self.sub_t + self.sub_h
        self.S = self.sub_h.size
        self.D = problem.model.energy_J / (_KW * float(np.mean(self.sub_h)))
        self.ends_bind = problem.soe_dependent_bounds and problem.structure.limits_bind_at_step_ends
        self.signature = (transcription, self.d, self.n, self.m, N, problem.brake_steps.size,
                          problem.soe_dependent_bounds, self.ends_bind)
        self.nlpsol_options: dict = {}
        self.kernel = "casadi graph"

    # -- sizes ------------------------------------------------------------------------------
    def n_states(self) -> int:
        return self.M if self.nodal else 1 + self.d * self.S

    def _interval_function(self) -> ca.Function:
        """The equations of one mesh interval as an SX Function (mapped over the mesh).

        Trapezoidal: ``(xl, xr, u_kW, bus, t, h, exo) -> (increment, cost, path)``;
        Radau: ``(x0, z[d], u_kW, bus, t, h, exo) -> (defect[d], cost, path)``;
        ``path`` holds ``(P - P_min(x), P_max(x) - P)`` in kW at the interval's points
        when the storage limits depend on the SOE (empty otherwise).
        """
        fn = self.p.functions()
        ode, pb = fn["ode"], fn["power_bounds"]
        u = ca.SX.sym("u_kW")
        bus = ca.SX.sym("P_bus_W")
        t = ca.SX.sym("t_s")
        h = ca.SX.sym("h_s")
        exo = ca.SX.sym("exo", self.p.exogenous().shape[0])
        P = _KW * u

        def path(states):
            if not self.p.soe_dependent_bounds:
                return ca.SX(0, 1)
            rows = []
            for x in states:
                lo, hi = pb(x)
                rows += [(P - lo) / _KW, (hi - P) / _KW]
            return ca.vertcat(*rows)

        def step_path(xl, xr):
            # the limits at both ends of a step bound the whole step (they are monotone in zeta, and
            # zeta is monotone over a step of constant power); when the charge limit falls and the
            # discharge limit rises with zeta, only the start binds a charge and only the end a
            # discharge: two rows instead of four
            if self.ends_bind:
                lo, _ = pb(xl)
                _, hi = pb(xr)
                return ca.vertcat((P - lo) / _KW, (hi - P) / _KW)
            return path([xl, xr])

        if self.kind == "rk4":
            xl, xr = ca.SX.sym("xl"), ca.SX.sym("xr")
            inc, cost, _ = self.p.rk4_increment(self.rk4_substeps)(xl, P, bus, t, h, exo)
            return ca.Function("rk4", [xl, xr, u, bus, t, h, exo], [inc, cost, step_path(xl, xr)])
        if self.kind == "trapezoidal":
            xl, xr = ca.SX.sym("xl"), ca.SX.sym("xr")
            fl, cl, _ = ode(xl, P, bus, t, exo)
            fr, cr, _ = ode(xr, P, bus, t + h, exo)
            return ca.Function(
                "trapezoid",
                [xl, xr, u, bus, t, h, exo],
                [h / 2 * (fl + fr), h / 2 * (cl + cr), step_path(xl, xr)],
            )
        d = self.d
        tau, C, w, _ = radau_coefficients(d)
        x0 = ca.SX.sym("x0")
        z = ca.SX.sym("z", d)
        xs = ca.vertcat(x0, z)
        defect, cost = [], 0
        for j in range(1, d + 1):
            fj, cj, _ = ode(z[j - 1], P, bus, t + tau[j] * h, exo)
            defect.append(ca.dot(ca.DM(C[:, j]), xs) - h * fj)
            cost = cost + h * w[j - 1] * cj
        return ca.Function(
            "radau", [x0, z, u, bus, t, h, exo], [ca.vertcat(*defect), cost, path([x0] + [z[j] for j in range(d)])]
        )

    def build(self, objective_scale: float):
        """The NLP (MX, the interval Function mapped over the mesh) and its bounds."""
        p = self.p
        if self.nodal and self.A is None and settings.nlp_kernels:
            from ._nlp_kernel import nodal_nlp

            nlp, self.nlpsol_options, self.kernel, n_path, kept = nodal_nlp(
                self, self._interval_function(), objective_scale)
            self.n_defects = self.S
            # which path rows exist depends on the step bounds: part of what a warm start must match
            self.signature = self.signature + (hashlib.sha1(np.packbits(kept).tobytes()).hexdigest(),)
            return (nlp,) + self._bounds(n_path)
        N = p.n_steps
        nb = p.brake_steps.size
        fn = p.functions()
        ns = self.n_states()
        X = ca.MX.sym("x", ns)
        U = ca.MX.sym("u_kW", N)
        B = ca.MX.sym("b_kW", nb)
        bus = ca.MX(ca.DM(p.P_bus_W).T)
        if nb:
            pick = _sparse(np.arange(nb), p.brake_steps, _KW, (nb, N))
            bus = bus + ca.mtimes(B.T, pick)
        sel = self.sub_step
        if sel.size == N and np.array_equal(sel, np.arange(N)):
            u_sub, bus_sub = U.T, bus
        else:
            rep = _sparse(sel, np.arange(self.S), 1.0, (N, self.S))
            u_sub, bus_sub = ca.mtimes(U.T, rep), ca.mtimes(bus, rep)
        exo_sub = p.exogenous()[:, sel]
        f_int = self._interval_function()
        F = f_int.map(self.S, *_MAP_MODE)
        # the objective through a cost-only copy of the interval Function: its gradient then does
        # not sweep back through the defect equations (half of Ipopt's function time otherwise)
        sx_in = f_int.sx_in()
        Fc = ca.Function(f"{f_int.name()}_cost", sx_in, [f_int(*sx_in)[1]]).map(self.S, *_MAP_MODE)
        if self.nodal:
            if self.A is None:
                xl, xr = X[:-1].T, X[1:].T
            else:
                xhat = ca.mtimes(self.A, X)
                xl, xr = xhat[:-1].T, xhat[1:].T
            incr, _, path = F(xl, xr, u_sub, bus_sub, row(self.sub_t), row(self.sub_h), exo_sub)
            cost = Fc(xl, xr, u_sub, bus_sub, row(self.sub_t), row(self.sub_h), exo_sub)
            if self.A is not None:
                # states at the cycle nodes inside a coarse interval: the interval's start node
                # plus the step increments so far; the SOE bounds are imposed on them too (the
                # straight line between mesh nodes would satisfy the bounds whatever the steps do)
                self.coarse_nodes = ca.mtimes(self.start_pick, X) + ca.mtimes(self.cumulate, incr.T)
                Sm = _sparse(self.interval_of_sub, np.arange(self.S), 1.0, (self.M - 1, self.S))
                incr = ca.mtimes(incr, Sm.T)
            defect = (X[1:].T - X[:-1].T - incr).T
        else:
            d = self.d
            Z = ca.reshape(X[1:], d, self.S)
            start = ca.horzcat(X[0], Z[d - 1, :-1]) if self.S > 1 else X[0]
            dmat, _, path = F(start, Z, u_sub, bus_sub, row(self.sub_t), row(self.sub_h), exo_sub)
            cost = Fc(start, Z, u_sub, bus_sub, row(self.sub_t), row(self.sub_h), exo_sub)
            defect = ca.reshape(dmat, d * self.S, 1)
        self.n_defects = int(defect.numel())
        g = [self.D * defect]
        if nb:
            g.append(genset_rows(p, U, B))
        inner = np.zeros(0, dtype=int)
        if self.nodal and self.A is not None:
            inner = self.inner_nodes
            g.append(self.coarse_nodes[inner.tolist()])
            self.coarse_fn = ca.Function("coarse_nodes", [ca.vertcat(X, U, B)], [self.coarse_nodes])
        if path.numel():
            g.append(ca.reshape(path, path.numel(), 1))
        J = (ca.sum2(cost) + fn["terminal"](X[-1])) / objective_scale
        nlp = {"x": ca.vertcat(X, U, B), "f": J, "g": ca.vertcat(*g)}
        return (nlp,) + self._bounds(int(path.numel()), inner.size)

    def _bounds(self, n_path: int, n_inner: int = 0):
        """``(lbx, ubx, lbg, ubg)``: variables ``x, u, b``; rows: defects, genset rows of the
        braking steps, SOE bounds at the inner cycle nodes of a coarse mesh, path rows."""
        p = self.p
        ns, nb = self.n_states(), p.brake_steps.size
        lbg = [np.zeros(self.n_defects), np.full(nb, p.model.genset.power_min_W / _KW),
               np.full(n_inner, p.zeta_min), np.zeros(n_path)]
        ubg = [np.zeros(self.n_defects), p.P_gen_max_W[p.brake_steps] / _KW,
               np.full(n_inner, p.zeta_max), np.full(n_path, np.inf)]
        lbx = np.concatenate([np.full(ns, p.zeta_min), p.P_lo_W / _KW, np.zeros(nb)])
        ubx = np.concatenate(
            [np.full(ns, p.zeta_max), p.P_hi_W / _KW, p.brake_max_W[p.brake_steps] / _KW]
        )
        lbx[0] = ubx[0] = p.zeta_initial
        if p.formulation.final_soe == "fixed":
            lbx[ns - 1] = ubx[ns - 1] = p.zeta_initial
        self.ns, self.nb = ns, nb
        return lbx, ubx, np.concatenate(lbg), np.concatenate(ubg)

    # -- guesses ------------------------------------------------------------------------------
    def guess_from(self, P_steps_W, zeta_nodes, brake_W=None):
        """Primal starting point from per-step powers and node SOEs."""
        p = self.p
        t = p.t_s
        if self.nodal:
            if self.A is None:
                t_nodes = np.concatenate([self.sub_t, [t[-1]]])
            else:
                t_nodes = np.concatenate([self.interval_t0, [t[-1]]])
            x = np.interp(t_nodes, t, zeta_nodes)
        else:
            tau, _, _, _ = radau_coefficients(self.d)
            rep = np.repeat(np.arange(self.S), self.d)
            t_pts = self.sub_t[rep] + np.tile(tau[1:], self.S) * self.sub_h[rep]
            x = np.concatenate([[p.zeta_initial], np.interp(t_pts, t, zeta_nodes)])
        u = np.clip(np.asarray(P_steps_W, float), p.P_lo_W, p.P_hi_W) / _KW
        if brake_W is None:
            b = np.zeros(self.nb)
        else:
            b = np.maximum(0.0, np.asarray(brake_W, float) - p.P_brake_fixed_W)[p.brake_steps] / _KW
        return np.concatenate([x, u, b])

    def costate_guess(self, u_steps, zeta_nodes, objective_scale, n_g):
        """Multipliers consistent with a constant co-state guess (PMP at the guess's interior steps)."""
        p = self.p
        N = p.n_steps
        hu = p.mapped("hamiltonian_u")
        zk = row(zeta_nodes[:-1])
        ex = p.exogenous()
        bus = row(p.P_bus_W)
        t = row(p.t_s[:-1])
        Lp, _ = hu(zk, row(u_steps), bus, t, ex, row(np.zeros(N)))
        fp = p.mapped("soe_rate_du")(zk, row(u_steps))
        Lp, fp = np.asarray(Lp).ravel(), np.asarray(fp).ravel()
        interior = (u_steps > p.P_lo_W + 1.0) & (u_steps < p.P_hi_W - 1.0) & (np.abs(fp) > 0)
        if not interior.any():
            return None, None
        lam = float(np.median(-Lp[interior] / fp[interior]))
        Hp, _ = hu(zk, row(u_steps), bus, t, ex, row(np.full(N, lam)))
        Hp = np.asarray(Hp).ravel()
        lam_g = np.zeros(n_g)
        scale = self.D * objective_scale
        if self.nodal:
            lam_g[: self.n_defects] = -lam / scale
        else:
            _, _, wq, _ = radau_coefficients(self.d)
            lam_g[: self.n_defects] = np.tile(-lam * wq / scale, self.S)
        lam_x = np.zeros(self.ns + N + self.nb)
        weight = _KW * p.h_s / objective_scale
        lam_x[self.ns:self.ns + N] = -weight * Hp
        if self.nb:
            # brake steps: where the guess runs the genset at its minimum, that constraint carries
            # the multiplier, and the brake (at zero) the remainder of its cost gradient
            kb = p.brake_steps
            gmin = p.model.genset.power_min_W
            at_min = u_steps[kb] >= p.P_bus_W[kb] - gmin - 1e-6 * np.maximum(1.0, np.abs(p.P_bus_W[kb]))
            Lbus = np.asarray(p.mapped("running_cost_bus")(zk, row(u_steps), bus, t, ex)).ravel()[kb]
            mu = np.where(at_min, weight[kb] * Hp[kb], 0.0)
            lam_g[self.n_defects:self.n_defects + self.nb] = mu
            lam_x[self.ns + kb] = np.where(at_min, 0.0, lam_x[self.ns + kb])
            lam_x[self.ns + N:] = -(weight[kb] * Lbus + mu)
        return lam_x, lam_g

    # -- results -----------------------------------------------------------------------------
    def unpack(self, w, lam_g, objective_scale):
        """Node SOE, step powers, brake, and the co-state (cost units) at the cycle nodes."""
        p = self.p
        N = p.n_steps
        ns, nb = self.ns, self.nb
        x = w[:ns]
        u = w[ns:ns + N] * _KW
        brake = p.P_brake_fixed_W.copy()
        if nb:
            brake[p.brake_steps] += w[ns + N:] * _KW
        nu = lam_g[: self.n_defects]
        scale = self.D * objective_scale
        rows = np.arange(N + 1)
        u_row = np.concatenate([u, [u[-1]]])
        bus = p.P_req_W + brake
        bus_row = np.concatenate([bus, [bus[-1]]])
        exo = p.exogenous()
        exo_row = np.hstack([exo, exo[:, -1:]])
        if self.nodal:
            # per mesh interval: lambda at its midpoint (trapezoidal), at its end node (the
            # discrete adjoint of a one-step RK4 defect: lambda_j = C_x + lambda_{j+1} (1 + F_x))
            lam_int = -nu * scale
            if self.A is None:
                zeta_rows = x[rows * self.n]
            else:
                zeta_rows = np.asarray(self.coarse_fn(w)).ravel()
            j = np.asarray(self.row_interval, dtype=int)
            if self.kind == "rk4":
                t_mid = self.interval_t1[j]
            else:
                t_mid = 0.5 * (self.interval_t0[j] + self.interval_t1[j])
            lam_j = lam_int[j]
            if self.kind == "rk4" and self.n == 1:
                # the exact discrete adjoint of the one-step defect: lambda_k = C_x + lambda_{k+1} (1 + F_x)
                inc = self.p.rk4_increment(self.rk4_substeps)
                zs_, ps_ = ca.SX.sym("z"), ca.SX.sym("p")
                args = [zs_, ps_] + [ca.SX.sym(f"a{i}", inc.size_in(i)) for i in range(2, inc.n_in())]
                d_, c_, _ = inc(*args)
                jac = ca.Function("rk4_adjoint", args, [ca.gradient(d_, zs_), ca.gradient(c_, zs_)]).map(N)
                Fx, Cx = (np.asarray(v).ravel() for v in jac(
                    row(zeta_rows[:-1]), row(u), row(bus), row(p.t_s[:-1]), row(p.h_s), exo))
                lam_rows = np.concatenate([Cx + lam_int[:N] * (1.0 + Fx), [lam_int[N - 1]]])
                return zeta_rows, u, brake, lam_rows
            hx = np.asarray(
                p.mapped("hamiltonian_x", N + 1)(
                    row(zeta_rows), row(u_row), row(bus_row), row(p.t_s), exo_row, row(lam_j)
                )
            ).ravel()
            lam_rows = lam_j - (p.t_s - t_mid) * hx
        else:
            d = self.d
            _, _, wq, extrap = radau_coefficients(d)
            lam_pts = (-nu * scale).reshape(self.S, d) / wq  # [interval, point]
            Z = x[1:].reshape(self.S, d)
            starts = np.concatenate([[x[0]], Z[:-1, d - 1]])
            first = rows[:-1] * self.n
            zeta_rows = np.concatenate([starts[first], [Z[-1, d - 1]]])
            lam_rows = np.concatenate([lam_pts[first] @ extrap, [lam_pts[-1, d - 1]]])
        return zeta_rows, u, brake, lam_rows


_PMP_START_OPTIONS = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-8,
    "warm_start_mult_bound_push": 1e-8,
    "mu_init": 1e-6,
}
START = ("pmp", "primal", "zero")
_NLPSOL_EXTRA: dict = {}
# nodal transcriptions on the cycle steps (or finer) take their NLP derivatives from per-interval
# kernels (:mod:`hevoc._nlp_kernel`) unless hevoc.settings.nlp_kernels is False
#: how the interval Function is mapped over the mesh (CasADi's serial map; "thread" measured ~10 %
#: faster on two cores but competes with other work on a shared machine)
_MAP_MODE: tuple = ()
#: RK4 substeps per cycle step in the rk4 transcription. Two keep its SOE within ~1e-7 per step of
#: the 4-substep re-evaluation on the ultracapacitor truck's hardest steps (1.6e-6 with one, at
#: 100 kW from a quarter-charged pack), at half the Hessian cost of four.
_RK4_SUBSTEPS = 2
#: Ipopt options of every collocation solve (the general model adds its own, hevoc.ocp.collocation)
IPOPT_DEFAULTS = {
    "tol": 1e-10,
    "acceptable_tol": 1e-7,
    "max_iter": 1000,
    "mu_strategy": "adaptive",
    "linear_solver": "mumps",
    "print_level": 0,
    "sb": "yes",
    # Ipopt relaxes bounds by 1e-8 while iterating; project the returned point back into the
    # variable bounds (the re-simulated SOE can still differ from the bounds by that order)
    "honor_original_bounds": "yes",
}


def ipopt_settings(base: dict, tol: float, max_iter: int, verbose: bool, extra: dict | None) -> dict:
    """Ipopt's options of a collocation solve: ``base`` with the tolerance, the iteration limit,
    the log level (``verbose``) and the user's own options on top."""
    opts = dict(base, tol=tol, max_iter=max_iter)
    if verbose:
        opts["print_level"] = 5
    if extra:
        opts.update(extra)
    return opts


@takes(CollocationOptions)
def solve_collocation(
    problem,
    *,
    transcription: str = "auto",
    degree: int = 3,
    intervals_per_step: int = 1,
    steps_per_interval: int = 1,
    warm_start: Solution | None = None,
    start: str = "pmp",
    tol: float = 1e-10,
    max_iter: int = 1000,
    ipopt_options: dict | None = None,
    verbose: bool = False,
) -> Solution:
    """Solve ``problem`` by direct collocation with Ipopt (MUMPS).

    Parameters
    ----------
    problem : hevoc.Problem
    transcription : {"auto", "trapezoidal", "rk4", "radau"}
        See the module notes; ``"auto"``: trapezoidal when the rates do not depend on the SOE,
        else ``"rk4"``.
    degree : int
        Radau degree, 1 to 5 (ignored for trapezoidal).
    intervals_per_step : int
        Mesh intervals per cycle step (finer mesh), >= 1.
    steps_per_interval : int
        Cycle steps per mesh interval (coarser mesh, trapezoidal only), >= 1.
    warm_start : Solution, optional
        An earlier solution: its primal values (and multipliers, if it came from the same
        transcription of a problem of the same size) start Ipopt.
    start : {"pmp", "primal", "zero"}
        Starting point when there is no ``warm_start``. ``"primal"``: the storage delivers one
        constant power (clipped to each step's bounds) whose level makes the SOE end where it
        starts, the structure of the optimum for an affine fuel map and a constant V_oc.
        ``"pmp"`` (default): the same, and when the final SOE is fixed also the multipliers of a
        constant co-state estimated from the guess's interior steps (``lambda = -L_P / f_P``),
        with Ipopt's warm-start options. ``"zero"``: no storage power, constant SOE.
    tol : float
        Ipopt's convergence tolerance.
    max_iter : int
        Ipopt's iteration limit.
    ipopt_options : dict, optional
        Further Ipopt options (names as in Ipopt's documentation).
    verbose : bool
        Print Ipopt's iteration log.

    Returns
    -------
    Solution
        ``method="collocation"``; ``lambda_g`` from the multipliers of the collocation equations.

    Raises
    ------
    SolverError
        If Ipopt does not converge; ``.status``, ``.iterations`` and ``.last_iterate``.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> sol = solve_collocation(p)
    >>> round(sol.fuel_g, 1), round(sol.lambda0_g, 1)
    (845.4, -2385.6)
    """
    t0 = time.perf_counter()
    # the options are validated by CollocationOptions (hevoc.options)
    if transcription == "auto":
        transcription = "rk4" if problem.structure.rates_depend_on_soe else "trapezoidal"
    tr = _Transcription(problem, transcription, degree, intervals_per_step, steps_per_interval)

    u_guess, z_guess = constant_power_guess(problem)
    if warm_start is not None:
        if not isinstance(warm_start, Solution):
            raise ParameterError(f"warm_start must be a hevoc Solution, got {type(warm_start).__name__}")
        if warm_start.n_steps != problem.n_steps:
            raise ParameterError(
                f"warm_start comes from a problem of {warm_start.n_steps} steps; this one has "
                f"{problem.n_steps}"
            )
    objective_scale = _objective_scale(problem, u_guess)
    nlp, lbx, ubx, lbg, ubg = tr.build(objective_scale)
    opts = ipopt_settings(IPOPT_DEFAULTS, tol, max_iter, verbose, ipopt_options)
    args = {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    nlp_warm = warm_start.warm_start if warm_start is not None else None
    if nlp_warm is not None and nlp_warm.signature == tr.signature:
        args.update(x0=nlp_warm.x, lam_x0=nlp_warm.lam_x, lam_g0=nlp_warm.lam_g)
        opts.update(
            warm_start_init_point="yes",
            warm_start_bound_push=1e-9,
            warm_start_slack_bound_push=1e-9,
            warm_start_mult_bound_push=1e-9,
            mu_init=1e-6,
        )
    elif warm_start is not None:
        tab = warm_start.table
        brake = tab["P_brake_W"].to_numpy()[:-1]
        args["x0"] = tr.guess_from(tab["P_ress_W"].to_numpy()[:-1], tab["zeta"].to_numpy(), brake)
    elif start == "zero":
        u0 = np.clip(0.0, problem.P_lo_W, problem.P_hi_W)
        args["x0"] = tr.guess_from(u0, np.full(problem.n_steps + 1, problem.zeta_initial))
    else:
        args["x0"] = tr.guess_from(u_guess, z_guess)
        if start == "pmp" and problem.formulation.final_soe == "fixed":
            # the guess meets the final condition: start Ipopt from multipliers consistent with it
            lam_x0, lam_g0 = tr.costate_guess(u_guess, z_guess, objective_scale, lbg.size)
            if lam_g0 is not None:
                args.update(lam_x0=lam_x0, lam_g0=lam_g0)
                opts.update(_PMP_START_OPTIONS)
    from ._threads import single_threaded_blas

    blas = single_threaded_blas()
    try:
        solver = ca.nlpsol(
            "hevoc_collocation",
            "ipopt",
            nlp,
            {"ipopt": opts, "print_time": False, "error_on_fail": False, **tr.nlpsol_options,
             **_NLPSOL_EXTRA},
        )
    except RuntimeError as exc:
        raise ParameterError(f"Ipopt rejected the options {ipopt_options!r}: {exc}") from None
    t1 = time.perf_counter()
    res = solver(**args)
    t2 = time.perf_counter()
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    success = bool(stats.get("success", False))
    iterations = int(stats.get("iter_count", 0))
    w = np.asarray(res["x"]).ravel()
    lam_g = np.asarray(res["lam_g"]).ravel()
    zeta_rows, u, brake, lam_rows = tr.unpack(w, lam_g, objective_scale)
    grams = problem.formulation.grams_per_unit(problem)
    extra = {
        "transcription": transcription,
        "degree": tr.d,
        "intervals_per_step": intervals_per_step,
        "steps_per_interval": steps_per_interval,
        "nlp_variables": int(w.size),
        "nlp_constraints": int(lam_g.size),
        "objective_scale": objective_scale,
        "nlp_kernel": tr.kernel,
        "blas_threads": blas,
        "warm_start": WarmStart(tr.signature, w, np.asarray(res["lam_x"]).ravel(), lam_g),
    }
    sol = build_solution(
        problem,
        "collocation",
        zeta_rows,
        u,
        lam_rows * grams,
        P_brake_W=brake,
        status=status,
        success=success,
        iterations=iterations,
        transcription_s=t1 - t0,
        solve_s=t2 - t1,
        extra=extra,
    )
    if not success:
        raise SolverError(
            f"Ipopt did not converge on {problem.name} ({transcription}): status {status} after "
            f"{iterations} iterations; the last iterate is in .last_iterate",
            status=status,
            iterations=iterations,
            last_iterate=sol,
        )
    return sol


def _objective_scale(problem, u_guess) -> float:
    """Marginal running cost of 1 kW over a mean step, from the guess (so NLP gradients are O(1))."""
    N = problem.n_steps
    dLdP, _ = problem.mapped("hamiltonian_u")(
        row(np.full(N, problem.zeta_initial)),
        row(u_guess),
        row(problem.P_bus_W),
        row(problem.t_s[:-1]),
        problem.exogenous(),
        row(np.zeros(N)),
    )
    g = np.abs(np.asarray(dLdP).ravel())
    g = g[np.isfinite(g) & (g > 0)]
    scale = float(np.median(g)) * _KW * float(np.mean(problem.h_s)) if g.size else 1.0
    return scale if scale > 0 else 1.0
