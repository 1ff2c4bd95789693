"""``solve_collocation``: the one-state problem by direct collocation with Ipopt (the method's
options, its transcription, starting point, the solve, and the Solution)."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .._threads import single_threaded_blas
from ..errors import ParameterError, SolverError
from ..guess import constant_power_guess
from ..options import CollocationOptions, takes
from ..solution import Solution, WarmStart, build_solution
from .base import objective_scale
from .ipopt import IPOPT_DEFAULTS, ipopt_settings
from .start import WARM_START_OPTIONS, check_warm_start, starting_point
from .transcriptions import make_transcription

__all__ = ["solve_collocation", "check_memory", "BYTES_PER_NLP_ENTRY"]

#: memory per NLP variable or constraint row (CasADi's expressions and derivatives, Ipopt, MUMPS's
#: factor), measured on UDDS (peak RSS above the loaded problem, divided by variables + rows):
#: trapezoidal 32 intervals per step 1.6 kB, Radau degree 3 with 8 intervals 1.7 kB, Radau on the
#: steps 2.6 kB; the estimate takes the lowest, so that it refuses only meshes that cannot fit
BYTES_PER_NLP_ENTRY = 1500.0

#: the presolve's Ipopt tolerance (the solve's where that is looser): its point starts the solve, whose
#: own equations put it ~5e-5 (scaled) from their optimum anyway (the truck's shift), so the presolve
#: need not reach 1e-10: the shift 30 -> 29 presolve iterations, its solve still 1, the same optimum
#: (68190.4607349 g) and model error (1.9e-11); its first 3,900 / 7,800 / 15,600 steps unchanged
#: (25 / 28 / 28). Looser is not free: at 1e-6 the presolve took 28 and the model error rose to 2.2e-10
PRESOLVE_TOL = 1e-8

#: the presolve's own Ipopt options: no bound multipliers for the fixed variables (the initial SOE),
#: which Ipopt (3.14) otherwise recovers from the gradient of the Lagrangian at every iteration for
#: CasADi's intermediate callback (``TNLP::get_curr_iterate``, ``TNLPAdapter::ResortBoundMultipliers``):
#: one more objective gradient evaluation per iteration, outside Ipopt's cache (CasADi's
#: ``n_call_nlp_grad_f`` 2 per iteration, Ipopt's own count 1). The solve that starts from the
#: presolve's point does not read them (a fixed variable is no variable of Ipopt's), so its iterates
#: and optimum are the same to the bit; the solve itself keeps them (its multipliers are the
#: solution's, :class:`hevoc.solution.WarmStart`, the sensitivities). The truck's shift: the presolve's
#: nlp_grad_f calls 62 -> 31 (29 iterations; one call 2.3 ms, ~0.07 s a solve), the point, multipliers
#: and solution table the same to the bit as 14d5747's
PRESOLVE_IPOPT = {"fixed_variable_treatment": "make_parameter_nodual"}


def check_memory(problem, transcription: str, degree: int, intervals_per_step: int, steps_per_interval: int) -> None:
    """Refuse, before building anything, a mesh whose NLP does not fit in memory
    (:func:`hevoc._memory.check_fits`): ``BYTES_PER_NLP_ENTRY`` per variable and constraint row, the
    rows and variables counted from the mesh (intervals x collocation points, per cycle step a control
    and, with SOE-dependent storage limits, two path rows per interval)."""
    from .._memory import check_fits

    N = problem.n_steps
    S = N * int(intervals_per_step) if int(steps_per_interval) <= 1 else -(-N // int(steps_per_interval))
    points = int(degree) if transcription == "radau" else 1
    states = S * points + 1
    rows = S * points + problem.brake_steps.size + (2 * S if problem.soe_dependent_bounds else 0)
    variables = states + N + problem.brake_steps.size
    parts = {"NLP": BYTES_PER_NLP_ENTRY * (variables + rows), "mesh arrays": 8.0 * 8 * S}
    check_fits(sum(parts.values()), f"collocation on {problem.name} ({S} mesh intervals: {N} steps x "
               f"intervals_per_step={intervals_per_step}, about {variables + rows:,} NLP variables and rows)",
               "intervals_per_step (or the Radau degree, or the cycle's length)", parts)


def _strategy(options: dict, fallback: dict | None) -> str:
    """What Ipopt ran, for the diagnostics: the transcription's own options (``name=value``), Ipopt's
    defaults, or the defaults after the transcription's options failed (their status, iterations)."""
    own = ", ".join(f"{k}={v}" for k, v in options.items())
    if fallback is not None:
        return f"defaults after {own}: {fallback['status']} in {fallback['iterations']} iterations"
    return own or "defaults"


