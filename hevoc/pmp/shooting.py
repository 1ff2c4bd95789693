"""Co-state shooting: the terminal condition, the first co-state estimate and the root finder (the
shared :func:`hevoc.roots.find_root` with the one-state settings)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .. import roots
from ..errors import SolverError
from ..guess import constant_power_guess
from ..numeric import median
from ..roots import NEAR_OFFSETS  # the narrow first round (shared with the general PMP)

__all__ = ["TerminalCondition", "costate_estimate", "find_root", "NEAR_OFFSETS"]


class TerminalCondition:
    """The condition the last arc meets: ``zeta(tf) = zeta(t0)`` with a fixed final SOE, else the
    transversality condition ``lambda(tf) = dphi/dzeta`` (4.78).

    Called with final SOEs and co-states (arrays or scalars, cost units), it returns the
    residual, increasing in the arc's co-state: a more negative co-state stores more (``zeta(tf)``
    rises), so the fixed condition's residual is ``zeta(t0) - zeta(tf)``.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> cond = TerminalCondition(p)
    >>> cond.fixed, round(cond(0.34, -2400.0), 12), cond.missed(0.35 + 1e-9, 1e-10)
    (True, 0.01, False)
    """

    def __init__(self, problem):
        self.fixed = problem.formulation.final_soe == "fixed"
        self.target = problem.zeta_initial
        zf = ca.SX.sym("zf")
        #: the terminal cost's gradient, dphi/dzeta (CasADi)
        self.dphi = ca.Function("dphi", [zf], [ca.gradient(problem.functions()["terminal"](zf), zf)])

    def __call__(self, zeta_f, lam_f):
        z = np.asarray(zeta_f, dtype=float)
        if self.fixed:
            r = self.target - z
        else:
            r = np.asarray(lam_f, dtype=float) - np.asarray(self.dphi(z.reshape(1, -1))).reshape(z.shape)
        return r if r.ndim else float(r)

    def missed(self, zeta_f: float, tol_soe: float) -> bool:
        """A fixed final SOE ``zeta_f`` misses the target by more than ``1e3 tol_soe``."""
        return bool(self.fixed and abs(zeta_f - self.target) > 1e3 * tol_soe)


def costate_estimate(problem) -> float:
    """A first co-state estimate (cost units): the median, over the interior steps of the
    constant-power guess (:func:`hevoc.guess.constant_power_guess`), of the co-state that makes
    the Hamiltonian stationary there (``-dL/du / df/du``); -1 if no step is interior.

    Examples
    --------
    >>> import hevoc
    >>> round(costate_estimate(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")), 1)
    -2385.6
    """
    p = problem
    u_g, z_g = constant_power_guess(p)
    hu = p.numpy("hamiltonian_u")
    fdu = p.numpy("soe_rate_du")
    Lp, _ = hu(z_g[:-1], u_g, p.P_bus_W, p.t_s[:-1], p.exogenous(), np.zeros(p.n_steps))
    fp = np.broadcast_to(fdu(z_g[:-1], u_g)[0], Lp.shape)
    inner = (u_g > p.P_lo_W + 1) & (u_g < p.P_hi_nobrake_W - 1) & (np.abs(fp) > 0)
    return median(-Lp[inner] / fp[inner]) if inner.any() else -1.0


def find_root(fun, guess, what, tol, budget=80, scale=1.0):
    """Root of a monotone scalar function: :func:`hevoc.roots.find_root` with the one-state PMP's
    settings (the first bracket's half-width ``2 max(|guess|, |scale|)``, Illinois stopping on a
    bracket narrower than ``1e-13 max(1, |a|, |b|)``, residuals taken as they are).

    Parameters
    ----------
    fun : callable
        Maps an array of co-states to an array of residuals.
    guess : float
        Where the bracketing starts.
    what : str
        What the root is, for the error messages.
    tol : float
        Tolerance on the residual.
    budget : int
        Regula falsi iterations.
    scale : float
        The first round brackets ``guess +- 1e-3 max(|guess|, |scale|)`` (:data:`NEAR_OFFSETS`); if
        the residual keeps its sign there, the rounds of :func:`hevoc.roots.find_root` follow, the
        first of half-width ``2 max(|guess|, |scale|)``, widened fourfold until the residual changes
        sign (12 times at most).

    Returns
    -------
    root : float
    evaluations : int

    Raises
    ------
    SolverError
        ``"no_bracket"``: no sign change found; ``"no_root"``: the residual jumps across zero.

    Examples
    --------
    >>> import numpy as np
    >>> root, n = find_root(lambda x: x**3 - 8.0, 1.0, "a cube root", 1e-12)
    >>> round(root, 12), n > 0
    (2.0, True)
    """
    kw = dict(budget=budget, xtol_rel=1e-13, xtol_floor=1.0, advice="; a control constraint switches (e.g. the "
              "brakes) -- use collocation or DP for this problem")
    width = max(abs(guess), abs(scale))
    try:  # a narrow round first: a good estimate is bracketed by three rollouts instead of eleven
        return roots.find_root(fun, guess, width, tol, what, offsets=NEAR_OFFSETS, rounds=1, **kw)
    except SolverError as exc:
        if exc.status != "no_bracket":
            raise
        near = exc.iterations
    root, n = roots.find_root(fun, guess, width, tol, what, **kw)
    return root, n + near
