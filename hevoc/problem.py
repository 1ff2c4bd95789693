"""The optimal control problem: a powertrain, a cycle, a formulation and SOE limits.

Three parts, each with one job: a :class:`ProblemSpec` (frozen: what the user chose, validated on
construction), its :class:`StepData` (the per-step signals and control bounds, a pure function of
the specification, :func:`discretise`) and a :class:`ProblemFunctions` (the CasADi Functions of the
problem, their numeric backends and the cached :class:`ProblemStructure` checks). :class:`Problem`
holds the three and reads their fields through.

State ``zeta`` (SOE) in ``[zeta_min, zeta_max]``; control ``P_ress`` (W, positive
discharging), piecewise constant over each cycle step; dynamics (4.61)
``d zeta/dt = -eps(zeta, P) P / E``; time-varying control bounds (4.59)

    max(P_bus - P_gen_max, P_min(zeta)) <= P_ress <= min(P_bus - P_gen_min, P_max(zeta)),

with ``P_bus = P_req + P_brake``. The friction brakes take regenerative power the
storage and genset do not: with SOE-independent storage limits the part they can
never absorb is fixed per step (``P_bus = max(P_req, P_min + P_gen_min)``); the
rest of the regenerative power is a bounded decision (``0 <= P_brake <= brake_max``)
at every regenerating step, which the optimum uses only when it must (a full
storage). With fuel costs, braking more than needed never pays. A request the powertrain cannot
meet at any SOE raises :class:`~hevoc.errors.InfeasibleProblemError` unless
``cap_power=True``, in which case it is capped and the unmet energy reported.
"""

from __future__ import annotations

import dataclasses
import functools
import time
import types

import casadi as ca
import numpy as np

from ._checks import finite, positive
from .components.vehicle import power_request
from .errors import InfeasibleProblemError, ParameterError
from .formulations import Formulation
from .powertrain import SeriesHybrid, signals

__all__ = ["Problem", "ProblemSpec", "StepData", "ProblemFunctions", "ProblemStructure", "discretise",
           "soe_correction_g"]

def soe_correction_g(powertrain, zeta_initial, zeta_final, eps_bar):
    """SOE correction (4.62)-(4.64): ``(zeta0 - zeta_f) E m1' / eps_bar``, g, with ``m1'`` the
    genset's fuel per electric joule (``m1``; ``m1 g10`` for a genset with a shaft)."""
    return (zeta_initial - zeta_final) * powertrain.energy_J * powertrain.genset.marginal_gpJ / eps_bar


def row(a) -> np.ndarray:
    """A 1-D array as a 1 x n row, the layout CasADi's map and mapaccum take."""
    return np.asarray(a, dtype=float).reshape(1, -1)


#: candidate powers per step at which :meth:`ProblemFunctions.check_finite_cost` probes the cost
PROBE_CONTROLS = 11

#: steps per call of the compiled re-evaluation (:meth:`ProblemFunctions.compiled_simulate`)
SIMULATE_CHUNK = 2048

#: exogenous signals of a step passed to cost functions, in this order
EXOGENOUS = ("P_req_W", "speed_mps", "accel_mps2", "P_pto_W", "P_acc_W")


def _rk4(ode, z, p, bus, t, h, exo, n):
    """``n`` RK4 substeps of ``ode`` over a step of length ``h`` under a constant control: the SOE
    increment, the running cost and the fuel over the step (SX expressions)."""
    inc, ck, fk = 0, 0, 0
    dt = h / n
    for i in range(n):
        ti = t + i * dt
        zk = z + inc
        k1 = ode(zk, p, bus, ti, exo)
        k2 = ode(zk + dt / 2 * k1[0], p, bus, ti + dt / 2, exo)
        k3 = ode(zk + dt / 2 * k2[0], p, bus, ti + dt / 2, exo)
        k4 = ode(zk + dt * k3[0], p, bus, ti + dt, exo)
        inc = inc + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        ck = ck + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        fk = fk + dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
    return inc, ck, fk



@dataclasses.dataclass(frozen=True)
class ProblemSpec:
    """What defines a problem, validated on construction (see :class:`Problem` for the fields)."""

    model: SeriesHybrid
    cycle: object
    formulation: Formulation
    zeta_min: float
    zeta_max: float
    zeta_initial: float
    cap_power: bool = False
    soe_correction_eps: float = 1.0
    name: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.formulation, Formulation):
            raise ParameterError(
                f"formulation must be a hevoc Formulation (ChargeSustaining, PlugIn, ...), "
                f"got {self.formulation!r}"
            )
        zmin = finite(self.zeta_min, "zeta_min")
        zmax = finite(self.zeta_max, "zeta_max")
        z0 = finite(self.zeta_initial, "zeta_initial")
        if not 0 <= zmin < zmax <= 1:
            raise ParameterError(
                f"SOE bounds must satisfy 0 <= zeta_min < zeta_max <= 1, got zeta_min={zmin!r}, "
                f"zeta_max={zmax!r}" + (" (inverted?)" if zmin >= zmax else "")
            )
        if not zmin <= z0 <= zmax:
            raise ParameterError(
                f"initial SOE zeta_initial={z0!r} lies outside the SOE bounds [{zmin}, {zmax}]"
            )
        self.model.ress.check_soe_range(zmin, zmax)
        cycle, model = self.cycle, self.model
        if cycle.has_shaft_loads and not model.genset.takes_shaft_loads:
            raise ParameterError(
                f"cycle '{cycle.name}' carries PTO/accessory loads on the engine shaft, but the genset "
                f"{type(model.genset).__name__} has no shaft to take them (they would be lost); use a "
                "ShaftGenset ([genset] with g00_W, g10, engine_power_max_W) or a cycle without them"
            )
        fix = functools.partial(object.__setattr__, self)
        fix("zeta_min", zmin)
        fix("zeta_max", zmax)
        fix("zeta_initial", z0)
        fix("soe_correction_eps", positive(self.soe_correction_eps, "soe_correction_eps"))
        fix("cap_power", bool(self.cap_power))
        fix("name", self.name or f"{cycle.name}-{self.formulation.mode}")