def _holds_twin(nlp) -> bool:
    """Whether the NLP of :meth:`~hevoc.collocation.base.Transcription.build` holds the presolve
    twin's equations too (its parameter ``p`` picks them)."""
    return "p" in nlp and nlp["p"].numel() == 1


def _presolve(tr, twin, nlp, scale, x0, ipopt, bounds):
    """Solve the transcription's cheaper twin (:meth:`~hevoc.collocation.base.Transcription.presolve`,
    or None) from the starting point ``x0``: ``nlp`` at ``p = 1`` when it holds the twin's
    equations, else the twin's own NLP; ``ipopt(nlp, nlpsol_options)`` makes the solver,
    ``bounds`` are ``tr``'s (``lbx, ubx, lbg, ubg``), the twin's too. Returns None without a twin,
    else its status, iterations, wall time and its NLP point as the next start."""
    if twin is None:
        return None
    t = time.perf_counter()
    if _holds_twin(nlp):
        solver, pick = ipopt(nlp, tr.nlpsol_options), {"p": 1.0}
    else:
        nlp = twin.build(scale)[0]
        if twin.signature != tr.signature:  # not the same NLP: its point would not start this one
            return None
        solver, pick = ipopt(nlp, twin.nlpsol_options), {}
    res = solver(**bounds, **x0, **pick)
    stats = solver.stats()
    # CasADi's own DMs (not numpy arrays: CasADi converts ~0.3 us per element each way)
    start = {"x0": res["x"], "lam_x0": res["lam_x"], "lam_g0": res["lam_g"]}
    return {"name": twin.describe(), "success": bool(stats.get("success", False)),
            "status": str(stats.get("return_status", "unknown")), "iterations": int(stats.get("iter_count", 0)),
            "gradients": int(stats.get("n_call_nlp_grad_f", 0)), "wall_s": time.perf_counter() - t, "start": start}


def _presolve_summary(presolved) -> str:
    """What the presolve did, for the diagnostics ("none" without one)."""
    if presolved is None:
        return "none"
    used = "its point started this solve" if presolved["success"] else "not used"
    return (f"{presolved['name']}: {presolved['status']} in {presolved['iterations']} iterations "
            f"({presolved['gradients']} objective gradients), {presolved['wall_s']:.2f} s; {used}")


