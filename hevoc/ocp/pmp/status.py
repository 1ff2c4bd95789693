"""What the Solution reports: the sink states integrated, the status, the diagnostics, and the
last iterate of a failed shooting."""

from __future__ import annotations

import time

import numpy as np

from ...errors import SolverError
from ..solution import build_ocp_solution

__all__ = ["integrate_sinks", "with_last_iterate", "solution_status", "diagnostics"]


def integrate_sinks(ocp, st, X, U, D, roll):
    """``X`` with the sink states integrated by the model's RK4 along the controls ``U``, ``D``, where
    the rollout strategy ``roll`` does not integrate them (the vectorised one)."""
    if not roll.integrates_sinks and st.sinks.any() and np.all(np.isfinite(U)):
        X = X.copy()
        X[st.sinks] = ocp.simulate(U, D).x[st.sinks]
    return X


def with_last_iterate(exc, ocp, st, roll, t0):
    """``exc`` (from :func:`hevoc.ocp.pmp.shooting.shoot`) with the Solution of the last rollout
    its ``exc.inner`` shooting tried as its ``last_iterate`` (None without one, or where a control is
    not finite); ``t0`` the solve's start (``time.perf_counter``)."""
    sol = None
    inner = getattr(exc, "inner", None)
    last = inner.last_iterate() if inner is not None else None
    if last is not None:
        X, U, D, Lam = last
        if np.all(np.isfinite(U)):
            X = integrate_sinks(ocp, st, X, U, D, roll)
            sol = build_ocp_solution(ocp, "pmp", X, U, D, Lam, status=exc.status or "failed", success=False,
                                     iterations=exc.iterations, solve_s=time.perf_counter() - t0)
    return SolverError(str(exc), status=exc.status, iterations=exc.iterations, last_iterate=sol)


def solution_status(ocp, st, X):
    """``(status, success)`` of the trajectory ``X``: a bound met by a state other than the primary
    is not treated (``success`` False, the status names it), else ``("converged", True)``."""
    names = ocp.state_names
    for i in range(ocp.functions.nx):
        if i == st.primary:
            continue
        treated = f"PMP treats the bounds of {names[st.primary]} only" if st.primary is not None else \
            "PMP treats no state bound here (every co-state is zero)"
        span = ocp.x_hi[i] - ocp.x_lo[i]
        tol = 1e-9 * np.where(np.isfinite(span), span, 1.0)
        on = (X[i] >= ocp.x_hi[i] - tol) | (X[i] <= ocp.x_lo[i] + tol)
        if np.any(on[1:]):
            k = int(np.flatnonzero(on[1:])[0]) + 1
            return f"state constraint of {names[i]} active from step {k}: {treated} (use collocation or DP)", False
    return "converged", True


def diagnostics(ocp, st, opts, traj, roll) -> dict:
    """The Solution's ``diagnostics`` (see :func:`hevoc.ocp.pmp.solve_pmp`)."""
    names = ocp.state_names
    # a rollout over a finite candidate set reports its plateaus: the shooting steps between them
    inner = "staircase: Illinois between plateaus" if getattr(roll, "plateaus", False) else "bracketing + Illinois"
    return {
        "rollout": roll.name,
        "unknowns": [names[i] for i in st.unknowns],
        "sink_states": [names[i] for i in np.flatnonzero(st.sinks)],
        "primary": names[st.primary] if st.primary is not None else None,
        "arcs": len(traj.touches) + 1,
        "touch_steps": list(traj.touches),
        "shooting_evaluations": traj.evals,
        "terminal_jump": traj.terminal_jump,
        "terminal_ties": traj.ties,
        "control_points": opts.control_points,
        "refine_iterations": opts.refine_iterations,
        "threads": opts.threads,
        "costate_integration": "trapezoidal",
        "shooting": ("none (every co-state zero)" if st.primary is None else inner if st.secondary is None
                     else f"nested: secant/Illinois over {inner}"),
    }
