"""Candidate controls for grid methods (DP, PMP, ECMS) on a general model: one shared module.

At a step ``k`` and a set of state points ``X`` (``(nx, P)``), the candidates are the tensor
grid of the *gridded* continuous controls between their bounds at each point (``points`` values
each, both bounds included), times every combination of the discrete controls; controls with a
rule take the rule's value. A candidate is feasible where its bounds are ordered and every path
constraint holds (to ``PATH_TOL`` of its scale). The same candidates serve every method, so a
difference between DP and PMP is never one of their control sets.

Examples
--------
>>> import numpy as np
>>> from hevoc.ocp import Model, OCP
>>> m = Model("toy")
>>> z = m.state("zeta", unit="-", lower=0, upper=1)
>>> w = m.signal("P_req_W", unit="W")
>>> u = m.control("P_ress_W", unit="W", lower=-10.0, upper=10.0)
>>> m.dynamics(zeta=-u / 100)
>>> m.cost("fuel_rate_gps", (w - u) ** 2, fuel=True)
>>> m.path("P_gen_W", w - u, lower=0.0)
>>> ocp = OCP(m, time_s=[0.0, 1.0], signals={"P_req_W": [5.0]}, initial={"zeta": 0.5})
>>> c = step_candidates(ocp, 0, np.array([[0.5]]), points=5)
>>> c.U[0, 0].tolist(), c.feasible[0].tolist()
([-10.0, -5.0, 0.0, 5.0, 10.0], [True, True, True, True, False])
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

__all__ = ["StepCandidates", "step_candidates", "evaluate_candidates", "unit_grid", "PATH_TOL"]

#: relative tolerance of a path constraint (of max(1, |bound|)): candidates on a bound are kept
PATH_TOL = 1e-9


@dataclasses.dataclass
class StepCandidates:
    """Candidates at one step: ``U`` ``(nu, P, C)``, ``D`` ``(nd, P, C)``, ``feasible`` ``(P, C)``;
    ``spacing`` ``(n_gridded, P)`` the grid spacing of each gridded control at each point."""

    U: np.ndarray
    D: np.ndarray
    feasible: np.ndarray
    spacing: np.ndarray


def unit_grid(n_gridded: int, points) -> np.ndarray:
    """Normalised positions in [0, 1] of the tensor grid, shape ``(n_gridded, G)``."""
    if n_gridded == 0:
        return np.zeros((0, 1))
    pts = [points] * n_gridded if np.isscalar(points) else list(points)
    axes = [np.linspace(0.0, 1.0, int(p)) if int(p) > 1 else np.array([0.5]) for p in pts]
    return np.array(list(itertools.product(*axes)), dtype=float).T


def _signals(problem, k, P: int) -> np.ndarray:
    """The signals of step ``k`` (an int: ``(nw, 1)``) or of one step per point (``(nw, P)``)."""
    if np.ndim(k) == 0:
        return problem.W[:, int(k):int(k) + 1]
    k = np.asarray(k, dtype=int).ravel()
    if k.size != P:
        raise ValueError(f"one step per state point: got {k.size} steps for {P} points")
    return problem.W[:, k]


def step_candidates(problem, k, X, points=101, positions=None) -> StepCandidates:
    """The candidate controls of step ``k`` at the state points ``X`` (``(nx, P)``).

    ``k``: a step, or one step per point (each point then reads its own step's signals);
    ``points``: grid values per gridded control (a number, or one per gridded control);
    ``positions``: optional ``(n_gridded, G)`` positions in [0, 1] instead of the uniform grid.
    """
    fn = problem.functions
    X = np.asarray(X, dtype=float).reshape(fn.nx, -1)
    P = X.shape[1]
    combos = problem.model.discrete_combinations()  # (nc, nd)
    grid = unit_grid(len(fn.gridded), points) if positions is None else np.asarray(positions, dtype=float)
    G, nc = grid.shape[1], combos.shape[0]
    C = G * nc
    w = _signals(problem, k, P)  # (nw, 1) broadcasts over the points, or (nw, P)
    D = np.broadcast_to(np.repeat(combos.T, G, axis=1)[:, None, :], (fn.nd, P, C)).copy()
    Xc = np.broadcast_to(X[:, :, None], (fn.nx, P, C))
    lo, hi = fn.numpy("control_bounds")(Xc, D, w[:, :, None])
    lo = np.broadcast_to(lo, (fn.nu, P, C))
    hi = np.broadcast_to(hi, (fn.nu, P, C))
    U = np.array(lo, dtype=float, copy=True)
    spacing = np.zeros((len(fn.gridded), P))
    s = np.tile(grid, (1, nc))  # (n_gridded, C)
    for j, ci in enumerate(fn.gridded):
        U[ci] = lo[ci] + s[j][None, :] * (hi[ci] - lo[ci])
        npts = grid.shape[1] if positions is not None else (points if np.isscalar(points) else list(points)[j])
        spacing[j] = np.max((hi[ci] - lo[ci]), axis=1) / max(int(npts) - 1, 1)
    if fn.ruled:
        U[fn.ruled] = fn.numpy("rules")(Xc, U, D, w[:, :, None])[0][fn.ruled]
    feasible = np.all(lo <= hi + PATH_TOL * np.maximum(1.0, np.abs(hi)), axis=0)
    feasible &= np.all((U >= lo - PATH_TOL * np.maximum(1.0, np.abs(lo)))
                       & (U <= hi + PATH_TOL * np.maximum(1.0, np.abs(hi))), axis=0)
    if problem.model.paths:
        g = fn.numpy("path")(Xc, U, D, w[:, :, None])[0]
        glo = fn.path_lower[:, None, None]
        ghi = fn.path_upper[:, None, None]
        tol_lo = PATH_TOL * np.maximum(1.0, np.abs(np.where(np.isfinite(glo), glo, 0.0)))
        tol_hi = PATH_TOL * np.maximum(1.0, np.abs(np.where(np.isfinite(ghi), ghi, 0.0)))
        feasible &= np.all((g >= glo - tol_lo) & (g <= ghi + tol_hi), axis=0)
    feasible &= np.all(np.isfinite(U), axis=0)
    return StepCandidates(U=U, D=D, feasible=feasible, spacing=spacing)


def evaluate_candidates(problem, k, X, cand: StepCandidates):
    """One step of the model under every candidate: ``(x_next (nx, P, C), cost (P, C), fuel (P, C))``,
    by the model's RK4 step (:attr:`ModelFunctions.substeps` substeps), infeasible candidates
    ``inf`` in cost."""
    fn = problem.functions
    X = np.asarray(X, dtype=float).reshape(fn.nx, -1)
    P, C = cand.feasible.shape
    Xc = np.broadcast_to(X[:, :, None], (fn.nx, P, C))
    w = _signals(problem, k, P)[:, :, None]
    h = problem.h_s[k] if np.ndim(k) == 0 else problem.h_s[np.asarray(k, dtype=int)][:, None]
    xn, cost, fuel = fn.numpy("rk4")(Xc, cand.U, cand.D, w, np.broadcast_to(h, (P, C))[None])
    xn = np.broadcast_to(xn, (fn.nx, P, C))
    cost = np.where(cand.feasible, np.broadcast_to(cost[0], (P, C)), np.inf)
    fuel = np.broadcast_to(fuel[0], (P, C))
    cost = np.where(np.isfinite(cost) & np.all(np.isfinite(xn), axis=0), cost, np.inf)
    return xn, cost, fuel