def _solve_nlp(tr, scale, warm_start, start, guess, tol, max_iter, verbose, ipopt_options, restart=None) -> dict:
    """Build ``tr``'s NLP and solve it with Ipopt from the starting point (the presolve first, when
    the transcription has one; the globalized defaults after the transcription's own options
    failed), or from ``restart`` (the NLP point of the previous round of path rows,
    :meth:`~hevoc.collocation.base.Transcription.restart_point`: no presolve). Returns the result,
    Ipopt's stats, the fallback and presolve records, the iterations and the build and solve wall
    times."""
    t0 = time.perf_counter()
    # one NLP for the presolve and this solve where the transcription can (its parameter p picks
    # the twin's equations): the truck's shift built one NLP graph instead of two (the
    # twin's own build cost 0.33 s CPU)
    twin = tr.presolve()
    nlp, lbx, ubx, lbg, ubg = tr.build(scale, twin)
    if restart is None:
        x0, start_opts = starting_point(tr, warm_start, start, guess, scale, tr.n_rows(lbg.size))
    else:
        x0, start_opts = restart, WARM_START_OPTIONS
    x0 = tr.nlp_point(x0)  # the canonical start in the NLP's own variables
    # the bounds as CasADi's DMs once for every solver call (CasADi converts ~0.3 us per element)
    bounds = {"lbx": ca.DM(lbx), "ubx": ca.DM(ubx), "lbg": ca.DM(lbg), "ubg": ca.DM(ubg)}
    if _holds_twin(nlp):
        bounds["p"] = 0.0  # this transcription's own equations (the presolve sets p = 1)

    def ipopt(base, iterations, nlp=nlp, nlpsol_options=tr.nlpsol_options, start_opts=start_opts, tol=tol):
        opts = ipopt_settings(base, tol, iterations, verbose, ipopt_options)
        opts.update(start_opts)
        nlpsol_options = {"ipopt": opts, "print_time": False, "error_on_fail": False, "no_nlp_grad": True,
                          "calc_lam_p": False, **nlpsol_options}
        try:
            return ca.nlpsol("hevoc_collocation", "ipopt", nlp, nlpsol_options)
        except RuntimeError as exc:
            raise ParameterError(f"Ipopt rejected the options {ipopt_options!r}: {exc}") from None

    presolved = None
    if start_opts is not WARM_START_OPTIONS:
        presolved = _presolve(tr, twin, nlp, scale, x0,
                              lambda n, o: ipopt({**IPOPT_DEFAULTS, **tr.ipopt_options, **PRESOLVE_IPOPT}, max_iter,
                                                 n, o, tol=max(tol, PRESOLVE_TOL)),
                              {k: v for k, v in bounds.items() if k != "p"})
        if presolved is not None and presolved["success"]:
            x0, start_opts = presolved["start"], WARM_START_OPTIONS
    used_before = presolved["iterations"] if presolved is not None else 0
    presolve_s = presolved["wall_s"] if presolved is not None else 0.0
    solver = ipopt(dict(IPOPT_DEFAULTS, **tr.ipopt_options), max_iter - used_before, start_opts=start_opts)
    t1 = time.perf_counter() - presolve_s  # the presolve (its NLP built and solved) counts as solving
    res = solver(**bounds, **x0)
    stats = solver.stats()
    fallback = None
    used = int(stats.get("iter_count", 0)) + used_before
    if tr.ipopt_options and not stats.get("success", False) and used < max_iter:
        # the transcription's own options are not globalized (rk4: Mehrotra's predictor-corrector):
        # the same start again with Ipopt's globalized defaults, within what is left of max_iter
        fallback = {"options": dict(tr.ipopt_options), "status": str(stats.get("return_status", "unknown")),
                    "iterations": used}
        solver = ipopt(IPOPT_DEFAULTS, max_iter - used, start_opts=start_opts)
        res = solver(**bounds, **x0)
        stats = solver.stats()
    iterations = int(stats.get("iter_count", 0)) + (fallback["iterations"] if fallback else used_before)
    point = tr.canonical_point(res["x"], res["lam_x"], res["lam_g"])
    return {"res": res, "point": point, "rows": int(lbg.size), "stats": stats, "fallback": fallback,
            "presolved": presolved, "iterations": iterations,
            "success": bool(stats.get("success", False)), "build_s": t1 - t0,
            "solve_s": time.perf_counter() - t1}


