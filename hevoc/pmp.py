"""Pontryagin's minimum principle by co-state shooting (seed 4.8, eqs. 4.72-4.78).

At each step the control minimises the Hamiltonian of the step's arc,
``H_k(u) = c_k(zeta, u) + lambda * d_k(zeta, u)`` (``c``: running cost, ``d``: SOE
increment, both from the problem's CasADi ``arc_increment`` Function; for a step of
length ``h`` this is ``h (L + lambda f)``), over the admissible set (4.59): first on a
grid spanning it, then by golden-section search between the grid neighbours of the
best point (the minimum is found to a small fraction of a watt, never by a coarse
enumeration alone). The co-state follows ``lambda' = -dH/dzeta`` from the CasADi
gradient (constant when nothing depends on zeta, e.g. a constant V_oc).

Shooting. With a fixed final SOE, ``lambda0`` is found by bracketing and a safeguarded
root finder on ``zeta(tf; lambda0) = zeta(t0)``, which is monotone in ``lambda0``.
With a terminal cost, on ``lambda(tf) = dphi/dzeta`` (4.78).

State constraints. When the trajectory of the unconstrained co-state leaves
``[zeta_min, zeta_max]``, the optimal one touches the bound and the co-state jumps
there. The solver builds it arc by arc, forward: on the current arc it finds the
``lambda`` whose trajectory just touches the violated bound (tangency: the extreme of
zeta over the arc equals the bound, a monotone root in ``lambda``), cuts the arc at the
touching point, and solves the rest of the horizon from that point on the bound with
the original terminal condition; the co-state jumps between arcs. For a problem whose
rates do not depend on zeta this reproduces the "taut" trajectory of the constrained
optimum (e.g. the plug-in composite touches zeta_min twice, and lambda takes three
constant values).

State-dependent models (an ultracapacitor: V_oc = V_max sqrt(zeta)) run their rollouts in
compiled code (:mod:`hevoc._rollout_kernels`) and include the mixed constraint of the storage's
SOE-dependent power limits in the co-state: where the control sits on ``P_min(zeta)`` or
``P_max(zeta)``, ``lambda' = -(H_zeta + H_u dP_lim/dzeta)`` (its multiplier is ``|dH/du|``).
With a free final SOE they use *clamped arcs* (:func:`_solve_clamped_arcs`): a control that
would leave the SOE bounds is inadmissible, each arc's co-state minimises the cost to ``tf``
with that co-state continued, and a new arc starts where the trajectory leaves a bound. This is
a heuristic for the jump conditions, not their solution: on the refuse truck, where braking
fills the small pack whatever the co-state, it ends 0.7-7.5 % above DP on the routes and can run the pack empty
before a climb that needs it (the trajectory is then reported as leaving the bounds); without
contacts it meets collocation to 1e-6.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ._checks import positive_int
from .errors import SolverError
from .numeric import golden_section, illinois
from .solution import build_solution

__all__ = ["solve_pmp"]

#: candidate values evaluated at once in the Hamiltonian minimisation (about 40 MB per array)
_CHUNK_ELEMENTS = 5_000_000
_BRAKE_POINTS = 6


class _Model:
    """The problem's arcs and Hamiltonian gradient, vectorised, with the candidate grid."""

    @staticmethod
    def costate_is_constant(problem) -> bool:
        """True if dH/dzeta is structurally zero (nothing depends on zeta)."""
        f = problem.functions()["hamiltonian_x"]
        z = ca.SX.sym("z")
        args = [z] + [ca.SX.sym(f"a{i}", f.size_in(i)) for i in range(1, 6)]
        return not ca.depends_on(f(*args), ca.vertcat(*args))

    @staticmethod
    def is_separable(problem) -> bool:
        return _Model.costate_is_constant(problem) and not problem.soe_dependent_bounds

    def __init__(self, problem, M):
        self.p = problem
        self.M = M
        self.arc = problem.numpy("arc_increment")
        self.costate_constant = self.costate_is_constant(problem)
        self.separable = self.costate_constant and not problem.soe_dependent_bounds
        if not self.costate_constant or problem.soe_dependent_bounds:
            self.hx = problem.numpy("hamiltonian_x")
            self.pb = problem.numpy("power_bounds")
        lo = problem.P_lo_W
        top = np.maximum(problem.P_lo_W, problem.P_hi_nobrake_W)
        hi = problem.P_hi_W
        s = np.linspace(0.0, 1.0, M)
        main = lo[:, None] + (top - lo)[:, None] * s[None, :]
        extra = top[:, None] + (hi - top)[:, None] * np.linspace(0.0, 1.0, _BRAKE_POINTS)[None, 1:]
        self.U = np.hstack([main, extra])  # (N, M + 5)
        self.lo, self.hi = lo, hi
        self.spacing = np.maximum((top - lo) / (M - 1), (hi - top) / (_BRAKE_POINTS - 1))
        self.exo = problem.exogenous()
        #: state-dependent models run their rollouts in compiled code (the model's CasADi Functions
        #: translated to numba); a per-step Python loop takes minutes on a 1,000-step cycle
        self.compiled = not self.separable
        if self.separable:
            steps = np.repeat(np.arange(problem.n_steps)[:, None], self.U.shape[1], axis=1)
            self.d, self.c = self.arcs(np.full(self.U.shape, problem.zeta_initial), self.U, steps)

    def compiled_rollout(self, k0, k1, z0, par, kind=0, clamp=False, ref_k=None, iterations=24):
        """Rollouts over steps k0..k1-1 in compiled code (:mod:`hevoc._rollout_kernels`) for the
        strategies in the rows of ``par``: zeta (B, n+1), u (B, n), lambda (B, n+1), clamped (B, n)."""
        from ._rollout_kernels import cached_rollout

        p = self.p
        roll = cached_rollout(p)
        par = np.ascontiguousarray(np.atleast_2d(np.asarray(par, dtype=float)))
        B, n = par.shape[0], k1 - k0
        sl = slice(k0, k1)
        out_z = np.empty((B, n + 1))
        out_u = np.empty((B, n))
        out_l = np.empty((B, n + 1))
        out_c = np.zeros((B, n), dtype=np.bool_)
        self.last_cost = np.empty(B)
        ref = np.zeros(n) if ref_k is None else np.ascontiguousarray(ref_k[sl], dtype=float)
        roll(int(kind), par, float(z0), np.ascontiguousarray(self.U[sl]), p.P_req_W[sl], p.P_brake_fixed_W[sl],
             p.P_bus_W[sl], p.brake_max_W[sl], float(p.model.genset.power_min_W), p.t_s[sl], p.h_s[sl],
             np.ascontiguousarray(self.exo[:, sl].T), float(p.zeta_min), float(p.zeta_max),
             np.ascontiguousarray(self.spacing[sl]), np.ascontiguousarray(self.lo[sl]),
             np.ascontiguousarray(self.hi[sl]), int(iterations), ref, bool(clamp), out_z, out_u, out_l, out_c,
             self.last_cost)
        return out_z, out_u, out_l, out_c

    def arcs(self, z, u, steps):
        p = self.p
        bus = p.P_req_W[steps] + p.brake_W(u, steps)
        d, c, _ = self.arc(z, u, bus, p.t_s[steps], p.h_s[steps], self.exo[:, steps])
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
        if self.separable:
            d, c = self.d[k], self.c[k]
        else:
            Z = np.repeat(np.asarray(z)[..., None], self.U.shape[1], axis=-1)
            K = np.repeat(k[..., None], self.U.shape[1], axis=-1)
            d, c = self.arcs(Z, self.U[k], K)
        H = c + np.asarray(lam)[..., None] * d
        m = np.argmin(H, axis=-1)
        if not np.all(np.isfinite(np.take_along_axis(H, m[..., None], -1))):
            raise SolverError(
                "PMP: no admissible control with a finite Hamiltonian at some step", status="no_admissible_control"
            )
        U = self.U[k]
        best = np.take_along_axis(U, m[..., None], -1)[..., 0]
        # bracket: one candidate spacing either side of the best point, within the step's bounds
        # (the convex Hamiltonian's minimum lies there; duplicates in the grid cannot collapse it)
        a = np.maximum(self.lo[k], best - self.spacing[k])
        b = np.minimum(self.hi[k], best + self.spacing[k])
        kk = np.broadcast_to(k, best.shape)
        zz = np.broadcast_to(z, best.shape)
        ll = np.broadcast_to(lam, best.shape)

        def H_at(u):
            d_, c_ = self.arcs(zz, u, kk)
            return c_ + ll * d_

        # golden-section search between the grid neighbours of the best point; the whole horizon
        # at once (separable) is cheap: refine to ~1e-5 of a grid spacing; step by step
        # (state-dependent model) to ~1e-4, where each iteration is a Python-level call
        u = golden_section(H_at, a, b, 36 if self.separable else 20)
        # keep the grid point if the search ended worse (a non-convex H)
        return np.where(H_at(u) <= H_at(best), u, best)

    def rollout(self, k0, k1, z0, lam0):
        """Trajectories over steps k0..k1-1 for co-states ``lam0`` (array of B): zeta (B, n+1),
        u (B, n), lambda (B, n+1)."""
        lam0 = np.atleast_1d(np.asarray(lam0, dtype=float))
        B, n = lam0.size, k1 - k0
        if self.costate_constant and not self.p.soe_dependent_bounds:
            ks = np.broadcast_to(np.arange(k0, k1), (B, n))
            lam = np.broadcast_to(lam0[:, None], (B, n))
            u = self.minimise(ks, np.full((B, n), z0), lam)
            d, _ = self.arcs(np.full((B, n), z0), u, ks)
            zeta = z0 + np.concatenate([np.zeros((B, 1)), np.cumsum(d, axis=1)], axis=1)
            return zeta, u, np.broadcast_to(lam0[:, None], (B, n + 1)).copy()
        if self.compiled:
            par = np.column_stack([lam0, np.ones(B)])
            zeta, u, lam, _ = self.compiled_rollout(k0, k1, z0, par)
            return zeta, u, lam
        zeta = np.empty((B, n + 1))
        lam = np.empty((B, n + 1))
        u = np.empty((B, n))
        zeta[:, 0] = z0
        lam[:, 0] = lam0
        p = self.p
        for j in range(n):
            k = k0 + j
            kk = np.full(B, k)
            uk = self.minimise(kk, zeta[:, j], lam[:, j])
            d, _ = self.arcs(zeta[:, j], uk, kk)
            bus = p.P_req_W[k] + p.brake_W(uk, k)
            hx = self.hx(zeta[:, j], uk, bus, np.full(B, p.t_s[k]), np.repeat(self.exo[:, k:k + 1], B, 1), lam[:, j])[0]
            u[:, j] = uk
            zeta[:, j + 1] = zeta[:, j] + d
            lam[:, j + 1] = lam[:, j] - p.h_s[k] * hx
        return zeta, u, lam


