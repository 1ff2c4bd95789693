"""The model interface: a researcher's own powertrain as CasADi expressions, written once.

A :class:`Model` declares

- **states** ``x`` (name, unit, default bounds), with their dynamics ``dx/dt = f(x, u, d, w)``;
- **continuous controls** ``u`` with bounds that may be CasADi expressions of the states, the
  discrete controls and the exogenous signals (not of other controls: a coupling between
  controls is a path constraint), and optionally a *rule*: the value grid methods (DP, PMP, ECMS)
  give the control instead of gridding it, a closed form the model author knows to be optimal
  for the other controls (e.g. the least friction braking that keeps the genset at or above its
  minimum power); collocation keeps such a control a free decision variable;
- **discrete controls** ``d`` taking values from a finite set (gear, engine on/off);
- **exogenous signals** ``w`` read from the cycle, constant over each cycle step;
- **running cost terms** (cost units per second, grams of fuel by default), one of them marked
  as the fuel; the running cost is their sum;
- **path constraints** ``lower <= g(x, u, d, w) <= upper``;
- **outputs**: named expressions the Solution tables carry (current, genset power, ...).

Every method evaluates the same CasADi Functions built from these expressions
(:class:`ModelFunctions`): collocation symbolically, DP and PMP numerically on whole arrays.

Examples
--------
A one-state storage with a genset, written in a cell:

>>> import casadi as ca
>>> m = Model("toy")
>>> z = m.state("zeta", unit="-", lower=0.3, upper=0.9)
>>> P_req = m.signal("P_req_W", unit="W")
>>> P = m.control("P_ress_W", unit="W", lower=-40e3, upper=30e3)
>>> m.dynamics(zeta=-P / 24.8e6)
>>> m.cost("fuel_rate_gps", 0.15 + 1e-4 * ca.fmax(P_req - P, 0), fuel=True)
>>> m.path("P_gen_W", P_req - P, lower=0.0, upper=95e3)
>>> m
Model('toy': states zeta [-]; controls P_ress_W [W]; signals P_req_W; cost fuel_rate_gps; path P_gen_W)
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re

import casadi as ca
import numpy as np

from .._checks import nearest
from ..errors import ParameterError, UnknownKeyError

__all__ = ["Model", "StateSpec", "ControlSpec", "DiscreteSpec", "PathSpec", "ModelFunctions"]

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclasses.dataclass(frozen=True)
class StateSpec:
    """A state: name, unit, default bounds (the problem may override them per node)."""

    name: str
    unit: str
    lower: float
    upper: float
    symbol: ca.SX = dataclasses.field(repr=False, compare=False)


@dataclasses.dataclass(frozen=True)
class ControlSpec:
    """A continuous control: bounds (numbers or expressions of ``x, d, w``), an optional rule."""

    name: str
    unit: str
    lower: ca.SX = dataclasses.field(repr=False)
    upper: ca.SX = dataclasses.field(repr=False)
    rule: ca.SX | None = dataclasses.field(repr=False, default=None)
    symbol: ca.SX = dataclasses.field(repr=False, compare=False, default=None)


@dataclasses.dataclass(frozen=True)
class DiscreteSpec:
    """A discrete control and the finite set of values it takes."""

    name: str
    unit: str
    values: tuple
    symbol: ca.SX = dataclasses.field(repr=False, compare=False)


@dataclasses.dataclass(frozen=True)
class PathSpec:
    """A path constraint ``lower <= expr <= upper`` (either side may be infinite)."""

    name: str
    expr: ca.SX = dataclasses.field(repr=False)
    lower: float
    upper: float


def _number(value, what: str) -> float:
    """``value`` as a float (infinite allowed), or a ParameterError naming it."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{what} must be a number, got {value!r}") from None
    if math.isnan(x) or isinstance(value, bool):
        raise ParameterError(f"{what} must be a number (not NaN or a bool), got {value!r}")
    return x


