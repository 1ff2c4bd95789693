"""A lower bound of a discrete-time OCP *as stated* by Lagrangian duality of its dynamics (issue 16).

The relaxation of :mod:`hevoc.ocp.relaxation` is an NLP on a smooth twin of the model: its optimum
bounds the twin's problem (and only if it is global). This module bounds the problem itself, on its
own (published, piecewise-linear) model, with no smoothing and no convexity assumption.

Write the problem as: minimise ``sum_k C_k(x_k, u_k)`` over the states ``x_1..x_N`` and the
controls (continuous and discrete) ``u_k``, subject to ``x_{k+1} = x_k + Delta_k(x_k, u_k)`` (the
model's own step, :meth:`hevoc.ocp.model.ModelFunctions.rk4_increment`), ``x_0`` given, ``x_k``
within its bounds, ``x_N`` within the final condition and ``u_k`` within the path constraints
at ``x_k``. Price each step's dynamics with a multiplier ``mu_{k+1}``:

    L(x, u; mu) = sum_k C_k + sum_k mu_{k+1} (x_{k+1} - x_k - Delta_k)
                = -mu_1 x_0 + sum_k phi_k(x_k, u_k) + mu_N x_N,
    phi_k = C_k(x_k, u_k) - mu_{k+1} Delta_k(x_k, u_k) + [k >= 1] (mu_k - mu_{k+1}) x_k.

On every feasible point ``L`` is the cost, and ``L >= g(mu) = -mu_1 x_0 + sum_k min phi_k +
min_{x_N} mu_N x_N`` (each minimum over that step's own admissible set, the steps apart). So
``g(mu)`` is at most the optimum, for **every** ``mu`` (weak duality: no convexity, no optimality of
any solver needed). The best ``mu`` is found by a linear programme: ``max_mu g(mu)`` is the dual of
the LP over convex weights of each step's points ``(x, u)`` (the problem with every step's choices
convexified), solved by HiGHS (CasADi's ``conic`` plugin); only each step's lower convex hull of
``(Delta, C)`` at each state enters it (a linear functional is least at a hull vertex), computed
here in one compiled pass over the candidates.

What it bounds exactly: each step's minimum of ``phi_k`` is taken over a grid: the states of
``state_points`` values between the state bounds (the initial state among them) and, per
combination of the discrete controls, ``split_points`` values of the continuous control between
its bounds plus the one-sided limit at the upper bound (a model may jump there: the P2 counts the
engine inertia at every split but 1). ``lower_bound_g`` is ``g(mu)`` with those grid minima. The
exact ``g(mu)`` takes the minima over the continuous state and control, so it lies below by each
step's grid error of its minimum (the trajectories themselves are not gridded: only each step's
inner minimum). That last step is measured, not certified: :func:`dual_bound` run on finer grids
(``bench/bench_p2_dual_bound.py``) shows how far ``g`` moves.
"""

from __future__ import annotations

import dataclasses
import time

import casadi as ca
import numpy as np

from ..errors import ParameterError, SolverError
from .._numba_cache import njit
from ..numeric import array_function
from .candidates import PATH_TOL
from .tables import StateSplit

__all__ = ["dual_bound", "DualBound", "step_hulls", "dual_value", "DUAL_STATUS", "SPLIT_POINTS", "STATE_POINTS"]

#: default values of the continuous control per discrete combination and step (the data's split
#: grid, -1:0.1:1, forty times finer). The grid's error of each step's minimum is first order in the
#: spacing (the published maps are piecewise linear, the limits cut between grid points): on the UDDS
#: cs the bound moves by -0.054 g from 201 to 401 values and -0.021 g from 401 to 801 (at 201 it lies
#: 0.017 g above ECMS's solution, at 801 0.058 g below it; bench/bench_p2_dual_bound.py)
SPLIT_POINTS = 801
#: default states per step (0.4:0.01:0.7 for the P2's SOC bounds; the initial state added: 61 states
#: move the UDDS cs bound by less than 1e-4 g)
STATE_POINTS = 31
#: the one-sided limit at the continuous control's upper bound, as a fraction of its range below it
LIMIT_OFFSET = 1e-9
#: most hull vertices kept per step and state (a step's lower hull of (Delta, C) has a few dozen)
MAX_VERTICES = 256
DUAL_STATUS = ("a Lagrangian dual bound of the problem as stated (its own model): at or below every integer "
               "solution by weak duality, for any multipliers; each step's inner minimum is taken on a grid of "
               "states and controls, whose error between grid points is measured by refining it, not certified")


