"""``solve_pmp``: the structure, the rollout and shooting strategies, the Solution."""

from __future__ import annotations

import time

from ...errors import SolverError
from ...options import OcpPMPOptions as PMPOptions
from ...options import takes
from ..solution import build_ocp_solution
from .kernels import pmp_functions
from .rollouts import make_rollout
from .shooting import shoot
from .status import diagnostics, integrate_sinks, solution_status, with_last_iterate
from .structure import analyse

__all__ = ["solve_pmp"]


@takes(PMPOptions)
def solve_pmp(ocp, *, control_points=101, refine_iterations: int = 30, tol: float = 1e-10,
              costate_guess: dict | None = None, rollout: str = "auto", max_arcs: int = 50, threads: int = 1):
    """Solve the general OCP ``ocp`` by Pontryagin's minimum principle and co-state shooting.

    Parameters
    ----------
    ocp : hevoc.ocp.OCP
    control_points : int or tuple of int
        Candidate grid points per gridded continuous control (the shared candidates of
        :mod:`hevoc.ocp.candidates`), >= 2; the minimum is then refined.
    refine_iterations : int
        Golden-section iterations of the refinement (the bracket shrinks by 0.618 per iteration
        from two grid spacings), >= 0.
    tol : float
        Relative tolerance of the terminal conditions and tangencies (of each state's final
        window, or of ``max(1, |x0|)``); a co-state residual is measured as ``tol`` of the
        co-state's scale.
    costate_guess : dict, optional
        ``{state name: co-state at t0}`` to start the shooting from (default: an estimate from
        the candidates for the primary state, 0 for the secondary).
    rollout : {"auto", "vectorised", "compiled", "tabulated"}
        ``"auto"``: vectorised when nothing the minimisation reads depends on a state, else
        compiled. ``"tabulated"`` (:mod:`~hevoc.ocp.pmp.tabulated`): the exact minimum over the
        candidate grid, the state-free part of every candidate's step evaluated once per solve
        (needs ``refine_iterations=0``).
    max_arcs : int
        Most tangency arcs on the primary state's bounds.
    threads : int
        numba threads of the compiled rollouts (a batch of co-states in parallel; 1: a serial
        kernel, which also compiles faster: ~5 s against ~8 s for the thermal EcoCAR).

    Returns
    -------
    Solution
        ``method="pmp"``; the co-state columns per state (``lambda_g`` for ``zeta``);
        ``iterations`` the rollouts the shooting took; ``diagnostics``: ``rollout``,
        ``unknowns``, ``sink_states``, ``primary``, ``arcs``, ``touch_steps``,
        ``shooting_evaluations``, ``terminal_jump``, ``terminal_ties``, ``control_points``, ``refine_iterations``,
        ``threads``, ``costate_integration``, ``shooting``.

    Raises
    ------
    ParameterError
        A bad option, or a problem with more than two co-states to shoot.
    SolverError
        The shooting failed (no bracket, a residual that jumps, no admissible control).
    """
    t0 = time.perf_counter()
    opts = PMPOptions(control_points, refine_iterations, tol, costate_guess, rollout, max_arcs, threads)
    st = analyse(ocp)
    pf = pmp_functions(ocp.functions, st.sinks)
    roll = make_rollout(ocp, pf, st, opts)
    try:
        traj = shoot(ocp, pf, st, opts, roll)
    except SolverError as exc:
        raise with_last_iterate(exc, ocp, st, roll, t0) from None
    X = integrate_sinks(ocp, st, traj.X, traj.U, traj.D, roll)
    status, success = solution_status(ocp, st, X)
    return build_ocp_solution(ocp, "pmp", X, traj.U, traj.D, traj.Lam, status=status, success=success,
                              iterations=traj.evals, solve_s=time.perf_counter() - t0,
                              diagnostics=diagnostics(ocp, st, opts, traj, roll))