def _root(fun, guess, what, tol, budget=80, scale=1.0):
    """Root of a monotone scalar function: batched bracketing around ``guess``, then Illinois
    regula falsi. ``fun`` maps an array of co-states to an array of residuals; returns the root
    and the number of evaluations."""
    g = guess
    scale = max(abs(g), abs(scale))
    offsets = np.array([-2.0, -1.0, -0.5, -0.2, -0.05, 0.0, 0.05, 0.2, 0.5, 1.0, 2.0])
    evals = 0
    for _ in range(12):
        cands = g + scale * offsets
        r = fun(cands)
        evals += cands.size
        exact = np.flatnonzero(r == 0)
        if exact.size:
            return float(cands[exact[0]]), evals
        change = np.flatnonzero(np.sign(r[:-1]) != np.sign(r[1:]))
        if change.size:
            i = change[np.argmin(np.abs(cands[change] - g))]
            a, b, fa, fb = cands[i], cands[i + 1], r[i], r[i + 1]
            break
        scale *= 4.0
    else:
        raise SolverError(f"PMP: could not bracket {what} around {guess:g}", status="no_bracket", iterations=evals)
    root, n, res = illinois(lambda c: fun(np.array([c]))[0], a, b, fa, fb, tol, 1e-13 * max(1.0, abs(a), abs(b)), budget)
    if not abs(res) <= max(tol, 1e3 * tol):
        raise SolverError(
            f"PMP: {what} has no root in [{a:g}, {b:g}]: the residual jumps there (|residual| "
            f"{abs(res):.3g} > {tol:g}); a control constraint switches (e.g. the brakes) -- use "
            "collocation or DP for this problem",
            status="no_root",
            iterations=evals + n,
        )
    return root, evals + n


