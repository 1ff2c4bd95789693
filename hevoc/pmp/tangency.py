"""Tangency arcs: PMP's state constraints where every arc is the same from any state."""

from __future__ import annotations

import numpy as np

from ..errors import SolverError
from .arcs import ArcResult
from .shooting import find_root

__all__ = ["TangencyArcs"]


class TangencyArcs:
    """The taut trajectory of a separable problem (rates and limits independent of the SOE),
    built arc by arc, forward.

    From the current point (the start, or the last touching point, on a bound) the co-state of
    the unconstrained arc to ``tf`` is the root of the terminal condition. If that trajectory
    leaves ``[zeta_min, zeta_max]``, the co-state whose trajectory just touches the bound it
    violates first (its extreme over the arc equals the bound, a monotone root) gives the arc up
    to the touching point, where the next arc starts on the bound; the co-state jumps there.

    Parameters
    ----------
    tol_soe : float
        Tolerance on the final SOE (fixed final SOE), on the tangency conditions, and on the
        bounds a trajectory may pass before it counts as leaving them.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.pmp.shooting import TerminalCondition, costate_estimate
    >>> from hevoc.rollout import ArcModel
    >>> p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    >>> r = TangencyArcs(1e-10).solve(p, ArcModel(p, 201), costate_estimate(p), TerminalCondition(p))
    >>> r.status, r.touches, bool(r.zeta[469] in (p.zeta_min, p.zeta_max))  # two arcs, one touch
    ('converged', [469], True)
    """

    diagnostics: dict = {}

    def __init__(self, tol_soe: float = 1e-10):
        self.tol_soe = tol_soe

    def solve(self, problem, model, lambda_estimate, terminal) -> ArcResult:
        """The trajectory of ``problem`` (see :class:`hevoc.pmp.arcs.ArcAlgorithm`)."""
        p, tol_soe = problem, self.tol_soe
        N = p.n_steps
        zeta = np.empty(N + 1)
        lam = np.empty(N + 1)
        u = np.empty(N)
        zeta[0] = p.zeta_initial
        k0, z0, guess = 0, p.zeta_initial, lambda_estimate
        touches, evals = [], 0

        def keep(k0, zs, us, ls, n):
            zeta[k0:k0 + n + 1] = zs[:n + 1]
            u[k0:k0 + n] = us[:n]
            lam[k0:k0 + n + 1] = ls[:n + 1]

        while True:
            # the unconstrained arc to the end
            roll = _Rollouts(model, k0, z0)
            lam_a, n = find_root(self._terminal_residual(roll, terminal), guess,
                                 what="lambda0 for the terminal condition",
                                 tol=max(1e-12, tol_soe) if terminal.fixed else 1e-9 * max(1.0, abs(guess)),
                                 scale=lambda_estimate)
            evals += n
            zs, us, ls = roll.at(lam_a)
            violated = self._first_violated_bound(p, zs)
            if violated is None:  # within the bounds: the last arc
                keep(k0, zs, us, ls, N - k0)
                break
            # find the co-state whose arc just touches the bound
            bound, lower = violated
            roll = _Rollouts(model, k0, z0)
            lam_t, n = find_root(self._tangency_residual(roll, bound, lower), lam_a,
                                 what=f"the co-state touching zeta = {bound}", tol=tol_soe, scale=lambda_estimate)
            evals += n
            zs, us, ls = roll.at(lam_t)
            j = self._touching_node(p, zs, k0, bound, lower, evals)
            keep(k0, zs, us, ls, j)
            kt = k0 + j
            zeta[kt] = bound  # the tangency holds to tol_soe; continue exactly on the bound
            touches.append(kt)
            if kt >= N:
                break
            k0, z0, guess = kt, bound, lam_t
            if len(touches) > N:
                raise SolverError("PMP: too many bound touches", status="touch_loop", iterations=evals)
        status = "terminal_condition_not_met" if terminal.missed(zeta[-1], tol_soe) else "converged"
        return ArcResult(zeta, u, lam, touches, evals, status)

    @staticmethod
    def _terminal_residual(roll, terminal):
        def r(lams):
            zeta, _, lam = roll(lams)
            return terminal(zeta[:, -1], lam[:, -1])
        return r

    @staticmethod
    def _tangency_residual(roll, bound, lower):
        def r(lams):
            zeta, _, _ = roll(lams)
            ext = zeta[:, 1:].min(axis=1) if lower else zeta[:, 1:].max(axis=1)
            return ext - bound
        return r

    def _first_violated_bound(self, p, zs):
        """The bound the arc ``zs`` leaves first beyond ``tol_soe`` and whether it is the lower one,
        or None."""
        below = zs[1:] < p.zeta_min - self.tol_soe
        above = zs[1:] > p.zeta_max + self.tol_soe
        if not (below.any() or above.any()):
            return None
        lower = (np.argmax(below) if below.any() else p.n_steps) < (np.argmax(above) if above.any() else p.n_steps)
        return (p.zeta_min if lower else p.zeta_max), lower

    def _touching_node(self, p, zs, k0, bound, lower, evals):
        """The node (offset from ``k0``) where the tangent arc ``zs`` touches ``bound``; an error
        if it crosses the other bound first."""
        j = int(np.argmin(zs[1:]) if lower else np.argmax(zs[1:])) + 1
        other = zs[:j + 1] > p.zeta_max + self.tol_soe if lower else zs[:j + 1] < p.zeta_min - self.tol_soe
        if other.any():
            raise SolverError(
                f"PMP: the arc touching zeta = {bound} at step {k0 + j} crosses the other SOE bound first "
                "(both bounds active within one arc); use collocation or DP for this problem",
                status="two_bound_arc",
                iterations=evals,
            )
        return j


class _Rollouts:
    """The rollouts of one arc (from node ``k0`` at SOE ``z0`` to ``tf``) that a shooting asks for,
    the last batch kept: the root a shooting returns is a co-state it has just evaluated (the exact
    zero of a bracketing round, or Illinois' last iterate), so :meth:`at` finds its trajectory
    there instead of rolling it out again (one rollout of three on UDDS).

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.rollout import ArcModel
    >>> p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(50), mode="cs")
    >>> roll = _Rollouts(ArcModel(p, 11), 0, p.zeta_initial)
    >>> zeta, _, _ = roll(np.array([-2500.0, -2300.0]))
    >>> z, u, lam = roll.at(-2300.0)
    >>> bool(np.array_equal(z, zeta[1])), roll.calls
    (True, 1)
    """

    def __init__(self, model, k0, z0):
        self.model, self.k0, self.z0 = model, k0, z0
        self.last = None
        self.calls = 0

    def __call__(self, lams):
        lams = np.atleast_1d(np.asarray(lams, dtype=float))
        zeta, u, lam = self.model.rollout(self.k0, self.model.problem.n_steps, self.z0, lams)
        self.calls += 1
        self.last = (lams, zeta, u, lam)
        return zeta, u, lam

    def at(self, lam0):
        """The trajectory ``(zeta, u, lambda)`` of the co-state ``lam0``: the last batch's row if it
        holds ``lam0``, else a new rollout."""
        if self.last is not None:
            hit = np.flatnonzero(self.last[0] == lam0)
            if hit.size:
                return tuple(x[hit[0]] for x in self.last[1:])
        return tuple(x[0] for x in self(np.array([lam0])))
