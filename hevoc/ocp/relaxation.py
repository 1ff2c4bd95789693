"""Relaxed collocation of a model's discrete controls by partial outer convexification, then sum-up
rounding and a final solve on the rounded schedule (issue 16, collocation (b)).

The discrete controls of a model (the P2's gear and engine state) take ``M`` combinations, the
*modes* ``m``. Partial outer convexification (Sager, Bock and Reinelt, Math. Program. 118, 2009)
gives every step ``k`` one convex multiplier ``w_{k,m}`` per mode and one continuous control
``u_{k,m}`` per mode, and writes the step as the multiplier-weighted sum of the modes' steps:

    x_{k+1} = x_k + sum_m w_{k,m} Delta(x_k, u_{k,m}, m),  cost_k = sum_m w_{k,m} C(x_k, u_{k,m}, m),
    sum_m w_{k,m} = 1,  0 <= w_{k,m} <= 1,

with ``Delta, C`` the model's own step (:meth:`hevoc.ocp.model.ModelFunctions.rk4_increment`: one
explicit Euler step for the P2). With every ``w`` in {0, 1} it is the original problem, so its optimum
is a lower bound of every integer solution, provided every integer-feasible choice stays feasible in
the relaxation. The path constraints and control bounds of mode ``m`` are imposed on ``u_{k,m}``
(its own control, whatever its weight), so a mode is offered at step ``k`` only where some control
keeps them (:func:`admissible_modes`, tested on a grid of the control at the state's bounds and
initial value); elsewhere its weight is fixed at 0 and its rows dropped.

Sum-up rounding (:func:`sum_up_rounding`, Sager's SUR) turns the multipliers into a schedule whose
integral deviation ``max_k |sum_{j<=k} (w_j - b_j) h_j|`` is bounded by the largest step times a
constant of ``M``; the final solve (:func:`hevoc.ocp.solve_collocation`) then optimises the continuous
control on that schedule.

The bound is that of a nonconvex NLP (the engine map, the battery): Ipopt's point is a local
optimum, not a certificate. :func:`bound_report` says so (``bound_status``) and compares like with
like: the bound against integer solutions *of the model the relaxation was written on* (for the P2
its smooth twin: the same controls cost differently on the published maps, so a published figure
neither confirms nor refutes it). It calls the bound *confirmed by DP* when it lies at or below the
fuel of a DP solution of that same model (the issue's test: a relaxation's global optimum must,
since DP's is an integer solution), *below the integer solutions* when it lies at or below every
integer solution of that model given (e.g. DP's and PMP's schedules held, the rounded one), and
*contradicted* when one of them lies below it (then it is certainly not the relaxation's global
optimum).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time

import casadi as ca
import numpy as np

from ..collocation import IPOPT_DEFAULTS, ipopt_settings
from ..errors import ParameterError, SolverError
from .solution import build_ocp_solution

__all__ = ["admissible_modes", "sum_up_rounding", "relax", "bound_report", "Relaxation", "ADMISSIBLE_POINTS",
           "BOUND_STATUS", "JIT_PAIRS"]

#: control values per mode and step on which :func:`admissible_modes` looks for a feasible one
#: (the data's split grid, -1:0.1:1, refined four times: 81 values)
ADMISSIBLE_POINTS = 81
#: relaxations of this many (step, mode) pairs or more are compiled to C by default (a UDDS has ~13000; a
#: 120-s test horizon ~1100, solved faster in CasADi's virtual machine than the ~20 s of compiling)
JIT_PAIRS = 3000
#: what ``bound_status`` can say of ``lower_bound_g``
BOUND_STATUS = {
    "convex": "rigorous: the relaxed problem is convex, Ipopt's optimum is its global one",
    "confirmed_by_dp": ("confirmed by DP: the relaxed optimum lies at or below the fuel of DP on the same model (the "
                        "relaxed problem is not convex: Ipopt's point is a local optimum, and DP's integer "
                        "solution does not contradict it as a bound)"),
    "below_integers": ("a local optimum of the nonconvex relaxation, at or below every integer solution of the same "
                       "model given (not a certificate: a bound of that model's problem only if it is the "
                       "relaxation's global optimum)"),
    "contradicted": ("not a bound: an integer solution of the same model lies below it (Ipopt's point is a local "
                     "optimum of the nonconvex relaxation, not its global one)"),
    "local": "only a local optimum: the relaxed problem is not convex and no integer solution of the same model "
             "was given",
}
#: the integer solutions' costs may lie this far (relative) below the bound and still count as at or above it
#: (Ipopt's tolerance on the two NLPs: 1e-8 of the scaled cost, a few hundred grams)
BOUND_TOL = 1e-9

_IPOPT = dict(IPOPT_DEFAULTS, fixed_variable_treatment="relax_bounds")


def admissible_modes(problem, points: int = ADMISSIBLE_POINTS):
    """Which modes (combinations of the discrete controls) some control value keeps within the
    path constraints and control bounds, per step.

    Each mode and step is tested on ``points`` values of each gridded control between its bounds,
    at the state's lower bound, upper bound and initial value; a mode is admissible where each of
    the three has a feasible value (the state is not known before the solve).

    Parameters
    ----------
    problem : OCP
    points : int
        Values per control (at least 2).

    Returns
    -------
    modes : ndarray, shape (M, nd)
        The combinations (:meth:`hevoc.ocp.Model.discrete_combinations`).
    admissible : ndarray of bool, shape (M, n_steps)
    u_feasible : ndarray, shape (nu, M, n_steps)
        A feasible control value at the initial state (NaN where none), for an initial guess.
    """
    if int(points) < 2:
        raise ParameterError(f"points must be an integer >= 2, got {points!r}")
    fn, n = problem.functions, problem.n_steps
    if fn.nu != 1:
        raise ParameterError(f"admissible_modes grids one continuous control; model '{problem.model.name}' has "
                             f"{fn.nu}")
    modes = problem.model.discrete_combinations()
    M = modes.shape[0]
    s = np.linspace(0.0, 1.0, int(points))
    states = [np.min(problem.x_lo, axis=1), np.max(problem.x_hi, axis=1), problem.x0]
    ok_all = np.ones((M, n), dtype=bool)
    u_feas = np.full((1, M, n), np.nan)
    g_lo, g_hi = fn.path_lower, fn.path_upper
    for j, x in enumerate(states):
        x = np.where(np.isfinite(x), x, problem.x0)
        ok = np.zeros((M, n), dtype=bool)
        for m in range(M):
            D = np.repeat(modes[m][:, None], n, axis=1)
            X = np.repeat(x[:, None], n, axis=1)
            lo, hi = (np.broadcast_to(b, (1, n)) for b in fn.numpy("control_bounds")(X, D, problem.W))
            U = lo[0][None, :] + s[:, None] * (hi[0] - lo[0])[None, :]  # (points, n)
            P = U.size
            Uf = U.reshape(1, P)
            Df, Wf, Xf = (np.tile(a, (1, len(s))) for a in (D, problem.W, X))
            g = fn.numpy("path")(Xf, Uf, Df, Wf)[0].reshape(-1, len(s), n)
            feas = np.all((g >= g_lo[:, None, None] - 1e-9) & (g <= g_hi[:, None, None] + 1e-9), axis=0)
            feas &= np.isfinite(g).all(axis=0)
            ok[m] = feas.any(axis=0)
            if j == 2:
                first = np.argmax(feas, axis=0)
                u_feas[0, m] = np.where(ok[m], U[first, np.arange(n)], np.nan)
        ok_all &= ok
    return modes, ok_all, u_feas


def sum_up_rounding(w, h_s, admissible=None):
    """Sager's sum-up rounding of convex multipliers to a schedule.

    At each step ``k`` the mode with the largest accumulated deficit
    ``sum_{j<=k} w_{j,m} h_j - sum_{j<k} b_{j,m} h_j`` is chosen (among the admissible ones; the
    first on ties).

    Parameters
    ----------
    w : array, shape (M, n)
        Multipliers, each column summing to 1.
    h_s : array, shape (n,)
        Step lengths (s).
    admissible : array of bool, shape (M, n), optional

    Returns
    -------
    choice : ndarray of int, shape (n,)
        The mode of every step.
    deviation : float
        ``max_{k,m} |sum_{j<=k} (w_{j,m} - b_{j,m}) h_j|`` (s), the integral deviation SUR bounds.

    Examples
    --------
    >>> b, dev = sum_up_rounding(np.array([[0.5, 0.5, 0.5, 0.5], [0.5, 0.5, 0.5, 0.5]]), np.ones(4))
    >>> b.tolist(), dev
    ([0, 1, 0, 1], 0.5)
    """
    w = np.asarray(w, dtype=float)
    h = np.asarray(h_s, dtype=float).ravel()
    if w.ndim != 2 or w.shape[1] != h.size:
        raise ParameterError(f"w must be (modes, steps) with one column per step length; got {w.shape} for "
                             f"{h.size} steps")
    M, n = w.shape
    adm = np.ones((M, n), dtype=bool) if admissible is None else np.asarray(admissible, dtype=bool)
    choice = np.zeros(n, dtype=int)
    acc = np.zeros(M)  # sum_{j<=k} w h - sum_{j<k} b h
    dev = 0.0
    for k in range(n):
        acc += w[:, k] * h[k]
        cand = np.where(adm[:, k], acc, -np.inf)
        b = int(np.argmax(cand))
        choice[k] = b
        acc[b] -= h[k]
        dev = max(dev, float(np.max(np.abs(acc))))
    return choice, dev


def _relaxed_nlp(problem, modes, admissible, sx, J_s, g_scale):
    """The convexified NLP over the admissible (step, mode) pairs; returns the nlp dict, the
    variable and row bounds and the pairs' step and mode indices."""
    fn, n = problem.functions, problem.n_steps
    nx = fn.nx
    mode_of, step_of = np.nonzero(admissible)  # pairs, mode-major
    order = np.lexsort((mode_of, step_of))  # step-major: a step's pairs together
    mode_of, step_of = mode_of[order], step_of[order]
    P = step_of.size
    x, u, d, w = (ca.SX.sym(k, m) for k, m in (("x", nx), ("u", fn.nu), ("d", fn.nd), ("w", fn.nw)))
    h = ca.SX.sym("h")
    dx, cost, _ = fn.rk4_increment(x, u, d, w, h)
    g = fn.path(x, u, d, w)
    F = ca.Function("pair", [x, u, d, w, h], [dx, cost, g]).map(P)
    X = ca.MX.sym("X", nx, n + 1)
    U = ca.MX.sym("U", fn.nu, P)
    Wt = ca.MX.sym("Wt", 1, P)
    xr = ca.DM(problem.x0)
    Xa = xr + X * ca.DM(sx)
    Dp = ca.DM(modes[mode_of].T)
    Wp = ca.DM(problem.W[:, step_of])
    Hp = ca.DM(problem.h_s[step_of].reshape(1, -1))
    dXp, Cp, Gp = F(Xa[:, step_of.tolist()], U, Dp, Wp, Hp)
    S = ca.DM(ca.Sparsity.triplet(P, n, list(range(P)), step_of.tolist()), 1.0)  # pair -> its step
    step_dx = ca.mtimes(dXp * ca.repmat(Wt, nx, 1), S)  # (nx, n)
    defect = (Xa[:, 1:] - Xa[:, :-1] - step_dx) / ca.DM(sx)
    convex = ca.mtimes(Wt, S) - 1.0
    J = ca.mtimes(Cp * Wt, ca.DM.ones(P, 1)) / J_s
    rows = Gp / ca.DM(g_scale)
    nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(Wt)), "f": J,
           "g": ca.vertcat(ca.vec(defect), ca.vec(convex), ca.vec(rows))}
    ng = len(problem.model.paths)
    lbg = np.concatenate([np.zeros(nx * n), np.zeros(n), np.tile(fn.path_lower / g_scale, P)])
    ubg = np.concatenate([np.zeros(nx * n), np.zeros(n), np.tile(fn.path_upper / g_scale, P)])
    assert lbg.size == nx * n + n + ng * P
    # variable bounds: states (every node; the initial fixed; the final condition), controls per pair
    xlo, xhi = problem.x_lo.copy(), problem.x_hi.copy()
    xlo[:, 0] = xhi[:, 0] = problem.x0
    xlo[:, -1], xhi[:, -1] = problem.x_final_lo, problem.x_final_hi
    xlo, xhi = (xlo - problem.x0[:, None]) / sx[:, None], (xhi - problem.x0[:, None]) / sx[:, None]
    ulo, uhi = fn.numpy("control_bounds")(np.repeat(problem.x0[:, None], P, axis=1), modes[mode_of].T,
                                          problem.W[:, step_of])
    ulo, uhi = (np.array(np.broadcast_to(b, (fn.nu, P)), dtype=float) for b in (ulo, uhi))
    lbx = np.concatenate([xlo.ravel(order="F"), ulo.ravel(order="F"), np.zeros(P)])
    ubx = np.concatenate([xhi.ravel(order="F"), uhi.ravel(order="F"), np.ones(P)])
    return nlp, lbx, ubx, lbg, ubg, step_of, mode_of


