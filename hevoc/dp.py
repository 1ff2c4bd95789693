"""Deterministic dynamic programming over an SOE grid (seed 4.7, eqs. 4.65-4.71).

The recursion
    V_N(zeta) = phi(zeta)   (free final SOE)
    V_k(zeta) = min_u  c_k(zeta, u) + V_{k+1}(zeta + d_k(zeta, u))
runs backwards on a uniform grid of ``grid_soe`` SOE points spanning exactly
``[zeta_min, zeta_max]``, with ``V_{k+1}`` interpolated linearly between grid points.
The arc ``(d_k, c_k)`` -- SOE increment and running cost over step ``k`` -- is one
RK4 step of the problem's CasADi model (``Problem.functions()["rk4_step"]``, the same
Functions the collocation uses). The candidate controls of step ``k`` are
``grid_control`` points spanning that step's admissible interval (4.59), both bounds
included, so every candidate is admissible and the resolution adapts to the step.

Arcs whose increment and cost do not depend on the SOE (a constant V_oc) are
evaluated once per control and step (``grid_control`` evaluations, not
``grid_soe x grid_control``): the "separable" path. Otherwise they are evaluated on
the whole grid each step: in numpy, or, for large problems, by the model compiled into
the numba loop (:func:`hevoc.numeric.compiled_scalar`, straight-line code generated from
the same SX Functions).

Fixed final SOE without boundary bias: the last step is an *exact landing*. From every
grid state the control that ends exactly on ``zeta(t0)`` is found by inverting the
(monotone) SOE increment on a fine control grid, so ``V_{N-1}`` is exact where the
target is reachable and infeasible elsewhere; no interpolation against infinite
cells enters near the target (the bias DPM's boundary-line and DynaProg's level-set
methods address). Infeasible states and arcs carry ``BIG`` (1e30), never NaN or Inf,
and an interpolation next to an infeasible node is itself infeasible (conservative).

Forward pass on the continuous model: from ``zeta(t0)`` each step evaluates every
candidate control at the *actual* state (no snapping to the grid), picks the best
against the stored ``V_{k+1}``, refines it on a local grid between its neighbours,
and integrates the model (RK4). The co-state estimate is ``lambda = dV_k/dzeta`` at the
trajectory's state, from the stored cost-to-go (central differences on the grid,
interpolated). Memory: the cost-to-go of every step, ``(N + 1) x grid_soe`` floats,
plus one chunk of arcs; the solution reports both and the process's peak RSS.
"""

from __future__ import annotations

import resource
import sys
import time
import warnings

import casadi as ca
import numpy as np

from .candidates import BRAKE_POINTS, control_candidates
from .errors import SolverError
from .problem import row
from .solution import build_solution
from .options import DPOptions, takes
from .settings import settings

__all__ = ["solve_dp"]

#: steps per chunk of arcs evaluated at once (bounds the memory of the backward pass)
_CHUNK_STEPS = 2000
_LANDING_POINTS = 4001
# the state-dependent path compiles the model above hevoc.settings.dp_compile_above arc evaluations
_REFINE_POINTS = 17
#: relative spread of the cost-to-go's slopes around a state above which the co-state is a kink
_KINK = 0.02


class _Progress:
    """A one-line progress report on stderr for long horizons."""

    def __init__(self, total: int, label: str, quiet: bool):
        self.total, self.label = total, label
        self.on = not quiet and total >= 2000
        self.next = 0.0
        self.t0 = time.perf_counter()

    def update(self, done: int) -> None:
        if not self.on:
            return
        frac = done / self.total
        if frac >= self.next or done == self.total:
            el = time.perf_counter() - self.t0
            sys.stderr.write(f"\r  {self.label}: {100 * frac:5.1f}%  ({el:.1f} s)")
            if done == self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()
            self.next = frac + 0.05


