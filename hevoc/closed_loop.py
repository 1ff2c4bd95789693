"""The plant of the causal strategies that run in closed loop (rules, MPC, stochastic DP).

A causal strategy decides each step from what it has measured; the plant is the problem's own
continuous model: the storage power the strategy asks for is made admissible (the step's bounds
(4.59) and the storage limits at the current SOE), the friction brakes take the least power that
keeps the genset at or above its minimum (:meth:`hevoc.Problem.brake_W`), and the SOE moves by the
problem's exact step (``arc_increment``: exact in one evaluation when the rates depend on neither
the SOE nor the time, the RK4 increment of the re-evaluation otherwise). A battery management
system then keeps the SOE in ``[zeta_min, zeta_max]``: a step that would leave the window is
shortened to the storage power that lands on the bound (the SOE increment falls monotonically
with the storage power), and only where no admissible power keeps the window (a discharge the
genset cannot take over) does the SOE leave it; the Solution then says so (``success`` False, the
status names the violation).

:func:`closed_loop_solution` assembles the Solution of such a run (:func:`hevoc.solution.build_solution`,
fuel re-evaluated on the continuous model).

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> plant = Plant(p)
>>> P, z1, adjusted = plant.step(0, p.zeta_initial, -1e6)   # far beyond the charge limit
>>> bool(P == plant.admissible(0, p.zeta_initial)[0]), adjusted
(True, True)
"""

from __future__ import annotations

import time

import numpy as np

from .solution import build_solution

__all__ = ["Plant", "closed_loop_solution", "soe_violation_status", "SOE_TOL"]

#: SOE beyond the window that counts as a violation (the plant lands steps on a bound to ~1e-12)
SOE_TOL = 1e-9
#: grid points of each round of the search for the power that lands a step on an SOE bound; three
#: rounds put it within (1/32)^3 ~ 3e-5 of the step's admissible range (a few W)
_SEARCH_POINTS = 33
_SEARCH_ROUNDS = 3


class Plant:
    """The continuous model in closed loop: admissible storage powers, friction brakes, the SOE step.

    Parameters
    ----------
    problem : hevoc.Problem

    Attributes
    ----------
    problem : hevoc.Problem
    bms_steps : int
        Steps the SOE window shortened so far (the strategy asked for a power that would have left it).
    """

    def __init__(self, problem) -> None:
        self.problem = problem
        self._arc = problem.numpy("arc_increment")
        self._bounds = problem.numpy("power_bounds") if problem.soe_dependent_bounds else None
        self._exo = problem.exogenous()
        self.bms_steps = 0

    def admissible(self, k: int, zeta: float) -> tuple[float, float]:
        """The admissible storage powers of step ``k`` from SOE ``zeta``, W: the step's bounds, and
        the storage limits at ``zeta`` when they depend on the SOE."""
        p = self.problem
        lo, hi = float(p.P_lo_W[k]), float(p.P_hi_W[k])
        if self._bounds is not None:
            b_lo, b_hi = (float(np.asarray(v).ravel()[0]) for v in self._bounds(zeta))
            lo, hi = max(lo, b_lo), min(hi, b_hi)
            hi = max(lo, hi)
        return lo, hi

    def increment(self, k: int, zeta: float, P_W) -> np.ndarray:
        """SOE increment of step ``k`` from ``zeta`` under storage powers ``P_W`` (an array), with
        the least friction braking each needs; NaN where the model is undefined."""
        p = self.problem
        P = np.atleast_1d(np.asarray(P_W, dtype=float))
        bus = p.P_req_W[k] + p.brake_W(P, k)
        d, _, _ = self._arc(zeta, P, bus, p.t_s[k], p.h_s[k], self._exo[:, k][:, None])
        return np.broadcast_to(np.asarray(d, dtype=float), P.shape)

    def _land(self, k, zeta, a, b, keeps):
        """The storage power between ``a`` (whose step leaves the window) and ``b`` (whose step keeps
        it) nearest to ``a`` for which ``keeps(zeta_next)`` holds, to :data:`_SEARCH_ROUNDS` rounds
        of :data:`_SEARCH_POINTS` points (the SOE increment is monotone in the power)."""
        for _ in range(_SEARCH_ROUNDS):
            grid = np.linspace(a, b, _SEARCH_POINTS)
            z1 = zeta + self.increment(k, zeta, grid)
            ok = keeps(z1) & np.isfinite(z1)
            ok[-1] = True
            i = max(1, int(np.argmax(ok)))  # the first point that keeps the window (never a)
            a, b = float(grid[i - 1]), float(grid[i])
        return b

    def step(self, k: int, zeta: float, P_des_W: float) -> tuple[float, float, bool]:
        """Apply the storage power ``P_des_W`` at step ``k`` from SOE ``zeta``.

        Returns
        -------
        P_W : float
            The power applied: ``P_des_W`` clipped to :meth:`admissible`, then moved towards the
            other end of the admissible range until the SOE stays in its window (where an admissible
            power does; the end of the range otherwise).
        zeta_next : float
            The SOE at the end of the step.
        adjusted : bool
            Whether the power applied differs from the one asked for.
        """
        p = self.problem
        lo, hi = self.admissible(k, zeta)
        P = float(min(max(P_des_W, lo), hi))
        z1 = zeta + float(self.increment(k, zeta, P)[0])
        if not p.zeta_min <= z1 <= p.zeta_max:
            # too much discharge: towards lo, the largest charge; too much charge: towards hi, the
            # largest discharge (an undefined arc: away from the sign of the power asked for)
            need_charge = bool(z1 < p.zeta_min) if np.isfinite(z1) else P > 0
            end = lo if need_charge else hi
            if need_charge:
                keeps = lambda z: z >= p.zeta_min  # noqa: E731
            else:
                keeps = lambda z: z <= p.zeta_max  # noqa: E731
            z_end = zeta + float(self.increment(k, zeta, end)[0])
            P = self._land(k, zeta, P, end, keeps) if keeps(np.array([z_end]))[0] else end
            self.bms_steps += 1
            z1 = zeta + float(self.increment(k, zeta, P)[0])
        return P, z1, bool(P != P_des_W)