@dataclasses.dataclass
class Relaxation:
    """What :func:`relax` found.

    Attributes
    ----------
    lower_bound_g : float
        The relaxed optimum's cost in grams (the fuel where the cost is the fuel).
    rounded : Solution
        The relaxed state trajectory with the rounded schedule and each step's control of its
        rounded mode (``method="relaxation"``): the start of the final solve on that schedule.
    schedule : dict
        The rounded discrete controls per step, by name.
    multipliers : ndarray, shape (M, n)
        The relaxed optimum's convex multipliers (0 where a mode is not admissible).
    modes : ndarray, shape (M, nd)
    admissible : ndarray of bool, shape (M, n)
    diagnostics : dict
        Ipopt's status, iterations and time, the pairs, the multipliers' fractionality, SUR's
        integral deviation, the rounded schedule's switches.
    """

    lower_bound_g: float
    rounded: object
    schedule: dict
    multipliers: np.ndarray
    modes: np.ndarray
    admissible: np.ndarray
    diagnostics: dict


def bound_report(lower_bound_g: float, cost_g: float, confirm=None, integers: dict | None = None,
                 model: str = "the relaxed problem's") -> dict:
    """The bound's figures and what it is (module docstring).

    Parameters
    ----------
    lower_bound_g : float
        The relaxed optimum's cost.
    cost_g : float
        The rounded solution's cost (the gap is ``(cost_g - lower_bound_g) / lower_bound_g``).
    confirm : Solution, optional
        A DP solution *of the same model* as the relaxation.
    integers : dict, optional
        ``{label: cost (g)}`` of integer solutions of the same model (the rounded one among them
        where it is).
    model : str
        Which model the bound is of, for ``bound_model``.

    Returns
    -------
    dict
        ``lower_bound_g``, ``gap``, ``bound_status`` (a key of :data:`BOUND_STATUS`), ``bound_text``,
        ``bound_rigorous`` (convex, or confirmed by DP), ``bound_model``, ``bound_checks``
        (``{label: cost}`` of the integer solutions it was compared with) and ``bound_margin_g``
        (the least of them minus the bound; NaN without any).
    """
    lb = float(lower_bound_g)
    checks = {str(k): float(v) for k, v in (integers or {}).items()}
    if confirm is not None:
        checks.setdefault("dp", float(confirm.cost_g))
    slack = BOUND_TOL * max(1.0, abs(lb))
    below = [k for k, v in checks.items() if v < lb - slack]
    if below:
        key = "contradicted"
    elif confirm is not None and confirm.method == "dp":
        key = "confirmed_by_dp"
    elif checks:
        key = "below_integers"
    else:
        key = "local"
    gap = (float(cost_g) - lb) / lb if lb > 0 else float("nan")
    margin = min(checks.values()) - lb if checks else float("nan")
    return {"lower_bound_g": lb, "gap": gap, "bound_status": key, "bound_text": BOUND_STATUS[key],
            "bound_rigorous": key in ("convex", "confirmed_by_dp"), "bound_model": model, "bound_checks": checks,
            "bound_margin_g": margin}