def _as_sx(value, what: str) -> ca.SX:
    if isinstance(value, ca.MX):
        raise ParameterError(f"{what}: write the model with the SX symbols the Model returns, not MX")
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        if math.isnan(float(value)):
            raise ParameterError(f"{what} is NaN; give a number (or +-inf for no bound) or an expression")
        return ca.SX(float(value))
    if isinstance(value, (ca.SX, ca.DM)):
        e = ca.SX(value)
        if e.numel() != 1:
            raise ParameterError(f"{what} must be a scalar expression, got shape {e.shape}")
        return e
    raise ParameterError(f"{what} must be a number or a CasADi SX expression of the model's symbols, got {value!r}")


class Model:
    """A powertrain model on the general interface (see the module docstring).

    Parameters
    ----------
    name : str
        A label for reports.
    cost_unit : str
        Unit of the running cost integral (``"g"``, grams of fuel, by default); co-states are in
        cost units per unit of each state.
    step : {"rk4", "euler"}
        The step every method takes over a cycle step under constant controls: ``"rk4"``
        (:attr:`ModelFunctions.substeps` RK4 substeps of the continuous model, the default), or
        ``"euler"``: one explicit Euler step, ``x_next = x + h f(x)``, cost ``h L(x)``, the
        discrete-time model of a published example that updates its state so (DynaProg's P2
        example: ``SOC_next = SOC - I dt / Q``).

    Notes
    -----
    Declare symbols with :meth:`state`, :meth:`control`, :meth:`discrete_control` and
    :meth:`signal` (each returns a CasADi SX symbol to build expressions with), then give
    :meth:`dynamics`, :meth:`cost`, and optionally :meth:`path` and :meth:`output`. A model is
    frozen by its first use in a problem (:meth:`functions`); declarations after that raise.
    """

    STEPS = ("rk4", "euler")

    def __init__(self, name: str, cost_unit: str = "g", step: str = "rk4") -> None:
        self.name = str(name)
        self.cost_unit = str(cost_unit)
        if step not in self.STEPS:
            raise ParameterError(f"model '{name}': step {step!r}{nearest(str(step), self.STEPS)}; valid: "
                                 f"{', '.join(self.STEPS)}")
        self.step = step
        self.states: list[StateSpec] = []
        self.controls: list[ControlSpec] = []
        self.discrete: list[DiscreteSpec] = []
        self.signals: list[tuple[str, str]] = []
        self._signal_syms: list[ca.SX] = []
        self._rates: dict[str, ca.SX] = {}
        self.costs: list[tuple[str, ca.SX]] = []
        self.fuel_term: str | None = None
        self._fuel_expr: ca.SX | None = None
        self.paths: list[PathSpec] = []
        self.outputs: list[tuple[str, ca.SX]] = []
        self._functions: ModelFunctions | None = None
        #: optional ``cycle -> {signal name: per-step array}`` (set by model builders)
        self.signal_source = None

    # -- declarations ------------------------------------------------------------------------
    def _new_name(self, name: str, what: str) -> str:
        if self._functions is not None:
            raise ParameterError(f"model '{self.name}' is already in use by a problem; declare {what} '{name}' before")
        if not isinstance(name, str) or not _NAME.match(name):
            raise ParameterError(f"{what} name must be an identifier (letters, digits, _), got {name!r}")
        taken = self.names()
        if name in taken:
            raise ParameterError(f"model '{self.name}' already has a symbol named '{name}'")
        return name

    def names(self) -> list[str]:
        """Every symbol and term name declared so far."""
        return ([s.name for s in self.states] + [c.name for c in self.controls] + [d.name for d in self.discrete]
                + [n for n, _ in self.signals] + [n for n, _ in self.costs] + [p.name for p in self.paths]
                + [n for n, _ in self.outputs])

    def state(self, name: str, *, unit: str, lower: float = -math.inf, upper: float = math.inf) -> ca.SX:
        """Declare a state; returns its symbol. ``lower``/``upper`` are default bounds."""
        self._new_name(name, "state")
        lo, hi = _number(lower, f"state '{name}' lower bound"), _number(upper, f"state '{name}' upper bound")
        if math.isnan(lo) or math.isnan(hi) or lo >= hi:
            raise ParameterError(f"state '{name}': bounds must satisfy lower < upper, got [{lower}, {upper}]")
        sym = ca.SX.sym(name)
        self.states.append(StateSpec(name, str(unit), lo, hi, sym))
        return sym

    def control(self, name: str, *, unit: str, lower=-math.inf, upper=math.inf, rule=None) -> ca.SX:
        """Declare a continuous control; returns its symbol.

        ``lower``/``upper``: numbers or SX expressions of states, discrete controls and signals.
        ``rule``: optional SX expression of the states, signals, discrete and *other* controls
        giving the value grid methods use (collocation optimises the control freely); it may be
        set after the control is declared with :meth:`set_rule`.
        """
        self._new_name(name, "control")
        sym = ca.SX.sym(name)
        spec = ControlSpec(name, str(unit), _as_sx(lower, f"control '{name}' lower bound"),
                           _as_sx(upper, f"control '{name}' upper bound"), None, sym)
        if spec.lower.is_constant() and spec.upper.is_constant() and float(spec.lower) > float(spec.upper):
            raise ParameterError(f"control '{name}': lower bound {float(spec.lower):g} above upper bound "
                                 f"{float(spec.upper):g}")
        self.controls.append(spec)
        if rule is not None:
            self.set_rule(name, rule)
        return sym

    def set_rule(self, name: str, rule) -> None:
        """Give control ``name`` the value grid methods use (see :meth:`control`)."""
        k = self._index(name, [c.name for c in self.controls], "control")
        spec = self.controls[k]
        expr = _as_sx(rule, f"control '{name}' rule")
        if ca.depends_on(expr, spec.symbol):
            raise ParameterError(f"control '{name}': its rule may not depend on the control itself")
        self.controls[k] = dataclasses.replace(spec, rule=expr)

    def discrete_control(self, name: str, values, *, unit: str = "-") -> ca.SX:
        """Declare a discrete control taking the (finite, distinct) ``values``; returns its symbol."""
        self._new_name(name, "discrete control")
        vals = tuple(_number(v, f"discrete control '{name}' value") for v in values)
        if not vals or len(set(vals)) != len(vals) or not all(math.isfinite(v) for v in vals):
            raise ParameterError(f"discrete control '{name}': give a non-empty set of distinct finite values, got {values!r}")
        sym = ca.SX.sym(name)
        self.discrete.append(DiscreteSpec(name, str(unit), vals, sym))
        return sym

    def signal(self, name: str, *, unit: str) -> ca.SX:
        """Declare an exogenous signal (one value per cycle step); returns its symbol."""
        self._new_name(name, "signal")
        sym = ca.SX.sym(name)
        self.signals.append((name, str(unit)))
        self._signal_syms.append(sym)
        return sym

    def dynamics(self, **rates) -> None:
        """``dx/dt`` of every state, by state name: ``m.dynamics(zeta=..., T_K=...)``."""
        names = [s.name for s in self.states]
        for key, expr in rates.items():
            self._index(key, names, "state")
            self._rates[key] = _as_sx(expr, f"dynamics of '{key}'")

    def cost(self, name: str, expr, *, fuel: bool = False) -> None:
        """Add a running cost term (cost units per second); ``fuel=True`` marks the fuel rate (g/s)."""
        self._new_name(name, "cost term")
        self.costs.append((name, _as_sx(expr, f"cost term '{name}'")))
        if fuel:
            self.fuel(expr)
            self.fuel_term = name

    def fuel(self, expr) -> None:
        """Declare the fuel mass rate (g/s) every Solution reports as ``fuel_g``, without adding it
        to the cost (:meth:`cost` with ``fuel=True`` does both)."""
        if self._fuel_expr is not None:
            raise ParameterError(f"model '{self.name}' already has a fuel rate")
        self._fuel_expr = _as_sx(expr, "fuel rate")

    def path(self, name: str, expr, *, lower: float = -math.inf, upper: float = math.inf) -> None:
        """Add a path constraint ``lower <= expr <= upper`` (at least one side finite)."""
        self._new_name(name, "path constraint")
        lo, hi = _number(lower, f"path constraint '{name}' lower bound"), _number(upper, f"path constraint '{name}' upper bound")
        if not (math.isfinite(lo) or math.isfinite(hi)) or lo > hi:
            raise ParameterError(f"path constraint '{name}': need lower <= upper with one finite, got [{lower}, {upper}]")
        self.paths.append(PathSpec(name, _as_sx(expr, f"path constraint '{name}'"), lo, hi))

    def output(self, name: str, expr) -> None:
        """Add a named output (a column of every Solution table)."""
        self._new_name(name, "output")
        self.outputs.append((name, _as_sx(expr, f"output '{name}'")))

    @staticmethod
    def _index(name, valid, what) -> int:
        if name not in valid:
            raise UnknownKeyError(f"unknown {what} '{name}'{nearest(str(name), valid)}; valid: {', '.join(valid)}")
        return valid.index(name)

    # -- sizes and names ---------------------------------------------------------------------
    @property
    def state_names(self) -> list[str]:
        return [s.name for s in self.states]

    @property
    def control_names(self) -> list[str]:
        return [c.name for c in self.controls]

    @property
    def discrete_names(self) -> list[str]:
        return [d.name for d in self.discrete]

    @property
    def signal_names(self) -> list[str]:
        return [n for n, _ in self.signals]

    def discrete_combinations(self) -> np.ndarray:
        """Every combination of the discrete controls' values, shape ``(n_combinations, nd)``."""
        if not self.discrete:
            return np.zeros((1, 0))
        return np.array(list(itertools.product(*[d.values for d in self.discrete])), dtype=float)

    def check(self) -> None:
        """Raise if the model is incomplete or refers to symbols it did not declare."""
        if not self.states:
            raise ParameterError(f"model '{self.name}' declares no state")
        if not self.controls and not self.discrete:
            raise ParameterError(f"model '{self.name}' declares no control")
        missing = [s.name for s in self.states if s.name not in self._rates]
        if missing:
            raise ParameterError(f"model '{self.name}': no dynamics for state(s) {', '.join(missing)} (m.dynamics(...))")
        if self._fuel_expr is not None:
            exprs_fuel = [("fuel rate", self._fuel_expr)]
        else:
            exprs_fuel = []
        if not self.costs:
            raise ParameterError(f"model '{self.name}' has no running cost term (m.cost(...))")
        known = [s.symbol for s in self.states] + [c.symbol for c in self.controls] + \
            [d.symbol for d in self.discrete] + list(self._signal_syms)
        exprs = ([("dynamics of " + k, e) for k, e in self._rates.items()] + [("cost " + n, e) for n, e in self.costs]
                 + [("path " + p.name, p.expr) for p in self.paths] + [("output " + n, e) for n, e in self.outputs]
                 + [(f"bounds of control {c.name}", ca.vertcat(c.lower, c.upper)) for c in self.controls]
                 + [(f"rule of control {c.name}", c.rule) for c in self.controls if c.rule is not None]
                 + exprs_fuel)
        for what, e in exprs:
            # by identity, not by name: a symbol of an earlier Model with the same name (a notebook
            # cell run twice) is not this model's
            free = [v for v in ca.symvar(e) if not any(ca.is_equal(v, k) for k in known)]
            if free:
                raise ParameterError(
                    f"model '{self.name}': {what} uses symbol(s) {', '.join(sorted(str(v) for v in free))} the model "
                    "did not declare (use the symbols this model's m.state/m.control/m.signal return; a symbol of "
                    "another Model, e.g. from an earlier run of the cell, does not count)")
        u = ca.vertcat(*[c.symbol for c in self.controls])
        for c in self.controls:
            if ca.depends_on(ca.vertcat(c.lower, c.upper), u):
                raise ParameterError(
                    f"model '{self.name}': the bounds of control '{c.name}' depend on a control; write the "
                    "coupling as a path constraint (m.path)")

    def functions(self) -> "ModelFunctions":
        """The model's CasADi Functions (built once; the model is frozen from then on)."""
        if self._functions is None:
            self.check()
            self._functions = ModelFunctions(self)
        return self._functions

    def __repr__(self) -> str:
        def fmt(items):
            return ", ".join(items) or "none"

        parts = [f"states {fmt(f'{s.name} [{s.unit}]' for s in self.states)}",
                 f"controls {fmt(f'{c.name} [{c.unit}]' for c in self.controls)}"]
        if self.discrete:
            parts.append(f"discrete {fmt(f'{d.name} {list(d.values)}' for d in self.discrete)}")
        parts.append(f"signals {fmt(self.signal_names)}")
        parts.append(f"cost {fmt(n for n, _ in self.costs)}")
        if self.paths:
            parts.append(f"path {fmt(p.name for p in self.paths)}")
        return f"Model({self.name!r}: " + "; ".join(parts) + ")"


