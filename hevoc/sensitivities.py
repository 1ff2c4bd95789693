"""Sensitivities of the optimum: how the optimal cost, the final SOE and the fuel of a collocation
solution change with the problem's parameters (``vehicle.mass_kg``, ``battery.energy_J``, ...).

``sensitivity(sol, ["vehicle.mass_kg", "battery.energy_J"])`` differentiates the solution's NLP
at its optimum (:mod:`hevoc.collocation.kkt`): the optimal cost by the envelope theorem (the
partial derivative of the NLP's Lagrangian in the parameter at the solution, bounds included),
the optimal point by the KKT system with the active set fixed, no re-solve. What the NLP's data
(objective, rows, variable and row bounds) do when a parameter moves comes from the one model:
the problem is built again from its file with the parameter at ``theta (1 +- step)``
(:meth:`hevoc.Problem.with_params`) and the same transcription's NLP evaluated at the solution
point, a central difference of functions that are exact to rounding (no solver in the loop:
the per-step request is linear in the mass, the storage and genset rates smooth in their
parameters), so every place a parameter enters, the power request, the brake split, the control
bounds, the SOE dynamics and the terminal price, is differentiated with the equations that are
solved, not a copy of them. The NLP's row and objective scalings are held at the solution's.

The result is a dict of figures with units in their names: ``cost_g``, ``zeta_final``,
``fuel_g`` (the NLP's), and per parameter ``dcost_g/d<name>``, ``dzeta_final/d<name>`` and
``dfuel_g/d<name>`` (the fuel only for costs whose running part is the fuel rate), e.g.
``dfuel_g/dvehicle.mass_kg`` in grams per kilogram.

Examples
--------
>>> import hevoc
>>> cycle = hevoc.cycles.load("udds").head(120)
>>> p = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
>>> s = hevoc.sensitivity(hevoc.solve(p), ["vehicle.mass_kg", "genset.m1_gpJ"])
>>> round(s["dcost_g/dvehicle.mass_kg"], 5), round(s["dzeta_final/dvehicle.mass_kg"], 12)
(0.01914, 0.0)
"""

from __future__ import annotations

import numbers
import pathlib

import casadi as ca
import numpy as np

from .errors import ParameterError, SensitivityError
from .formulations import ChargeSustaining, PlugIn, SoeCorrected

__all__ = ["sensitivity", "RELATIVE_STEP"]

#: relative step of the central differences of the NLP's data (not of re-solves): the data are
#: linear or smooth in the parameters and exact to rounding, so the truncation error (step^2) and
#: the rounding error (1e-16 / step) are both below 1e-9 of the derivative at 1e-5
RELATIVE_STEP = 1e-5

#: formulations whose running cost is the fuel rate (then d fuel = d cost - d terminal cost)
_FUEL_RUNNING = (ChargeSustaining, PlugIn, SoeCorrected)


def _parameter_values(problem, names) -> dict:
    """The current value of each dotted parameter of ``problem`` (validated names)."""
    from .config import parse_toml
    from .params import apply_params, check_name, parameters, table_keys

    record = getattr(problem, "provenance", None)
    if record is None:
        raise ParameterError(f"{problem!r} was not loaded from a problem file (no provenance): its parameters have "
                             "no names to differentiate by; load it with hevoc.load_problem")
    if isinstance(names, str) or not hasattr(names, "__iter__"):
        raise ParameterError(f"names must be a list of dotted parameter names, e.g. ['vehicle.mass_kg'], "
                             f"got {names!r}")
    names = list(names)
    if not names:
        raise ParameterError("names is empty: give at least one parameter, e.g. ['vehicle.mass_kg']")
    if len(set(names)) != len(names):
        raise ParameterError(f"names holds a parameter twice: {names!r}")
    data = apply_params(parse_toml(pathlib.Path(record.source)), record.params)
    keys = table_keys(data)
    for name in names:
        check_name(name, keys, "sensitivity names")
    table = parameters(record.source, record.params).set_index("key")["value"]
    values = {}
    for name in names:
        if name not in table.index:
            raise ParameterError(f"parameter '{name}' has no value in {record.source} (the model does not use it)")
        value = table[name]
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or isinstance(value, numbers.Integral):
            raise ParameterError(f"parameter '{name}' = {value!r} is not a continuous number: it has no derivative "
                                 "(an integer such as a cell count, a list or a name)")
        values[name] = float(value)
    return values