def _arcs(problem, z, u, steps):
    """SOE increment and running cost (cost units) of the arcs, from the problem's CasADi
    ``arc_increment`` Function evaluated on numpy arrays.

    ``z``, ``u``: arrays of equal shape (..., flattened internally), ``steps``: the step
    index of each element. Non-finite results are returned as NaN for the caller to mark.
    """
    shape = z.shape
    z = z.ravel()
    u = u.ravel()
    steps = np.broadcast_to(steps, shape).ravel()
    bus = problem.P_req_W[steps] + problem.brake_W(u, steps)
    f = problem.numpy("arc_increment")
    d, c, _ = f(z, u, bus, problem.t_s[steps], problem.h_s[steps], problem.exogenous()[:, steps])
    return np.broadcast_to(d, z.shape).reshape(shape), np.broadcast_to(c, z.shape).reshape(shape)


def _compiled_general_step(problem):
    """The backward step of the state-dependent path with the model compiled into the loop."""
    from . import _dp_kernels as K
    from .numeric import compiled_scalar

    f = problem.functions()
    arc = compiled_scalar(f["arc_increment"])
    bounds = compiled_scalar(f["power_bounds"])
    return K.make_general_backward(arc, bounds, bool(problem.soe_dependent_bounds))


#: power points of the increment table of the tabulated path (linear interpolation in the power
#: between them: an error below 1e-9 in SOE for a 2 MJ ultracapacitor at 100 W spacing)
_TABLE_POWER_POINTS = 4001


def _soften(Vk, zg, big):
    """Replace infeasible nodes by a steep linear penalty from the nearest feasible node.

    On a grid, a feasible set whose edge falls between two nodes loses a node each time an
    arc shifts it by a fraction of a cell, if an interpolation next to an infeasible node is
    infeasible; over a long cycle the feasible band erodes away. Instead the infeasible nodes
    carry ``V_edge + kappa |zeta - zeta_edge|``, with ``kappa`` ten times the steepest slope of
    the feasible cost-to-go: entering that region costs ten times more than any SOE is worth,
    so trajectories avoid it, while the bias of the one cell at the edge stays small;
    interpolation stays defined, and the forward pass still refuses arcs that leave the SOE
    bounds. Returns the mask of penalised nodes (excluded from the co-state estimate).
    """
    bad = Vk >= big / 2
    if not bad.any():
        return bad
    good = np.flatnonzero(~bad)
    if good.size == 0:
        return bad
    dzg = zg[1] - zg[0]
    adjacent = np.flatnonzero(np.diff(good) == 1)
    slope = np.abs(np.diff(Vk[good])[adjacent]) / dzg if adjacent.size else np.zeros(1)
    spread = float(Vk[good].max() - Vk[good].min())
    kappa = 10.0 * max(float(slope.max()), spread / (zg[-1] - zg[0]), 1.0)
    pos = np.searchsorted(good, np.arange(Vk.size))
    left = good[np.clip(pos - 1, 0, good.size - 1)]
    right = good[np.clip(pos, 0, good.size - 1)]
    nearest = np.where(np.abs(zg - zg[left]) <= np.abs(zg - zg[right]), left, right)
    Vk[bad] = Vk[nearest[bad]] + kappa * np.abs(zg[bad] - zg[nearest[bad]])
    return bad


def _mark(d, c, big):
    bad = ~(np.isfinite(d) & np.isfinite(c))
    if bad.any():
        d = np.where(bad, 0.0, d)
        c = np.where(bad, big, c)
    return d, c