def _jit_options(jit, pairs: int) -> dict:
    """nlpsol's options to compile the NLP's functions to C (CasADi's ``jit`` with the shell
    compiler): where asked, or by default where the relaxation has :data:`JIT_PAIRS` pairs or
    more and a C compiler is on the PATH (the compile takes ~20 s; CasADi's virtual machine is
    ~25 times slower per evaluation of this model's smooth maps)."""
    if jit is None:
        jit = pairs >= JIT_PAIRS and os.environ.get("HEVOC_COMPILE", "1") != "0" and bool(
            shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc"))
    if not jit:
        return {}
    return {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}}


def relax(problem, *, warm_start=None, warm_schedule=None, admissible_points: int = ADMISSIBLE_POINTS,
          tol: float = 1e-8, max_iter: int = 3000, ipopt_options: dict | None = None, verbose: bool = False,
          jit: bool | None = None, integer: bool = False) -> Relaxation:
    """Relax the discrete controls of ``problem`` (outer convexification), solve by Ipopt and round
    the multipliers (SUR).

    Parameters
    ----------
    problem : OCP
        A problem with discrete controls and one continuous control, whose model an NLP can
        differentiate (for the P2: its ``smooth`` variant).
    warm_start : Solution, optional
        An integer solution of the problem (e.g. DP's) to start the relaxation from: its states,
        its modes as the multipliers, its control on its modes (a mode it uses is offered at that
        step whatever :func:`admissible_modes` says).
    warm_schedule : dict, optional
        The warm start's discrete controls per step, where they are not its table's (the P2's
        engine state of a published-model solution: :func:`hevoc.ocp.parallel.fixed_schedule`).
    admissible_points : int
        Of :func:`admissible_modes`.
    tol, max_iter, ipopt_options, verbose
        Ipopt's.
    jit : bool, optional
        Compile the NLP's functions to C (default: :func:`_jit_options`' rule).
    integer : bool
        Keep the multipliers binary and solve the mixed-integer NLP by bonmin (CasADi's plugin:
        branch and bound over the same NLP, each node by Ipopt; ``ipopt_options`` then go to bonmin)
        instead of the relaxation: an independent check on short horizons. ``lower_bound_g`` is
        then bonmin's integer optimum (a local one: the NLP is not convex) and ``schedule`` its own.

    Returns
    -------
    Relaxation

    Raises
    ------
    SolverError
        If Ipopt does not converge on the relaxation, or no mode is admissible at some step.
    """
    from ..solution import Solution

    t0 = time.perf_counter()
    fn, n = problem.functions, problem.n_steps
    if fn.nd == 0:
        raise ParameterError(f"model '{problem.model.name}' has no discrete control to relax")
    modes, adm, u_feas = admissible_modes(problem, admissible_points)
    M = modes.shape[0]
    # the initial guess: a warm start's states and modes, else the initial state and every mode alike
    X = np.repeat(problem.x0[:, None], n + 1, axis=1)
    Wg = adm / np.maximum(adm.sum(axis=0, keepdims=True), 1)
    Ug = np.where(np.isfinite(u_feas), u_feas, 0.0)
    if warm_start is not None:
        if not isinstance(warm_start, Solution):
            raise ParameterError(f"warm_start must be a hevoc Solution, got {type(warm_start).__name__}")
        tab = warm_start.table
        if len(tab) != n + 1:
            raise ParameterError(f"warm_start has {len(tab) - 1} steps, the problem {n}")
        X = tab[problem.state_names].to_numpy().T.copy()
        src = warm_schedule or {k: tab[k].to_numpy()[:-1] for k in problem.model.discrete_names}
        Dws = np.vstack([np.asarray(src[k], dtype=float).ravel() for k in problem.model.discrete_names])
        Uws = tab[problem.model.control_names].to_numpy()[:-1].T
        hit = np.all(modes[:, :, None] == Dws[None, :, :], axis=1)  # (M, n)
        adm |= hit
        Wg = np.where(hit, 1.0, 0.0)
        Ug = np.where(hit[None], Uws[:, None, :], Ug)
    missing = np.flatnonzero(~adm.any(axis=0))
    if missing.size:
        k = int(missing[0])
        raise SolverError(f"no mode of {problem.model.discrete_names} is feasible at step {k} (t = "
                          f"{problem.t_s[k]:g} s) of '{problem.name}' for any tested control: the problem is "
                          "infeasible there")
    span = np.max(problem.x_hi, axis=1) - np.min(problem.x_lo, axis=1)
    sx = np.where(np.isfinite(span) & (span > 0), span, 1.0)
    # the objective's scale: the median step cost of the initial guess's modes
    Dg = modes[np.argmax(Wg, axis=0)].T
    Ugs = Ug[:, np.argmax(Wg, axis=0), np.arange(n)]
    c = np.abs(np.asarray(fn.numpy("running")(X[:, :-1], Ugs, Dg, problem.W)[0], dtype=float).ravel() * problem.h_s)
    c = c[np.isfinite(c) & (c > 0)]
    J_s = float(np.median(c)) if c.size else 1.0
    bnd = np.abs(np.vstack([fn.path_lower, fn.path_upper]))
    g_scale = np.maximum(np.where(np.isfinite(bnd), bnd, 0.0).max(axis=0), 1.0)
    nlp, lbx, ubx, lbg, ubg, step_of, mode_of = _relaxed_nlp(problem, modes, adm, sx, J_s, g_scale)
    P = step_of.size
    x0 = np.concatenate([((X - problem.x0[:, None]) / sx[:, None]).ravel(order="F"),
                         Ug[:, mode_of, step_of].ravel(order="F"), Wg[mode_of, step_of]])
    if integer:
        nX = fn.nx * (n + 1)
        discrete = [False] * (nX + fn.nu * P) + [True] * P
        opts = dict({"print_level": 5 if verbose else 0, "bb_log_level": 1 if verbose else 0,
                     "nlp_log_level": 1 if verbose else 0}, **(ipopt_options or {}))
        plugin, cfg = "bonmin", {"bonmin": opts, "discrete": discrete}
    else:
        plugin, cfg = "ipopt", {"ipopt": ipopt_settings(_IPOPT, tol, max_iter, verbose, ipopt_options)}
    try:
        solver = ca.nlpsol("relaxation", plugin, nlp, dict(cfg, print_time=False, **_jit_options(jit, P)))
    except RuntimeError as exc:
        raise ParameterError(f"Ipopt would not start with these options: {str(exc).splitlines()[-1]}") from None
    t1 = time.perf_counter()
    res = solver(x0=np.clip(x0, lbx, ubx), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    t2 = time.perf_counter()
    stats = solver.stats()
    status = stats.get("return_status", "unknown")
    iters = int(stats.get("iter_count", 0))
    if not stats.get("success", False):
        raise SolverError(f"{plugin} did not converge on the relaxation of '{problem.name}': {status} after "
                          f"{iters} iterations", status=status, iterations=iters)
    z = np.asarray(res["x"]).ravel()
    nX = fn.nx * (n + 1)
    Xr = problem.x0[:, None] + z[:nX].reshape(fn.nx, n + 1, order="F") * sx[:, None]
    Ur = z[nX:nX + fn.nu * P].reshape(fn.nu, P, order="F")
    W = np.zeros((M, n))
    W[mode_of, step_of] = np.clip(z[nX + fn.nu * P:], 0.0, 1.0)
    Ufull = np.zeros((fn.nu, M, n))
    Ufull[:, mode_of, step_of] = Ur
    choice, deviation = sum_up_rounding(W, problem.h_s, adm)
    D = modes[choice].T
    Uc = Ufull[:, choice, np.arange(n)]
    rounded = build_ocp_solution(problem, "relaxation", Xr, Uc, D, np.full_like(Xr, np.nan), status=status,
                                 success=True, iterations=iters, solve_s=t2 - t0)
    frac = np.minimum(W, 1.0 - W)[adm]
    diag = {"solver": plugin, "status": status, "iterations": iters, "ipopt_s": t2 - t1, "build_s": t1 - t0, "pairs": int(P),
            "modes": int(M), "admissible_per_step_mean": float(adm.sum(axis=0).mean()),
            "compiled": bool(_jit_options(jit, P)),
            "fractional_steps": int(np.sum(np.max(W, axis=0) < 1.0 - 1e-6)),
            "max_fractionality": float(frac.max()) if frac.size else 0.0,
            "sur_integral_deviation_s": deviation, "rounded_switches": int(np.sum(np.any(np.diff(D, axis=1) != 0,
                                                                                       axis=0))),
            "relaxed_state_final": {k: float(Xr[i, -1]) for i, k in enumerate(problem.state_names)}}
    lower = float(res["f"]) * J_s * float(problem.grams_per_unit)
    return Relaxation(lower, rounded, {k: D[i] for i, k in enumerate(problem.model.discrete_names)}, W, modes, adm,
                      diag)