@takes(CollocationOptions)
def solve_collocation(
    problem,
    *,
    transcription: str = "auto",
    degree: int = 3,
    intervals_per_step: int = 1,
    steps_per_interval: int = 1,
    warm_start: Solution | None = None,
    start: str = "pmp",
    tol: float = 1e-10,
    max_iter: int = 1000,
    ipopt_options: dict | None = None,
    verbose: bool = False,
) -> Solution:
    """Solve ``problem`` by direct collocation with Ipopt (MUMPS).

    Parameters
    ----------
    problem : hevoc.Problem
    transcription : {"auto", "trapezoidal", "rk4", "radau"}
        See the module notes; ``"auto"``: trapezoidal when the rates do not depend on the SOE,
        else ``"rk4"``.
    degree : int
        Radau degree, 1 to 5 (ignored for trapezoidal).
    intervals_per_step : int
        Mesh intervals per cycle step (finer mesh), >= 1.
    steps_per_interval : int
        Cycle steps per mesh interval (coarser mesh, trapezoidal only), >= 1.
    warm_start : Solution, optional
        An earlier solution: its primal values (and multipliers, if it came from the same
        transcription of a problem of the same size) start Ipopt.
    start : {"pmp", "primal", "zero"}
        Starting point when there is no ``warm_start``. ``"primal"``: the storage delivers one
        constant power (clipped to each step's bounds) whose level makes the SOE end where it
        starts, the structure of the optimum for an affine fuel map and a constant V_oc.
        ``"pmp"`` (default): the same, and when the final SOE is fixed also the multipliers of a
        constant co-state estimated from the guess's interior steps (``lambda = -L_P / f_P``),
        with Ipopt's warm-start options. ``"zero"``: no storage power, constant SOE.
    tol : float
        Ipopt's convergence tolerance.
    max_iter : int
        Ipopt's iteration limit.
    ipopt_options : dict, optional
        Further Ipopt options (names as in Ipopt's documentation).
    verbose : bool
        Print Ipopt's iteration log.

    Returns
    -------
    Solution
        ``method="collocation"``; ``lambda_g`` from the multipliers of the collocation equations.

    Raises
    ------
    SolverError
        If Ipopt does not converge; ``.status``, ``.iterations`` and ``.last_iterate``.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> sol = solve_collocation(p)
    >>> round(sol.fuel_g, 1), round(sol.lambda0_g, 1)
    (845.4, -2385.6)
    """
    t0 = time.perf_counter()
    # the options are validated by CollocationOptions (hevoc.options)
    check_memory(problem, transcription, degree, intervals_per_step, steps_per_interval)
    tr = make_transcription(problem, transcription, degree, intervals_per_step, steps_per_interval)
    guess = constant_power_guess(problem)
    check_warm_start(problem, warm_start)
    scale = objective_scale(problem, guess[0])
    blas = single_threaded_blas()
    tr.start_path_rows()
    iterations, rounds, build_s, restart = 0, 0, 0.0, None
    t_loop = time.perf_counter()
    while True:  # until no path row the NLP left out is violated (at most every row added once)
        rounds += 1
        run = _solve_nlp(tr, scale, warm_start, start, guess, tol, max_iter - iterations, verbose, ipopt_options,
                         restart)
        iterations += run["iterations"]
        build_s += run["build_s"]
        w, lam_x, lam_g = run["point"]  # canonical (tr.canonical_point)
        if not run["success"] or not tr.add_violated_path_rows(w):
            break
        # the next round from this one's point (its multipliers, the added rows' zero)
        restart = tr.restart_point(w, lam_x, lam_g)
    stats, fallback, presolved = run["stats"], run["fallback"], run["presolved"]
    t2 = time.perf_counter()
    t1 = t_loop + build_s  # transcription_s: before the loop and the NLP builds; solve_s: the rest
    status, success = str(stats.get("return_status", "unknown")), bool(stats.get("success", False))
    zeta_rows, u, brake, lam_rows = tr.unpack(w, lam_g, scale)
    extra = {
        "transcription": tr.name, "degree": tr.d, "intervals_per_step": intervals_per_step,
        "steps_per_interval": steps_per_interval, "nlp_variables": int(w.size),
        "nlp_constraints": run["rows"], "objective_scale": scale, "nlp_kernel": tr.kernel,
        "blas_threads": blas, "ipopt_strategy": _strategy(tr.ipopt_options, fallback),
        "presolve": _presolve_summary(presolved), "path_rows": tr.path_rows_summary(rounds),
        "warm_start": WarmStart(tr.signature, w, lam_x, lam_g),
    }
    lambda_g = lam_rows * problem.formulation.grams_per_unit(problem)
    sol = build_solution(problem, "collocation", zeta_rows, u, lambda_g, P_brake_W=brake, status=status,
                         success=success, iterations=iterations, transcription_s=t1 - t0, solve_s=t2 - t1,
                         extra=extra)
    if success and not sol.success:  # Ipopt converged, but the re-evaluated trajectory is invalid
        raise SolverError(
            f"collocation on {problem.name} ({tr.name}): {sol.status}; the last iterate is in .last_iterate",
            status=sol.status, iterations=iterations, last_iterate=sol)
    if not success:
        if status == "Invalid_Number_Detected":
            status_hint = ("; the cost or the model is not finite (NaN or inf) at the starting point or "
                           "an iterate: check a custom cost's domain (sqrt or log of a negative value, a division by "
                           "zero)")
        else:
            status_hint = ""
        raise SolverError(
            f"Ipopt did not converge on {problem.name} ({tr.name}): status {status} after "
            f"{iterations} iterations{status_hint}; the last iterate is in .last_iterate",
            status=status, iterations=iterations, last_iterate=sol)
    return sol
