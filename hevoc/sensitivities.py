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
solved, not a copy of them. The NLP's row and objective scalings are held at the reference's. A
piece of the data with a kink inside the step (a request crossing the motor's limit exactly there)
gives the mean of its two one-sided slopes; a change of the NLP's structure within the step (a step
that starts or stops braking) is refused (:class:`~hevoc.errors.SensitivityError`).

The one-state series hybrid (:mod:`hevoc.collocation`) and the general models (:mod:`hevoc.ocp`,
e.g. ``ecocar_thermal`` with the pack temperature: every state's final value is differentiated)
are both covered; the solution is first re-converged on the CasADi-graph form of its NLP from its
own point (a few iterations), so that the multipliers belong to exactly the NLP differentiated.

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

__all__ = ["sensitivity", "RELATIVE_STEP"]

#: relative step of the central differences of the NLP's data (not of re-solves): the data are
#: linear or smooth in the parameters and exact to rounding, so the truncation error (step^2) and
#: the rounding error (1e-16 / step) are both below 1e-9 of the derivative at 1e-5
RELATIVE_STEP = 1e-5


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


class _Family:
    """The NLP of one kind of problem, built for the reference problem or (``like`` the
    reference) for a problem with a parameter moved, with the reference's scalings. Gives the NLP
    (``nlp``, ``bounds``), the objective's divisor ``J_scale``, where the final states are
    (``final``: name -> (index in x, scale, offset)), the terminal cost as a Function of ``x`` and what the
    structure of two builds must share (``signature``)."""

    def _finish(self, terminal_of_x) -> None:
        x, f, g = self.nlp["x"], self.nlp["f"], self.nlp["g"]
        lam = ca.MX.sym("lam", g.numel())
        self.fun = ca.Function("nlp_data", [x, lam], [f, g, ca.gradient(f + ca.dot(lam, g), x)])
        self.terminal = ca.Function("terminal_of_x", [x], [terminal_of_x, ca.gradient(terminal_of_x, x)])

    def at(self, w, lam_g):
        f, g, grad = self.fun(w, lam_g)
        return float(f), np.asarray(g).ravel(), np.asarray(grad).ravel()

    def terminal_at(self, w):
        value, grad = self.terminal(w)
        return float(value), np.asarray(grad).ravel()

    def same_structure(self, other) -> bool:
        return self.signature == other.signature and all(
            a.shape == b.shape for a, b in zip(self.bounds, other.bounds))


class _OneState(_Family):
    """The one-state collocation's NLP (:mod:`hevoc.collocation`) as a CasADi graph."""

    def __init__(self, problem, sol, like=None) -> None:
        from .collocation.transcriptions import make_transcription

        d = sol.diagnostics
        self.tr = make_transcription(problem, d["transcription"], d["degree"], d["intervals_per_step"],
                                     d["steps_per_interval"])
        self.J_scale = float(d["objective_scale"]) if like is None else like.J_scale
        if like is not None:
            self.tr.D = like.tr.D  # the defect rows' scale of the reference
        self.nlp, *bounds = self.tr.graph_nlp(self.J_scale)
        self.bounds = tuple(np.asarray(b, dtype=float) for b in bounds)
        self.signature = self.tr.signature
        ns = self.tr.ns
        self.final = {"zeta": (ns - 1, 1.0, 0.0)}
        self.x0 = sol.warm_start.x
        self.cost_unit = problem.formulation.cost_unit
        self.grams = problem.formulation.grams_per_unit(problem)
        ode = problem.functions()["ode"]
        _, L, fuel = ode(*[ca.SX.sym(f"a{i}", ode.size_in(i)) for i in range(ode.n_in())])
        self.fuel_running = bool((L - fuel).is_zero())  # the running cost is the fuel rate, structurally
        self._finish(problem.functions()["terminal"](self.nlp["x"][ns - 1]))

    def resolve(self, sol):
        from .collocation.ipopt import IPOPT_DEFAULTS
        from .collocation.start import WARM_START_OPTIONS

        ws = sol.warm_start
        lbx, _, lbg, _ = self.bounds
        args, opts = {"x0": ws.x}, dict(IPOPT_DEFAULTS)
        if ws.lam_g.size == lbg.size and ws.x.size == lbx.size:
            args.update(lam_x0=ws.lam_x, lam_g0=ws.lam_g)
            opts.update(WARM_START_OPTIONS)
        return _solve(self, args, opts)


class _General(_Family):
    """The general model's collocation NLP (:class:`hevoc.ocp.collocation.CollocationNLP`)."""

    def __init__(self, problem, sol, like=None) -> None:
        from .ocp.collocation import CollocationNLP, solution_guess

        d = sol.diagnostics
        schedule = sol if problem.model.discrete_names else None
        self.built = CollocationNLP(problem, d["transcription"], d["degree"], schedule,
                                    guess=solution_guess(problem, sol), like=None if like is None else like.built)
        b = self.built
        self.nlp = b.nlp
        self.bounds = (b.lbx, b.ubx, b.lbg, b.ubg)
        self.J_scale = b.J_scale
        self.signature = (b.transcription, b.tr.d, problem.n_steps)
        self.final = {name: (int(b.final_index[i]), float(b.final_scale[i]), float(b.final_offset[i]))
                      for i, name in enumerate(problem.state_names)}
        self.x0 = b.x0
        self.cost_unit = problem.model.cost_unit
        self.grams = problem.grams_per_unit
        run = problem.functions.running
        args = [ca.SX.sym(f"a{i}", run.size_in(i)) for i in range(run.n_in())]
        L, fuel = run(*args)[:2]
        self.fuel_running = bool((L - fuel).is_zero())  # the running cost is the fuel rate, structurally
        xf = ca.DM(b.final_offset) + b.nlp["x"][b.final_index.tolist()] * ca.DM(b.final_scale)
        self._finish(problem.terminal(xf)[0])

    def resolve(self, sol):
        return _solve(self, {"x0": self.x0}, dict(self.built.ipopt))


def _solve(family, args, opts):
    """The reference NLP solved from the solution's point: the multipliers of exactly this NLP
    (the solve may have used another form of it, e.g. the kernels that drop redundant path rows)."""
    lbx, ubx, lbg, ubg = family.bounds
    opts.update(tol=1e-10, max_iter=200, print_level=0, sb="yes")
    solver = ca.nlpsol("hevoc_sensitivity", "ipopt", family.nlp, {"ipopt": opts, "print_time": False,
                                                                 "error_on_fail": False})
    res = solver(lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **args)
    if not solver.stats().get("success", False):
        raise SensitivityError(f"the solution's NLP did not converge again from its own point "
                               f"({solver.stats().get('return_status')}): no KKT point to differentiate at")
    return (np.asarray(res[k]).ravel() for k in ("x", "lam_x", "lam_g"))


def _source(source, solve_options):
    """``(solution, problem, family)`` of what :func:`sensitivity` was given."""
    from .ocp.problem import OCP
    from .problem import Problem
    from .solution import Solution

    if isinstance(source, (Problem, OCP)):
        from .solve import solve

        sol, problem = solve(source, method="collocation", **solve_options), source
    elif isinstance(source, Solution):
        if solve_options:
            raise ParameterError(f"solve options {sorted(solve_options)} apply to a problem, not to a solution")
        sol, problem = source, source.source
        if problem is None:
            raise ParameterError("this Solution does not hold its problem: pass the problem, "
                                 "hevoc.sensitivity(problem, names)")
    else:
        raise ParameterError(f"sensitivity takes a collocation Solution or a problem, got {type(source).__name__}")
    if sol.scalars.get("method") != "collocation":
        raise ParameterError(f"sensitivity needs a collocation solution (it differentiates the NLP at its optimum), "
                             f"got method {sol.scalars.get('method')!r}")
    if isinstance(problem, OCP):
        return sol, problem, _General
    if sol.warm_start is None:
        raise ParameterError("this collocation Solution holds no NLP point (warm_start): solve it again")
    return sol, problem, _OneState


def sensitivity(source, names, *, step: float = RELATIVE_STEP, **solve_options) -> dict:
    """Derivatives of the optimum with respect to named parameters, from the NLP's KKT system.

    Parameters
    ----------
    source : hevoc.Solution, hevoc.Problem or hevoc.ocp.OCP
        A collocation solution of a problem loaded from a file (``hevoc.load_problem``: the
        one-state series hybrid or a general model such as ``ecocar_thermal``), or such a problem
        (solved first by collocation with ``solve_options``).
    names : list of str
        Dotted parameter names of the problem's file (``hevoc params NAME`` lists them), e.g.
        ``["vehicle.mass_kg", "battery.energy_J", "genset.m1_gpJ"]``; continuous numbers only.
    step : float
        Relative step of the central differences of the NLP's data (:data:`RELATIVE_STEP`).
    **solve_options
        Collocation options when ``source`` is a problem.

    Returns
    -------
    dict
        ``cost_g`` (``cost_<unit>`` for a cost in another unit), the final value of every state
        (``zeta_final``, ``T_K_final``, ...), ``fuel_g`` (the NLP's, when the running cost is the fuel
        rate), ``parameters`` (name -> value), and per parameter ``dcost_g/d<name>``,
        ``d<state>_final/d<name>``, ``dfuel_g/d<name>``; ``one_sided``: the parameters at an edge of
        their range (a minimum power of 0, an initial SOE at the window's top), differentiated into the
        range only (the optimum's derivative on that side); ``stationarity`` (the KKT residual of the
        point) and ``envelope_gap`` (the largest difference between the envelope's dJ and the
        objective's derivative along the KKT system's dw, relative to the envelope's terms: ~1e-8
        when the active set is consistent).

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
    sol, problem, family = _source(source, solve_options)
    if not (isinstance(step, numbers.Real) and 0 < step < 0.1):
        raise ParameterError(f"step must be a relative step in (0, 0.1), got {step!r}")
    values = _parameter_values(problem, names)
    ref = family(problem, sol)
    w, lam_x, lam_g = ref.resolve(sol)
    from .collocation.kkt import KKTPoint

    point = KKTPoint(ref.nlp, w, lam_x, lam_g, ref.bounds)
    cols = {k: [] for k in ("df", "dgrad", "dg", "dlbx", "dubx", "dlbg", "dubg", "dterm")}
    nominal = (ref.at(w, lam_g), ref.bounds, ref.terminal_at(w)[0])
    one_sided = []
    for name, theta in values.items():
        delta = step * (abs(theta) if theta != 0 else 1.0)
        sides, refused = {}, {}
        for sign in (+1, -1):
            try:
                other = problem.with_params({name: theta + sign * delta})
            except ParameterError as exc:  # the edge of the parameter's range (e.g. a minimum power of 0)
                refused[sign] = exc
                continue
            data = family(other, sol, like=ref)
            if not data.same_structure(ref):
                raise SensitivityError(
                    f"the NLP's structure changes when '{name}' moves by {sign * delta:+.3g} from {theta!r} "
                    f"(variables or rows: e.g. a step starts or stops braking): the optimum is not "
                    "differentiable there")
            sides[sign] = (data.at(w, lam_g), data.bounds, data.terminal_at(w)[0])
        if not sides:
            raise SensitivityError(f"'{name}' = {theta!r} cannot move by +-{delta:.3g}: {refused[1]}")
        if len(sides) == 1:  # at the edge of its range: the one-sided difference into the range
            one_sided.append(name)
        hi_side = sides.get(+1, nominal)
        lo_side = sides.get(-1, nominal)
        (fp, gp, dp), bp, tp = hi_side
        (fm, gm, dm), bm, tm = lo_side
        h = delta * len(sides)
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
    unit = ref.cost_unit
    to_g = ref.grams if unit == "g" else 1.0  # a cost in grams reported as is, another in its unit
    J = float(ref.fun(w, lam_g)[0]) * ref.J_scale
    out = {f"cost_{unit}": J * to_g}
    for state, (i, sc, offset) in ref.final.items():
        out[f"{state}_final"] = offset + sc * float(w[i])
    out["parameters"] = dict(values)
    term, term_grad = ref.terminal_at(w)
    if ref.fuel_running:
        out["fuel_g"] = (J - term) * ref.grams
    for k, name in enumerate(values):
        out[f"dcost_{unit}/d{name}"] = float(d.dJ[k] * ref.J_scale * to_g)
        for state, (i, sc, _) in ref.final.items():
            out[f"d{state}_final/d{name}"] = float(d.dw[i, k] * sc)
        if ref.fuel_running:
            dterm = stack["dterm"][k] + term_grad @ d.dw[:, k]
            out[f"dfuel_g/d{name}"] = float((d.dJ[k] * ref.J_scale - dterm) * ref.grams)
    out["one_sided"] = one_sided
    out["stationarity"] = point.stationarity
    out["envelope_gap"] = float(np.max(d.gap))
    return out