class _NlpData:
    """The solution's transcription of one problem: its NLP (CasADi graph) and bounds, with the
    scalings of the reference transcription, evaluated at a point."""

    def __init__(self, problem, options, scale, D=None) -> None:
        from .collocation.transcriptions import make_transcription

        self.problem = problem
        self.tr = make_transcription(problem, options["transcription"], options["degree"],
                                     options["intervals_per_step"], options["steps_per_interval"])
        if D is not None:
            self.tr.D = D
        self.nlp, *bounds = self.tr.graph_nlp(scale)
        self.bounds = tuple(np.asarray(b, dtype=float) for b in bounds)
        x, f, g = self.nlp["x"], self.nlp["f"], self.nlp["g"]
        lam = ca.MX.sym("lam", g.numel())
        self.fun = ca.Function("nlp_data", [x, lam], [f, g, ca.gradient(f + ca.dot(lam, g), x)])
        self.terminal = problem.functions()["terminal"]

    def at(self, w, lam_g):
        f, g, grad = self.fun(w, lam_g)
        return float(f), np.asarray(g).ravel(), np.asarray(grad).ravel()


def _options_of(sol) -> dict:
    if sol.scalars.get("method") != "collocation" or sol.warm_start is None:
        raise ParameterError(f"sensitivity needs a collocation solution of a one-state problem (it differentiates "
                             f"the NLP at its optimum), got method {sol.scalars.get('method')!r}")
    d = sol.diagnostics
    return {k: d[k] for k in ("transcription", "degree", "intervals_per_step", "steps_per_interval")}


def _resolve(ref: _NlpData, sol):
    """The reference NLP solved from the solution's point: the multipliers of exactly this NLP
    (the solve may have used the kernel form of it, which drops redundant path rows)."""
    from .collocation.ipopt import IPOPT_DEFAULTS, ipopt_settings
    from .collocation.start import WARM_START_OPTIONS

    ws = sol.warm_start
    lbx, ubx, lbg, ubg = ref.bounds
    args = {"x0": ws.x}
    opts = ipopt_settings(IPOPT_DEFAULTS, 1e-10, 200, False, None)
    if ws.lam_g.size == lbg.size and ws.x.size == lbx.size:
        args.update(lam_x0=ws.lam_x, lam_g0=ws.lam_g)
        opts.update(WARM_START_OPTIONS)
    solver = ca.nlpsol("hevoc_sensitivity", "ipopt", ref.nlp, {"ipopt": opts, "print_time": False,
                                                             "error_on_fail": False})
    res = solver(lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **args)
    if not solver.stats().get("success", False):
        raise SensitivityError(f"the solution's NLP did not converge again from its own point "
                               f"({solver.stats().get('return_status')}): no KKT point to differentiate at")
    return (np.asarray(res[k]).ravel() for k in ("x", "lam_x", "lam_g"))