def _frozen(a) -> np.ndarray:
    """A read-only float copy of ``a``."""
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclasses.dataclass(frozen=True)
class StepData:
    """The discretised problem: per-step signals and control bounds (read-only arrays), from
    :func:`discretise`. Powers in W per step (``n_steps``), ``t_s`` per node (``n_steps + 1``)."""

    road: object
    t_s: np.ndarray
    h_s: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    P_pto_W: np.ndarray
    P_acc_W: np.ndarray
    #: the power request, capped where ``cap_power`` allowed it
    P_req_W: np.ndarray
    #: the part of each step's request that was capped (``cap_power``): beyond the traction motor's
    #: limit, then beyond what storage and genset deliver together (0 where nothing was capped)
    P_unmet_W: np.ndarray
    unmet_energy_J: float
    #: genset electric power limit per step (what the shaft loads leave of the engine)
    P_gen_max_W: np.ndarray
    soe_dependent_bounds: bool
    P_brake_fixed_W: np.ndarray
    brake_max_W: np.ndarray
    #: the regenerative power the friction brakes may take in all (fixed part + decision)
    P_regen_W: np.ndarray
    brake_steps: np.ndarray
    P_bus_W: np.ndarray
    motor_brake_energy_J: float
    #: per-step control bounds without the SOE-dependent storage limits
    P_lo_W: np.ndarray
    P_hi_W: np.ndarray
    #: the upper bound without braking beyond the fixed part (where good controls lie)
    P_hi_nobrake_W: np.ndarray

    @property
    def n_steps(self) -> int:
        return int(self.P_req_W.size)

    def exogenous(self) -> np.ndarray:
        """Exogenous signals per step, shape (len(EXOGENOUS), n_steps)."""
        return np.vstack([self.P_req_W, self.speed_mps, self.accel_mps2, self.P_pto_W, self.P_acc_W])


def discretise(spec: ProblemSpec) -> StepData:
    """The step data of ``spec``: power request, friction-brake split and control bounds per step.

    Raises :class:`~hevoc.errors.InfeasibleProblemError` where the powertrain cannot serve the
    request (unless ``cap_power``) or the shaft loads leave the genset below its minimum.
    """
    model, cycle, cap_power = spec.model, spec.cycle, spec.cap_power
    zmin, zmax = spec.zeta_min, spec.zeta_max
    road = power_request(cycle, model.vehicle, model.traction, cap=cap_power)
    P_pto = cycle.step_mean("P_pto_W")
    P_acc = cycle.step_mean("P_acc_W")
    t_s = np.asarray(cycle.time_s, dtype=float)
    h_s = cycle.step_s
    P_req = road.P_req_W.copy()
    unmet = road.unmet_W.copy()

    gmin = model.genset.power_min_W
    gmax = model.genset.electric_max_W(P_pto + P_acc)
    low = np.flatnonzero(gmax < gmin)
    if low.size:
        raise InfeasibleProblemError(
            f"cycle '{cycle.name}': the shaft loads leave the engine less than the genset's minimum "
            f"electric power at {low.size} step(s) (first at step {low[0]}, t = {t_s[low[0]]:g} s: "
            f"{(P_pto + P_acc)[low[0]] / 1e3:.1f} kW of PTO + accessories)"
        )
    pmin_hi, pmin_lo, pmax_hi = model.power_bounds_range_W(zmin, zmax)
    soe_dependent = bool(model.bounds_depend_on_soe())
    deficit = P_req - (pmax_hi + gmax)
    short = np.flatnonzero(deficit > 1e-9)
    if short.size and not cap_power:
        worst = short[np.argmax(deficit[short])]
        avail = pmax_hi + gmax[worst]
        raise InfeasibleProblemError(
            f"cycle '{cycle.name}': storage and genset cannot deliver the power request at "
            f"{short.size} step(s) (first at step {short[0]}, t = {t_s[short[0]]:g} s; "
            f"worst at step {worst}: request {P_req[worst] / 1e3:.2f} kW, at most "
            f"{avail / 1e3:.2f} kW available, shortfall "
            f"{deficit[worst] / 1e3:.2f} kW); pass cap_power=True (--cap-power) to cap it "
            "and report the unmet energy"
        )
    if short.size:
        unmet[short] += deficit[short]
        P_req[short] = pmax_hi + gmax[short]
    # friction brakes: with SOE-independent storage limits, what neither storage nor genset
    # can absorb at any SOE is fixed; beyond that, at every regenerating step, the brakes may
    # take the rest of the regenerative power (needed when the storage is full)
    regen = np.maximum(0.0, -road.P_em_W)
    brake_need = np.maximum(0.0, pmin_hi + gmin - P_req)
    brake_fixed = np.zeros_like(P_req) if soe_dependent else np.minimum(brake_need, regen)
    brake_max = np.maximum(0.0, regen - brake_fixed)
    bus = P_req + brake_fixed
    P_lo = np.maximum(bus - gmax, pmin_lo)
    P_hi = np.minimum(bus + brake_max - gmin, pmax_hi)
    P_hi_nobrake = np.minimum(bus - gmin, pmax_hi)
    if not soe_dependent:
        P_lo = np.maximum(P_lo, pmin_hi)
    # a request at the powertrain's limit (capped, or within the 1e-9 W tolerance above) leaves one
    # control, the storage at its highest power with the genset at its maximum: its two bounds are
    # the same number computed two ways (bus - P_gen_max and P_max), which round-off can order the
    # wrong way by an ulp (Ipopt then refuses the problem as ill-posed: lower bound above upper)
    at_limit = np.flatnonzero(deficit > -1e-6)
    P_lo[at_limit] = np.minimum(P_lo[at_limit], P_hi[at_limit])
    brake_steps = np.flatnonzero(brake_max > 0)
    brake_steps.flags.writeable = False
    return StepData(
        road=road, t_s=_frozen(t_s), h_s=_frozen(h_s), speed_mps=_frozen(road.speed_mean_mps),
        accel_mps2=_frozen(road.accel_mps2), P_pto_W=_frozen(P_pto), P_acc_W=_frozen(P_acc),
        P_req_W=_frozen(P_req), P_unmet_W=_frozen(unmet), unmet_energy_J=float(np.sum(unmet * h_s)),
        P_gen_max_W=_frozen(gmax),
        soe_dependent_bounds=soe_dependent, P_brake_fixed_W=_frozen(brake_fixed), brake_max_W=_frozen(brake_max),
        P_regen_W=_frozen(brake_fixed + brake_max),
        brake_steps=brake_steps, P_bus_W=_frozen(bus),
        motor_brake_energy_J=float(np.sum(road.P_em_brake_W * h_s)),
        P_lo_W=_frozen(P_lo), P_hi_W=_frozen(P_hi), P_hi_nobrake_W=_frozen(P_hi_nobrake),
    )