def _fused(problem):
    """``F(z) -> [Delta (nx), cost, g (ng)]`` of one packed input ``z = [x, u, d, w, h]``."""
    fn = problem.functions
    nx, nu, nd, nw = fn.nx, fn.nu, fn.nd, fn.nw
    z = ca.SX.sym("z", nx + nu + nd + nw + 1)
    x, u = z[:nx], z[nx:nx + nu]
    d, w, h = z[nx + nu:nx + nu + nd], z[nx + nu + nd:nx + nu + nd + nw], z[-1]
    dx, cost, _ = fn.rk4_increment(x, u, d, w, h)
    g = fn.path(x, u, d, w)
    outs = [dx[i] for i in range(nx)] + [cost] + [g[i] for i in range(g.numel())]
    return ca.Function("dual_step", [z], outs)


def _candidates(problem, split_points: int):
    """``(U, D)`` per step: ``U (n, C)`` the continuous control, ``D (nd, C)`` the discrete values
    (the same for every step), and ``valid (n, C)`` (a duplicate of a fixed control is not)."""
    fn, n = problem.functions, problem.n_steps
    modes = problem.model.discrete_combinations()
    s = np.linspace(0.0, 1.0, int(split_points))
    per = s.size + 1
    C = modes.shape[0] * per
    U = np.empty((n, C))
    valid = np.ones((n, C), dtype=bool)
    D = np.repeat(modes.T, per, axis=1)
    X0 = np.repeat(problem.x0[:, None], n, axis=1)
    for m in range(modes.shape[0]):
        Dm = np.repeat(modes[m][:, None], n, axis=1)
        lo, hi = (np.broadcast_to(np.asarray(b, dtype=float)[0], (n,)) for b in
                  fn.numpy("control_bounds")(X0, Dm, problem.W))
        span = hi - lo
        cols = slice(m * per, (m + 1) * per)
        U[:, cols] = np.concatenate([lo[:, None] + s[None, :] * span[:, None],
                                     (hi - LIMIT_OFFSET * np.maximum(span, 0.0))[:, None]], axis=1)
        fixed = span <= 0.0
        valid[fixed, m * per + 1:(m + 1) * per] = False
    return U, D, valid


def _hull_kernel(Hc, nx, ndep, kmax):
    """The compiled pass: per step and state, every valid candidate's ``(Delta, C)`` (through the
    model's state-mixed part ``Hc``), its feasibility, and the lower convex hull of the feasible
    points (vertices by increasing Delta)."""
    @njit(cache=True)  # found again by the next process (the captured Hc by its fingerprint)
    def run(QT, PM, cost_col, free_ok, xs, Sx, state_ok, dlo, dhi, dx_dep, C, A_out, B_out, c_out, count):
        n = state_ok.shape[0]
        G = xs.shape[0]
        B = np.empty(C)
        A = np.empty(C)
        idx = np.empty(C, dtype=np.int64)
        xa = np.empty(nx)
        for k in range(n):
            for i in range(G):
                count[k, i] = 0
                if not state_ok[k, i]:
                    continue
                xa[0] = xs[i]
                m = 0
                for c in range(C):
                    r = k * C + c
                    if not free_ok[r]:
                        continue
                    out = Hc(xa, Sx[i], QT[r], PM[r])
                    ok = True
                    for j in range(ndep):
                        v = out[j]
                        if not np.isfinite(v):
                            ok = False
                        elif j != dx_dep and (v < dlo[j] - 1e-9 * max(1.0, abs(dlo[j]))
                                              or v > dhi[j] + 1e-9 * max(1.0, abs(dhi[j]))):
                            ok = False
                    if not ok:
                        continue
                    B[m] = out[dx_dep]
                    A[m] = QT[r, cost_col]
                    idx[m] = c
                    m += 1
                if m == 0:
                    continue
                order = np.argsort(B[:m], kind="mergesort")
                h = 0
                for t in range(m):
                    p = order[t]
                    bp, ap = B[p], A[p]
                    if h > 0 and bp == B_out[k, i, h - 1]:
                        if ap < A_out[k, i, h - 1]:
                            h -= 1  # the same Delta at a lower cost replaces it
                        else:
                            continue
                    while h >= 2:
                        b0, a0 = B_out[k, i, h - 2], A_out[k, i, h - 2]
                        b1, a1 = B_out[k, i, h - 1], A_out[k, i, h - 1]
                        if (b1 - b0) * (ap - a0) - (a1 - a0) * (bp - b0) <= 0.0:
                            h -= 1
                        else:
                            break
                    if h >= kmax:
                        count[k, i] = -1
                        break
                    B_out[k, i, h] = bp
                    A_out[k, i, h] = ap
                    c_out[k, i, h] = idx[p]
                    h += 1
                if count[k, i] == 0:
                    count[k, i] = h

    return run


