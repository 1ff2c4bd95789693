"""The :class:`~hevoc.solution.Solution` of a general-model method, built the same way by all.

Table: one row per time node: ``t_s``; every state; every continuous and discrete control,
signal, output and cost term (step values: the value of the step that starts at the node, NaN
on the last row); the co-state of every state (:func:`costate_column`); the multipliers of the
path constraints where the method has them (``mu_<name>``); ``lambda_resolved``.

Scalars: ``method, mode, problem, n_steps, states, fuel_g, cost_g, cost, initial_state,
final_state, final_state_method, state_model_error, bound_violation, lambda0, lambda_final,
status, success, iterations, build_s, solve_s, wall_s``; for a model with a state ``zeta``
(the SOE) also the one-state keys with their meaning (``zeta_initial, zeta_final, delta_zeta,
lambda0_g, lambda_final_g, soe_model_error, soe_bound_violation``; ``fuel_corrected_g`` where
the problem prices the SOE change). Method-specific figures go to ``scalars["diagnostics"]``
and can never overwrite a common key. Fuel, cost and final states are re-evaluated on the
continuous model (RK4) from the method's controls.
"""

from __future__ import annotations

import numpy as np

from ..solution import Solution

__all__ = ["build_ocp_solution", "costate_column"]

#: relative tolerance (of each state's range) under which a bound violation of the re-evaluated
#: trajectory is the method's discretisation, not a failure
BOUND_TOLERANCE = 1e-5
#: relative tolerance (of max(1, |bound|)) of the control bounds and path constraints re-checked on
#: the returned controls (Ipopt's bound relaxation is 1e-8 of a bound)
CONTROL_TOLERANCE = 1e-6
#: methods that impose the final conditions (a miss makes their Solution unsuccessful; a causal
#: strategy cannot impose a fixed final value, and its status only says so, but a final window is a
#: bound it must keep)
IMPOSES_FINAL_CONDITIONS = ("collocation", "dp", "pmp")


def _control_violations(problem, X, U, D) -> dict:
    """``{control or path constraint: number of steps}`` where the returned controls leave their
    bounds (at the step's start state) or a path constraint is violated (at the step's start)."""
    fn = problem.functions
    n = problem.n_steps
    out = {}
    xk = X[:, :-1]
    if fn.nu:
        lo, hi = fn.numpy("control_bounds")(xk, D, problem.W)
        lo = np.broadcast_to(lo, (fn.nu, n))
        hi = np.broadcast_to(hi, (fn.nu, n))
        for i, name in enumerate(problem.model.control_names):
            # relative to the control's magnitude over the horizon, as the path constraints below
            # (the collocation scales its bound rows by the control's scale: a bound near zero at
            # one step is met to that scale's tolerance, not to the step's own)
            finite_b = np.abs(np.concatenate([lo[i], hi[i]]))
            finite_b = finite_b[np.isfinite(finite_b)]
            tol = CONTROL_TOLERANCE * max(1.0, float(finite_b.max()) if finite_b.size else 1.0)
            bad = ~((U[i] >= lo[i] - tol) & (U[i] <= hi[i] + tol))
            if bad.any():
                out[name] = int(bad.sum())
    if problem.model.paths:
        g = np.broadcast_to(fn.numpy("path")(xk, U, D, problem.W)[0], (len(problem.model.paths), n))
        for i, p in enumerate(problem.model.paths):
            lo_t = CONTROL_TOLERANCE * max(1.0, abs(p.lower)) if np.isfinite(p.lower) else 0.0
            hi_t = CONTROL_TOLERANCE * max(1.0, abs(p.upper)) if np.isfinite(p.upper) else 0.0
            scale = CONTROL_TOLERANCE * max(1.0, float(np.nanmax(np.abs(g[i]))))
            bad = ~((g[i] >= p.lower - lo_t - scale) & (g[i] <= p.upper + hi_t + scale))
            if bad.any():
                out[p.name] = int(bad.sum())
    return out