def check_reachable(spec: ProblemSpec, steps: StepData) -> None:
    """Raise if a fixed final SOE lies outside what the extreme policies can reach."""
    if spec.formulation.final_soe != "fixed":
        return
    f = spec.model.functions()
    gmax = ca.SX.sym("gmax")
    bus = ca.SX.sym("bus")
    top = ca.SX.sym("top")  # the highest storage power of the step (friction brakes included)
    h = ca.SX.sym("h")
    # explicit Euler on [genset at full power, all-electric]; without the SOE bounds this
    # over-estimates the reachable range, so a target outside it is surely unreachable
    zz = ca.SX.sym("zz", 2)
    lo_c, _ = f["power_bounds"](zz[0])
    _, hi_d = f["power_bounds"](zz[1])
    # clipped to the SOE bounds: a trajectory cannot leave them, and the model (e.g. a V_oc
    # table) is only defined inside
    nxt = ca.fmin(spec.zeta_max, ca.fmax(spec.zeta_min, ca.vertcat(
        zz[0] + h * f["soe_rate"](zz[0], ca.fmax(bus - gmax, lo_c)),
        zz[1] + h * f["soe_rate"](zz[1], ca.fmin(top, hi_d)),
    )))
    run = ca.Function("extreme", [zz, bus, top, h, gmax], [nxt]).mapaccum("extremes", steps.n_steps)
    out = np.asarray(run(ca.DM([spec.zeta_initial] * 2), row(steps.P_bus_W), row(steps.P_hi_W), row(steps.h_s),
                         row(steps.P_gen_max_W)))
    z_hi, z_lo = float(out[0, -1]), float(out[1, -1])
    target = spec.zeta_initial
    if not (np.isfinite(z_hi) and np.isfinite(z_lo)):
        return  # the model is undefined on an extreme policy: leave the verdict to the method
    if not z_lo - 1e-9 <= target <= z_hi + 1e-9:
        raise InfeasibleProblemError(
            f"charge-sustaining target zeta(tf) = {target} is out of reach on cycle "
            f"'{spec.cycle.name}': from zeta0 = {target} the powertrain can end anywhere in "
            f"[{z_lo:.4f}, {z_hi:.4f}] at best (genset at full power throughout gives the upper "
            "end, all-electric with the brakes taking the regeneration the lower); change the SOE "
            "target or the genset limits"
        )


def check_servable(spec: ProblemSpec, steps: StepData) -> None:
    """Raise where no energy management can serve the request: the highest SOE any strategy can
    have at each step (the genset at its maximum from the start, the storage taking every watt
    it can) leaves the storage short of the request, or falls below ``zeta_min``.

    Any other strategy has a lower SOE at every step, and the storage gives less power at a
    lower SOE, so a step this envelope cannot serve no strategy can. (A request beyond the
    storage's limit at its best SOE is caught per step by :func:`discretise`; this is the
    sustained deficit, with an SOE-dependent limit or an SOE that runs out.) Explicit Euler
    with a margin of 0.1 % of the storage's power and 1e-6 of SOE: a case within those
    margins is left to the methods.
    """
    if np.all(steps.P_bus_W <= steps.P_gen_max_W):
        return  # the genset alone can serve every step: the envelope never discharges
    f = spec.model.functions()
    z = ca.SX.sym("z")
    bus, gmax, h = ca.SX.sym("bus"), ca.SX.sym("gmax"), ca.SX.sym("h")
    p_lo, p_hi = f["power_bounds"](z)
    need = bus - gmax  # what the storage must give with the genset at its maximum
    p = ca.fmax(p_lo, ca.fmin(need, p_hi))
    nxt = ca.fmin(spec.zeta_max, z + h * f["soe_rate"](z, p))
    step = ca.Function("envelope", [z, bus, h, gmax], [nxt, need - p_hi, p_hi])
    run = step.mapaccum("envelope", steps.n_steps, [0], [0])
    z_next, short, avail = (np.asarray(a).ravel() for a in
                            run(spec.zeta_initial, row(steps.P_bus_W), row(steps.h_s), row(steps.P_gen_max_W)))
    z_start = np.concatenate([[spec.zeta_initial], z_next[:-1]])
    if not np.all(np.isfinite(z_next)):
        return  # the model is undefined on the envelope (e.g. a V_oc table left): the methods say where
    margin = 1e-3 * np.maximum(np.abs(avail), 1.0)
    bad = np.flatnonzero(short > margin)
    low = np.flatnonzero(z_next < spec.zeta_min - 1e-6)
    if not bad.size and not low.size:
        return
    t = np.asarray(spec.cycle.time_s, dtype=float)
    limits = "their limits: hevoc params PROBLEM"
    if bad.size and (not low.size or bad[0] <= low[0]):
        k = int(bad[0])
        raise InfeasibleProblemError(
            f"cycle '{spec.cycle.name}': no energy management can serve the request at t = {t[k]:g} s "
            f"(step {k}; {bad.size} step(s) in all): with the genset at its maximum from the start, the "
            f"storage is at most at SOE {z_start[k]:.4f} there and gives at most {avail[k] / 1e3:.2f} kW, "
            f"the request needs {(short[k] + avail[k]) / 1e3:.2f} kW from it; a larger genset or storage "
            f"({limits}); cap_power (--cap-power) caps only the request beyond the storage's limit at its "
            "best SOE, not a sustained deficit")
    k = int(low[0])
    raise InfeasibleProblemError(
        f"cycle '{spec.cycle.name}': the SOE falls below zeta_min = {spec.zeta_min:g} at t = {t[k + 1]:g} s "
        f"(step {k}) whatever the energy management: even with the genset at its maximum from the start it "
        f"reaches {z_next[k]:.4f}; a lower zeta_min, a higher zeta_initial, a larger genset or storage ({limits})")


