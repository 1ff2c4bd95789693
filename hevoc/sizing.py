"""Component sizing in one NLP: the battery's size (or the genset's rating) as a decision
variable beside the energy management of several cycles at once, with an amortised component cost.

The size is a scale factor ``s`` of the number of cells in series (a pack of ``s`` times the
nominal string): open-circuit voltage, resistance and energy all scale with ``s``
(``V = s V0``, ``R = s R0``, ``E = s E0``) and the current limits stay those of one cell string.
Series cells are the usual way a pack family is sized for one vehicle (the current, set by the
cells' capacity and the motor, stays; the voltage and energy grow), and the choice keeps the
model exact in closed form: at terminal power ``P`` the current is
``I = 2P / (s V0 + sqrt(s^2 V0^2 - 4 s R0 P)) = I0(P / s)`` and the SOE rate
``-V I / E = soe_rate0(zeta, P / s)``, with power limits ``s P_min0 <= P <= s P_max0``. The NLP
therefore carries the power per nominal pack ``v = P / s`` (bounded by the nominal limits) and
evaluates the problem's own model (``functions()["ode"]``) at ``(zeta, v)`` with the bus power
shifted by ``(s - 1) v``, so that its genset sees ``P_gen = P_bus - s v``: the same equations every
method solves, no copy. A test checks it against problems rebuilt with the scaled cell voltage,
resistance and energy (``with_params``), solved by the ordinary collocation.

Each cycle's NLP is the trapezoidal transcription of :mod:`hevoc.collocation.trapezoidal` on the
cycle steps (exact for a piecewise-constant control when the rates do not depend on the SOE, as
with EcoCAR's constant V_oc), the friction brakes a decision at every regenerating step
(``0 <= b <= P_regen``: how much braking the storage cannot absorb depends on its size), the
genset's limits rows ``P_gen_min <= P_req + b - s v <= P_gen_max``; the NLPs of the cycles are
stacked and share ``s``. With ``size="genset"`` the pack stays and the decision is the scale of
an affine genset's rating ``genset.power_max_W`` (its fuel line ``m0 + m1 P_gen`` kept: a family of
gensets on the same operating line, assumed), a row ``P_gen <= s P_gen_max0`` per step, priced by
:class:`GensetCost`. The objective is ``sum_c w_c (J_c + C(s) d_c)``: each cycle's optimal
cost plus the amortised cost of the pack over the cycle's distance ``d_c``.

Cost data (:class:`BatteryCost`, every default an assumption with its source):

- ``price_usd_per_kWh = 139``: the volume-weighted average Li-ion pack price of BloombergNEF's 2023
  battery price survey (139 $/kWh, December 2023), for a pack at EcoCAR's nominal energy
  (24.8 MJ = 6.89 kWh);
- ``life_km = 241_402``: 150,000 miles, the full useful life of light-duty vehicles in US EPA's
  emission rules (the usual warranty and amortisation horizon of a hybrid pack); the pack's cost is
  spread evenly over it (no discounting, no residual value: assumed);
- ``fuel_usd_per_L = 0.85``: E85, as the problem file's ``prices.fuel_usd_per_L`` (DESIGN.md 4),
  to express the cost in grams of fuel of equal price.

Examples
--------
>>> import hevoc
>>> cycles = [hevoc.cycles.load("udds").head(200), hevoc.cycles.load("hwfet").head(200)]
>>> p = hevoc.load_problem("ecocar_phev", cycle=cycles[0], mode="cs")
>>> r = hevoc.size(p, cycles=cycles, weights=[0.5, 0.5], bounds=(0.2, 3.0))
>>> 0.2 < r.scale < 3.0, len(r.solutions)
(True, 2)
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ._checks import positive
from .errors import InfeasibleProblemError, ParameterError, SolverError
from .formulations import ChargeSustaining, PlugIn, SoeCorrected

__all__ = ["BatteryCost", "GensetCost", "SizingResult", "SIZES", "size", "scaled_battery_params"]

KW = 1000.0
#: formulations whose running cost is the fuel rate and whose terminal cost is linear in E
_SIZABLE = (ChargeSustaining, PlugIn, SoeCorrected)


@dataclasses.dataclass(frozen=True)
class BatteryCost:
    """The amortised cost of the battery pack (see the module notes for the sources).

    Parameters
    ----------
    price_usd_per_kWh : float
        Pack price per kWh of energy, $ (assumed: BloombergNEF's 2023 average, 139 $/kWh).
    life_km : float
        Distance over which the pack's price is spread, km (assumed: 150,000 miles).
    fuel_usd_per_L : float
        Fuel price to express the cost in grams of fuel, $/L (E85, DESIGN.md 4).
    """

    price_usd_per_kWh: float = 139.0
    life_km: float = 241_402.0
    fuel_usd_per_L: float = 0.85

    def __post_init__(self) -> None:
        positive(self.price_usd_per_kWh, "cost.price_usd_per_kWh")
        positive(self.life_km, "cost.life_km")
        positive(self.fuel_usd_per_L, "cost.fuel_usd_per_L")

    def grams_per_km(self, problem) -> float:
        """Amortised cost of the nominal pack (``s = 1``) per km, in grams of fuel of equal price."""
        kwh = problem.model.energy_J / 3.6e6
        usd_per_g = self.fuel_usd_per_L / (problem.model.fuel_density_kgpL * 1000.0)
        return kwh * self.price_usd_per_kWh / self.life_km / usd_per_g


@dataclasses.dataclass(frozen=True)
class GensetCost:
    """The amortised cost of the genset (engine and generator) per kW of rating.

    Parameters
    ----------
    price_usd_per_kW : float
        Price per kW of electric rating, $ (assumed: 50 $/kW for engine and generator together, an
        order of magnitude with no source in the seed or DESIGN.md; replace it with sourced data).
    life_km : float
        Distance over which the price is spread, km (assumed: 150,000 miles, as the battery's).
    fuel_usd_per_L : float
        Fuel price to express the cost in grams of fuel, $/L (E85, DESIGN.md 4).
    """

    price_usd_per_kW: float = 50.0
    life_km: float = 241_402.0
    fuel_usd_per_L: float = 0.85

    def __post_init__(self) -> None:
        positive(self.price_usd_per_kW, "cost.price_usd_per_kW")
        positive(self.life_km, "cost.life_km")
        positive(self.fuel_usd_per_L, "cost.fuel_usd_per_L")

    def grams_per_km(self, problem) -> float:
        """Amortised cost of the problem's genset rating (``s = 1``) per km, in grams of fuel."""
        kw = problem.model.genset.power_max_W / 1e3
        usd_per_g = self.fuel_usd_per_L / (problem.model.fuel_density_kgpL * 1000.0)
        return kw * self.price_usd_per_kW / self.life_km / usd_per_g


@dataclasses.dataclass(frozen=True)
class SizingResult:
    """The sized battery and the energy management of every cycle with it.

    Attributes
    ----------
    scale : float
        The optimal scale factor of the sized component: of the cells in series (``size="battery"``)
        or of the genset's rating ``genset.power_max_W`` (``size="genset"``); 1 = the problem's own.
    cost_g : float
        The weighted objective ``sum_c w_c (J_c + C(s) d_c)``, g.
    component_cost_g : float
        Its amortised pack part ``sum_c w_c C(s) d_c``, g.
    fuel_g : list of float
        Each cycle's fuel in the sizing NLP, g.
    cycle_cost_g : list of float
        Each cycle's optimal cost ``J_c`` in the sizing NLP, g.
    weights : list of float
    params : dict
        The parameters of the sized component, for ``with_params``: the pack's
        ``battery.cell_voltage_V``, ``battery.cell_resistance_ohm``, ``battery.energy_J``, or the
        genset's ``genset.power_max_W``.
    solutions : list of hevoc.Solution
        Each cycle solved by collocation with the sized component (the problem rebuilt with ``params``).
    status : str
        Ipopt's return status.
    iterations : int
    at_bound : str or None
        ``"feasibility"`` when the optimum is the least scale that serves every cycle's peak power
        (the pack's cost pushes it down until a cycle can no longer be driven), ``"lower"`` or
        ``"upper"`` at the ends of ``bounds``, None inside.
    """

    scale: float
    cost_g: float
    component_cost_g: float
    fuel_g: list
    cycle_cost_g: list
    weights: list
    params: dict
    solutions: list = dataclasses.field(repr=False)
    status: str = ""
    iterations: int = 0
    at_bound: str | None = None


def scaled_battery_params(problem, scale: float) -> dict:
    """The dotted parameters of a pack of ``scale`` times the series cells: cell voltage,
    cell resistance and energy times ``scale`` (the same pack as ``scale x cells_series`` cells)."""
    b = problem.model.ress
    return {"battery.cell_voltage_V": b.cell_voltage_V * scale,
            "battery.cell_resistance_ohm": b.cell_resistance_ohm * scale,
            "battery.energy_J": problem.model.energy_J * scale}


def _check_genset(problem) -> None:
    from .components import AffineGenset

    if not isinstance(problem.model.genset, AffineGenset):
        raise ParameterError(f"{problem.name}: sizing the genset scales an affine genset's rating; this problem's genset "
                             f"is a {type(problem.model.genset).__name__} (its limit also depends on the shaft loads)")


class _Battery:
    """``size="battery"``: the scale of the cells in series."""

    name, cost = "battery", BatteryCost
    what = "battery scale"

    def nlp(self, problem, s):
        return _CycleNLP(problem, s)

    def feasible(self, part):
        return part.s_feasible

    def params(self, problem, scale):
        return scaled_battery_params(problem, scale)


class _Genset:
    """``size="genset"``: the scale of the genset's rating (its fuel line unchanged: a family of gensets
    on the same optimal operating line; the idle fuel ``m0`` not scaled, assumed)."""

    name, cost = "genset", GensetCost
    what = "genset rating scale"

    def nlp(self, problem, s):
        _check_genset(problem)
        return _CycleNLP(problem, 1.0, rating_W=s * problem.model.genset.power_max_W)

    def feasible(self, part):
        return part.rating_feasible_W / part.p.model.genset.power_max_W

    def params(self, problem, scale):
        return {"genset.power_max_W": problem.model.genset.power_max_W * scale}


#: what :func:`size` sizes
SIZES = {"battery": _Battery(), "genset": _Genset()}


def _check(problem) -> None:
    from .components import Battery

    if not isinstance(problem.model.ress, Battery):
        raise ParameterError(f"{problem.name}: sizing scales a battery's series cells; this problem's storage is a "
                             f"{type(problem.model.ress).__name__}")
    if problem.model.ress.voc_depends_on_soe:
        raise ParameterError(f"{problem.name}: sizing needs a constant V_oc (the trapezoidal rule is exact then); this "
                             "battery has a V_oc(zeta) table")
    if not isinstance(problem.formulation, _SIZABLE):
        raise ParameterError(f"{problem.name}: sizing takes a charge-sustaining, plug-in or SOE-corrected cost (running "
                             f"cost the fuel rate), got {problem.formulation!r}")


class _CycleNLP:
    """One cycle's trapezoidal NLP with the pack's scale ``s`` (a symbol or 1) and, when given, the
    genset's rating ``rating_W`` (a symbol) as its upper limit."""

    def __init__(self, problem, s, rating_W=None) -> None:
        from .guess import constant_power_guess

        p = self.p = problem
        N = p.n_steps
        self.regen = np.flatnonzero(p.P_regen_W > 0)
        nb = self.regen.size
        lo0, hi0 = (float(v) for v in p.functions()["power_bounds"](p.zeta_initial))
        self.X = ca.MX.sym("x", N + 1)
        self.V = ca.MX.sym("v_kW", N)
        self.B = ca.MX.sym("b_kW", nb)
        pick = ca.DM.triplet(list(range(nb)), self.regen.tolist(), ca.DM.ones(nb), nb, N)
        bus = ca.DM(p.P_req_W).T + KW * ca.mtimes(self.B.T, pick)          # 1 x N, W
        v = KW * self.V.T
        shifted = bus - (s - 1) * v                                        # the ode's genset sees bus - s v
        ode = p.functions()["ode"].map(N)
        t, h, exo = ca.DM(p.t_s[:-1]).T, ca.DM(p.h_s).T, ca.DM(p.exogenous())
        fl, cl, _ = ode(self.X[:-1].T, v, shifted, t, exo)
        fr, cr, _ = ode(self.X[1:].T, v, shifted, t + h, exo)
        self.D = p.model.energy_J / (KW * float(np.mean(p.h_s)))
        defect = self.D * (self.X[1:].T - self.X[:-1].T - h / 2 * (fl + fr))
        self.running = ca.sum2(h / 2 * (cl + cr))
        self.terminal = s * p.functions()["terminal"](self.X[-1])         # linear in E: E = s E0
        self.J = self.running + self.terminal
        gen = (bus - s * v) / KW
        self.g = ca.vertcat(defect.T, gen.T)
        self.lbg = np.concatenate([np.zeros(N), np.full(N, p.model.genset.power_min_W / KW)])
        self.ubg = np.concatenate([np.zeros(N), p.P_gen_max_W / KW])
        if rating_W is not None:  # the rating is the genset's limit: a row of its own per step
            self.g = ca.vertcat(self.g, (gen - rating_W / KW).T)
            self.ubg[N:] = np.inf
            self.lbg = np.concatenate([self.lbg, np.full(N, -np.inf)])
            self.ubg = np.concatenate([self.ubg, np.zeros(N)])
        self.x = ca.vertcat(self.X, self.V, self.B)
        lbx = np.concatenate([np.full(N + 1, p.zeta_min), np.full(N, lo0 / KW), np.zeros(nb)])
        ubx = np.concatenate([np.full(N + 1, p.zeta_max), np.full(N, hi0 / KW), p.P_regen_W[self.regen] / KW])
        lbx[0] = ubx[0] = p.zeta_initial
        if p.formulation.final_soe == "fixed":
            lbx[N] = ubx[N] = p.zeta_initial
        self.lbx, self.ubx = lbx, ubx
        u, zeta = constant_power_guess(p)
        brake = np.maximum(0.0, p.P_brake_fixed_W)[self.regen] / KW
        self.x0 = np.concatenate([zeta, np.clip(u / KW, lo0 / KW, hi0 / KW), brake])
        # the least pack scale and genset rating that serve every traction step:
        # P_req <= s P_max0 + P_gen_max
        self.s_feasible = float(np.max((p.P_req_W - p.P_gen_max_W) / hi0, initial=0.0))
        self.rating_feasible_W = float(max(np.max(p.P_req_W - hi0, initial=0.0), p.model.genset.power_min_W))


def _cycle_problems(problem, cycles):
    record = getattr(problem, "provenance", None)
    if cycles is None:
        return [problem]
    if record is None:
        raise ParameterError("cycles= rebuilds the problem on each cycle from its file: load it with hevoc.load_problem")
    if isinstance(cycles, (str, bytes)) or not hasattr(cycles, "__iter__"):
        raise ParameterError(f"cycles must be a list of cycles (names or hevoc.cycles.Cycle), got {cycles!r}")
    cycles = list(cycles)
    if not cycles:
        raise ParameterError("cycles is empty: give at least one cycle")
    return [dataclasses.replace(record, cycle=c).rebuilt() for c in cycles]


def size(problem, cycles=None, weights=None, *, size: str = "battery", cost=None,
         bounds=(0.25, 4.0), tol: float = 1e-10, max_iter: int = 1000) -> SizingResult:
    """The battery's size and the energy management of several cycles in one NLP.

    Parameters
    ----------
    problem : hevoc.Problem
        A one-state problem loaded from a file; its mode and parameters apply to every cycle.
    cycles : list, optional
        The cycles (names, CSV paths or :class:`~hevoc.cycles.Cycle`); default: the problem's own.
    weights : list of float, optional
        Weight of each cycle (e.g. its share of the driving), > 0; default 1 each.
    size : {"battery", "genset"}
        What is sized: the scale factor of the battery's cells in series (see the module notes), or
        of an affine genset's rating ``genset.power_max_W`` (its fuel line kept).
    cost : BatteryCost or GensetCost, optional
        The amortised component cost (default: :class:`BatteryCost` or :class:`GensetCost`, labelled
        assumptions).
    bounds : (float, float)
        Range of the scale factor, ``0 < lower <= upper``; the lower end is raised to the least
        scale that serves every cycle's power request (with the other component at its maximum).
    tol, max_iter : Ipopt's tolerance and iteration limit.

    Returns
    -------
    SizingResult

    Raises
    ------
    InfeasibleProblemError
        No scale within ``bounds`` serves every cycle.
    SolverError
        Ipopt did not converge.
    """
    if size not in SIZES:
        raise ParameterError(f"size={size!r}: the sizing NLP sizes one of {', '.join(map(repr, SIZES))}")
    kind = SIZES[size]
    cost = kind.cost() if cost is None else cost
    if not isinstance(cost, kind.cost):
        raise ParameterError(f"cost of size={size!r} must be a hevoc.sizing.{kind.cost.__name__}, got {cost!r}")
    problems = _cycle_problems(problem, cycles)
    for p in problems:
        _check(p)
    weights = [1.0] * len(problems) if weights is None else list(weights)
    if len(weights) != len(problems) or not all(np.isfinite(w) and w > 0 for w in weights):
        raise ParameterError(f"weights must be {len(problems)} positive numbers (one per cycle), got {weights!r}")
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise ParameterError(f"bounds must be (lower, upper) scale factors, got {bounds!r}") from None
    if not (0 < lo <= hi and np.isfinite(hi)):
        raise ParameterError(f"bounds must satisfy 0 < lower <= upper, got {bounds!r}")
    from .collocation.base import objective_scale
    from .collocation.ipopt import IPOPT_DEFAULTS, ipopt_settings
    from .guess import constant_power_guess

    s = ca.MX.sym("s")
    parts = []
    for p in problems:
        parts.append(kind.nlp(p, s))
    need = max(kind.feasible(part) for part in parts)
    if need > hi:
        raise InfeasibleProblemError(f"no {kind.what} within {bounds!r} serves every cycle: at least {need:.4g} "
                                     "(the largest power request, with the other component at its maximum)")
    floor = "feasibility" if need >= lo else "lower"
    lo = max(lo, need)
    per_km = [cost.grams_per_km(p) * p.cycle.distance_m / 1e3 for p in problems]
    J_scale = max(objective_scale(p, constant_power_guess(p)[0]) for p in problems)
    J = sum(w * (part.J + s * c) for w, part, c in zip(weights, parts, per_km))
    nlp = {"x": ca.vertcat(s, *[part.x for part in parts]), "f": J / J_scale,
           "g": ca.vertcat(*[part.g for part in parts])}
    s0 = min(max(1.0, lo), hi)
    x0 = np.concatenate([[s0]] + [part.x0 for part in parts])
    lbx = np.concatenate([[lo]] + [part.lbx for part in parts])
    ubx = np.concatenate([[hi]] + [part.ubx for part in parts])
    lbg = np.concatenate([part.lbg for part in parts])
    ubg = np.concatenate([part.ubg for part in parts])
    opts = ipopt_settings(IPOPT_DEFAULTS, tol, max_iter, False, None)
    solver = ca.nlpsol("hevoc_sizing", "ipopt", nlp, {"ipopt": opts, "print_time": False, "error_on_fail": False})
    res = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    if not stats.get("success", False):
        raise SolverError(f"the sizing NLP did not converge: {status} after {stats.get('iter_count', 0)} iterations",
                          status=status, iterations=int(stats.get("iter_count", 0)))
    w = np.asarray(res["x"]).ravel()
    scale = float(w[0])
    evaluate = ca.Function("parts", [nlp["x"]], [ca.vertcat(*[ca.vertcat(part.J, part.running) for part in parts])])
    values = np.asarray(evaluate(w)).ravel().reshape(-1, 2)
    params = kind.params(problems[0], scale)
    from .solve import solve

    solutions = [solve(p.with_params(params)) for p in problems]
    component = sum(wt * scale * c for wt, c in zip(weights, per_km))
    edge = 1e-7 * max(1.0, hi)
    at_bound = floor if scale <= lo + edge else ("upper" if scale >= hi - edge else None)
    return SizingResult(scale=scale, cost_g=float(res["f"]) * J_scale, component_cost_g=float(component),
                        fuel_g=values[:, 1].tolist(), cycle_cost_g=values[:, 0].tolist(), weights=weights,
                        params=params, solutions=solutions, status=status, iterations=int(stats.get("iter_count", 0)),
                        at_bound=at_bound)
