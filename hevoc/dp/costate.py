"""The co-state estimate of the one-state dynamic programme: ``lambda = dV_k/dzeta`` along the
trajectory, from the stored cost-to-go, and where it is resolved."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np

from ..errors import SolverError
from .loops import BIG

__all__ = ["costate", "KINK"]

#: relative spread of the cost-to-go's slopes around a state above which the co-state is a kink
KINK = 0.02


def costate(problem, V, soft, grid, zeta, P):
    """The co-state ``dV_k/dzeta`` at the trajectory's states (cost units) and its
    ``lambda_resolved`` mask.

    Parameters
    ----------
    problem : hevoc.Problem
    V, soft : ndarray, shape (N + 1, grid.n)
        The cost-to-go and its penalised nodes (:meth:`Grid.soften <hevoc.dp.grid.Grid.soften>`).
    grid : hevoc.dp.grid.Grid
    zeta : ndarray (N + 1)
        The trajectory's states.
    P : ndarray (N)
        Its controls.

    Returns
    -------
    lam : ndarray (N + 1)
    resolved : ndarray of bool (N + 1)
        The two cells around the state are free of penalties, the slope is defined and not a
        kink, and (fixed final SOE) the step is before the closing stretch with the control on a
        bound to the end.
    """
    N, nz = problem.n_steps, grid.n
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # nanmean of an all-NaN pair: handled below
        lam, unresolved = _slopes(problem, V, soft, grid, zeta)
    # the co-state is resolved where the two cells around the state are free of penalties
    cell = grid.cells(zeta)
    resolved = np.ones(N + 1, dtype=bool)
    for off in (-1, 0, 1, 2):
        idx = np.clip(cell + off, 0, nz - 1)
        inside = (cell + off >= 0) & (cell + off <= nz - 1)
        resolved &= inside & ~soft[np.arange(N + 1), idx]
    resolved &= ~unresolved
    # before a fixed final SOE, the closing stretch with the control on a bound to the end has a
    # cost-to-go with a kink along the trajectory: the co-state is not identified there
    if problem.formulation.final_soe == "fixed":
        span = np.maximum(problem.P_hi_W - problem.P_lo_W, 1.0)
        on_bound = (np.minimum(P - problem.P_lo_W, problem.P_hi_W - P) <= 1e-3 * span)
        on_bound[N - 1] = True
        free_steps = np.flatnonzero(~on_bound)
        tail = free_steps[-1] + 1 if free_steps.size else 0
        resolved[tail + 1:] = False
    return lam, resolved


def _slopes(problem, V, soft, grid, zeta):
    """dV_k/dzeta at the trajectory's states, and the states where it is not resolved.

    Only the nodes around each state are read (memory O(N), not O(N x grid)): node slopes by
    central differences where both neighbours are feasible and unpenalised, one-sided otherwise,
    linearly interpolated to the state.
    """
    N = problem.n_steps
    zg, dz, nz = grid.nodes, grid.step, grid.n
    rows = np.arange(N + 1)
    cell = grid.cells(zeta)
    idx = np.clip(cell[:, None] + np.arange(-1, 3)[None, :], 0, nz - 1)  # nodes j-1 .. j+2
    vals = V[rows[:, None], idx]
    good = (vals < BIG / 2) & ~soft[rows[:, None], idx]
    inside = (cell[:, None] + np.arange(-1, 3)[None, :] >= 0) & (cell[:, None] + np.arange(-1, 3)[None, :] <= nz - 1)
    good &= inside
    diff = np.where(good[:, 1:] & good[:, :-1], (vals[:, 1:] - vals[:, :-1]) / dz, np.nan)  # 3 cell slopes
    # node slopes at j and j+1: mean of the adjacent cell slopes that exist
    s_j = np.nanmean(diff[:, 0:2], axis=1)
    s_j1 = np.nanmean(diff[:, 1:3], axis=1)
    w = np.clip((zeta - zg[cell]) / dz, 0.0, 1.0)
    lam = np.where(np.isfinite(s_j) & np.isfinite(s_j1), (1 - w) * s_j + w * s_j1,
                   np.where(np.isfinite(s_j), s_j, s_j1))
    if problem.formulation.final_soe == "free":
        zf = ca.SX.sym("zf")
        g = ca.Function("dphi", [zf], [ca.gradient(problem.functions()["terminal"](zf), zf)])
        lam[N] = float(g(zeta[N]))
    else:
        lam[N] = lam[N - 1]
    # a step whose cost-to-go has no usable slope takes its neighbours' value and is marked
    # unresolved; so does one where the three cell slopes around the state differ by more than
    # 2 %: the cost-to-go has a kink there (e.g. a small storage that the next braking fills
    # whatever its SOE), its derivative is set-valued and no single co-state is identified by it
    bad = ~np.isfinite(lam)
    with np.errstate(invalid="ignore"):
        top = np.maximum(np.nanmax(np.abs(diff), axis=1), 1e-300)
        spread = (np.nanmax(diff, axis=1) - np.nanmin(diff, axis=1)) / top
    kink = np.isfinite(spread) & (spread > KINK)
    kink[N] = False
    if bad.any():
        idx = np.flatnonzero(~bad)
        if idx.size == 0:
            raise SolverError("dynamic programming: the cost-to-go has no finite slope along the "
                              "trajectory; refine grid_soe", status="no_costate")
        lam[bad] = np.interp(np.flatnonzero(bad), idx, lam[idx])
    return lam, bad | kink