class _Functions(dict):
    """The dict of :meth:`ProblemFunctions.functions`, with entries built on first look-up
    (``lazy``: name -> builder): ``functions()["simulate"]`` builds the mapaccum when first read."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy: dict = {}

    def __missing__(self, name):
        if name not in self.lazy:
            raise KeyError(name)
        self[name] = value = self.lazy.pop(name)()
        return value


class ProblemFunctions:
    """The CasADi Functions of one problem, their numeric backends (mapped CasADi, numpy, numba
    scalar code; the collocation compiles its NLP kernels to C from them) and the structure checks (:class:`ProblemStructure`), each built once on first use."""

    def __init__(self, problem: "Problem") -> None:
        self.problem = problem
        self._functions = None
        self._rk4: dict = {}
        self._mapped: dict = {}
        self._numpy: dict = {}
        self._tables: dict = {}
        self._simulate_chunk = None
        self._cost_checked = False
        self.structure = ProblemStructure(self)

    def functions(self) -> dict[str, ca.Function]:
        """CasADi Functions shared by every method (built once per problem).

        ``ode(zeta, P_ress, P_bus, t, exo) -> [zeta_dot, cost_rate, fuel_rate]``,
        ``terminal(zeta_f) -> cost``, ``hamiltonian_x(zeta, P, P_bus, t, exo, lam) -> dH/dzeta``,
        ``simulate``: RK4 over every step (``mapaccum``); ``rk4_step`` / ``rk4_increment`` one
        step of it; ``brake(P_ress, P_req, P_regen)``: the friction-brake rule
        (:meth:`SeriesHybrid.friction_brake_W`); ``power_bounds_dzeta``: the storage limits
        slopes; ``arc_increment``: the increments of one step, exact in one evaluation when
        the rates depend on neither zeta nor t (else the RK4 increment); and the model Functions.
        """
        if self._functions is not None:
            return self._functions
        problem = self.problem
        base = problem.model.functions()
        z = ca.SX.sym("zeta")
        p = ca.SX.sym("P_ress_W")
        bus = ca.SX.sym("P_bus_W")
        t = ca.SX.sym("t_s")
        exo = ca.SX.sym("exo", len(EXOGENOUS))
        lam = ca.SX.sym("lam")
        named = {k: exo[i] for i, k in enumerate(EXOGENOUS)}
        named["t_s"] = t
        s = signals(problem.model, z, p, bus, named)
        cost = problem.formulation.running_cost(s, problem)
        cost = ca.SX(cost) if not isinstance(cost, ca.SX) else cost
        if cost.numel() != 1:
            raise ParameterError(f"the running cost must be a scalar expression, got shape {cost.shape}")
        fdot = base["soe_rate"](z, p)
        fuel = s.fuel_rate_gps
        ode = ca.Function("ode", [z, p, bus, t, exo], [fdot, cost, fuel])
        zf = ca.SX.sym("zeta_f")
        term = problem.formulation.terminal_cost(zf, problem)
        term = ca.SX(term) if not isinstance(term, ca.SX) else term
        terminal = ca.Function("terminal", [zf], [term])
        ham = cost + lam * fdot
        hx = ca.Function("hamiltonian_x", [z, p, bus, t, exo, lam], [ca.gradient(ham, z)])
        hp = ca.Function("hamiltonian_u", [z, p, bus, t, exo, lam], [ca.gradient(ham, p), ham])
        hbus = ca.Function("running_cost_bus", [z, p, bus, t, exo], [ca.gradient(cost, bus)])
        # RK4 with 4 substeps per cycle step: the continuous-model re-evaluation; the SOE increment
        # is accumulated on its own, so that it is structurally free of zeta when the model is
        # (constant V_oc): grid methods test that with depends_on
        h = ca.SX.sym("h")
        inc, ck, fk = _rk4(ode, z, p, bus, t, h, exo, 4)
        step = ca.Function("rk4_step", [z, p, bus, t, h, exo], [z + inc, ck, fk])
        increment = ca.Function("rk4_increment", [z, p, bus, t, h, exo], [inc, ck, fk])
        # when the rates depend on neither zeta nor t, one evaluation gives the exact arc
        rates = ca.vertcat(fdot, cost, fuel)
        if not (ca.depends_on(rates, z) or ca.depends_on(rates, t)):
            exact = ca.Function("arc_increment", [z, p, bus, t, h, exo], [h * fdot, h * cost, h * fuel])
        else:
            exact = ca.Function("arc_increment", [z, p, bus, t, h, exo], [inc, ck, fk])
        P_req, regen = ca.SX.sym("P_req_W"), ca.SX.sym("P_regen_W")
        brake = ca.Function("brake", [p, P_req, regen], [problem.model.friction_brake_W(p, P_req, regen)])
        lo, hi = base["power_bounds"](z)
        dbounds = ca.Function("power_bounds_dzeta", [z], [ca.gradient(lo, z), ca.gradient(hi, z)])
        self._functions = _Functions(
            base,
            brake=brake,
            power_bounds_dzeta=dbounds,
            soe_rate_du=ca.Function("soe_rate_du", [z, p], [ca.gradient(fdot, p)]),
            ode=ode,
            terminal=terminal,
            hamiltonian_x=hx,
            hamiltonian_u=hp,
            running_cost_bus=hbus,
            rk4_step=step,
            rk4_increment=increment,
            arc_increment=exact,
        )
        # RK4 over every step, built on first use (mapaccum: 4 ms of a command-line solve that a
        # model whose increments are free of the SOE never needs, see Problem.simulate)
        self._functions.lazy["simulate"] = lambda: step.mapaccum("simulate", problem.n_steps)
        return self._functions

    def compiled_simulate(self):
        """``functions()["simulate"]``'s RK4 step over :data:`SIMULATE_CHUNK` steps compiled to C
        (:mod:`hevoc._ccompile`, once per machine and model: the code is the model's, not the
        horizon's), ``(z0, P, P_bus, t, h, exo) -> (z_last, zeta, cost, fuel)`` with 1 x chunk rows;
        None without compiled code (the virtual machine's mapaccum then). The same operations in
        the same order as the mapaccum, so the same floats; the truck's 31,200-step shift
        re-evaluated in 0.14 s instead of 0.46 s (its mapaccum built and run by the virtual
        machine), one process at a load of ~4."""
        from .settings import settings

        if not settings.compiling:
            return None
        if self._simulate_chunk is None:
            from ._ccompile import compile_functions

            acc = self.functions()["rk4_step"].mapaccum("hevoc_simulate_steps", SIMULATE_CHUNK)
            ins = [ca.MX.sym(f"in{k}", *acc.size_in(k)) for k in range(acc.n_in())]
            zs, cost, fuel = acc(*ins)
            chunk = ca.Function("hevoc_simulate_chunk", ins, [zs[-1], zs, cost, fuel])
            (lib,), how = compile_functions([chunk], "simulate")
            self._simulate_chunk = lib if how == "compiled" else False
        return self._simulate_chunk or None

    def check_finite_cost(self) -> None:
        """Raise :class:`~hevoc.errors.ParameterError` (a :class:`~hevoc.errors.CustomCostError` for
        a custom cost) if the running cost or the SOE rate is not finite at some step for every
        probe: ``PROBE_CONTROLS`` candidate powers spanning the step's admissible interval, at
        ``zeta_min``, ``zeta_initial`` and ``zeta_max``; or the terminal cost at all three. A cost
        that is NaN or infinite only on part of the admissible set is left to the methods (grid
        methods treat those controls as inadmissible). Checked once per problem."""
        if self._cost_checked:
            return
        from .candidates import control_candidates
        from .errors import CustomCostError
        from .formulations import CustomCost

        problem = self.problem
        N = problem.n_steps
        U = control_candidates(problem, PROBE_CONTROLS)  # (N, C)
        C = U.shape[1]
        steps = np.repeat(np.arange(N), C)
        u = U.ravel()
        exo_all, t_all = problem.exogenous(), problem.t_s[:-1]
        zs = (problem.zeta_min, problem.zeta_initial, problem.zeta_max)
        ok = np.zeros(N, dtype=bool)
        cost_at = None

        def finite_at(z, sel):
            """Whether the rates are finite at SOE ``z`` for the candidates ``sel`` (and the cost, rate)."""
            k = steps[sel]
            bus = problem.P_req_W[k] + problem.brake_W(u[sel], k)
            fdot, cost, _ = self.evaluate("ode", np.full(sel.size, z), u[sel], bus, t_all[k], exo_all[:, k])
            fdot, cost = (np.broadcast_to(np.asarray(v, dtype=float), (sel.size,)) for v in (fdot, cost))
            return np.isfinite(fdot) & np.isfinite(cost), cost, fdot

        # rates free of the SOE: one probe SOE says what all three would
        probe_soe = zs if self.structure.rates_depend_on_soe else zs[:1]
        with np.errstate(all="ignore"):
            # first one candidate per step, the one nearest zero power: a step finite there needs no other
            # probe (the truck's 31,200-step shift: 31,200 evaluations instead of 499,200); the others
            # as before, every candidate at each probe SOE while the step has no finite one
            ok |= finite_at(probe_soe[0], np.arange(N) * C + np.argmin(np.abs(U), axis=1))[0]
            for i, z in enumerate(probe_soe):
                rows = np.flatnonzero(~ok)  # the steps still without a finite probe
                if not rows.size:
                    break
                fin, cost, fdot = finite_at(z, (rows[:, None] * C + np.arange(C)).ravel())
                if i == 0:  # the first probe SOE's table, for the message
                    cost_at = (z, rows, cost.reshape(rows.size, C), fdot.reshape(rows.size, C))
                ok[rows] |= fin.reshape(rows.size, C).any(axis=1)
            term = np.array([float(self.functions()["terminal"](z)) for z in zs])
        error = CustomCostError if isinstance(problem.formulation, CustomCost) else ParameterError
        hint = "check the cost's domain (a sqrt or log of a negative value, a division by zero) and its units"
        bad = np.flatnonzero(~ok)
        if bad.size:
            k = bad[0]
            z, rows, cost, fdot = cost_at
            r = np.searchsorted(rows, k)  # the row of step k in the first probe SOE's table
            j = int(np.argmin(np.abs(U[k])))
            raise error(
                f"{problem.name}: the running cost (or the SOE rate) is not finite at {bad.size} step(s), first at "
                f"step {k} (t = {problem.t_s[k]:g} s), for every storage power in "
                f"[{U[k, 0] / 1e3:.3g}, {U[k, -1] / 1e3:.3g}] kW "
                f"at SOE {', '.join(f'{v:g}' for v in zs)} (e.g. P_ress_W = {U[k, j]:.4g} W at zeta = {z:g}: cost "
                f"{float(cost[r, j]):g}, SOE rate {float(fdot[r, j]):g}); {hint}")
        if not np.isfinite(term).any():
            raise error(f"{problem.name}: the terminal cost is not finite at any final SOE probed "
                        f"({', '.join(f'{v:g}: {c:g}' for v, c in zip(zs, term))}); {hint}")
        self._cost_checked = True

    def evaluate(self, name, *args):
        """``functions()[name]`` on arrays of points: a tuple of its outputs, each an array over the
        points (a multi-row output as ``(rows, points)``). Inputs as for :meth:`numpy` (a multi-row
        input such as ``exo`` as ``(rows, points)``; scalars broadcast). By the numpy translation,
        ~100x faster than CasADi's mapped virtual machine on 30,000 points (68 ms -> 0.4 ms for
        ``hamiltonian_u``); CasADi's map for an operation the translation does not know."""
        try:
            return tuple(self.numpy(name)(*args))
        except NotImplementedError:
            n = max(np.shape(a)[-1] if np.ndim(a) else 1 for a in args)
            ins = [np.broadcast_to(np.asarray(a, float), np.shape(a)[:-1] + (n,)) if np.ndim(a) > 1
                   else np.broadcast_to(np.asarray(a, float), (n,)) for a in args]
            out = self.mapped(name, n)(*[a.reshape(-1, n) if a.ndim > 1 else row(a) for a in ins])
            out = out if isinstance(out, (tuple, list)) else (out,)
            return tuple(np.asarray(o) if o.shape[0] > 1 else np.asarray(o).ravel() for o in out)

    def rk4_increment(self, substeps: int) -> ca.Function:
        """``(zeta, P, P_bus, t, h, exo) -> (d zeta, cost, fuel)`` over one step by RK4 with
        ``substeps`` substeps (``functions()["rk4_increment"]`` has 4), cached."""
        cache = self._rk4
        n = int(substeps)
        if n not in cache:
            z, p, bus, t, h = (ca.SX.sym(k) for k in ("zeta", "P_ress_W", "P_bus_W", "t_s", "h"))
            exo = ca.SX.sym("exo", len(EXOGENOUS))
            inc, ck, fk = _rk4(self.functions()["ode"], z, p, bus, t, h, exo, n)
            cache[n] = ca.Function(f"rk4_increment_{n}", [z, p, bus, t, h, exo], [inc, ck, fk])
        return cache[n]

    def mapped(self, name: str, n: int | None = None) -> ca.Function:
        """``functions()[name]`` mapped over ``n`` points (default: one per step), cached.

        Call it with 1 x n rows (see :func:`row`); this is how grid methods evaluate the
        model on whole arrays.
        """
        n = self.problem.n_steps if n is None else int(n)
        key = (name, n)
        cache = self._mapped
        if key not in cache:
            cache[key] = self.functions()[name].map(n)
        return cache[key]

    def table(self, key, build):
        """A table of the problem's arcs (arrays the caller does not modify), built once by
        ``build()`` and kept by ``key``: the candidate arcs that ECMS, i-ECMS, the sweep and the
        co-state report's check would each tabulate again."""
        if key not in self._tables:
            self._tables[key] = build()
        return self._tables[key]

    def numpy(self, name: str):
        """``functions()[name]`` as a numpy function (:func:`hevoc.numeric.numpy_function`), cached.

        Inputs are arrays over points (a multi-row input such as ``exo`` as ``(rows, points)``).
        """
        cache = self._numpy
        if name not in cache:
            from .numeric import numpy_function

            cache[name] = numpy_function(self.functions()[name])
        return cache[name]


    def scalar(self, name: str):
        """``functions()[name]`` compiled by numba as a scalar function (:func:`hevoc.numeric.compiled_scalar`),
        for the compiled loops of DP, PMP and the ECMS family; cached in the process by the model."""
        from .numeric import compiled_scalar

        return compiled_scalar(self.functions()[name])


class ProblemStructure:
    """What the problem's equations depend on, answered once from the CasADi expressions
    (structural dependence, not numbers) and cached: the methods choose their paths by these."""

    def __init__(self, functions: ProblemFunctions) -> None:
        self._f = functions

    @functools.cached_property
    def soe_dependent_bounds(self) -> bool:
        """The storage power limits vary with the SOE."""
        return bool(self._f.problem.steps.soe_dependent_bounds)

    @functools.cached_property
    def rates_depend_on_soe(self) -> bool:
        """The SOE rate or the running cost depends on the SOE."""
        f = self._f.functions()["ode"]
        args = [ca.SX.sym(f"a{i}", f.size_in(i)) for i in range(f.n_in())]
        fdot, cost, _ = f(*args)
        return bool(ca.depends_on(ca.vertcat(fdot, cost), args[0]))

    @functools.cached_property
    def costate_constant(self) -> bool:
        """dH/dzeta is structurally zero (nothing in the Hamiltonian depends on zeta)."""
        f = self._f.functions()["hamiltonian_x"]
        z = ca.SX.sym("z")
        args = [z] + [ca.SX.sym(f"a{i}", f.size_in(i)) for i in range(1, 6)]
        return not ca.depends_on(f(*args), ca.vertcat(*args))

    @functools.cached_property
    def separable(self) -> bool:
        """The co-state is constant and the storage limits do not depend on the SOE: every arc is
        the same from any state, so methods evaluate each (step, control) once."""
        return self.costate_constant and not self.soe_dependent_bounds

    @functools.cached_property
    def arcs_separable(self) -> bool:
        """The RK4 arc's SOE increment and cost are structurally independent of the SOE."""
        f = self._f.functions()["rk4_increment"]
        z = ca.SX.sym("z")
        args = [z] + [ca.SX.sym(f"a{i}", f.size_in(i)) for i in range(1, f.n_in())]
        inc, cost, _ = f(*args)
        return not (ca.depends_on(inc, z) or ca.depends_on(cost, z))

    @functools.cached_property
    def increments_free_of_soe(self) -> bool:
        """The RK4 step's SOE, cost and fuel increments (``rk4_increment``) are structurally
        independent of the SOE: the SOE along a control trajectory is the running sum of
        increments evaluated at once (:meth:`Problem.simulate_rows`)."""
        f = self._f.functions()["rk4_increment"]
        args = [ca.SX.sym(f"a{i}", f.size_in(i)) for i in range(f.n_in())]
        return not ca.depends_on(ca.vertcat(*f(*args)), args[0])

    @functools.cached_property
    def arcs_tabulable(self) -> bool:
        """The arc's SOE increment depends on the state and the power only (not on the step's
        request, time or exogenous signals), the cost not on the state, and the step is uniform:
        one table of increments over (SOE x power) then serves every step."""
        h = self._f.problem.h_s
        if not np.allclose(h, h[0], rtol=1e-12, atol=0):
            return False
        f = self._f.functions()["arc_increment"]
        args = [ca.SX.sym(f"a{i}", f.size_in(i)) for i in range(f.n_in())]
        inc, cost, _ = f(*args)
        others = ca.vertcat(args[2], args[3], args[5])
        return not (ca.depends_on(inc, others) or ca.depends_on(cost, args[0]))

    @functools.cached_property
    def limits_bind_at_step_ends(self) -> bool:
        """The storage's charge limit ``P_min(zeta)`` does not rise and its discharge limit
        ``P_max(zeta)`` does not fall over the SOE range (on 1001 points): a charge (zeta rising)
        then meets its tightest limit at the step's start, a discharge at its end."""
        p = self._f.problem
        samples = 1001
        z = np.linspace(p.zeta_min, p.zeta_max, samples)
        lo, hi = (np.asarray(v).ravel() for v in self._f.mapped("power_bounds", samples)(row(z)))
        # the argument also needs a charge limit <= 0 <= the discharge limit (a positive power
        # discharges, so zeta falls over the step) and finite limits
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= 0) and np.all(hi >= 0)):
            return False
        tol = 1e-9 * max(1.0, float(np.max(np.abs(hi))), float(np.max(np.abs(lo))))
        return bool(np.all(np.diff(lo) <= tol) and np.all(np.diff(hi) >= -tol))


