"""Initial guesses shared by the one-state methods (collocation's starting point, PMP's co-state
bracket)."""

from __future__ import annotations

import numpy as np

from .numeric import illinois

__all__ = ["constant_power_guess"]


def constant_power_guess(problem):
    """The storage delivers one constant power, clipped to each step's bounds, the level chosen
    by regula falsi so the SOE ends where it starts. This is the structure of the optimum for an
    affine fuel map and a constant V_oc (PMP with a constant co-state), and a good start otherwise;
    it halves Ipopt's iterations against a load-following guess (collocation) and brackets the
    co-state search (PMP).

    Returns the storage power per step (W) and the SOE per node of that policy.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> u, zeta = constant_power_guess(p)
    >>> u.shape, zeta.shape, round(float(abs(zeta[-1] - zeta[0])), 6)
    ((1369,), (1370,), 0.0)
    """
    N = problem.n_steps

    def f(z, u):
        return problem.evaluate("soe_rate", np.broadcast_to(z, (N,)), u)[0]

    lo, hi = problem.P_lo_W, np.maximum(problem.P_lo_W, problem.P_hi_nobrake_W)
    bus = problem.P_bus_W
    h = problem.h_s
    z0 = problem.zeta_initial

    def delta(c):
        u = np.clip(np.full_like(bus, -c), lo, hi)
        return float(np.sum(h * f(z0, u))), u

    # delta(c) increases with c; Illinois regula falsi on the bracket of all admissible levels
    a, b = -float(np.max(hi)) - 1.0, -float(np.min(lo)) + 1.0
    fa, _ = delta(a)
    fb, _ = delta(b)
    c = 0.5 * (a + b)
    if fa < 0 < fb:
        c, _, _ = illinois(lambda x: delta(x)[0], a, b, fa, fb, 1e-10, 1e-6, budget=60)  # a guess
    _, u = delta(c)
    zeta = z0 + np.concatenate([[0.0], np.cumsum(h * f(z0, u))])
    margin = 1e-3 * (problem.zeta_max - problem.zeta_min)
    zeta = np.clip(zeta, problem.zeta_min + margin, problem.zeta_max - margin)
    zeta[0] = z0
    if problem.soe_dependent_bounds:
        # keep the guess inside the storage limits at both ends of each step (the limits are
        # monotone in zeta through V_oc), so the model is evaluated where it is defined
        lo_n, hi_n = problem.evaluate("power_bounds", zeta)
        u = np.clip(u, np.maximum(lo_n[:-1], lo_n[1:]), np.minimum(hi_n[:-1], hi_n[1:]))
    return u, zeta
