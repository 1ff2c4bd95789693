"""An optimal control problem on a general :class:`~hevoc.ocp.model.Model`.

:class:`OCP` is a frozen specification: the model, the time grid and the exogenous signals of
every step (from a cycle through the model's ``signal_source``, or given), the initial state, the
bounds of every state (defaults from the model, overridable per node), the terminal condition
of every state, and an optional terminal cost. Methods read it; nothing in it changes after
construction.

Terminal conditions, per state (``final={name: condition}``):

- ``"fixed"``: the final value equals the initial one (charge-sustaining);
- a number: the final value equals it;
- ``(lo, hi)``: the final value lies in the window;
- ``"free"`` (default): no condition (a terminal cost may price it).

Examples
--------
>>> import casadi as ca, numpy as np
>>> from hevoc.ocp import Model, OCP
>>> m = Model("toy")
>>> z = m.state("zeta", unit="-", lower=0.3, upper=0.9)
>>> w = m.signal("P_req_W", unit="W")
>>> u = m.control("P_ress_W", unit="W", lower=-40e3, upper=30e3)
>>> m.dynamics(zeta=-u / 24.8e6)
>>> m.cost("fuel_rate_gps", 0.15 + 1e-4 * (w - u), fuel=True)
>>> m.path("P_gen_W", w - u, lower=0.0, upper=95e3)
>>> ocp = OCP(m, time_s=np.arange(11.0), signals={"P_req_W": np.full(10, 10e3)},
...           initial={"zeta": 0.5}, final={"zeta": "fixed"})
>>> ocp.n_steps, ocp.final_kind
(10, {'zeta': 'fixed'})
"""

from __future__ import annotations

import time
import types

import casadi as ca
import numpy as np

from .._checks import nearest
from ..errors import ParameterError, UnknownKeyError
from .model import Model

__all__ = ["OCP"]