def soe_violation_status(problem, zeta) -> tuple[bool, str]:
    """``(success, status)`` of a closed-loop SOE trajectory: ``"completed"``, or a status naming how
    far (beyond :data:`SOE_TOL`), how often and where the SOE left its window."""
    zeta = np.asarray(zeta, dtype=float)
    over = np.maximum(zeta - problem.zeta_max, problem.zeta_min - zeta)
    bad = np.flatnonzero(~(over <= SOE_TOL))
    if not bad.size:
        return True, "completed"
    worst = float(np.nanmax(np.where(np.isfinite(over), over, np.inf)))
    return False, (f"the SOE left [{problem.zeta_min}, {problem.zeta_max}] at {bad.size} "
                   f"node(s), first at t = {problem.t_s[bad[0]]:g} s, by up to {worst:.3g} (no admissible "
                   "storage power kept it inside)")


def closed_loop_solution(problem, method: str, zeta, P_W, lambda_g, t_start: float, extra: dict,
                         status: str | None = None, success: bool | None = None, iterations: int = 0,
                         transcription_s: float = 0.0):
    """The Solution of a closed-loop run: the plant's SOE ``zeta`` (N+1), the storage powers applied
    ``P_W`` (N) with the least braking, a co-state-like figure ``lambda_g`` per node (NaN where the
    strategy has none: ``lambda_resolved`` False there).

    :func:`~hevoc.solution.build_solution` re-checks the re-evaluated trajectory (bounds left by more
    than its tolerance, figures not finite: ``success`` False, the status saying so); an SOE beyond
    the window by more than :data:`SOE_TOL` that its tolerance lets pass is flagged here the same way
    (the plant lands on the bounds to ~1e-12, so anything more is a step no admissible power kept in)."""
    P = np.asarray(P_W, dtype=float)
    lam = np.asarray(lambda_g, dtype=float)
    sol = build_solution(problem, method, zeta, P, lam, P_brake_W=problem.brake_W(P),
                         lambda_resolved=np.isfinite(lam), status="completed" if status is None else status,
                         success=True if success is None else bool(success), iterations=iterations,
                         transcription_s=transcription_s, solve_s=time.perf_counter() - t_start - transcription_s,
                         extra=extra)
    ok, soe_status = soe_violation_status(problem, zeta)
    if not ok and sol.scalars["success"]:
        sol.scalars["success"] = False
        sol.scalars["status"] = f"{sol.scalars['status']}; {soe_status}"
    return sol
