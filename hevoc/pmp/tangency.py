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
            lam_a, n = find_root(self._terminal_residual(model, terminal, k0, z0), guess,
                                 what="lambda0 for the terminal condition",
                                 tol=max(1e-12, tol_soe) if terminal.fixed else 1e-9 * max(1.0, abs(guess)),
                                 scale=lambda_estimate)
            evals += n
            zs, us, ls = (x[0] for x in model.rollout(k0, N, z0, lam_a))
            violated = self._first_violated_bound(p, zs)
            if violated is None:  # within the bounds: the last arc
                keep(k0, zs, us, ls, N - k0)
                break
            # find the co-state whose arc just touches the bound
            bound, lower = violated
            lam_t, n = find_root(self._tangency_residual(model, k0, z0, bound, lower), lam_a,
                                 what=f"the co-state touching zeta = {bound}", tol=tol_soe, scale=lambda_estimate)
            evals += n
            zs, us, ls = (x[0] for x in model.rollout(k0, N, z0, lam_t))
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
    def _terminal_residual(model, terminal, k0, z0):
        N = model.problem.n_steps

        def r(lams):
            zeta, _, lam = model.rollout(k0, N, z0, lams)
            return terminal(zeta[:, -1], lam[:, -1])
        return r

    @staticmethod
    def _tangency_residual(model, k0, z0, bound, lower):
        N = model.problem.n_steps

        def r(lams):
            zeta, _, _ = model.rollout(k0, N, z0, lams)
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