#: co-state candidates per round of the batched search of the clamped arcs, and the rounds (the
#: bracket shrinks by (points - 1) / 2 per round: 4**12 ~ 1.7e7)
_SEARCH_POINTS = 9
_SEARCH_ROUNDS = 12
#: half-width of the local co-state search of an arc, relative to the previous arc's co-state
_LOCAL_SPAN = 0.08


def _solve_clamped_arcs(p, mdl, lam_est):
    """Free final SOE on a state-dependent model: PMP arcs with the state constraint as a control
    constraint, each arc's co-state chosen by minimising the cost to the end.

    Every rollout keeps the SOE within its bounds (a control that would leave them is
    inadmissible at that step: the brakes take the regeneration a full storage cannot). From
    the current point, the co-state ``lambda`` (evolving by ``lambda' = -dH/dzeta``) that minimises
    the running cost to ``tf`` plus the terminal cost is found by a batched search; its
    trajectory is kept through its first stretch on a bound, where the optimal co-state jumps, and
    the search restarts where it leaves the bound (locally, around the co-state reached there). The last arc meets ``lambda(tf) = dphi/dzeta``
    (4.78) to the search's precision: the minimum over a free ``lambda`` is that condition.
    Returns zeta, u, lambda (cost units), the touching steps and the rollout count.
    """
    N = p.n_steps
    term = p.functions()["terminal"]
    zeta = np.empty(N + 1)
    lam = np.empty(N + 1)
    u = np.empty(N)
    zeta[0] = p.zeta_initial
    k0, z0 = 0, p.zeta_initial
    guess = lam_est
    touches, rollouts = [], 0
    width0 = max(abs(lam_est), 1e-9)
    while k0 < N:
        def total(lams):
            zs, _, _, _ = mdl.compiled_rollout(k0, N, z0, np.column_stack([lams, np.ones(lams.size)]), clamp=True)
            return mdl.last_cost + np.asarray(term(zs[:, -1].reshape(1, -1))).ravel()

        # the co-state of the next arc lies near the last one's (a jump at a contact is a fraction
        # of it): search locally, widening if the minimum sits at an end of the bracket
        span0 = _LOCAL_SPAN * max(abs(guess), 1e-9 * width0)
        a, b = guess - span0, guess + span0
        for _ in range(_SEARCH_ROUNDS + 6):
            cands = np.linspace(a, b, _SEARCH_POINTS)
            J = total(cands)
            rollouts += cands.size
            m = int(np.argmin(J))
            if m == 0 or m == cands.size - 1:  # the minimum is at an end: move the bracket there
                span = b - a
                a, b = (a - span, a + 0.25 * span) if m == 0 else (b - 0.25 * span, b + span)
                continue
            a, b = cands[m - 1], cands[m + 1]
            if b - a <= 1e-6 * width0:
                break
        best = 0.5 * (a + b)
        zs, us, ls, cl = (x[0] for x in mdl.compiled_rollout(
            k0, N, z0, np.array([[best, 1.0]]), clamp=True))
        rollouts += 1
        hit = np.flatnonzero(cl)
        if hit.size == 0:
            zeta[k0:] = zs
            u[k0:] = us
            lam[k0:] = ls
            break
        first = int(hit[0])
        after = np.flatnonzero(~cl[first:])
        # keep the arc through its first stretch on a bound: the next arc starts where it leaves it
        end = first + (int(after[0]) if after.size else cl.size - first)
        kt = k0 + end
        zeta[k0:kt + 1] = zs[:end + 1]
        u[k0:kt] = us[:end]
        lam[k0:kt + 1] = ls[:end + 1]
        touches.append(k0 + first)
        k0, z0, guess = kt, float(zs[end]), float(ls[end])
    return zeta, u, lam, touches, rollouts


