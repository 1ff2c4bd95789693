"""The initial co-states of the shooting: given, or estimated from the candidates at ``x0``."""

from __future__ import annotations

import numpy as np

from ...errors import ParameterError
from ..candidates import step_candidates

__all__ = ["costate_estimate", "initial_costates", "slope_estimate", "estimate_steps"]


def costate_estimate(ocp, pf, i, opts) -> float:
    """A first co-state of state ``i``: minus the median over steps of the least-squares slope of
    the step cost against the state's increment over the feasible candidates at ``x0`` (the
    exchange rate of cost for state; about ``-m1 E / eps`` for the SOE of a series hybrid); -1 if
    no step has three feasible candidates with distinct increments.

    Parameters
    ----------
    ocp : hevoc.ocp.OCP
    pf : hevoc.ocp.pmp.kernels.PMPFunctions
    i : int
        The state.
    opts : hevoc.options.OcpPMPOptions
        Its ``control_points`` make the candidates.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.ocp import from_problem
    >>> from hevoc.ocp.pmp.kernels import pmp_functions
    >>> from hevoc.options import OcpPMPOptions
    >>> ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs"))
    >>> round(costate_estimate(ocp, pmp_functions(ocp.functions, [False]), 0, OcpPMPOptions()), 1)
    -3315.3
    """
    steps = estimate_steps(ocp.n_steps)
    X0 = np.repeat(ocp.x0[:, None], steps.size, axis=1)
    cand = step_candidates(ocp, steps, X0, points=opts.control_points)
    dx, cost, _, feas, _ = pf.numpy("arc")(X0[:, :, None], cand.U[ocp.functions.gridded], cand.D,
                                           ocp.W[:, steps, None], ocp.h_s[None, steps, None])
    ok = cand.feasible & (feas[0] > 0.5) & np.isfinite(cost[0])
    return slope_estimate(dx[i], cost[0], ok)


def estimate_steps(n):
    """The steps the estimate looks at: at most 120, evenly spread over the ``n`` steps."""
    return np.unique(np.linspace(0, n - 1, min(n, 120)).astype(int))


def slope_estimate(dx, cost, ok) -> float:
    """Minus the median over steps (rows) of the least-squares slope of ``cost`` against ``dx``
    over the candidates (columns) where ``ok``; -1 if no step has three feasible candidates with
    distinct increments."""
    d = np.where(ok, dx, np.nan)
    c = np.where(ok, cost, np.nan)
    with np.errstate(all="ignore"):
        dm, cm = np.nanmean(d, axis=1, keepdims=True), np.nanmean(c, axis=1, keepdims=True)
        slope = np.nansum((d - dm) * (c - cm), axis=1) / np.nansum((d - dm) ** 2, axis=1)
    slope = slope[np.isfinite(slope) & (np.sum(ok, axis=1) >= 3)]
    return float(-np.median(slope)) if slope.size else -1.0


def initial_costates(ocp, pf, st, opts, roll=None) -> np.ndarray:
    """The co-states at ``t0`` the shooting starts from, ``(nx,)``: ``opts.costate_guess`` where
    given, else :func:`costate_estimate` for the primary state and for a secondary one with a
    final target (0 for a free one); 0 for the sink states. A rollout strategy ``roll`` that
    evaluates its candidates' arcs itself (``arcs_at``: the tabulated one) gives them for the
    estimate (the same candidates, the same estimate to rounding, without evaluating the model
    anew).

    Raises
    ------
    ParameterError
        ``costate_guess`` names a state the problem does not have.
    """
    names = ocp.state_names
    guess = dict(opts.costate_guess or {})
    for key in guess:
        if key not in names:
            raise ParameterError(f"costate_guess: unknown state '{key}'; states: {', '.join(names)}")
    lam = np.zeros(ocp.functions.nx)
    arcs = getattr(roll, "arcs_at", None)
    if arcs is not None:
        dx, cost, ok = arcs(ocp.x0, estimate_steps(ocp.n_steps))

        def estimate(i):
            return slope_estimate(dx[i], cost, ok)
    else:
        def estimate(i):
            return costate_estimate(ocp, pf, i, opts)
    if names[st.primary] not in guess:
        lam[st.primary] = estimate(st.primary)
    else:
        lam[st.primary] = float(guess[names[st.primary]])
    if st.secondary is not None:
        # a state with a final target trades against the cost like the primary; a free one starts at 0
        s = st.secondary
        est = estimate(s) if ocp.final_kind[names[s]] != "free" and names[s] not in guess else 0.0
        lam[s] = float(guess.get(names[s], est))
    lam[st.sinks] = 0.0
    return lam
