"""The problem's model as the dynamic programme evaluates it: arcs on numpy arrays, one step
of the continuous model, and the friction-brake rule on a step."""

from __future__ import annotations

import numpy as np

from .loops import BIG

__all__ = ["arcs", "arc_costs", "mark", "extra_brake", "step"]


def arcs(problem, z, u, steps):
    """SOE increment and running cost (cost units) of the arcs, from the problem's CasADi
    ``arc_increment`` Function evaluated on numpy arrays.

    Parameters
    ----------
    problem : hevoc.Problem
    z, u : ndarray
        States and storage powers, of equal shape (flattened internally).
    steps : ndarray of int
        The step index of each element (broadcast to the shape of ``z``; one of fewer elements and
        the same dimensions, e.g. a column of steps, is gathered as it is and broadcast).

    Returns
    -------
    d, c : ndarray
        Of the shape of ``z``; non-finite results are left for :func:`mark`.
    """
    shape = z.shape
    f = problem.numpy("arc_increment")
    steps = np.asarray(steps)
    if steps.size < z.size and steps.ndim == z.ndim:
        # steps that broadcast (a column: one step per row of candidates): each step's data gathered
        # once and broadcast by numpy, the same floats as the flat gather below
        bus = problem.P_req_W[steps] + problem.brake_W(u, steps)
        d, c, _ = f(z, u, bus, problem.t_s[steps], problem.h_s[steps], problem.exogenous()[:, steps])
        return np.broadcast_to(d, shape), np.broadcast_to(c, shape)
    z = z.ravel()
    u = u.ravel()
    steps = np.broadcast_to(steps, shape).ravel()
    bus = problem.P_req_W[steps] + problem.brake_W(u, steps)
    d, c, _ = f(z, u, bus, problem.t_s[steps], problem.h_s[steps], problem.exogenous()[:, steps])
    return np.broadcast_to(d, z.shape).reshape(shape), np.broadcast_to(c, z.shape).reshape(shape)


def arc_costs(problem, z, u, steps):
    """The running costs of :func:`arcs` alone (the same floats): the numpy evaluation of the
    ``arc_increment`` Function's cost output, whose expression graph leaves out what only the SOE
    increment needs (an RK4 arc's four stages of the storage model, where the cost reads none of
    them: the refuse truck's fuel). ``steps`` broadcast as a column of step indices (one per row of
    ``u``), as in :func:`arcs`."""
    f = problem.model_functions.table(("arc cost function",), lambda: _cost_function(problem))
    steps = np.asarray(steps)
    bus = problem.P_req_W[steps] + problem.brake_W(u, steps)
    (c,) = f(z, u, bus, problem.t_s[steps], problem.h_s[steps], problem.exogenous()[:, steps])
    return np.broadcast_to(c, np.shape(u))


def _cost_function(problem):
    import casadi as ca

    from ..numeric import numpy_function

    arc = problem.functions()["arc_increment"]
    args = [ca.SX.sym(arc.name_in(i), arc.sparsity_in(i)) for i in range(arc.n_in())]
    _, c, _ = arc(*args)
    return numpy_function(ca.Function("arc_cost", args, [c]))


def mark(d, c):
    """The arcs ``(d, c)`` with a non-finite increment or cost made infeasible: increment 0,
    cost ``BIG``.

    Examples
    --------
    >>> d, c = mark(np.array([0.1, np.nan]), np.array([2.0, 3.0]))
    >>> d.tolist(), c.tolist()
    ([0.1, 0.0], [2.0, 1e+30])
    """
    bad = ~(np.isfinite(d) & np.isfinite(c))
    if bad.any():
        d = np.where(bad, 0.0, d)
        c = np.where(bad, BIG, c)
    return d, c


def extra_brake(problem, k, P):
    """Friction-brake power on step ``k`` beyond the fixed part, for storage power ``P``."""
    return float(problem.brake_W(P, k) - problem.P_brake_fixed_W[k])


def step(problem, k, z, P):
    """The SOE after step ``k`` from ``z`` under storage power ``P`` (one RK4 step of the
    continuous model, with the step's brake rule)."""
    zn, _, _ = problem.mapped("rk4_step", 1)(z, P, problem.P_bus_W[k] + extra_brake(problem, k, P), problem.t_s[k],
                                             problem.h_s[k], problem.exogenous()[:, k])
    return float(zn)