def _per_node(value, n_nodes: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{what}: give a number or one value per node ({n_nodes}), got {value!r}") from None
    if arr.ndim == 0:
        if np.isnan(arr):
            raise ParameterError(f"{what} is NaN")
        return np.full(n_nodes, float(arr))
    if arr.shape != (n_nodes,):
        raise ParameterError(f"{what}: give a number or one value per node ({n_nodes}), got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise ParameterError(f"{what}: NaN at node {int(np.flatnonzero(np.isnan(arr))[0])}")
    return arr


def _scalar(value, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{what}: not a number: {value!r}") from None
    if np.isnan(x):
        raise ParameterError(f"{what} is NaN")
    return x


class _FinalStates:
    """The final states a terminal cost receives (``xf.<state>``); an unknown name is an error with
    the nearest state."""

    def __init__(self, symbols: dict) -> None:
        self.__dict__.update(symbols)
        self._names = list(symbols)

    def __getattr__(self, name):
        raise UnknownKeyError(f"terminal_cost: unknown state '{name}'{nearest(name, self._names)}; "
                              f"states: {', '.join(self._names)}")


class OCP:
    """A continuous-time optimal control problem on a general model (see the module docstring).

    Parameters
    ----------
    model : Model
    cycle : hevoc.cycles.Cycle, optional
        The drive cycle; its signals come from ``model.signal_source(cycle)``.
    time_s : array of n_steps + 1, optional
        The time nodes (from the cycle if omitted).
    signals : dict, optional
        ``{signal name: array of n_steps}``, one value per step (overrides the cycle's).
    initial : dict
        ``{state name: value}`` for every state.
    final : dict, optional
        ``{state name: "fixed" | "free" | value | (lo, hi)}``; unnamed states are free.
    bounds : dict, optional
        ``{state name: (lower, upper)}``, each a number or one value per node; defaults are the
        model's.
    terminal_cost : callable, optional
        ``terminal_cost(xf) -> expression`` of the final states (``xf.<state name>``, SX), in cost
        units.
    mode : str
        A label of the formulation (``"cs"``, ``"cd"``, ``"custom"``, ...).
    name : str, optional
    soe_correction_gpu : float, optional
        Grams of fuel per unit of the state ``zeta`` for the SOE-corrected fuel
        ``fuel_corrected_g = fuel_g + (zeta0 - zeta_f) soe_correction_gpu`` (4.62)-(4.64).
    grams_per_unit : float
        Grams of fuel one cost unit is worth (the model's ``cost_unit``; 1 for a cost in grams):
        Solutions report ``cost_g`` and the SOE's ``lambda0_g`` in grams.
    """

    def __init__(self, model: Model, cycle=None, *, time_s=None, signals=None, initial: dict,
                 final: dict | None = None, bounds: dict | None = None, terminal_cost=None,
                 mode: str = "custom", name: str | None = None, soe_correction_gpu: float | None = None,
                 grams_per_unit: float = 1.0) -> None:
        t0 = time.perf_counter()
        if not isinstance(model, Model):
            raise ParameterError(f"model must be a hevoc.Model, got {model!r}")
        self.model = model
        fn = model.functions()
        from ..cycles import Cycle

        if cycle is not None and not isinstance(cycle, Cycle):
            raise ParameterError(f"cycle must be a hevoc Cycle (hevoc.cycles.load(...)), got {type(cycle).__name__}; "
                                 "give time nodes as time_s=")
        self.cycle = cycle
        if time_s is None:
            if cycle is None:
                raise ParameterError("give a cycle or time_s (the time nodes)")
            time_s = cycle.time_s
        t = np.asarray(time_s, dtype=float).ravel()
        if t.size < 2 or np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ParameterError("time_s must be at least 2 finite, strictly increasing values")
        self.t_s = t
        self.h_s = np.diff(t)
        n = self.n_steps
        values = {}
        if cycle is not None and model.signal_source is not None:
            values.update(model.signal_source(cycle))
        if signals:
            names = model.signal_names
            for key in signals:
                if key not in names:
                    raise UnknownKeyError(f"unknown signal '{key}'{nearest(key, names)}; the model reads: {', '.join(names)}")
            values.update(signals)
        W = np.zeros((fn.nw, n))
        for i, key in enumerate(model.signal_names):
            if key not in values:
                raise ParameterError(f"signal '{key}' has no values: pass signals={{'{key}': array of {n}}} or a cycle")
            try:
                arr = np.asarray(values[key], dtype=float)
            except (TypeError, ValueError):
                raise ParameterError(f"signal '{key}': need {n} numbers (one per step), got {values[key]!r}") from None
            if arr.shape != (n,):
                raise ParameterError(f"signal '{key}': need one value per step ({n}), got {arr.size}")
            if not np.all(np.isfinite(arr)):
                raise ParameterError(f"signal '{key}' is not finite at step {int(np.flatnonzero(~np.isfinite(arr))[0])}")
            W[i] = arr
        self.W = W
        names = model.state_names
        initial = dict(initial)
        for key in initial:
            if key not in names:
                raise UnknownKeyError(f"unknown state '{key}' in initial{nearest(key, names)}; states: {', '.join(names)}")
        missing = [k for k in names if k not in initial]
        if missing:
            raise ParameterError(f"initial: give the initial value of every state; missing {', '.join(missing)}")
        self.x0 = np.array([float(initial[k]) for k in names])
        bounds = dict(bounds or {})
        for key in bounds:
            if key not in names:
                raise UnknownKeyError(f"unknown state '{key}' in bounds{nearest(key, names)}; states: {', '.join(names)}")
        self.x_lo = np.zeros((fn.nx, n + 1))
        self.x_hi = np.zeros((fn.nx, n + 1))
        for i, spec in enumerate(model.states):
            pair = bounds.get(spec.name, (spec.lower, spec.upper))
            if not isinstance(pair, (tuple, list)) or len(pair) != 2:
                raise ParameterError(f"bounds of '{spec.name}': give (lower, upper), each a number or one value "
                                     f"per node, got {pair!r}")
            lo, hi = pair
            self.x_lo[i] = _per_node(lo, n + 1, f"bounds of '{spec.name}' (lower)")
            self.x_hi[i] = _per_node(hi, n + 1, f"bounds of '{spec.name}' (upper)")
            if np.any(self.x_lo[i] >= self.x_hi[i]):
                k = int(np.flatnonzero(self.x_lo[i] >= self.x_hi[i])[0])
                raise ParameterError(f"bounds of '{spec.name}': lower >= upper at node {k}")
            if not self.x_lo[i, 0] <= self.x0[i] <= self.x_hi[i, 0]:
                raise ParameterError(
                    f"initial {spec.name} = {self.x0[i]!r} lies outside its bounds "
                    f"[{self.x_lo[i, 0]}, {self.x_hi[i, 0]}]")
        final = dict(final or {})
        for key in final:
            if key not in names:
                raise UnknownKeyError(f"unknown state '{key}' in final{nearest(key, names)}; states: {', '.join(names)}")
        self.final_kind: dict[str, str] = {}
        self.x_final_lo = self.x_lo[:, -1].copy()
        self.x_final_hi = self.x_hi[:, -1].copy()
        for i, key in enumerate(names):
            cond = final.get(key, "free")
            if isinstance(cond, str):
                if cond not in ("fixed", "free"):
                    raise ParameterError(f"final condition of '{key}': '{cond}'{nearest(cond, ['fixed', 'free'])}; "
                                         "valid: 'fixed', 'free', a number, or (lo, hi)")
                if cond == "fixed":
                    self.x_final_lo[i] = self.x_final_hi[i] = self.x0[i]
                self.final_kind[key] = cond
            elif isinstance(cond, (tuple, list)):
                if len(cond) != 2:
                    raise ParameterError(f"final window of '{key}' must be (lo, hi), got {cond!r}")
                lo, hi = (_scalar(c, f"final window of '{key}'") for c in cond)
                if not lo < hi:
                    raise ParameterError(f"final window of '{key}' must have lo < hi, got {cond!r}")
                self.x_final_lo[i] = max(lo, self.x_final_lo[i])
                self.x_final_hi[i] = min(hi, self.x_final_hi[i])
                self.final_kind[key] = "window"
            else:
                v = _scalar(cond, f"final condition of '{key}' (a number, 'fixed', 'free' or (lo, hi))")
                self.x_final_lo[i] = self.x_final_hi[i] = v
                self.final_kind[key] = "fixed"
            if self.x_final_lo[i] > self.x_final_hi[i] or not (
                    self.x_lo[i, -1] <= self.x_final_lo[i] and self.x_final_hi[i] <= self.x_hi[i, -1]):
                raise ParameterError(f"final condition of '{key}' lies outside its bounds at tf "
                                     f"[{self.x_lo[i, -1]}, {self.x_hi[i, -1]}]")
        xf = ca.SX.sym("xf", fn.nx)
        if terminal_cost is None:
            phi = ca.SX(0.0)
        else:
            phi = terminal_cost(_FinalStates({k: xf[i] for i, k in enumerate(names)}))
            if isinstance(phi, (int, float)):
                phi = ca.SX(float(phi))
            if not isinstance(phi, ca.SX) or phi.numel() != 1:
                raise ParameterError(f"terminal_cost must return a scalar SX expression, got {phi!r}")
        try:
            self.terminal = ca.Function("terminal", [xf], [phi, ca.densify(ca.gradient(phi, xf))], ["xf"],
                                        ["phi", "phi_x"])
        except RuntimeError:
            raise ParameterError("terminal_cost uses a symbol other than the final states it receives "
                                 f"(xf.{', xf.'.join(names)})") from None
        #: per state: the terminal cost depends on its final value
        self.terminal_depends_on = [bool(ca.depends_on(phi, xf[i])) for i in range(fn.nx)]
        #: per state: a *sink*, whose final value is free and unpriced and which reaches neither the
        #: cost nor a constraint, directly or through the rate of a state that does: its co-state is
        #: identically zero while its own bounds are inactive (answered once, for every method)
        self.sinks = [not m for m in fn.states_that_matter(
            [self.final_kind[k] != "free" or self.terminal_depends_on[i] for i, k in enumerate(names)])]
        self.mode = str(mode)
        self.name = name or f"{model.name}:{getattr(cycle, 'name', 'signals')}:{self.mode}"
        self.soe_correction_gpu = soe_correction_gpu
        from .._checks import positive

        self.grams_per_unit = positive(grams_per_unit, "grams_per_unit")
        self._simulate = None
        self.build_s = time.perf_counter() - t0

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return int(self.t_s.size - 1)

    @property
    def functions(self):
        """The model's :class:`~hevoc.ocp.model.ModelFunctions`."""
        return self.model.functions()

    @property
    def state_names(self) -> list[str]:
        return self.model.state_names

    def index(self, state: str) -> int:
        """Position of ``state`` in the state vector."""
        names = self.state_names
        if state not in names:
            raise UnknownKeyError(f"unknown state '{state}'{nearest(state, names)}; states: {', '.join(names)}")
        return names.index(state)

    @property
    def fixed_final(self) -> np.ndarray:
        """Boolean per state: the final value is imposed (``fixed`` or a number)."""
        return np.array([self.final_kind[k] == "fixed" for k in self.state_names])

    # -- the continuous model ----------------------------------------------------------------
    def simulate(self, U, D=None) -> types.SimpleNamespace:
        """Integrate the continuous model (RK4, 4 substeps per step) under per-step controls.

        ``U``: ``(nu, n_steps)`` continuous controls, ``D``: ``(nd, n_steps)`` discrete ones. Returns
        ``x`` ``(nx, n_steps + 1)``, ``cost`` and ``fuel_g`` per step.
        """
        fn = self.functions
        n = self.n_steps
        U = np.asarray(U, dtype=float).reshape(fn.nu, n)
        D = np.zeros((fn.nd, n)) if D is None else np.asarray(D, dtype=float).reshape(fn.nd, n)
        if self._simulate is None:
            self._simulate = fn.rk4.mapaccum("simulate", n)
        xs, cost, fuel = self._simulate(self.x0, U, D, self.W, self.h_s.reshape(1, -1))
        x = np.hstack([self.x0.reshape(-1, 1), np.asarray(xs).reshape(fn.nx, n)])
        return types.SimpleNamespace(x=x, cost=np.asarray(cost).ravel(), fuel_g=np.asarray(fuel).ravel())

    def terminal_cost(self, xf) -> float:
        return float(self.terminal(np.asarray(xf, dtype=float))[0])

    #: where the problem came from (:class:`hevoc.params.Provenance`; set by :func:`hevoc.load_problem`)
    provenance = None

    def with_params(self, params=None):
        """This problem built again from its file with the dotted ``params`` changed (same name,
        cycle, mode and options; see :mod:`hevoc.params`)::

            bigger = problem.with_params({"battery.energy_J": 30e6})
        """
        from ..params import with_params

        return with_params(self, params)

    def __repr__(self) -> str:
        conds = ", ".join(f"{k}: {v}" for k, v in self.final_kind.items())
        return f"OCP({self.name!r}, {self.n_steps} steps, states {self.state_names}, final {{{conds}}})"