@dataclasses.dataclass
class StepHulls:
    """Each step's lower convex hull of ``(Delta, C)`` per state grid point.

    Attributes
    ----------
    x : ndarray, shape (G,)
        The state grid.
    delta, cost : ndarray, shape (n, G, K)
        The vertices' increments and costs (model units); ``count (n, G)`` of them valid.
    control, discrete : ndarray, shape (n, G, K) and (nd, n, G, K)
        The vertices' continuous control and discrete values.
    build_s : float
    """

    x: np.ndarray
    delta: np.ndarray
    cost: np.ndarray
    count: np.ndarray
    control: np.ndarray
    discrete: np.ndarray
    build_s: float


def step_hulls(problem, *, split_points: int = SPLIT_POINTS, state_points: int = STATE_POINTS) -> StepHulls:
    """Every step's lower convex hull of ``(Delta, C)`` over the candidates (module docstring), per
    state of the grid.

    Parameters
    ----------
    problem : OCP
        One state, one continuous control (the P2: SOC, split); any discrete controls.
    split_points, state_points : int
        The grids (at least 2 each).

    Returns
    -------
    StepHulls
    """
    t0 = time.perf_counter()
    fn, n = problem.functions, problem.n_steps
    if fn.nx != 1 or fn.nu != 1:
        raise ParameterError(f"dual_bound grids one state and one continuous control; model '{problem.model.name}' "
                             f"has {fn.nx} states and {fn.nu} controls")
    if fn.bounds_depend_on_state:
        raise ParameterError(f"dual_bound grids the control between bounds free of the state; model "
                             f"'{problem.model.name}' has bounds that depend on it")
    for name, v in (("split_points", split_points), ("state_points", state_points)):
        if isinstance(v, bool) or int(v) != v or int(v) < 2:
            raise ParameterError(f"{name} must be an integer >= 2, got {v!r}")
    xlo, xhi = float(np.min(problem.x_lo[0, 1:])), float(np.max(problem.x_hi[0, 1:]))
    if not (np.isfinite(xlo) and np.isfinite(xhi) and xlo < xhi):
        raise ParameterError(f"dual_bound needs finite state bounds, got [{xlo}, {xhi}]")
    xs = np.unique(np.append(np.linspace(xlo, xhi, int(state_points)), problem.x0[0]))
    G = xs.size
    state_ok = (xs[None, :] >= problem.x_lo[0, :-1, None] - 1e-12) & (xs[None, :] <= problem.x_hi[0, :-1, None] + 1e-12)
    state_ok[0] = xs == problem.x0[0]
    U, D, valid = _candidates(problem, split_points)
    C = U.shape[1]
    sp = StateSplit(_fused(problem), 1)
    ng = fn.path_lower.size
    nout = 2 + ng
    if 0 not in sp.dep:
        raise ParameterError("dual_bound: the model's step does not depend on the state")
    PM = np.empty((n * C, fn.nu + fn.nd + fn.nw + 1))
    PM[:, 0] = U.ravel()
    PM[:, 1:1 + fn.nd] = np.tile(D.T, (n, 1))
    PM[:, 1 + fn.nd:1 + fn.nd + fn.nw] = np.repeat(problem.W.T, C, axis=0)
    PM[:, -1] = np.repeat(problem.h_s, C)
    QT = sp.q_table(PM)
    pos = {i: sp.nqe + j for j, i in enumerate(sp.free)}
    if 1 not in pos:
        raise ParameterError("dual_bound: the running cost depends on the state (not separable from the battery)")
    free_ok = valid.ravel() & np.isfinite(QT[:, pos[1]])
    with np.errstate(invalid="ignore"):
        for q in range(ng):
            i = 2 + q
            if i in pos:
                gq = QT[:, pos[i]]
                tl = PATH_TOL * max(1.0, abs(fn.path_lower[q])) if np.isfinite(fn.path_lower[q]) else 0.0
                th = PATH_TOL * max(1.0, abs(fn.path_upper[q])) if np.isfinite(fn.path_upper[q]) else 0.0
                free_ok &= (gq >= fn.path_lower[q] - tl) & (gq <= fn.path_upper[q] + th)
    dlo = np.full(len(sp.dep), -np.inf)
    dhi = np.full(len(sp.dep), np.inf)
    for j, i in enumerate(sp.dep):
        if i >= 2:
            dlo[j], dhi[j] = fn.path_lower[i - 2], fn.path_upper[i - 2]
    assert sp.nout == nout
    Sn = array_function(sp.S)
    Sx = np.ascontiguousarray(np.stack([np.broadcast_to(np.asarray(o, dtype=float).reshape(-1), (G,))
                                        for o in Sn(xs[None, :])], axis=1))
    _, Hc = sp.compiled
    kern = _hull_kernel(Hc, 1, len(sp.dep), MAX_VERTICES)
    A = np.zeros((n, G, MAX_VERTICES))
    B = np.zeros((n, G, MAX_VERTICES))
    cidx = np.zeros((n, G, MAX_VERTICES), dtype=np.int64)
    count = np.zeros((n, G), dtype=np.int64)
    kern(np.ascontiguousarray(QT), np.ascontiguousarray(PM), pos[1], free_ok, xs, Sx, state_ok, dlo, dhi,
         sp.dep.index(0), C, A, B, cidx, count)
    if np.any(count < 0):
        raise SolverError(f"dual_bound: a step's hull has more than {MAX_VERTICES} vertices")
    if np.any(count.max(axis=1) == 0):
        k = int(np.flatnonzero(count.max(axis=1) == 0)[0])
        raise SolverError(f"dual_bound: no candidate is feasible at any grid state at step {k} (t = "
                          f"{problem.t_s[k]:g} s) of '{problem.name}'")
    K = max(int(count.max()), 1)
    ks = np.arange(n)[:, None, None]
    ctrl = U[ks, cidx[:, :, :K]]
    disc = D[:, cidx[:, :, :K]]
    return StepHulls(xs, B[:, :, :K].copy(), A[:, :, :K].copy(), count, ctrl, disc, time.perf_counter() - t0)


