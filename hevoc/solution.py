"""The Solution every method returns: one table, scalar figures, the solver status.

Rows are the cycle's time nodes ``t_0 .. t_N``. ``zeta`` and ``lambda_g`` are node
values; the step quantities (``P_ress_W``, ``P_gen_W``, ``P_req_W``, ``P_unmet_W``,
``P_brake_W``, ``fuel_rate_gps``, ``current_A``, ``eps``) hold the value of the step that starts
at the node, so the last row (no step after ``t_N``) has NaN there. With ``cap_power``,
``P_req_W`` is the capped request the powertrain serves and ``P_unmet_W`` the part of the
request it could not (``unmet_energy_J`` and ``capped_steps`` in the scalars).

Scalar figures are re-evaluated on the continuous model from the method's control
trajectory (:meth:`hevoc.Problem.simulate`, RK4): ``fuel_g``, ``cost_g``,
``zeta_final``, ``delta_zeta``, ``fuel_corrected_g`` (4.62)-(4.64). The method's
own final state is ``zeta_final_method``; the two differ by the method's
discretisation error (``soe_model_error``).

Every Solution is checked on that re-evaluation: a trajectory that leaves the SOE bounds by more
than :data:`BOUND_TOLERANCE` of the SOE window, or a fuel, cost or final SOE that is not finite,
makes ``success`` False and the status says which (whatever the method reported).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Solution", "WarmStart", "build_solution", "BOUND_TOLERANCE"]

#: share of the SOE window by which a re-evaluated trajectory may leave the SOE bounds before its
#: Solution is flagged: the methods' own discretisation error stays far below it (collocation and
#: PMP measured at 1e-8 of the EcoCAR's 0.06 window, DP 0); a causal strategy that cannot keep
#: the bounds leaves them by a share of the window
BOUND_TOLERANCE = 1e-5

COLUMNS = [
    "t_s",
    "zeta",
    "P_ress_W",
    "P_gen_W",
    "P_req_W",
    "P_unmet_W",
    "P_brake_W",
    "fuel_rate_gps",
    "current_A",
    "eps",
    "lambda_g",
    "lambda_resolved",
]


@dataclasses.dataclass(frozen=True)
class WarmStart:
    """The NLP point a collocation solve ended at (primal values and multipliers), with the
    signature of the NLP it belongs to: a later solve of the same NLP starts from it."""

    signature: tuple
    x: np.ndarray = dataclasses.field(repr=False)
    lam_x: np.ndarray = dataclasses.field(repr=False)
    lam_g: np.ndarray = dataclasses.field(repr=False)


@dataclasses.dataclass
class Solution:
    """The result of one method on one problem.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per time node (given as a DataFrame, or as a dict of equal-length columns that
        becomes the DataFrame when first read: a solve whose table nobody reads, such as the
        CLI's ``--json``, never imports pandas), columns ``t_s, zeta, P_ress_W, P_gen_W, P_req_W, P_unmet_W,
        P_brake_W, fuel_rate_gps, current_A, eps, lambda_g, lambda_resolved`` (``P_req_W`` the
        request as served, capped where ``cap_power`` allowed it; ``P_unmet_W`` what was
        capped). ``lambda_resolved`` is False where the method cannot resolve the co-state
        (dynamic programming: the cost-to-go around the state is penalised, e.g. in the last
        steps before a fixed final SOE or against an SOE bound).
    scalars : dict
        The common figures: ``method, mode, problem, cycle, n_steps, fuel_g, fuel_corrected_g,
        cost_g, cost, cost_unit, zeta_initial, zeta_final, zeta_final_method, delta_zeta,
        soe_bound_violation, unmet_energy_J, capped_steps, lambda0_g, lambda_final_g, status,
        success, iterations, build_s, transcription_s, solve_s, wall_s``, the ``options`` that
        made it, and ``diagnostics``: the method's own figures
        (a grid size, the arcs of PMP, the NLP kernel), kept apart so that they can never
        overwrite a common figure. Each is also an attribute (``sol.fuel_g``, ``sol.arcs``).
    options : hevoc.options.Options
        The method's options.
    warm_start : WarmStart or None
        Where a collocation solve ended, to start another one of the same NLP.
    related : dict
        Solutions the method solved on its way, by name (the P2's relaxed collocation: each
        checked schedule held on the smooth twin, ``"pmp_schedule"`` and ``"dp_schedule"``, whose
        multipliers the co-state report compares with PMP's); empty for most methods.
    """

    table: pd.DataFrame
    scalars: dict
    #: the options that made it (:mod:`hevoc.options`), set by the method
    options: object = dataclasses.field(default=None, repr=False, compare=False)
    #: where a collocation solve ended (:class:`WarmStart`)
    warm_start: WarmStart | None = dataclasses.field(default=None, repr=False, compare=False)
    #: the problem it solves (not pickled: its CasADi Functions stay in the process)
    source: object = dataclasses.field(default=None, repr=False, compare=False)
    #: solutions the method solved on its way, by name (see the class docstring)
    related: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def __getstate__(self):
        state = dict(self.__dict__)
        state["source"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    def sensitivity(self, names, **options) -> dict:
        """Derivatives of this optimum with respect to the named parameters of its problem, from the
        NLP's KKT system (:func:`hevoc.sensitivities.sensitivity`; collocation solutions)."""
        from .sensitivities import sensitivity

        return sensitivity(self, names, **options)

    def __post_init__(self):
        if isinstance(self.table, dict):
            self.__dict__["_columns"] = self.__dict__.pop("table")

    @property
    def diagnostics(self) -> dict:
        """The method's own figures (never a common one)."""
        return self.scalars.setdefault("diagnostics", {})

    def __getattr__(self, name):
        if name == "table" and "_columns" in self.__dict__:
            import pandas as pd

            table = pd.DataFrame(self.__dict__["_columns"])
            self.__dict__["table"] = table
            del self.__dict__["_columns"]
            return table
        scalars = self.__dict__.get("scalars", {})
        if name in scalars:
            return scalars[name]
        diag = scalars.get("diagnostics", {})
        if name in diag:
            return diag[name]
        raise AttributeError(f"Solution has no attribute or figure {name!r}")

    def summary(self) -> dict:
        """JSON-ready scalar figures: a number that is not finite becomes None, with its reason in
        ``null_reasons`` (:mod:`hevoc._json`)."""
        from ._json import strict

        return strict({k: v for k, v in self.scalars.items() if not k.startswith("_")})

    def to_dict(self) -> dict:
        """The scalar figures, options and diagnostics as plain JSON-ready values (strict: a
        non-finite number becomes None, its reason in ``null_reasons``)."""
        return self.summary()

    def to_json(self) -> str:
        """:meth:`to_dict` as one strict JSON object (no NaN or Infinity)."""
        return json.dumps(self.summary(), allow_nan=False)

    def to_csv(self, path) -> pathlib.Path:
        """Write the table to ``path`` (CSV) atomically (a temporary file beside it, flushed, then
        renamed: a reader never sees a partial table); returns the path."""
        from . import _atomic

        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with _atomic.write_file(path, "w", newline="") as fh:
            self.table.to_csv(fh, index=False, float_format="%.10g")
        return path

    def plot(self, axes=None, label: str | None = None, **kwargs):
        """Draw SOE, power split and co-state against time.

        Parameters
        ----------
        axes : sequence of 3 matplotlib Axes, optional
            Draw into these (to overlay solutions); a new figure otherwise. Labels, units,
            legends and the title (every solution drawn, with its fuel) are set either way.
            A general model's Solution takes ``2 * n_states + 1`` axes
            (:func:`hevoc.ocp.plotting.plot_ocp_solution`).
        label : str, optional
            Legend label (default: the method).
        **kwargs
            ``title``, ``powers`` (:func:`hevoc.plotting.plot_solution`) or line keywords.

        Returns
        -------
        matplotlib.figure.Figure
        """
        if "states" in self.scalars:
            from .ocp.plotting import plot_ocp_solution

            return plot_ocp_solution(self, axes=axes, label=label, **kwargs)
        from .plotting import plot_solution

        return plot_solution(self, axes=axes, label=label, **kwargs)

    def __repr__(self) -> str:
        from ._display import solution_repr

        return solution_repr(self)

    def _repr_html_(self) -> str:
        from ._display import solution_html

        return solution_html(self)


def build_solution(
    problem,
    method: str,
    zeta_nodes,
    P_ress_W,
    lambda_nodes,
    *,
    P_brake_W=None,
    lambda_resolved=None,
    status: str,
    success: bool,
    iterations: int,
    transcription_s: float,
    solve_s: float,
    extra: dict | None = None,
) -> Solution:
    """Assemble a :class:`Solution`, re-evaluating fuel and cost on the continuous model."""
    n = problem.n_steps
    P = np.asarray(P_ress_W, dtype=float).ravel()
    brake = problem.P_brake_fixed_W if P_brake_W is None else np.asarray(P_brake_W, dtype=float)
    sim = problem.simulate(P, brake)
    f = problem.functions()
    zeta_nodes = np.asarray(zeta_nodes, dtype=float).ravel()
    lam = np.asarray(lambda_nodes, dtype=float).ravel()
    bus = sim.P_bus_W
    zk = zeta_nodes[:-1]
    (current,) = problem.evaluate("current", zk, P)
    (eps,) = problem.evaluate("effectiveness", zk, P)

    def node(step_values):
        return np.concatenate([step_values, [np.nan]])

    # the columns (in COLUMNS' order): the Solution makes them a DataFrame when its table is read
    table = {
        "t_s": problem.t_s,
        "zeta": zeta_nodes,
        "P_ress_W": node(P),
        "P_gen_W": node(bus - P),
        "P_req_W": node(problem.P_req_W),
        "P_unmet_W": node(problem.P_unmet_W),
        "P_brake_W": node(bus - problem.P_req_W),
        "fuel_rate_gps": node(sim.fuel_g / problem.h_s),
        "current_A": node(current),
        "eps": node(eps),
        "lambda_g": lam,
        "lambda_resolved": np.ones(n + 1, dtype=bool) if lambda_resolved is None
        else np.asarray(lambda_resolved, dtype=bool),
    }
    zeta_final = float(sim.zeta[-1])
    grams = problem.formulation.grams_per_unit(problem)
    terminal = float(f["terminal"](zeta_final))
    cost = float(np.sum(sim.cost)) + terminal
    fuel = float(np.sum(sim.fuel_g))
    scalars = {
        "method": method,
        "mode": problem.mode,
        "problem": problem.name,
        "cycle": problem.cycle.name,
        "n_steps": n,
        "fuel_g": fuel,
        "fuel_corrected_g": fuel + float(problem.soe_correction_g(zeta_final)),
        "cost_g": cost * grams,
        "cost": cost,
        "cost_unit": problem.formulation.cost_unit,
        "zeta_min": problem.zeta_min,
        "zeta_max": problem.zeta_max,
        "zeta_initial": problem.zeta_initial,
        "zeta_final": zeta_final,
        "zeta_final_method": float(zeta_nodes[-1]),
        "delta_zeta": zeta_final - problem.zeta_initial,
        "soe_model_error": float(np.max(np.abs(sim.zeta - zeta_nodes))),
        # a trajectory that leaves the model's domain (NaN) violates the bounds without limit
        "soe_bound_violation": float(
            max(0.0, np.max(sim.zeta) - problem.zeta_max, problem.zeta_min - np.min(sim.zeta))
        ) if np.all(np.isfinite(sim.zeta)) else float("inf"),
        "lambda0_g": float(lam[0]),
        "lambda_final_g": float(lam[-1]),
        "brake_energy_J": float(np.sum((bus - problem.P_req_W) * problem.h_s))
        + problem.motor_brake_energy_J,
        "unmet_energy_J": problem.unmet_energy_J,
        "capped_steps": int(np.count_nonzero(problem.P_unmet_W > 0)),
        "status": status,
        "success": bool(success),
        "iterations": int(iterations),
        "build_s": problem.build_s,
        "transcription_s": transcription_s,
        "solve_s": solve_s,
        "wall_s": problem.build_s + transcription_s + solve_s,
    }
    problems = _invalid(problem, sim.zeta, scalars)
    if problems:
        scalars["success"] = False
        scalars["status"] = f"{status}; " + "; ".join(problems)
    prices = getattr(problem.formulation, "prices", None)
    if prices is not None:
        scalars["cost_usd"] = cost * grams * prices.fuel_usd_per_g(problem.model.fuel_density_kgpL)
    extra = dict(extra or {})
    warm = extra.pop("warm_start", None)
    scalars["diagnostics"] = extra
    return Solution(table=table, scalars=scalars, warm_start=warm, source=problem)


def _invalid(problem, zeta, scalars) -> list[str]:
    """What makes the re-evaluated trajectory ``zeta`` (nodes) and its figures invalid: the SOE
    bounds left (by more than :data:`BOUND_TOLERANCE` of the window), a figure not finite."""
    out = []
    lo, hi = problem.zeta_min, problem.zeta_max
    t = problem.t_s
    bad = np.flatnonzero(~np.isfinite(zeta))
    if bad.size:
        out.append(f"the SOE is not finite from t = {t[bad[0]]:g} s (the trajectory leaves the model's domain)")
    else:
        tol = BOUND_TOLERANCE * (hi - lo)
        off = np.flatnonzero((zeta < lo - tol) | (zeta > hi + tol))
        if off.size:
            out.append(f"the SOE leaves its bounds [{lo:g}, {hi:g}] by up to {scalars['soe_bound_violation']:.3g} "
                       f"at {off.size} node(s), first at t = {t[off[0]]:g} s (zeta {zeta[off[0]]:.4f}; range "
                       f"{float(np.min(zeta)):.4f} to {float(np.max(zeta)):.4f})")
    for key in ("fuel_g", "cost_g"):
        if not math.isfinite(scalars[key]):
            out.append(f"{key} is {scalars[key]} (not finite)")
    return out