class ModelFunctions:
    """The CasADi Functions of a :class:`Model`, with inputs ``x`` (nx), ``u`` (nu), ``d`` (nd),
    ``w`` (nw) as column vectors, and the structure checks answered once.

    Functions: ``rates(x, u, d, w) -> xdot``; ``running(x, u, d, w) -> [L, fuel, terms]``;
    ``path(x, u, d, w) -> g`` (bounds :attr:`path_lower`, :attr:`path_upper`);
    ``control_bounds(x, d, w) -> [lo, hi]``; ``rules(x, u, d, w) -> u`` with every ruled control
    replaced by its rule; ``outputs(x, u, d, w)``; ``hamiltonian(x, u, d, w, lam) -> [H, H_x, H_u]``
    with ``H = L + lam^T f``; ``rk4(x, u, d, w, h) -> [x_next, cost, fuel]`` by :attr:`substeps`
    RK4 substeps (one explicit Euler step for a model with ``step="euler"``).
    """

    substeps = 4

    def __init__(self, model: Model) -> None:
        self.model = model
        x = ca.vertcat(*[s.symbol for s in model.states])
        u = ca.vertcat(*[c.symbol for c in model.controls]) if model.controls else ca.SX(0, 1)
        d = ca.vertcat(*[q.symbol for q in model.discrete]) if model.discrete else ca.SX(0, 1)
        w = ca.vertcat(*model._signal_syms) if model._signal_syms else ca.SX(0, 1)
        self.x, self.u, self.d, self.w = x, u, d, w
        self.nx, self.nu, self.nd, self.nw = x.numel(), u.numel(), d.numel(), w.numel()
        f = ca.vertcat(*[model._rates[s.name] for s in model.states])
        terms = ca.vertcat(*[e for _, e in model.costs])
        L = ca.sum1(terms)
        fuel = model._fuel_expr if model._fuel_expr is not None else ca.SX(0.0)
        ins = [x, u, d, w]
        names = ["x", "u", "d", "w"]
        self.rates = ca.Function("rates", ins, [f], names, ["xdot"])
        self.running = ca.Function("running", ins, [L, fuel, terms], names, ["L", "fuel", "terms"])
        g = ca.vertcat(*[p.expr for p in model.paths]) if model.paths else ca.SX(0, 1)
        self.path = ca.Function("path", ins, [g], names, ["g"])
        self.path_lower = np.array([p.lower for p in model.paths], dtype=float)
        self.path_upper = np.array([p.upper for p in model.paths], dtype=float)
        lo = ca.vertcat(*[c.lower for c in model.controls]) if model.controls else ca.SX(0, 1)
        hi = ca.vertcat(*[c.upper for c in model.controls]) if model.controls else ca.SX(0, 1)
        self.control_bounds = ca.Function("control_bounds", [x, d, w], [lo, hi], ["x", "d", "w"], ["lo", "hi"])
        ruled = ca.vertcat(*[c.rule if c.rule is not None else c.symbol for c in model.controls]) \
            if model.controls else ca.SX(0, 1)
        self.rules = ca.Function("rules", ins, [ruled], names, ["u_ruled"])
        #: indices of the controls grid methods grid (the others follow their rule)
        self.gridded = [k for k, c in enumerate(model.controls) if c.rule is None]
        self.ruled = [k for k, c in enumerate(model.controls) if c.rule is not None]
        outs = ca.vertcat(*[e for _, e in model.outputs]) if model.outputs else ca.SX(0, 1)
        self.outputs = ca.Function("outputs", ins, [outs], names, ["y"])
        lam = ca.SX.sym("lam", self.nx)
        H = L + ca.dot(lam, f)
        self.hamiltonian = ca.Function("hamiltonian", ins + [lam], [H, ca.densify(ca.gradient(H, x)), ca.densify(ca.gradient(H, u))],
                                       names + ["lam"], ["H", "H_x", "H_u"])
        self.f_expr, self.L_expr, self.fuel_expr, self.g_expr = f, L, fuel, g
        h = ca.SX.sym("h")
        delta, cost, fu = self.rk4_expressions(x, u, d, w, h)
        self.rk4 = ca.Function("rk4", ins + [h], [x + delta, cost, fu], names + ["h"], ["x_next", "cost", "fuel"])
        #: the same step as its increment (accumulated on its own: ``x_next - x`` would lose the
        #: digits of ``x``; 4e-17 of an SOE of 0.35 is 1e-13 g of a Hamiltonian of ~1 g)
        self.rk4_increment = ca.Function("rk4_increment", ins + [h], [delta, cost, fu], names + ["h"],
                                         ["dx", "cost", "fuel"])
        # structure checks, answered once
        self.rates_depend_on_state = [bool(ca.depends_on(ca.vertcat(f, L), x[i])) for i in range(self.nx)]
        self.bounds_depend_on_state = bool(ca.depends_on(ca.vertcat(lo, hi), x))
        #: per state: the running cost, a path constraint, a control bound or a control's rule
        #: depends on it directly
        self.cost_depends_on_state = [bool(ca.depends_on(ca.vertcat(L, g, lo, hi, ruled), x[i]))
                                      for i in range(self.nx)]
        #: per state: the other states whose rates depend on it
        self.feeds = [[j for j in range(self.nx) if j != i and ca.depends_on(f[j], x[i])] for i in range(self.nx)]
        #: per state: the path constraints or the control bounds depend on it
        self.constraints_depend_on_state = [bool(ca.depends_on(ca.vertcat(g, lo, hi), x[i])) for i in range(self.nx)]
        #: indices of the controls whose bounds depend on the state (bound rows, not variable bounds)
        self.state_dependent_controls = [i for i in range(self.nu)
                                         if ca.depends_on(ca.vertcat(lo[i], hi[i]), x)]
        self.path_depends_on_state = bool(model.paths) and bool(ca.depends_on(g, x))
        self._numpy: dict = {}

    def rk4_expressions(self, x, u, d, w, h):
        """``(increment, cost, fuel)`` of :attr:`substeps` RK4 substeps over a step of length ``h``
        under constant ``u, d, w`` (expressions of the given ones): the one RK4 every method uses;
        one explicit Euler step for a model declared with ``step="euler"``."""
        if self.model.step == "euler":
            L, fuel = self.running(x, u, d, w)[:2]
            return h * self.rates(x, u, d, w), h * L, h * fuel
        dt = h / self.substeps
        delta, cost, fuel = ca.SX.zeros(self.nx), 0, 0
        for _ in range(self.substeps):
            xs = x + delta
            k1 = self.rates(xs, u, d, w)
            k2 = self.rates(xs + dt / 2 * k1, u, d, w)
            k3 = self.rates(xs + dt / 2 * k2, u, d, w)
            k4 = self.rates(xs + dt * k3, u, d, w)
            l1, l2, l3, l4 = (self.running(z, u, d, w)[:2]
                              for z in (xs, xs + dt / 2 * k1, xs + dt / 2 * k2, xs + dt * k3))
            cost = cost + dt / 6 * (l1[0] + 2 * l2[0] + 2 * l3[0] + l4[0])
            fuel = fuel + dt / 6 * (l1[1] + 2 * l2[1] + 2 * l3[1] + l4[1])
            delta = delta + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return delta, cost, fuel

    def states_that_matter(self, seeds) -> list[bool]:
        """Per state: it can change the cost, directly (``seeds[i]``: the running cost, a constraint
        or its own terminal condition, cost or active bound depends on it) or through the rate of
        a state that can. A state that feeds only itself cannot, and its co-state is zero."""
        matter = [bool(a) or bool(b) for a, b in zip(self.cost_depends_on_state, seeds)]
        for _ in range(self.nx):
            matter = [matter[i] or any(matter[j] for j in self.feeds[i]) for i in range(self.nx)]
        return matter

    def numpy(self, name: str):
        """Function ``name`` evaluated by numpy on whole arrays (:func:`hevoc.numeric.numpy_function`,
        the same expression graph): every input as ``(n_i, points...)`` (``n_i`` its length, any
        broadcastable point shape), every output returned as ``(n_j, points...)``. Cached."""
        if name not in self._numpy:
            from ..numeric import array_function

            self._numpy[name] = array_function(getattr(self, name))
        return self._numpy[name]