def dual_value(hulls: StepHulls, mu, x0: float, final) -> tuple[float, np.ndarray]:
    """``g(mu)`` (module docstring) on the hulls, and each step's minimum of ``phi_k``.

    Parameters
    ----------
    hulls : StepHulls
    mu : array, shape (n,)
        ``mu[k]`` prices step ``k``'s dynamics (the module's ``mu_{k+1}``).
    x0 : float
    final : (float, float)
        The final state's bounds.
    """
    mu = np.asarray(mu, dtype=float).ravel()
    n, G, K = hulls.cost.shape
    if mu.size != n:
        raise ParameterError(f"mu must have one multiplier per step ({n}), got {mu.size}")
    valid = np.arange(K)[None, None, :] < hulls.count[:, :, None]
    phi = hulls.cost - mu[:, None, None] * hulls.delta
    prev = np.concatenate([[0.0], mu[:-1]])
    lin = np.where(np.arange(n)[:, None] >= 1, (prev - mu)[:, None] * hulls.x[None, :], 0.0)
    phi = np.where(valid, phi + lin[:, :, None], np.inf)
    step_min = phi.reshape(n, -1).min(axis=1)
    lo, hi = final
    term = min(mu[-1] * lo, mu[-1] * hi)
    return float(-mu[0] * x0 + step_min.sum() + term), step_min


