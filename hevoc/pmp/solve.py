"""``solve_pmp``: the arc model, the co-state estimate, the arc algorithm, the Solution."""

from __future__ import annotations

import time

from .._checks import positive_int
from ..errors import ParameterError, SolverError
from ..options import PMPOptions, takes
from ..rollout import ArcModel
from ..solution import build_solution
from .contact import ContactArcs
from .shooting import TerminalCondition, costate_estimate
from .tangency import TangencyArcs

__all__ = ["solve_pmp", "arc_algorithm"]


def arc_algorithm(problem, tol_soe: float):
    """The arc algorithm for ``problem``: tangency arcs where every arc is the same from any state
    (:attr:`hevoc.problem.ProblemStructure.separable`), contact arcs on a state-dependent model.

    Examples
    --------
    >>> import hevoc
    >>> type(arc_algorithm(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs"), 1e-10)).__name__
    'TangencyArcs'
    """
    return TangencyArcs(tol_soe) if problem.structure.separable else ContactArcs(tol_soe)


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
    model = ArcModel(p, M)
    terminal = TerminalCondition(p)
    arcs = arc_algorithm(p, tol_soe)
    res = arcs.solve(p, model, costate_estimate(p), terminal)
    # at a touching node the table holds the next arc's co-state (the right limit)
    sol = build_solution(
        p, "pmp", res.zeta, res.u, res.lam * p.formulation.grams_per_unit(p), P_brake_W=p.brake_W(res.u),
        status=res.status, success=res.status == "converged", iterations=res.evaluations, transcription_s=0.0,
        solve_s=time.perf_counter() - t0,
        extra={"grid_control": M, "arcs": len(res.touches) + 1, "touch_steps": res.touches,
               "shooting_evaluations": res.evaluations, "costate_constant": bool(model.costate_constant),
               **arcs.diagnostics},
    )
    if res.status == "terminal_condition_not_met":
        # e.g. a last arc on which the final SOE jumps with the co-state (a braking whose energy is
        # stored for lambda < 0 and braked for lambda > 0: a singular arc PMP cannot split)
        raise SolverError(
            f"PMP: the final SOE {res.zeta[-1]:.9f} misses the target {terminal.target} (tolerance "
            f"{1e3 * tol_soe:g}); use collocation or DP for this problem",
            status=res.status, iterations=res.evaluations, last_iterate=sol)
    return sol