class Problem:
    """A state-constrained optimal control problem on one drive cycle.

    Parameters
    ----------
    model : SeriesHybrid
    cycle : hevoc.cycles.Cycle
    formulation : Formulation
    zeta_min, zeta_max : float
        SOE bounds, ``0 <= zeta_min < zeta_max <= 1``.
    zeta_initial : float
        Initial SOE, within the bounds.
    cap_power : bool
        Cap power requests the powertrain cannot meet (and report the unmet energy)
        instead of raising.
    soe_correction_eps : float
        ``eps_bar`` of the SOE correction (4.62)-(4.64) (assumption: 1.0 unless set).
    name : str, optional
        A label for reports.

    Attributes
    ----------
    spec : ProblemSpec
        The arguments above, validated (read through: ``problem.zeta_min`` ...).
    steps : StepData
        The per-step data (read through: ``problem.P_bus_W`` ...).
    model_functions : ProblemFunctions
        The CasADi Functions and their backends; ``problem.structure`` its checks.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> p.n_steps, p.zeta_initial, p.zeta_final_target
    (1369, 0.35, 0.35)
    >>> p.structure.separable, p.P_bus_W.flags.writeable
    (True, False)
    """

    def __init__(
        self,
        model: SeriesHybrid,
        cycle,
        formulation: Formulation,
        *,
        zeta_min: float,
        zeta_max: float,
        zeta_initial: float,
        cap_power: bool = False,
        soe_correction_eps: float = 1.0,
        name: str | None = None,
    ) -> None:
        t_start = time.perf_counter()
        self.spec = ProblemSpec(model, cycle, formulation, zeta_min, zeta_max, zeta_initial,
                                cap_power, soe_correction_eps, name)
        self.steps = discretise(self.spec)
        check_reachable(self.spec, self.steps)
        check_servable(self.spec, self.steps)
        self.model_functions = ProblemFunctions(self)
        self.build_s = time.perf_counter() - t_start

    # -- sizes and labels ----------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self.cycle.n_steps

    @property
    def mode(self) -> str:
        return self.formulation.mode

    @property
    def structure(self) -> ProblemStructure:
        return self.model_functions.structure

    @property
    def zeta_final_target(self) -> float | None:
        """The imposed final SOE (charge-sustaining), or None if free."""
        return self.zeta_initial if self.formulation.final_soe == "fixed" else None

    def exogenous(self) -> np.ndarray:
        """Exogenous signals per step, shape (len(EXOGENOUS), n_steps)."""
        return self.steps.exogenous()

    def soe_correction_g(self, zeta_final):
        """SOE correction (4.62)-(4.64) of this problem (:func:`soe_correction_g`)."""
        return soe_correction_g(self.model, self.zeta_initial, zeta_final, self.soe_correction_eps)

    # -- the model Functions (owned by model_functions) ----------------------------------
    def functions(self) -> dict[str, ca.Function]:
        """:meth:`ProblemFunctions.functions`."""
        return self.model_functions.functions()

    def rk4_increment(self, substeps: int) -> ca.Function:
        """:meth:`ProblemFunctions.rk4_increment`."""
        return self.model_functions.rk4_increment(substeps)

    def mapped(self, name: str, n: int | None = None) -> ca.Function:
        """:meth:`ProblemFunctions.mapped`."""
        return self.model_functions.mapped(name, n)

    def numpy(self, name: str):
        """:meth:`ProblemFunctions.numpy`."""
        return self.model_functions.numpy(name)

    def evaluate(self, name: str, *args):
        """:meth:`ProblemFunctions.evaluate`."""
        return self.model_functions.evaluate(name, *args)

    def check_finite_cost(self) -> None:
        """:meth:`ProblemFunctions.check_finite_cost` (every method runs it first)."""
        self.model_functions.check_finite_cost()

    def brake_W(self, P_ress_W, steps=None):
        """Total friction-brake power for storage powers ``P_ress_W`` at ``steps`` (default: all):
        :meth:`SeriesHybrid.friction_brake_W` (the least braking that keeps the genset at or above
        its minimum power) within the step's regenerative power, evaluated from its CasADi
        expression (``functions()["brake"]``). At an admissible power it includes the fixed part
        ``P_brake_fixed_W``. Arrays broadcast."""
        steps = slice(None) if steps is None else steps
        d = self.steps
        (out,) = self.model_functions.numpy("brake")(P_ress_W, d.P_req_W[steps], d.P_regen_W[steps])
        return out[()] if out.ndim == 0 else out

    def simulate(self, P_ress_W, P_brake_W=None) -> types.SimpleNamespace:
        """Integrate the continuous model (RK4, 4 substeps per step) under a control trajectory.

        Parameters
        ----------
        P_ress_W : array of n_steps
            Storage power per step.
        P_brake_W : array of n_steps, optional
            Brake power per step (defaults to the fixed brake power of the problem).

        Returns
        -------
        namespace with ``zeta`` (n_steps + 1), ``fuel_g`` and ``cost`` per step (n_steps),
        ``P_bus_W`` per step.

        Where the increments are free of the SOE (:attr:`ProblemStructure.increments_free_of_soe`),
        by :meth:`simulate_rows` (one numpy evaluation of every step, the same floats as CasADi's
        mapaccum of the RK4 step), else by that mapaccum (``functions()["simulate"]``), compiled
        from :data:`SIMULATE_CHUNK` steps on (:meth:`ProblemFunctions.compiled_simulate`, the same
        floats).
        """
        P = np.asarray(P_ress_W, dtype=float).ravel()
        if P.size != self.n_steps:
            raise ParameterError(f"P_ress_W must have {self.n_steps} values (one per step), got {P.size}")
        brake = self.P_brake_fixed_W if P_brake_W is None else np.asarray(P_brake_W, float)
        if self.structure.increments_free_of_soe:
            (sim,) = self.simulate_rows(P[None], np.broadcast_to(brake, P.shape)[None])
            return types.SimpleNamespace(**{k: np.array(v) for k, v in vars(sim).items()})  # own arrays
        bus = self.P_req_W + brake
        args = [row(P), row(bus), row(self.t_s[:-1]), row(self.h_s), self.exogenous()]
        chunk = self.model_functions.compiled_simulate() if self.n_steps >= SIMULATE_CHUNK else None
        if chunk is not None:  # the compiled steps, chunk after chunk; padded with steps of h = 0
            n = self.n_steps
            pad = -n % SIMULATE_CHUNK
            args = [np.hstack([a, np.repeat(a[:, -1:], pad, axis=1)]) for a in args]
            args[3][:, n:] = 0.0
            z, parts = self.zeta_initial, []
            # chunk by chunk from Python: CasADi's mapaccum of the compiled chunk took longer to build
            # (0.3 s over 16 chunks of 2,048 steps) than the virtual machine's whole re-evaluation
            for i in range(0, n + pad, SIMULATE_CHUNK):
                z, *out = chunk(z, *(a[:, i:i + SIMULATE_CHUNK] for a in args))
                parts.append(out)
            zs, cost, fuel = (np.concatenate([np.asarray(o[j]).ravel() for o in parts])[:n] for j in range(3))
        else:
            zs, cost, fuel = self.functions()["simulate"](self.zeta_initial, *args)
        zeta = np.concatenate([[self.zeta_initial], np.asarray(zs).ravel()])
        return types.SimpleNamespace(
            zeta=zeta,
            fuel_g=np.asarray(fuel).ravel(),
            cost=np.asarray(cost).ravel(),
            P_bus_W=bus,
        )

    def simulate_rows(self, P_ress_W, P_brake_W) -> list:
        """:meth:`simulate` of each row of ``P_ress_W`` (B, n_steps) with the brake powers of the same
        row of ``P_brake_W`` (B, n_steps; e.g. :meth:`brake_W` of the rows): a list of B namespaces
        as :meth:`simulate` returns.

        Where the RK4 step's SOE, cost and fuel increments (``rk4_increment``) are free of the SOE,
        every step of every row is one numpy evaluation of that increment (the expression graph
        ``simulate`` steps through) and the SOE their running sum from the initial one, added in the
        order ``simulate`` adds them: the 169 rows of an ECMS sweep in one call instead of 169 calls
        of CasADi's virtual machine (0.8 s of a UDDS sweep). Otherwise :meth:`simulate` per row.

        Examples
        --------
        >>> import hevoc
        >>> p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
        >>> u = np.stack([np.zeros(p.n_steps), np.full(p.n_steps, 2e3)])
        >>> [s, *_] = p.simulate_rows(u, p.brake_W(u))
        >>> ref = p.simulate(u[0], p.brake_W(u[0]))
        >>> bool(np.allclose(s.zeta, ref.zeta, rtol=0, atol=1e-14) and np.allclose(s.fuel_g, ref.fuel_g, rtol=1e-14))
        True
        """
        u = np.atleast_2d(np.asarray(P_ress_W, dtype=float))
        brake = np.broadcast_to(np.asarray(P_brake_W, dtype=float), u.shape)
        if u.shape[1] != self.n_steps:
            raise ParameterError(f"P_ress_W must have {self.n_steps} columns (one per step), got {u.shape[1]}")
        if not self.structure.increments_free_of_soe:
            return [self.simulate(u[b], brake[b]) for b in range(u.shape[0])]
        bus = self.P_req_W + brake
        inc, cost, fuel = self.numpy("rk4_increment")(self.zeta_initial, u, bus, self.t_s[:-1], self.h_s,
                                                      self.exogenous())
        inc, cost, fuel = (np.broadcast_to(a, u.shape) for a in (inc, cost, fuel))
        zeta = np.cumsum(np.hstack([np.full((u.shape[0], 1), self.zeta_initial), inc]), axis=1)
        return [types.SimpleNamespace(zeta=zeta[b], fuel_g=fuel[b], cost=cost[b], P_bus_W=bus[b])
                for b in range(u.shape[0])]

    #: where the problem came from (:class:`hevoc.params.Provenance`; set by :func:`hevoc.load_problem`)
    provenance = None

    def with_params(self, params=None):
        """This problem built again from its file with the dotted ``params`` changed (same name,
        cycle, mode and options; see :mod:`hevoc.params`)::

            bigger = problem.with_params({"battery.energy_J": 30e6})
        """
        from .params import with_params

        return with_params(self, params)

    def __repr__(self) -> str:
        return (
            f"Problem({self.name!r}, {self.n_steps} steps, mode={self.mode!r}, "
            f"zeta in [{self.zeta_min}, {self.zeta_max}], zeta0={self.zeta_initial})"
        )


def _read_through(part: str, name: str) -> property:
    return property(lambda self: getattr(getattr(self, part), name),
                    doc=f"``{part}.{name}`` (read-only)")


for _f in dataclasses.fields(ProblemSpec):
    setattr(Problem, _f.name, _read_through("spec", _f.name))
for _f in dataclasses.fields(StepData):
    setattr(Problem, _f.name, _read_through("steps", _f.name))
del _f