@takes(DPOptions)
def solve_dp(problem, *, grid_soe: int = 601, grid_control: int = 201, quiet: bool = True):
    """Solve ``problem`` by dynamic programming on an SOE grid.

    Parameters
    ----------
    problem : hevoc.Problem
    grid_soe : int
        SOE grid points spanning ``[zeta_min, zeta_max]`` (>= 3).
    grid_control : int
        Candidate controls per step, spanning the step's admissible interval (>= 2).
    quiet : bool
        No progress report on stderr (reports appear for horizons of 2000 steps or more).

    Returns
    -------
    Solution
        ``method="dp"``; fuel and cost re-evaluated on the continuous model from the forward
        pass; ``lambda_g`` = dV/dzeta along the trajectory; figures ``grid_soe``,
        ``grid_control``, ``arc_evaluations``, ``arcs_per_s``, ``memory_value_function_MB``,
        ``peak_rss_MB``, ``separable``.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> sol = hevoc.solve(p, method="dp")
    >>> round(sol.fuel_g, 0), round(sol.zeta_final, 6)
    (845.0, 0.35)
    """
    from . import _dp_kernels as K

    t0 = time.perf_counter()
    nz, M = int(grid_soe), int(grid_control)  # validated by DPOptions
    K.warm_up()
    N = problem.n_steps
    BIG = K.BIG
    z0g, z1g = problem.zeta_min, problem.zeta_max
    zg = np.linspace(z0g, z1g, nz)
    dz = (z1g - z0g) / (nz - 1)
    fixed = problem.formulation.final_soe == "fixed"
    target = problem.zeta_initial
    separable = problem.structure.arcs_separable and not problem.soe_dependent_bounds
    V = np.empty((N + 1, nz))
    soft = np.zeros((N + 1, nz), dtype=bool)  # penalised (infeasible) nodes, see _soften
    arc_count = 0

    if problem.soe_dependent_bounds:
        lo_z, hi_z = (np.asarray(v).ravel() for v in problem.mapped("power_bounds", nz)(row(zg)))

    def general_arcs(k, U):
        """(nz, M) increments and costs at every grid state, SOE-dependent limits applied."""
        Z = np.repeat(zg[:, None], U.size, axis=1)
        UU = np.repeat(U[None, :], nz, axis=0)
        d, c = _arcs(problem, Z, UU, np.full(Z.shape, k))
        if problem.soe_dependent_bounds:
            zn = np.clip(Z + d, z0g, z1g)
            lo_n = np.interp(zn, zg, lo_z)
            hi_n = np.interp(zn, zg, hi_z)
            ok = (UU >= np.maximum(lo_z[:, None], lo_n) - 1e-6) & (UU <= np.minimum(hi_z[:, None], hi_n) + 1e-6)
            c = np.where(ok, c, BIG)
        return _mark(d, c, BIG)

    # -- terminal cost-to-go --------------------------------------------------------------
    last = N - 1
    if fixed:
        V[N] = BIG
        V[N][np.argmin(np.abs(zg - target))] = 0.0
        # exact landing from every grid state: invert the monotone SOE increment of the last step
        Uf = np.linspace(problem.P_lo_W[last], problem.P_hi_W[last], _LANDING_POINTS)
        Uf = np.union1d(Uf, np.linspace(problem.P_lo_W[last], problem.P_hi_nobrake_W[last], _LANDING_POINTS))
        if separable:
            d, c = _arcs(problem, np.full(Uf.size, target), Uf, np.full(Uf.size, last))
            d, c = _mark(d, c, BIG)
            arc_count += Uf.size
            good = c < BIG / 2
            d, c = d[good], c[good]
            need = target - zg
            order = np.argsort(d)
            ok = (need >= d.min() - 1e-15) & (need <= d.max() + 1e-15)
            V[last] = np.where(ok, np.interp(need, d[order], c[order]), BIG)
        else:
            d, c = general_arcs(last, np.linspace(problem.P_lo_W[last], problem.P_hi_W[last], 4 * M))
            arc_count += d.size
            V[last] = BIG
            for i in range(nz):
                good = c[i] < BIG / 2
                if good.sum() >= 2:
                    di, ci = d[i][good], c[i][good]
                    order = np.argsort(di)
                    need = target - zg[i]
                    if di.min() - 1e-15 <= need <= di.max() + 1e-15:
                        V[last, i] = np.interp(need, di[order], ci[order])
        soft[last] = _soften(V[last], zg, BIG)
        soft[N] = True
        soft[N][np.argmin(np.abs(zg - target))] = False
        k_end = last
    else:
        V[N] = np.asarray(problem.mapped("terminal", nz)(row(zg))).ravel()
        V[N] = np.where(np.isfinite(V[N]), V[N], BIG)
        soft[N] = _soften(V[N], zg, BIG)
        k_end = N

    # -- backward recursion ---------------------------------------------------------------
    prog = _Progress(k_end, "DP backward", quiet)
    compiled_step = None
    # state-dependent arcs: numpy on whole (grid x controls) arrays, or, for large problems where
    # the compilation (a few seconds per model) pays off, the model compiled into the loop
    tabulated = not separable and problem.structure.arcs_tabulable
    use_compiled = not separable and not tabulated and nz * (M + 5) * N > settings.dp_compile_above
    out = np.empty(nz)
    if tabulated:
        from .numeric import compiled_scalar

        arc_c = compiled_scalar(problem.functions()["arc_increment"])
        P_table = np.linspace(float(problem.P_lo_W.min()), float(problem.P_hi_W.max()), _TABLE_POWER_POINTS)
        dP = P_table[1] - P_table[0]
        D = np.empty((nz, P_table.size))
        K.make_table_builder(arc_c)(zg, P_table, float(problem.h_s[0]), np.zeros(problem.exogenous().shape[0]), D)
        arc_count += D.size
        if problem.soe_dependent_bounds:
            lo_t, hi_t = np.ascontiguousarray(lo_z, dtype=float), np.ascontiguousarray(hi_z, dtype=float)
            lo_s, hi_s = np.empty(nz), np.empty(nz)
            K.safe_limits(D, z0g, dz, lo_t, hi_t, lo_s, hi_s)
        else:
            lo_t = hi_t = lo_s = hi_s = np.zeros(nz)
    k1 = k_end
    while k1 > 0:
        k0 = max(0, k1 - _CHUNK_STEPS)
        U = control_candidates(problem, M, k0, k1)
        if separable:
            steps = np.repeat(np.arange(k0, k1)[:, None], U.shape[1], axis=1)
            d, c = _arcs(problem, np.full(U.shape, target), U, steps)
            d, c = _mark(d, c, BIG)
            arc_count += d.size
            for k in range(k1 - 1, k0 - 1, -1):
                K.backward_separable(V[k + 1], z0g, dz, d[k - k0], c[k - k0], out)
                V[k] = out
                soft[k] = _soften(V[k], zg, BIG)
                prog.update(k_end - k)
        elif tabulated:
            steps = np.repeat(np.arange(k0, k1)[:, None], U.shape[1], axis=1)
            _, c = _arcs(problem, np.full(U.shape, target), U, steps)
            c = np.where(np.isfinite(c), c, BIG)
            for k in range(k1 - 1, k0 - 1, -1):
                K.backward_table(V[k + 1], z0g, dz, np.ascontiguousarray(U[k - k0]), np.ascontiguousarray(c[k - k0]),
                                 D, P_table[0], dP, lo_t, hi_t, lo_s, hi_s, bool(problem.soe_dependent_bounds), out)
                arc_count += nz * U.shape[1]
                V[k] = out
                soft[k] = _soften(V[k], zg, BIG)
                prog.update(k_end - k)
        elif use_compiled:
            if compiled_step is None:
                compiled_step = _compiled_general_step(problem)
            exo = np.ascontiguousarray(problem.exogenous().T)
            for k in range(k1 - 1, k0 - 1, -1):
                Uk = np.ascontiguousarray(U[k - k0])
                bus = problem.P_req_W[k] + problem.brake_W(Uk, k)
                compiled_step(V[k + 1], z0g, dz, Uk, bus, problem.t_s[k], problem.h_s[k],
                              exo[k], out)
                arc_count += nz * Uk.size
                V[k] = out
                soft[k] = _soften(V[k], zg, BIG)
                prog.update(k_end - k)
        else:
            for k in range(k1 - 1, k0 - 1, -1):
                d, c = general_arcs(k, U[k - k0])
                arc_count += d.size
                K.backward_general(V[k + 1], z0g, dz, d, c, out)
                V[k] = out
                soft[k] = _soften(V[k], zg, BIG)
                prog.update(k_end - k)
        k1 = k0
    t_back = time.perf_counter()

    v0 = K.value_at(V[0], z0g, dz, problem.zeta_initial)
    if v0 >= BIG / 2 or K.value_at(soft[0].astype(np.float64), z0g, dz, problem.zeta_initial) > 0.5:
        raise SolverError(
            f"dynamic programming found no feasible trajectory from zeta0 = {problem.zeta_initial} "
            f"on the {nz}-point SOE grid (the cost-to-go is infeasible there); refine grid_soe or "
            "check the SOE bounds and the final-SOE target",
            status="infeasible_on_grid",
        )

    # -- forward pass on the continuous model ------------------------------------------------
    prog = _Progress(N, "DP forward", quiet)
    zeta = np.empty(N + 1)
    P = np.empty(N)
    zeta[0] = problem.zeta_initial
    n_free = last if fixed else N  # steps chosen against the cost-to-go
    if separable:
        # the arcs do not depend on the state: choose along whole chunks in compiled code,
        # then again among the candidates plus a local refinement around each first choice
        for k0 in range(0, n_free, _CHUNK_STEPS):
            k1 = min(n_free, k0 + _CHUNK_STEPS)
            U = control_candidates(problem, M, k0, k1)
            steps = np.repeat(np.arange(k0, k1)[:, None], U.shape[1], axis=1)
            d, c = _mark(*_arcs(problem, np.full(U.shape, target), U, steps), BIG)
            m = np.empty(k1 - k0, dtype=np.int64)
            zs = np.empty(k1 - k0)
            fail = K.forward_separable(V, k0, z0g, dz, zeta[k0], d, c, m, zs)
            if fail < 0:
                rows = np.arange(k1 - k0)
                a_ = U[rows, np.maximum(m - 1, 0)]
                b_ = U[rows, np.minimum(m + 1, U.shape[1] - 1)]
                Ur = a_[:, None] + (b_ - a_)[:, None] * np.linspace(0.0, 1.0, _REFINE_POINTS)[None, :]
                stepsr = np.repeat(np.arange(k0, k1)[:, None], _REFINE_POINTS, axis=1)
                dr, cr = _mark(*_arcs(problem, np.full(Ur.shape, target), Ur, stepsr), BIG)
                U = np.hstack([U, Ur])
                d, c = np.hstack([d, dr]), np.hstack([c, cr])
                arc_count += Ur.size
                fail = K.forward_separable(V, k0, z0g, dz, zeta[k0], d, c, m, zs)
            if fail >= 0:
                raise SolverError(
                    f"dynamic programming: no feasible control at step {fail} (t = {problem.t_s[fail]:g} s) "
                    f"on the forward pass; the SOE grid is too coarse for this problem (grid_soe={nz})",
                    status="infeasible_forward",
                )
            arc_count += k1 - k0
            P[k0:k1] = U[np.arange(k1 - k0), m]
            zeta[k0 + 1:k1 + 1] = zs
            prog.update(k1)
    elif tabulated or use_compiled:
        from .numeric import compiled_scalar

        fwd = K.make_general_forward(compiled_scalar(problem.functions()["arc_increment"]),
                                     compiled_scalar(problem.functions()["power_bounds"]),
                                     bool(problem.soe_dependent_bounds))
        exo_all = np.ascontiguousarray(problem.exogenous().T)
        gmin = float(problem.model.genset.power_min_W)
        for k0 in range(0, n_free, _CHUNK_STEPS):
            k1 = min(n_free, k0 + _CHUNK_STEPS)
            U = np.ascontiguousarray(control_candidates(problem, M, k0, k1))
            sl = slice(k0, k1)
            us = np.empty(k1 - k0)
            zs = np.empty(k1 - k0)
            fail = fwd(V, k0, z0g, dz, zeta[k0], U, problem.P_req_W[sl], problem.P_brake_fixed_W[sl],
                       problem.P_bus_W[sl], problem.brake_max_W[sl], gmin, problem.t_s[sl], problem.h_s[sl],
                       exo_all[sl], _REFINE_POINTS, z0g, z1g, us, zs)
            if fail >= 0:
                raise SolverError(
                    f"dynamic programming: no feasible control at step {fail} (t = {problem.t_s[fail]:g} s) "
                    f"on the forward pass; the SOE grid is too coarse for this problem (grid_soe={nz})",
                    status="infeasible_forward",
                )
            arc_count += (k1 - k0) * (U.shape[1] + _REFINE_POINTS + 1)
            P[sl] = us
            zeta[k0 + 1:k1 + 1] = zs
            prog.update(k1)
    else:
        step_fn = problem.mapped("rk4_step", 1)
        for k in range(n_free):
            zk = zeta[k]
            U = control_candidates(problem, M, k, k + 1)[0]
            d, c = _mark(*_arcs(problem, np.full(U.size, zk), U, np.full(U.size, k)), BIG)
            m, best = K.choose(V[k + 1], z0g, dz, zk, d, c)
            if m < 0:
                raise SolverError(
                    f"dynamic programming: no feasible control at step {k} (t = {problem.t_s[k]:g} s) "
                    f"from zeta = {zk:.6f}; the SOE grid is too coarse for this problem (grid_soe={nz})",
                    status="infeasible_forward",
                )
            a_, b_ = U[max(m - 1, 0)], U[min(m + 1, U.size - 1)]
            Ur = np.linspace(a_, b_, _REFINE_POINTS)
            dr, cr = _mark(*_arcs(problem, np.full(Ur.size, zk), Ur, np.full(Ur.size, k)), BIG)
            mr, best_r = K.choose(V[k + 1], z0g, dz, zk, dr, cr)
            P[k] = Ur[mr] if (mr >= 0 and best_r <= best) else U[m]
            arc_count += U.size + _REFINE_POINTS
            zn, _, _ = step_fn(zk, P[k], problem.P_bus_W[k] + _brake(problem, k, P[k]), problem.t_s[k],
                               problem.h_s[k], problem.exogenous()[:, k])
            zeta[k + 1] = float(zn)
            prog.update(k + 1)
    if fixed:
        P[last] = _land(problem, zeta[last], target, last)
        zn, _, _ = problem.mapped("rk4_step", 1)(
            zeta[last], P[last], problem.P_bus_W[last] + _brake(problem, last, P[last]),
            problem.t_s[last], problem.h_s[last], problem.exogenous()[:, last])
        zeta[N] = float(zn)
    t_fwd = time.perf_counter()

    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # nanmean of an all-NaN pair: handled below
        lam, unresolved = _costate(problem, V, soft, zg, dz, zeta, BIG)
    # the co-state is resolved where the two cells around the state are free of penalties
    cell = np.clip(np.floor((zeta - z0g) / dz).astype(int), 0, nz - 2)
    resolved = np.ones(N + 1, dtype=bool)
    for off in (-1, 0, 1, 2):
        idx = np.clip(cell + off, 0, nz - 1)
        inside = (cell + off >= 0) & (cell + off <= nz - 1)
        resolved &= inside & ~soft[np.arange(N + 1), idx]
    resolved &= ~unresolved
    # before a fixed final SOE, the closing stretch with the control on a bound to the end has a
    # cost-to-go with a kink along the trajectory: the co-state is not identified there
    if fixed:
        span = np.maximum(problem.P_hi_W - problem.P_lo_W, 1.0)
        on_bound = (np.minimum(P - problem.P_lo_W, problem.P_hi_W - P) <= 1e-3 * span)
        on_bound[last] = True
        free_steps = np.flatnonzero(~on_bound)
        tail = free_steps[-1] + 1 if free_steps.size else 0
        resolved[tail + 1:] = False
    grams = problem.formulation.grams_per_unit(problem)
    brake = problem.brake_W(P)
    v_mb = V.nbytes / 2**20
    extra = {
        "grid_soe": nz,
        "grid_control": M,
        "separable": bool(separable),
        "arc_path": "separable" if separable else ("tabulated" if tabulated else ("compiled" if use_compiled else "numpy")),
        "arc_evaluations": int(arc_count),
        "backward_s": t_back - t0,
        "forward_s": t_fwd - t_back,
        "arcs_per_s": float(arc_count / max(t_fwd - t0, 1e-12)),
        "interpolations": int(k_end) * nz * (M + BRAKE_POINTS - 1),  # candidates incl. the braking ones
        "memory_value_function_MB": v_mb + soft.nbytes / 2**20,
        "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "cost_to_go_g": float(v0) * grams,
    }
    return build_solution(
        problem,
        "dp",
        zeta,
        P,
        lam * grams,
        P_brake_W=brake,
        lambda_resolved=resolved,
        status="optimal_on_grid",
        success=True,
        iterations=0,
        transcription_s=0.0,
        solve_s=t_fwd - t0,
        extra=extra,
    )