def costate_column(state: str, cost_unit: str = "g") -> str:
    """Name of the co-state column of ``state``: ``lambda_g`` for the SOE ``zeta`` (cost units
    per unit SOE, as the one-state Solution), ``lambda_<state>_<cost unit>`` otherwise (cost units
    per unit of the state, e.g. ``lambda_T_K_g``: grams per kelvin).

    >>> costate_column("zeta"), costate_column("T_K")
    ('lambda_g', 'lambda_T_K_g')
    """
    return f"lambda_{cost_unit}" if state == "zeta" else f"lambda_{state}_{cost_unit}"


def build_ocp_solution(problem, method: str, X, U, D, Lam, *, status: str, success: bool, iterations: int,
                       solve_s: float, lambda_resolved=None, path_multipliers=None, diagnostics=None) -> Solution:
    """Assemble the Solution of ``method`` (see the module docstring).

    ``X``: ``(nx, n + 1)`` the method's own states at the nodes; ``U``: ``(nu, n)``; ``D``:
    ``(nd, n)``; ``Lam``: ``(nx, n + 1)`` co-states (NaN where the method has none);
    ``path_multipliers``: ``(ng, n)`` or None.
    """
    fn = problem.functions
    model = problem.model
    n = problem.n_steps
    X = np.asarray(X, dtype=float).reshape(fn.nx, n + 1)
    U = np.asarray(U, dtype=float).reshape(fn.nu, n)
    D = np.zeros((fn.nd, n)) if D is None else np.asarray(D, dtype=float).reshape(fn.nd, n)
    Lam = np.asarray(Lam, dtype=float).reshape(fn.nx, n + 1)
    sim = problem.simulate(U, D)
    xk = X[:, :-1]
    outs = fn.numpy("outputs")(xk, U, D, problem.W)[0] if model.outputs else np.zeros((0, n))
    _, fuel_rate, terms = fn.numpy("running")(xk, U, D, problem.W)

    def node(values):
        return np.concatenate([np.asarray(values, dtype=float).ravel(), [np.nan]])

    cols = {"t_s": problem.t_s}
    for i, s in enumerate(model.states):
        cols[s.name] = X[i]
    for i, c in enumerate(model.controls):
        cols[c.name] = node(U[i])
    for i, q in enumerate(model.discrete):
        cols[q.name] = node(D[i])
    for i, name in enumerate(model.signal_names):
        cols[name] = node(problem.W[i])
    for i, (name, _) in enumerate(model.outputs):
        cols[name] = node(outs[i])
    for i, (name, _) in enumerate(model.costs):
        cols[name] = node(np.broadcast_to(terms[i], (n,)))
    if "fuel_rate_gps" not in cols:
        cols["fuel_rate_gps"] = node(np.broadcast_to(fuel_rate[0], (n,)))
    for i, s in enumerate(model.states):
        cols[costate_column(s.name, model.cost_unit)] = Lam[i]
    if path_multipliers is not None and model.paths:
        mu = np.asarray(path_multipliers, dtype=float).reshape(len(model.paths), n)
        for i, p in enumerate(model.paths):
            cols[f"mu_{p.name}"] = node(mu[i])
    cols["lambda_resolved"] = (np.ones(n + 1, dtype=bool) if lambda_resolved is None
                               else np.asarray(lambda_resolved, dtype=bool).ravel())
    table = cols  # a DataFrame when the Solution's table is first read

    names = model.state_names
    xf = sim.x[:, -1]
    span = np.maximum(np.max(problem.x_hi, axis=1) - np.min(problem.x_lo, axis=1), 0.0)
    finite = np.isfinite(span) & (span > 0)
    viol = np.where(np.isfinite(sim.x).all(axis=1),
                    np.max(np.maximum(0.0, np.maximum(sim.x - problem.x_hi, problem.x_lo - sim.x)), axis=1),
                    np.inf)
    terminal = problem.terminal_cost(xf)
    cost = float(np.sum(sim.cost)) + terminal
    fuel = float(np.sum(sim.fuel_g))
    ok = bool(success)
    scale = np.where(finite, span, np.maximum(1.0, np.abs(problem.x0)))
    flagged = [k for i, k in enumerate(names) if viol[i] > BOUND_TOLERANCE * scale[i]]
    # every final condition (a fixed value, a window, the bounds at tf) on the re-evaluated state
    tol_f = BOUND_TOLERANCE * scale
    miss = [k for i, k in enumerate(names)
            if not (problem.x_final_lo[i] - tol_f[i] <= xf[i] <= problem.x_final_hi[i] + tol_f[i])]
    control_violations = _control_violations(problem, X, U, D)
    if ok and flagged:
        ok = False
        status = f"{status}; leaves the bounds of {', '.join(flagged)}"
    if ok and control_violations:
        ok = False
        status = f"{status}; violates {', '.join(f'{k} at {v} step(s)' for k, v in control_violations.items())}"
    # a final window is a bound at tf, which a causal strategy must keep too (a fixed final value it
    # cannot impose: its status only says so)
    windows = [k for k in miss if problem.final_kind.get(k) == "window"]
    if miss and (method in IMPOSES_FINAL_CONDITIONS or windows):
        ok = False
    if miss:
        status = f"{status}; final condition of {', '.join(miss)} not met"
    for k in windows:
        i = names.index(k)
        status = (f"{status} (final window of {k} [{problem.x_final_lo[i]:g}, {problem.x_final_hi[i]:g}], "
                  f"reached {xf[i]:.6g})")
    if ok and (not np.isfinite(cost)):
        ok = False
        status = f"{status}; cost not finite"
    grams = float(problem.grams_per_unit)
    scalars = {
        "method": method,
        "mode": problem.mode,
        "problem": problem.name,
        "cycle": getattr(problem.cycle, "name", None),
        "n_steps": n,
        "states": list(names),
        "fuel_g": fuel,
        "cost_g": cost * grams,
        "cost": cost,
        "cost_unit": model.cost_unit,
        "initial_state": {k: float(problem.x0[i]) for i, k in enumerate(names)},
        "final_state": {k: float(xf[i]) for i, k in enumerate(names)},
        "final_state_method": {k: float(X[i, -1]) for i, k in enumerate(names)},
        "final_condition_error": {k: float(xf[i] - problem.x_final_lo[i]) for i, k in enumerate(names)
                                  if problem.fixed_final[i]},
        "final_condition_met": not miss,
        "control_violations": control_violations,
        "state_model_error": {k: float(np.max(np.abs(sim.x[i] - X[i]))) for i, k in enumerate(names)},
        "bound_violation": {k: float(viol[i]) for i, k in enumerate(names)},
        "state_bounds": {k: [float(problem.x_lo[i].min()), float(problem.x_hi[i].max())] for i, k in enumerate(names)},
        "state_units": {s.name: s.unit for s in model.states},
        "control_units": {c.name: c.unit for c in model.controls},
        "lambda0": {k: float(Lam[i, 0]) for i, k in enumerate(names)},
        "lambda_final": {k: float(Lam[i, -1]) for i, k in enumerate(names)},
        "status": status,
        "success": ok,
        "iterations": int(iterations),
        "build_s": problem.build_s,
        "solve_s": float(solve_s),
        "wall_s": problem.build_s + float(solve_s),
    }
    if "P_unmet_W" in model.signal_names:  # a model that caps its demand (cap_power): what it could not serve
        unmet = problem.W[model.signal_names.index("P_unmet_W")]
        scalars["unmet_energy_J"] = float(np.sum(unmet * problem.h_s))
        scalars["capped_steps"] = int(np.count_nonzero(unmet > 0))
    if "zeta" in names:
        i = names.index("zeta")
        scalars.update({
            "zeta_min": float(problem.x_lo[i].min()),
            "zeta_max": float(problem.x_hi[i].max()),
            "zeta_initial": float(problem.x0[i]),
            "zeta_final": float(xf[i]),
            "zeta_final_method": float(X[i, -1]),
            "delta_zeta": float(xf[i] - problem.x0[i]),
            "soe_model_error": scalars["state_model_error"]["zeta"],
            "soe_bound_violation": float(viol[i]),
            "lambda0_g": float(Lam[i, 0]) * grams,
            "lambda_final_g": float(Lam[i, -1]) * grams,
        })
        if problem.soe_correction_gpu is not None:
            scalars["fuel_corrected_g"] = fuel + (problem.x0[i] - xf[i]) * problem.soe_correction_gpu
    scalars["diagnostics"] = dict(diagnostics or {})
    return Solution(table=table, scalars=scalars, source=problem)
