"""Pontryagin's minimum principle by co-state shooting (seed 4.8, eqs. 4.72-4.78).

At each step the control minimises the Hamiltonian of the step's arc,
``H_k(u) = c_k(zeta, u) + lambda * d_k(zeta, u)`` (``c``: running cost, ``d``: SOE
increment, both from the problem's CasADi ``arc_increment`` Function; for a step of
length ``h`` this is ``h (L + lambda f)``), over the admissible set (4.59): first on a
grid spanning it, then by golden-section search between the grid neighbours of the
best point (the minimum is found to a small fraction of a watt, never by a coarse
enumeration alone). The co-state follows ``lambda' = -dH/dzeta`` from the CasADi
gradient (constant when nothing depends on zeta, e.g. a constant V_oc), integrated by the
trapezoidal rule over each step with the step's control held (affine in lambda, so the implicit
rule is explicit; Euler's one-sided rate put the co-state 2.7 % off collocation's after the truck's
charging at the current limit, the trapezoidal rule 0.16 %).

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
Their state constraints are solved by *contact arcs*
(:func:`_solve_contact_arcs`; the arcs, the candidate grid and the rollouts are
:class:`hevoc.rollout.ArcModel`): from each contact on, the co-states are classed by the bound their
(clamped) trajectory presses on first, the class boundaries found by batched bisection, and the
arc's co-state is the terminal condition's root among the contact-free ones, or the boundary
whose trajectory makes the earlier contact. On the refuse truck, where braking fills the small
pack and the optimum empties it just before (the co-state jumps at both contacts), this meets
collocation within 0.05 % on the five cycles (results/refuse_truck/summary.md).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ._checks import positive_int
from .errors import ParameterError, SolverError
from .guess import constant_power_guess
from .numeric import illinois
from .rollout import ArcModel
from .solution import build_solution
from .options import PMPOptions, takes

__all__ = ["solve_pmp"]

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


#: co-state candidates per round of the batched bisections of the contact search (a multiple of
#: the two cores), and their tolerance relative to the co-state
_CONTACT_POINTS = 8
_CONTACT_TOL = 1e-8
#: half-width of the first bracket of an arc's co-state, relative to the last arc's co-state
_CONTACT_SPAN = 0.08
#: bracket expansions (doubling) before a class of trajectories is declared absent
_EXPANSIONS = 40


def _solve_contact_arcs(p, mdl, lam_est, residual):
    """State-constrained PMP on a state-dependent model: arcs between contacts with the SOE bounds.

    From the current point (the start, or where the last arc left a bound) every co-state
    ``lambda`` (continued by ``lambda' = -dH/dzeta``) gives one trajectory, clamped to the bounds;
    its class is the bound it presses on first (upper, lower, or none before ``tf``). A more
    negative co-state stores more at every step, so the classes are ordered in ``lambda``: upper
    first, none, lower first. Batched bisections find their boundaries to 1e-8 of ``|lambda|``:

    - if some co-states reach ``tf`` without a contact, the arc's co-state meets the terminal
      condition ``residual(zeta(tf), lambda(tf)) = 0`` among them (the last arc), or else is the
      end of that class nearest the root (the trajectory touches the bound; a new arc starts at
      the touching point);
    - otherwise the boundary co-state touches both bounds in the limit, and the optimal trajectory
      takes the earlier contact: the trajectory of that side is kept through its first stretch on
      the bound (the pack full while the brakes take the rest, or empty while the genset carries
      the load), and a new arc starts where it leaves the bound.

    This is the taut-string construction of the one-dimensional state-constrained optimum
    carried over to a co-state that evolves: the co-state is continuous along each arc and jumps
    only at contacts. Returns zeta, u, lambda (cost units), the steps where a new arc starts (the
    co-state's jumps: a touching point, or the end of a stretch on a bound) and the rollouts.
    """
    N = p.n_steps
    zeta = np.empty(N + 1)
    lam = np.empty(N + 1)
    u = np.empty(N)
    zeta[0] = p.zeta_initial
    k0, z0, guess = 0, p.zeta_initial, lam_est
    scale = max(abs(lam_est), 1e-9)
    tol = _CONTACT_TOL * scale
    touches = []
    count = [0]

    def run(k0, z0, lams, stop):
        lams = np.atleast_1d(np.asarray(lams, dtype=float))
        zs, us, ls, _ = mdl.compiled_rollout(k0, N, z0, np.column_stack([lams, np.ones(lams.size)]),
                                             clamp=True, stop_after=stop)
        count[0] += lams.size
        return -mdl.last_side.copy(), zs, us, ls, mdl.last_first.copy(), mdl.last_stop.copy()

    def classes(k0, z0, lams):
        return run(k0, z0, lams, 1)[0]

    def bisect(l, r, test):
        """Shrink [l, r] (test False at l, True at r, monotone) to the switch, batched."""
        for _ in range(200):  # (a bracket of 1e300 shrinks to 1e-16 in 200 rounds of 9)
            if r - l <= max(tol, 16 * np.finfo(float).eps * max(abs(l), abs(r))):
                break
            cands = np.linspace(l, r, _CONTACT_POINTS + 2)[1:-1]
            t = test(cands)
            i = int(np.argmax(t)) if t.any() else cands.size
            l, r = (cands[i - 1] if i > 0 else l), (cands[i] if i < cands.size else r)
        return l, r

    def keep(k0, zs, us, ls, n):
        zeta[k0:k0 + n + 1] = zs[:n + 1]
        u[k0:k0 + n] = us[:n]
        lam[k0:k0 + n + 1] = ls[:n + 1]

    while k0 < N:  # every arc advances by at least one step
        span = _CONTACT_SPAN * max(abs(guess), 1e-2 * scale)
        lo, hi = guess - span, guess + span
        c_lo, c_hi = classes(k0, z0, [lo, hi])
        for i in range(_EXPANSIONS):
            if c_lo == -1:
                break
            lo -= span * 2.0**i
            c_lo = classes(k0, z0, [lo])[0]
        for i in range(_EXPANSIONS):
            if c_hi == 1:
                break
            hi += span * 2.0**i
            c_hi = classes(k0, z0, [hi])[0]
        # the upper-first class ends at a, the lower-first class starts at b
        a_l, a_r = bisect(lo, hi, lambda c: classes(k0, z0, c) >= 0) if c_lo == -1 else (lo, lo)
        c_ar = classes(k0, z0, [a_r])[0]
        if c_ar == 0:
            b_l, b_r = bisect(a_r, hi, lambda c: classes(k0, z0, c) >= 1) if c_hi == 1 else (hi, hi)
            _, za, ua, la, _, _ = run(k0, z0, [a_r], 0)
            _, zb, ub, lb, _, _ = run(k0, z0, [b_l], 0)
            ra = residual(za[0, -1], la[0, -1])
            rb = residual(zb[0, -1], lb[0, -1])
            if ra >= 0.0 or rb <= 0.0:
                # the terminal condition lies beyond the contact-free co-states: touch the bound
                zs, us, ls = (za, ua, la) if ra >= 0.0 else (zb, ub, lb)
                # the touching point; where the trajectory runs along the bound, the end of that run
                z_arc = zs[0, 1:] if ra >= 0.0 else -zs[0, 1:]
                j = int(np.argmax(z_arc))
                while j + 1 < z_arc.size and z_arc[j + 1] >= z_arc[j] - 1e-12:
                    j += 1
                j += 1
                keep(k0, zs[0], us[0], ls[0], j)
                touches.append(k0 + j)
                k0, z0, guess = k0 + j, float(zs[0, j]), float(ls[0, j])
                continue

            def right_of_root(c):
                cls, zs, _, ls, _, _ = run(k0, z0, c, 0)
                r = np.array([residual(zs[i, -1], ls[i, -1]) for i in range(c.size)])
                return ((cls == 0) & (r >= 0.0)) | (cls == 1)

            l, r = bisect(a_r, b_l, right_of_root)
            _, zs, us, ls, _, _ = run(k0, z0, [0.5 * (l + r)], 0)
            keep(k0, zs[0], us[0], ls[0], N - k0)
            break
        if c_ar == 1 and c_lo == -1:
            # no contact-free co-state: the boundary one touches both bounds; take the earlier contact
            _, zu, uu, lu, fu, su = run(k0, z0, [a_l], 2)
            _, zl, ul, ll, fl, sl = run(k0, z0, [a_r], 2)
            if fl[0] < fu[0]:
                zs, us, ls, n = zl[0], ul[0], ll[0], int(sl[0])
            else:
                zs, us, ls, n = zu[0], uu[0], lu[0], int(su[0])
        else:
            # every co-state tried presses the same bound first (the storage alone cannot keep the
            # trajectory off it, e.g. a demand above the genset's limit): the one that presses last
            # (a_r: the most negative tried for the lower bound, the least negative for the upper)
            _, zs, us, ls, _, s1 = run(k0, z0, [a_r], 2)
            zs, us, ls, n = zs[0], us[0], ls[0], int(s1[0])
        keep(k0, zs, us, ls, n)
        touches.append(k0 + n)  # where the next arc starts: the co-state jumps there
        k0, z0, guess = k0 + n, float(zs[n]), float(ls[n])
    return zeta, u, lam, touches, count[0]


@takes(PMPOptions)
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
        raise ParameterError(f"grid_control must be >= 3, got {grid_control}")
    p = problem
    N = p.n_steps
    mdl = ArcModel(p, M)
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
    u_g, z_g = constant_power_guess(p)
    hu = p.numpy("hamiltonian_u")
    fdu = p.numpy("soe_rate_du")
    Lp, _ = hu(z_g[:-1], u_g, p.P_bus_W, p.t_s[:-1], p.exogenous(), np.zeros(N))
    fp = np.broadcast_to(fdu(z_g[:-1], u_g)[0], Lp.shape)
    inner = (u_g > p.P_lo_W + 1) & (u_g < p.P_hi_nobrake_W - 1) & (np.abs(fp) > 0)
    lam_est = float(np.median(-Lp[inner] / fp[inner])) if inner.any() else -1.0

    if mdl.compiled:
        def residual(zf_, lf_):
            # increasing in the arc's co-state: a more negative one stores more (zeta(tf) rises)
            return target - zf_ if fixed else lf_ - float(dphi_fn(zf_))
        zeta, u, lam, touches, evals = _solve_contact_arcs(p, mdl, lam_est, residual)
        grams = p.formulation.grams_per_unit(p)
        # every rollout is clamped to the SOE bounds; a trajectory outside them (a model that cannot
        # be kept inside, e.g. a demand only the storage can meet) is reported, not hidden
        inside = bool(np.all(np.isfinite(zeta)) and zeta.min() >= p.zeta_min - 1e-6 and zeta.max() <= p.zeta_max + 1e-6)
        status = "converged" if inside else "leaves_soe_bounds"
        missed = inside and fixed and abs(zeta[-1] - target) > 1e3 * tol_soe
        if missed:
            status = "terminal_condition_not_met"
        sol = build_solution(
            p, "pmp", zeta, u, lam * grams, P_brake_W=p.brake_W(u),
            status=status, success=status == "converged",
            iterations=evals, transcription_s=0.0, solve_s=time.perf_counter() - t0,
            extra={"grid_control": M, "arcs": len(touches) + 1, "touch_steps": touches,
                   "shooting_evaluations": evals, "costate_constant": bool(mdl.costate_constant),
                   "state_constraints": "contact arcs"},
        )
        if missed:
            # e.g. a last arc on which the final SOE jumps with the co-state (a braking whose energy is
            # stored for lambda < 0 and braked for lambda > 0: a singular arc PMP cannot split)
            raise SolverError(
                f"PMP: the final SOE {zeta[-1]:.9f} misses the target {target} (tolerance {1e3 * tol_soe:g}); "
                "use collocation or DP for this problem", status=status, iterations=evals, last_iterate=sol)
        return sol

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