def _brake(problem, k, P):
    """Friction-brake power on step k beyond the fixed part, for storage power P."""
    return float(problem.brake_W(P, k) - problem.P_brake_fixed_W[k])


def _land(problem, z, target, k):
    """The control of step k that ends exactly on ``target`` from ``z`` (bisection on the model)."""
    lo, hi = problem.P_lo_W[k], problem.P_hi_W[k]
    f = problem.mapped("rk4_step", 1)

    def end(P):
        zn, _, _ = f(z, P, problem.P_bus_W[k] + _brake(problem, k, P), problem.t_s[k], problem.h_s[k],
                     problem.exogenous()[:, k])
        return float(zn)

    e_lo, e_hi = end(lo), end(hi)  # the SOE falls as P rises: e_lo >= e_hi
    if not e_hi - 1e-12 <= target <= e_lo + 1e-12:
        raise SolverError(
            f"dynamic programming: the final SOE target {target} is out of reach in the last step "
            f"from zeta = {z:.6f} (reachable [{e_hi:.6f}, {e_lo:.6f}]); refine grid_soe",
            status="infeasible_landing",
        )
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if end(mid) > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _costate(problem, V, soft, zg, dz, zeta, BIG):
    """dV_k/dzeta at the trajectory's states (cost units), from the stored cost-to-go.

    Only the nodes around each state are read (memory O(N), not O(N x grid)): node slopes by
    central differences where both neighbours are feasible and unpenalised, one-sided otherwise,
    linearly interpolated to the state.
    """
    N = problem.n_steps
    nz = zg.size
    rows = np.arange(N + 1)
    cell = np.clip(np.floor((zeta - zg[0]) / dz).astype(int), 0, nz - 2)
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
    # unresolved (the caller's lambda_resolved); so does one where the three cell slopes around
    # the state differ by more than 2 %: the cost-to-go has a kink there (e.g. a small storage that
    # the next braking fills whatever its SOE), its derivative is set-valued and no single co-state
    # is identified by it
    bad = ~np.isfinite(lam)
    with np.errstate(invalid="ignore"):
        spread = (np.nanmax(diff, axis=1) - np.nanmin(diff, axis=1)) / np.maximum(np.nanmax(np.abs(diff), axis=1), 1e-300)
    kink = np.isfinite(spread) & (spread > _KINK)
    kink[N] = False
    if bad.any():
        idx = np.flatnonzero(~bad)
        if idx.size == 0:
            raise SolverError("dynamic programming: the cost-to-go has no finite slope along the "
                              "trajectory; refine grid_soe", status="no_costate")
        lam[bad] = np.interp(np.flatnonzero(bad), idx, lam[idx])
    return lam, bad | kink
