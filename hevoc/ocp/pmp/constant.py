"""ECMS that ends on its target: the constant equivalence co-state shot like PMP's ``lambda0``.

ECMS holds its co-state constant; on a model whose co-state moves with the state (the P2's
SOC-dependent ``V_oc`` and resistances) the constant-co-state rollout is not PMP's, and the final
state is a function of the constant, with jumps where a discrete control switches. This module
runs the constant-co-state rollout in PMP's compiled kernel (the same candidates, enumeration of
the discrete controls and refinement: :func:`constant_functions` replaces only the co-state step
by the identity) and shoots the constant with PMP's :func:`~hevoc.ocp.pmp.shooting.shoot`: a final
window is met where the residual jumps into it, a fixed final state by breaking the ties at the
jump (:mod:`hevoc.ocp.pmp.ties`). The tuned constant is the best fixed equivalence factor for the
cycle (as the seed's Table 4.7 factors): knowledge of the whole cycle, as i-ECMS's ``lambda0``.
"""

from __future__ import annotations

import copy
import time

import casadi as ca

from ...errors import SolverError
from ...options import OcpPMPOptions as PMPOptions
from ..solution import build_ocp_solution
from .kernels import pmp_functions
from .rollouts import CompiledRollout
from .shooting import shoot
from .status import with_last_iterate
from .structure import analyse

__all__ = ["constant_functions", "solve_ecms_shot"]


def constant_functions(pf):
    """A copy of the :class:`~hevoc.ocp.pmp.kernels.PMPFunctions` ``pf`` whose co-state step keeps
    the co-state as it is (``lam1 = lam0``; the sinks' entries zero as before)."""
    if getattr(pf, "_constant", None) is None:
        c = copy.copy(pf)
        f = pf.costate_step
        ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        keep = ca.DM((~pf.sinks).astype(float))
        c.costate_step = ca.Function("ecms_costate_step", ins, [ca.densify(ins[6] * keep)],
                                     [f.name_in(i) for i in range(f.n_in())], ["lam1"])
        c._numpy, c._rollout = {}, {}
        pf._constant = c
    return pf._constant


def solve_ecms_shot(ocp, *, control_points=101, refine_iterations: int = 30, tol: float = 1e-10,
                    costate_guess: dict | None = None):
    """ECMS with the constant co-state that lands the final state on its target (module docstring).

    Returns
    -------
    Solution
        ``method="ecms"``; the co-state columns hold the constant; ``diagnostics``: ``costate_g``
        (the tuned constants), ``shooting_evaluations``, ``terminal_jump``, ``terminal_ties``.

    Raises
    ------
    SolverError
        The shooting failed (no bracket, no admissible control).
    """
    t0 = time.perf_counter()
    opts = PMPOptions(control_points, refine_iterations, tol, costate_guess, "compiled", 1, 1)
    st = analyse(ocp)
    pf = constant_functions(pmp_functions(ocp.functions, st.sinks))
    roll = CompiledRollout(ocp, pf, st, opts)
    try:
        traj = shoot(ocp, pf, st, opts, roll)
    except SolverError as exc:
        raise with_last_iterate(exc, ocp, st, roll, t0) from None
    lam0 = {k: float(traj.Lam[i, 0]) for i, k in enumerate(ocp.state_names)}
    return build_ocp_solution(ocp, "ecms", traj.X, traj.U, traj.D, traj.Lam, status="causal rollout, constant "
                              "co-state shot to the final target", success=True, iterations=traj.evals,
                              solve_s=time.perf_counter() - t0,
                              diagnostics={"costate_g": lam0, "shooting_evaluations": traj.evals,
                                           "terminal_jump": traj.terminal_jump, "terminal_ties": traj.ties,
                                           "control_points": control_points})