def solve_pmp(problem, *, grid_control: int = 201, tol_soe: float = 1e-10):
    """Solve ``problem`` by Pontryagin's minimum principle and co-state shooting.

    Parameters
    ----------
    problem : hevoc.Problem
    grid_control : int
        Grid points spanning each step's admissible interval for the first pass of the
        Hamiltonian minimisation (then refined by golden-section search), >= 3.
    tol_soe : float
        Tolerance on the final SOE (fixed final SOE) and on the tangency conditions.

    Returns
    -------
    Solution
        ``method="pmp"``; ``lambda_g`` is the co-state of the trajectory (piecewise, with a jump
        where a bound is touched); figures ``arcs`` (number of arcs), ``touch_steps``,
        ``shooting_evaluations``.

    Examples
    --------
    >>> import hevoc
    >>> sol = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs"), method="pmp")
    >>> round(sol.fuel_g, 2), round(sol.lambda0_g, 1)
    (845.41, -2385.6)
    """
    t0 = time.perf_counter()
    M = positive_int(grid_control, "grid_control")
    if M < 3:
        from .errors import ParameterError

        raise ParameterError(f"grid_control must be >= 3, got {grid_control}")
    p = problem
    N = p.n_steps
    mdl = _Model(p, M)
    fixed = p.formulation.final_soe == "fixed"
    target = p.zeta_initial
    zf = ca.SX.sym("zf")
    dphi_fn = ca.Function("dphi", [zf], [ca.gradient(p.functions()["terminal"](zf), zf)])
    evals = 0

    def terminal_residual(k0, z0):
        def r(lams):
            zeta, _, lam = mdl.rollout(k0, N, z0, lams)
            if fixed:
                return zeta[:, -1] - target
            return lam[:, -1] - np.asarray(dphi_fn(zeta[:, -1].reshape(1, -1))).ravel()
        return r

    def tangency_residual(k0, z0, bound, lower):
        def r(lams):
            zeta, _, _ = mdl.rollout(k0, N, z0, lams)
            ext = zeta[:, 1:].min(axis=1) if lower else zeta[:, 1:].max(axis=1)
            return ext - bound
        return r

    # a first co-state estimate: stationarity at the interior steps of the constant-power guess
    from .collocation import _initial_guess

    u_g, z_g = _initial_guess(p)
    hu = p.numpy("hamiltonian_u")
    fdu = p.numpy("soe_rate_du")
    Lp, _ = hu(z_g[:-1], u_g, p.P_bus_W, p.t_s[:-1], p.exogenous(), np.zeros(N))
    fp = np.broadcast_to(fdu(z_g[:-1], u_g)[0], Lp.shape)
    inner = (u_g > p.P_lo_W + 1) & (u_g < p.P_hi_nobrake_W - 1) & (np.abs(fp) > 0)
    lam_est = float(np.median(-Lp[inner] / fp[inner])) if inner.any() else -1.0

    if mdl.compiled and not fixed:
        zeta, u, lam, touches, evals = _solve_clamped_arcs(p, mdl, lam_est)
        grams = p.formulation.grams_per_unit(p)
        # the heuristic can empty the storage before a demand only it can meet: then the trajectory
        # leaves the SOE bounds (reported, not hidden: success False)
        inside = bool(np.all(np.isfinite(zeta)) and zeta.min() >= p.zeta_min - 1e-6 and zeta.max() <= p.zeta_max + 1e-6)
        return build_solution(
            p, "pmp", zeta, u, lam * grams, P_brake_W=p.brake_W(u),
            status="converged" if inside else "leaves_soe_bounds", success=inside,
            iterations=evals, transcription_s=0.0, solve_s=time.perf_counter() - t0,
            extra={"grid_control": M, "arcs": len(touches) + 1, "touch_steps": touches,
                   "shooting_evaluations": evals, "costate_constant": bool(mdl.costate_constant),
                   "state_constraints": "clamped arcs"},
        )

    # -- arcs, forward ----------------------------------------------------------------------
    zeta = np.empty(N + 1)
    lam = np.empty(N + 1)
    u = np.empty(N)
    zeta[0] = target
    k0, z0 = 0, target
    touches = []
    guess = lam_est
    scale_soe = max(1e-12, tol_soe)
    while True:
        # the unconstrained arc to the end
        res = terminal_residual(k0, z0)
        # fixed final SOE: zeta(tf) rises as lambda falls (more negative: storing is worth more)
        lam_a, n = _root(res, guess, what="lambda0 for the terminal condition",
                         tol=scale_soe if fixed else 1e-9 * max(1.0, abs(guess)), scale=lam_est)
        evals += n
        zs, us, ls = (x[0] for x in mdl.rollout(k0, N, z0, lam_a))
        below = zs[1:] < p.zeta_min - tol_soe
        above = zs[1:] > p.zeta_max + tol_soe
        if not (below.any() or above.any()):
            zeta[k0:] = zs
            u[k0:] = us
            lam[k0:] = ls
            break
        # the first violated bound: find the co-state whose arc just touches it
        first_below = np.argmax(below) if below.any() else N
        first_above = np.argmax(above) if above.any() else N
        lower = first_below < first_above
        bound = p.zeta_min if lower else p.zeta_max
        lam_t, n = _root(tangency_residual(k0, z0, bound, lower), lam_a,
                         what=f"the co-state touching zeta = {bound}", tol=tol_soe, scale=lam_est)
        evals += n
        zs, us, ls = (x[0] for x in mdl.rollout(k0, N, z0, lam_t))
        j = int(np.argmin(zs[1:]) if lower else np.argmax(zs[1:])) + 1  # touching node, offset from k0
        kt = k0 + j
        other = zs[:j + 1] > p.zeta_max + tol_soe if lower else zs[:j + 1] < p.zeta_min - tol_soe
        if other.any():
            raise SolverError(
                f"PMP: the arc touching zeta = {bound} at step {kt} crosses the other SOE bound first "
                "(both bounds active within one arc); use collocation or DP for this problem",
                status="two_bound_arc",
                iterations=evals,
            )
        zeta[k0:kt + 1] = zs[:j + 1]
        u[k0:kt] = us[:j]
        lam[k0:kt + 1] = ls[:j + 1]
        zeta[kt] = bound  # the tangency holds to tol_soe; continue exactly on the bound
        touches.append(kt)
        if kt >= N:
            break
        k0, z0, guess = kt, bound, lam_t
        if len(touches) > N:
            raise SolverError("PMP: too many bound touches", status="touch_loop", iterations=evals)
    t1 = time.perf_counter()
    if fixed and abs(zeta[-1] - target) > 1e3 * tol_soe:
        raise SolverError(
            f"PMP: the final SOE {zeta[-1]:.9f} misses the target {target} (tolerance {1e3 * tol_soe:g})",
            status="terminal_condition_not_met",
            iterations=evals,
        )
    grams = p.formulation.grams_per_unit(p)
    brake = p.brake_W(u)
    # at a touching node the table holds the next arc's co-state (the right limit)
    return build_solution(
        p,
        "pmp",
        zeta,
        u,
        lam * grams,
        P_brake_W=brake,
        status="converged",
        success=True,
        iterations=evals,
        transcription_s=0.0,
        solve_s=t1 - t0,
        extra={
            "grid_control": M,
            "arcs": len(touches) + 1,
            "touch_steps": touches,
            "shooting_evaluations": evals,
            "costate_constant": bool(mdl.costate_constant),
        },
    )
