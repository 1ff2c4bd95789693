"""``solve_mpc``: receding-horizon collocation in closed loop on the continuous model.

Every ``every_s`` seconds the controller solves the horizon NLP (:class:`~hevoc.mpc.horizon.HorizonNLP`,
built once) from the measured SOE over the next ``horizon_s`` seconds of predicted request
(:mod:`hevoc.mpc.predictors`), warm-started from the previous plan shifted, and applies the plan's
first ``every_s`` seconds to the plant (:class:`hevoc.closed_loop.Plant`: the storage power of the
plan, moved by the difference between the true and the predicted bus power, i.e. the genset holds
its planned power and the storage takes the prediction error; the SOE by the problem's exact step).

The SOE left at the horizon's end is priced by a co-state estimate and steered to a reference
(module notes of :mod:`hevoc.mpc.horizon`):

``costate_source="cs"`` (default)
    ``lambda0`` of the charge-sustaining optimum of the same cycle (collocation on the problem, or
    on its charge-sustaining variant: same model, cycle, window and initial SOE), the knowledge of
    the future the seed's i-ECMS has too (4.84);
``costate_source="adaptive"``
    no knowledge of the cycle: ``lambda(t) = lambda_prior + k_i int (zeta - zeta_ref) dt`` with
    ``lambda_prior = -m1' E`` (the fuel a joule of genset electricity costs, times the storage
    energy) and adaptive ECMS's integral gain (:data:`hevoc.ecms.K_P_PER_LAMBDA` /
    :data:`hevoc.ecms.T_I_S`);
``lambda0_g``
    a given co-state (grams per unit SOE) overrides both.

The reference is ``zeta_ref`` (default the initial SOE) less the SOE the predicted speed at the
horizon's end would regenerate (``0.8 m v^2 / 2E``, the anticipation of the ECMS family, kept 2 %
of the window inside the bounds); the quadratic weight is
``k_q = soe_weight |lambda| / (window / 2)``: at half a window from the reference the steering adds
``soe_weight`` of the co-state to the price of the SOE.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .._checks import finite
from ..closed_loop import Plant, closed_loop_solution
from ..errors import ParameterError
from ..options import MPCOptions, takes
from .horizon import HorizonNLP
from .predictors import make_predictor

__all__ = ["solve_mpc", "charge_sustaining_costate_g", "solve_time_figures"]


def charge_sustaining_costate_g(problem) -> float:
    """``lambda0`` (g per unit SOE) of the charge-sustaining optimum of ``problem``'s cycle by
    collocation: the problem itself when it is charge-sustaining, else its charge-sustaining variant."""
    from ..collocation import solve_collocation
    from ..formulations import ChargeSustaining
    from ..problem import Problem

    p = problem
    if p.formulation.final_soe != "fixed" or p.mode != "cs":
        p = Problem(p.model, p.cycle, ChargeSustaining(), zeta_min=p.zeta_min, zeta_max=p.zeta_max,
                    zeta_initial=p.zeta_initial, cap_power=p.cap_power, soe_correction_eps=p.soe_correction_eps,
                    name=f"{p.cycle.name}-cs")
    return float(solve_collocation(p).lambda0_g)


def solve_time_figures(seconds) -> dict:
    """Median, 95th percentile and maximum of per-step solve times, in ms."""
    s = np.asarray(seconds, dtype=float) * 1e3
    if not s.size:
        return {"median_ms": math.nan, "p95_ms": math.nan, "max_ms": math.nan}
    return {"median_ms": float(np.median(s)), "p95_ms": float(np.percentile(s, 95)), "max_ms": float(s.max())}


def _steps_within(t_s, k, seconds) -> int:
    """Steps from node ``k`` whose start lies less than ``seconds`` after ``t_k`` (at least one)."""
    t = np.asarray(t_s)
    return max(1, int(np.searchsorted(t[:-1], t[k] + seconds - 1e-9, side="left") - k))


@takes(MPCOptions)
def solve_mpc(problem, *, horizon_s: float = 30.0, every_s: float = 1.0, predictor="perfect", decay_s: float = 20.0,
              costate_source: str = "cs", lambda0_g: float | None = None, zeta_ref: float | None = None,
              soe_weight: float = 0.1, transcription: str = "auto", tol: float = 1e-8, max_iter: int = 200,
              ipopt_options: dict | None = None):
    """Model predictive control: receding-horizon collocation in closed loop (see the module notes).

    Parameters
    ----------
    problem : hevoc.Problem
    horizon_s : float
        Length of each horizon, s.
    every_s : float
        The plan is re-solved every ``every_s`` seconds (at least every step).
    predictor : {"perfect", "constant", "decay"} or callable
        What the horizon knows of the future request (:mod:`hevoc.mpc.predictors`).
    decay_s : float
        Time constant of the ``"decay"`` predictor, s.
    costate_source : {"cs", "adaptive"}
        Where the terminal co-state estimate comes from (module notes).
    lambda0_g : float, optional
        A given terminal co-state, g per unit SOE (overrides ``costate_source``).
    zeta_ref : float, optional
        The terminal SOE reference (default: the initial SOE), before the regeneration anticipation.
    soe_weight : float
        Weight of the quadratic steering to the reference (module notes), >= 0.
    transcription : {"auto", "trapezoidal", "rk4"}
        The horizon's transcription (as collocation's).
    tol, max_iter : float, int
        Ipopt's tolerance and iteration limit per horizon.
    ipopt_options : dict, optional
        Further Ipopt options.

    Returns
    -------
    Solution
        ``method="mpc"``; ``lambda_g`` the co-state of each plan's first interval (its defect
        multiplier, mapped as in collocation) where a plan was solved. Diagnostics: ``solve_time``
        (``median_ms, p95_ms, max_ms`` of the Ipopt calls, wall clock) and ``solve_cpu`` (the same in
        process CPU time, less sensitive to a loaded machine), ``solves``, ``failed_solves`` (Ipopt
        did not converge: the previous plan, shifted, was applied), ``iterations_median``,
        ``bms_steps`` (steps the plant shortened to keep the SOE window), ``lambda_estimate_g``,
        ``build_s`` (the NLP, built once), ``costate_s`` (the charge-sustaining optimum behind the
        estimate). ``success`` False with the status naming it if the SOE left its bounds.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(120), mode="cs")
    >>> sol = hevoc.solve(p, method="mpc", horizon_s=20, lambda0_g=-2385.6)
    >>> sol.success, sol.diagnostics["solves"], sol.diagnostics["failed_solves"]
    (True, 120, 0)
    """
    t0 = time.perf_counter()
    p = problem
    grams = p.formulation.grams_per_unit(p)
    t_cost = time.perf_counter()
    if lambda0_g is not None:
        lam_ref, source = finite(lambda0_g, "lambda0_g") / grams, "given"
    elif costate_source == "cs":
        lam_ref, source = charge_sustaining_costate_g(p) / grams, "cs"
    else:
        lam_ref, source = -p.model.genset.marginal_gpJ * p.model.energy_J / grams, "adaptive"
    costate_s = time.perf_counter() - t_cost
    ref = p.zeta_initial if zeta_ref is None else finite(zeta_ref, "zeta_ref")
    if not p.zeta_min <= ref <= p.zeta_max:
        raise ParameterError(f"zeta_ref={ref!r} must lie inside the SOE bounds [{p.zeta_min}, {p.zeta_max}]")
    window = p.zeta_max - p.zeta_min
    k_q = soe_weight * abs(lam_ref) / (0.5 * window)
    k_i = 0.0
    if source == "adaptive":
        from ..ecms import K_P_PER_LAMBDA, T_I_S

        k_i = K_P_PER_LAMBDA * 0.06 / window * abs(lam_ref) / T_I_S
    h_min = float(np.min(p.h_s))
    n = max(1, min(p.n_steps, int(math.ceil(horizon_s / h_min - 1e-9))))
    nlp = HorizonNLP(p, n, transcription, tol, max_iter, ipopt_options)
    pred = make_predictor(p, predictor, decay_s)
    plant = Plant(p)
    from ..ecms import REF_MARGIN, REGEN_FRACTION

    mass = p.model.vehicle.mass_kg
    room = REF_MARGIN * window

    N = p.n_steps
    zeta = np.empty(N + 1)
    P = np.empty(N)
    lam_nodes = np.full(N + 1, np.nan)
    zeta[0] = p.zeta_initial
    walls, cpus, iters = [], [], []
    failed, integral = 0, 0.0
    plan, plan_k, k = None, 0, 0
    while k < N:
        if not np.isfinite(zeta[k]):  # the storage left its model's domain (a forced discharge emptied it)
            zeta[k:], P[k:] = np.nan, np.nan
            break
        data = pred.horizon(k, n)
        lam = lam_ref + k_i * integral
        m_k = mass if p.cycle.mass_kg is None else float(p.cycle.mass_kg[min(k + 1, N)])
        z_ref = float(np.clip(ref - REGEN_FRACTION * 0.5 * m_k * data.speed_end_mps ** 2 / p.model.energy_J,
                              p.zeta_min + room, p.zeta_max - room))
        new = nlp.solve(zeta[k], data, lam, z_ref, k_q, None if plan is None else nlp.shifted(plan, k - plan_k))
        walls.append(new.wall_s)
        cpus.append(new.cpu_s)
        iters.append(new.iterations)
        if not new.success:
            failed += 1
        if new.success or plan is None:  # a failed solve follows the previous plan (the first: its iterate)
            plan, plan_k = new, k
            if new.success:
                lam_nodes[k] = new.lambda0 * grams
        for j in range(min(_steps_within(p.t_s, k, every_s), N - k)):
            i = min(k + j - plan_k, n - 1)
            # the genset holds its planned power: the storage takes the prediction error of the bus power
            P_des = plan.P_W[i] + p.P_bus_W[k + j] - plan.P_bus_W[i]
            P[k + j], zeta[k + j + 1], _ = plant.step(k + j, zeta[k + j], P_des)
            integral += (zeta[k + j] - ref) * p.h_s[k + j]
        k += j + 1
    extra = {
        "horizon_s": float(horizon_s), "horizon_steps": n, "every_s": float(every_s), "predictor": pred.name,
        "transcription": nlp.transcription, "nlp_variables": nlp.n_variables, "nlp_constraints": nlp.n_rows,
        "solves": len(walls), "failed_solves": failed, "iterations_median": float(np.median(iters)) if iters else 0.0,
        "solve_time": solve_time_figures(walls), "solve_cpu": solve_time_figures(cpus),
        "costate_source": source, "lambda_estimate_g": float(lam_ref * grams), "k_q": float(k_q), "k_i": float(k_i),
        "zeta_ref": ref, "bms_steps": plant.bms_steps, "build_s": nlp.build_s, "costate_s": costate_s,
        "blas_threads": nlp.blas_threads,
    }
    status = "completed" if not failed else f"completed with {failed} failed horizon solve(s) (previous plan applied)"
    return closed_loop_solution(p, "mpc", zeta, P, lam_nodes, t0, extra, status=status,
                                iterations=int(np.sum(iters)), transcription_s=nlp.build_s + costate_s)