def _best_multipliers(hulls: StepHulls, x0: float, final, verbose: bool = False):
    """The LP over the hull vertices' convex weights (module docstring) by HiGHS: its optimum and
    the multipliers of its dynamics rows (the ``mu`` maximising ``g`` on the hulls)."""
    n, G, K = hulls.cost.shape
    valid = np.arange(K)[None, None, :] < hulls.count[:, :, None]
    kk, ii, vv = np.nonzero(valid)
    V = kk.size
    xi = hulls.x[ii]
    nxt = xi + hulls.delta[kk, ii, vv]
    # rows 0..n-1: each step's weights sum to 1; row n + k (k <= n - 2): step k + 1's state minus step k's
    # next state (x_{k+1} - x_k - Delta_k = 0; step 0's state is x0, its grid's only point); row 2n - 1:
    # the last step's next state within the final condition
    first, later, notlast, last = kk >= 0, kk >= 1, kk <= n - 2, kk == n - 1
    r = np.concatenate([kk, n + kk[later] - 1, n + kk[notlast], np.full(int(last.sum()), 2 * n - 1)])
    c = np.concatenate([np.flatnonzero(first), np.flatnonzero(later), np.flatnonzero(notlast), np.flatnonzero(last)])
    v = np.concatenate([np.ones(V), xi[later], -nxt[notlast], nxt[last]])
    nrow = 2 * n
    Am = ca.DM.triplet(r.astype(int).tolist(), c.astype(int).tolist(), ca.DM(v), nrow, V)
    scale = float(np.median(np.abs(hulls.cost[valid]))) or 1.0
    g = hulls.cost[kk, ii, vv] / scale
    lba = np.concatenate([np.ones(n), np.zeros(n - 1), [final[0]]])
    uba = np.concatenate([np.ones(n), np.zeros(n - 1), [final[1]]])
    lp = ca.conic("dual_lp", "highs", {"a": Am.sparsity(), "h": ca.Sparsity(V, V)},
                  {"highs": {"output_flag": bool(verbose), "solver": "ipm", "run_crossover": "off"},
                   "error_on_fail": False})
    res = lp(g=g, a=Am, lba=lba, uba=uba, lbx=np.zeros(V), ubx=np.full(V, np.inf))
    stats = lp.stats()
    if not stats.get("success", False):
        raise SolverError(f"HiGHS did not solve the dual bound's LP: {stats.get('return_status', 'unknown')}")
    # CasADi's Lagrangian is f + lam_a' A theta: row n + k is x_{k+1} - x_k - Delta_k, priced by mu_k; the
    # final row is x_{n-1} + Delta_{n-1}, priced by -mu_{n-1}
    lam = np.asarray(res["lam_a"]).ravel() * scale
    mu = np.empty(n)
    mu[:n - 1] = lam[n:2 * n - 1]
    mu[n - 1] = -lam[2 * n - 1]
    return float(res["cost"]) * scale, mu, {"lp_variables": int(V), "lp_status": stats.get("return_status")}


@dataclasses.dataclass
class DualBound:
    """What :func:`dual_bound` found.

    Attributes
    ----------
    lower_bound_g : float
        ``g(mu)`` on the grids (grams).
    lp_g : float
        The LP's optimum (``max g`` on the hulls; equal to ``lower_bound_g`` up to HiGHS's tolerance).
    multipliers : ndarray, shape (n,)
        ``mu`` (cost units per unit of the state; ``-lambda`` of PMP's co-state convention).
    step_min : ndarray, shape (n,)
    diagnostics : dict
    """

    lower_bound_g: float
    lp_g: float
    multipliers: np.ndarray
    step_min: np.ndarray
    diagnostics: dict


def dual_bound(problem, *, split_points: int = SPLIT_POINTS, state_points: int = STATE_POINTS, hulls=None,
               verbose: bool = False) -> DualBound:
    """The Lagrangian dual bound of ``problem`` on its own model (module docstring).

    Parameters
    ----------
    problem : OCP
        One state, one continuous control, the final state fixed or in a window.
    split_points, state_points : int
        The grids of each step's inner minimum.
    hulls : StepHulls, optional
        Of :func:`step_hulls` (computed if not given).
    verbose : bool
        HiGHS's log.

    Returns
    -------
    DualBound
    """
    t0 = time.perf_counter()
    if problem.functions.nx != 1:
        raise ParameterError(f"dual_bound takes one state; '{problem.name}' has {problem.functions.nx}")
    hl = hulls if hulls is not None else step_hulls(problem, split_points=split_points, state_points=state_points)
    x0 = float(problem.x0[0])
    final = (float(np.asarray(problem.x_final_lo).ravel()[0]), float(np.asarray(problem.x_final_hi).ravel()[0]))
    t1 = time.perf_counter()
    lp_val, mu, info = _best_multipliers(hl, x0, final, verbose)
    t2 = time.perf_counter()
    g, step_min = dual_value(hl, mu, x0, final)
    gpu = float(problem.grams_per_unit)
    diag = dict(info, split_points=int(split_points), state_points=int(hl.x.size), hull_s=hl.build_s,
                lp_s=t2 - t1, total_s=time.perf_counter() - t0, mean_vertices=float(hl.count[hl.count > 0].mean()),
                max_vertices=int(hl.count.max()), status_text=DUAL_STATUS)
    return DualBound(g * gpu, lp_val * gpu, mu, step_min, diag)