def sensitivity(source, names, *, step: float = RELATIVE_STEP, **solve_options) -> dict:
    """Derivatives of the optimum with respect to named parameters, from the NLP's KKT system.

    Parameters
    ----------
    source : hevoc.Solution or hevoc.Problem
        A collocation solution of a one-state problem loaded from a file (``hevoc.load_problem``),
        or such a problem (solved first by collocation with ``solve_options``).
    names : list of str
        Dotted parameter names of the problem's file (``hevoc params NAME`` lists them), e.g.
        ``["vehicle.mass_kg", "battery.energy_J", "genset.m1_gpJ"]``; continuous numbers only.
    step : float
        Relative step of the central differences of the NLP's data (:data:`RELATIVE_STEP`).
    **solve_options
        Options of :func:`hevoc.solve_collocation` when ``source`` is a problem.

    Returns
    -------
    dict
        ``cost_g`` (or ``cost_<unit>``), ``zeta_final``, ``fuel_g`` (the NLP's, when the running cost
        is the fuel rate), ``parameters`` (name -> value), and per parameter ``dcost_g/d<name>``,
        ``dzeta_final/d<name>``, ``dfuel_g/d<name>``; ``stationarity`` (the KKT residual of the point)
        and ``envelope_gap`` (the largest difference between the envelope's dJ and the objective's
        derivative along the KKT system's dw, relative to the envelope's terms: ~1e-8 when the
        active set is consistent).

    Raises
    ------
    UnknownKeyError
        A name that is not a parameter of the problem (the nearest valid one named).
    ParameterError
        A parameter without a derivative (an integer, a list) or without a value; a solution of
        another method.
    SensitivityError
        The NLP's structure (its variables or rows) changes within the step, or the solution is no
        KKT point.
    """
    from .problem import Problem
    from .solution import Solution

    if isinstance(source, Problem):
        from .collocation import solve_collocation

        sol, problem = solve_collocation(source, **solve_options), source
    elif isinstance(source, Solution):
        if solve_options:
            raise ParameterError(f"solve options {sorted(solve_options)} apply to a problem, not to a solution")
        sol, problem = source, source.source
        if problem is None:
            raise ParameterError("this Solution does not hold its problem (made before hevoc kept it): "
                                 "pass the problem, hevoc.sensitivity(problem, names)")
    else:
        raise ParameterError(f"sensitivity takes a collocation Solution or a Problem, got {type(source).__name__}")
    if not (isinstance(step, numbers.Real) and 0 < step < 0.1):
        raise ParameterError(f"step must be a relative step in (0, 0.1), got {step!r}")
    values = _parameter_values(problem, names)
    options = _options_of(sol)
    scale = float(sol.diagnostics["objective_scale"])
    ref = _NlpData(problem, options, scale)
    w, lam_x, lam_g = _resolve(ref, sol)
    from .collocation.kkt import KKTPoint

    point = KKTPoint(ref.nlp, w, lam_x, lam_g, ref.bounds)
    n = len(values)
    ns = ref.tr.ns
    cols = {k: [] for k in ("df", "dgrad", "dg", "dlbx", "dubx", "dlbg", "dubg", "dterm")}
    for name, theta in values.items():
        delta = step * (abs(theta) if theta != 0 else 1.0)
        sides = []
        for sign in (+1, -1):
            try:
                other = problem.with_params({name: theta + sign * delta})
            except ParameterError as exc:
                raise SensitivityError(f"'{name}' = {theta!r} cannot move by {sign * delta:+.3g}: {exc}") from None
            data = _NlpData(other, options, scale, D=ref.tr.D)
            if (data.tr.signature != ref.tr.signature or
                    any(a.shape != b.shape for a, b in zip(data.bounds, ref.bounds))):
                raise SensitivityError(
                    f"the NLP's structure changes when '{name}' moves by {sign * delta:+.3g} from {theta!r} "
                    f"(variables or rows: e.g. a step starts or stops braking): the optimum is not "
                    "differentiable there")
            sides.append((data.at(w, lam_g), data.bounds, float(data.terminal(w[ns - 1]))))
        (fp, gp, dp), bp, tp = sides[0]
        (fm, gm, dm), bm, tm = sides[1]
        h = 2 * delta
        cols["df"].append((fp - fm) / h)
        cols["dg"].append((gp - gm) / h)
        cols["dgrad"].append((dp - dm) / h)
        for key, a, b in zip(("dlbx", "dubx", "dlbg", "dubg"), bp, bm):
            with np.errstate(invalid="ignore"):
                d = np.where(np.isfinite(a) & np.isfinite(b), (a - b) / h, 0.0)
            cols[key].append(d)
        cols["dterm"].append((tp - tm) / h)
    stack = {k: (np.column_stack(v) if np.ndim(v[0]) else np.asarray(v)) for k, v in cols.items()}
    d = point.derivatives(stack["df"], stack["dgrad"], stack["dg"], stack["dlbx"], stack["dubx"],
                          stack["dlbg"], stack["dubg"])
    f, grams = problem.formulation, problem.formulation.grams_per_unit(problem)
    unit = "g" if f.cost_unit == "g" else f.cost_unit
    J = float(ref.fun(w, lam_g)[0]) * scale
    to_cost = scale * (grams if unit == "g" else 1.0)
    zf = float(w[ns - 1])
    out = {f"cost_{unit}": J * (grams if unit == "g" else 1.0), "zeta_final": zf, "parameters": dict(values)}
    dzf = d.dw[ns - 1]
    fuel = isinstance(f, _FUEL_RUNNING)
    if fuel:
        term = float(ref.terminal(zf))
        dterm_dz = _terminal_slope(ref.terminal, zf)
        out["fuel_g"] = J - term
    for i, name in enumerate(values):
        out[f"dcost_{unit}/d{name}"] = float(d.dJ[i] * to_cost)
        out[f"dzeta_final/d{name}"] = float(dzf[i])
        if fuel:
            out[f"dfuel_g/d{name}"] = float(d.dJ[i] * scale - stack["dterm"][i] - dterm_dz * dzf[i])
    out["stationarity"] = point.stationarity
    out["envelope_gap"] = float(np.max(d.gap))
    return out


def _terminal_slope(terminal: ca.Function, zeta_final: float) -> float:
    """d terminal cost / d zeta_final at ``zeta_final``."""
    z = ca.SX.sym("z")
    return float(ca.Function("terminal_slope", [z], [ca.gradient(terminal(z), z)])(zeta_final))
