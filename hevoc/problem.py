"""The optimal control problem: a powertrain, a cycle, a formulation and SOE limits.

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

import time
import types

import casadi as ca
import numpy as np

from ._checks import finite, positive
from .components.vehicle import power_request
from .errors import InfeasibleProblemError, ParameterError
from .formulations import Formulation
from .powertrain import SeriesHybrid, signals

__all__ = ["Problem", "soe_correction_g"]

def soe_correction_g(powertrain, zeta_initial, zeta_final, eps_bar):
    """SOE correction (4.62)-(4.64): ``(zeta0 - zeta_f) E m1' / eps_bar``, g, with ``m1'`` the
    genset's fuel per electric joule (``m1``; ``m1 g10`` for a genset with a shaft)."""
    return (zeta_initial - zeta_final) * powertrain.energy_J * powertrain.genset.marginal_gpJ / eps_bar


def row(a) -> np.ndarray:
    """A 1-D array as a 1 x n row, the layout CasADi's map and mapaccum take."""
    return np.asarray(a, dtype=float).reshape(1, -1)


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

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> p.n_steps, p.zeta_initial, p.zeta_final_target
    (1369, 0.35, 0.35)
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
        if not isinstance(formulation, Formulation):
            raise ParameterError(
                f"formulation must be a hevoc Formulation (ChargeSustaining, PlugIn, ...), "
                f"got {formulation!r}"
            )
        zmin = finite(zeta_min, "zeta_min")
        zmax = finite(zeta_max, "zeta_max")
        z0 = finite(zeta_initial, "zeta_initial")
        if not 0 <= zmin < zmax <= 1:
            raise ParameterError(
                f"SOE bounds must satisfy 0 <= zeta_min < zeta_max <= 1, got zeta_min={zmin!r}, "
                f"zeta_max={zmax!r}" + (" (inverted?)" if zmin >= zmax else "")
            )
        if not zmin <= z0 <= zmax:
            raise ParameterError(
                f"initial SOE zeta_initial={z0!r} lies outside the SOE bounds [{zmin}, {zmax}]"
            )
        model.ress.check_soe_range(zmin, zmax)
        if cycle.has_shaft_loads and not model.genset.takes_shaft_loads:
            raise ParameterError(
                f"cycle '{cycle.name}' carries PTO/accessory loads on the engine shaft, but the genset "
                f"{type(model.genset).__name__} has no shaft to take them (they would be lost); use a "
                "ShaftGenset ([genset] with g00_W, g10, engine_power_max_W) or a cycle without them"
            )
        self.model = model
        self.cycle = cycle
        self.formulation = formulation
        self.zeta_min, self.zeta_max, self.zeta_initial = zmin, zmax, z0
        self.soe_correction_eps = positive(soe_correction_eps, "soe_correction_eps")
        self.name = name or f"{cycle.name}-{formulation.mode}"
        self.cap_power = bool(cap_power)

        road = power_request(cycle, model.vehicle, model.traction, cap=cap_power)
        self.road = road
        self.P_pto_W = cycle.step_mean("P_pto_W")
        self.P_acc_W = cycle.step_mean("P_acc_W")
        self.t_s = np.asarray(cycle.time_s, dtype=float)
        self.h_s = cycle.step_s
        self.speed_mps = road.speed_mean_mps
        self.accel_mps2 = road.accel_mps2
        P_req = road.P_req_W.copy()
        unmet = road.unmet_W.copy()

        gmin = model.genset.power_min_W
        #: genset electric power limit per step (what the shaft loads leave of the engine)
        self.P_gen_max_W = gmax = model.genset.electric_max_W(self.P_pto_W + self.P_acc_W)
        low = np.flatnonzero(gmax < gmin)
        if low.size:
            raise InfeasibleProblemError(
                f"cycle '{cycle.name}': the shaft loads leave the engine less than the genset's minimum "
                f"electric power at {low.size} step(s) (first at step {low[0]}, t = {self.t_s[low[0]]:g} s: "
                f"{(self.P_pto_W + self.P_acc_W)[low[0]] / 1e3:.1f} kW of PTO + accessories)"
            )
        pmin_hi, pmin_lo, pmax_hi = model.power_bounds_range_W(zmin, zmax)
        self.soe_dependent_bounds = model.bounds_depend_on_soe()
        deficit = P_req - (pmax_hi + gmax)
        short = np.flatnonzero(deficit > 1e-9)
        if short.size and not cap_power:
            worst = short[np.argmax(deficit[short])]
            avail = pmax_hi + gmax[worst]
            raise InfeasibleProblemError(
                f"cycle '{cycle.name}': storage and genset cannot deliver the power request at "
                f"{short.size} step(s) (first at step {short[0]}, t = {self.t_s[short[0]]:g} s; "
                f"worst at step {worst}: request {P_req[worst] / 1e3:.2f} kW, at most "
                f"{avail / 1e3:.2f} kW available, shortfall "
                f"{deficit[worst] / 1e3:.2f} kW); pass cap_power=True (--cap-power) to cap it "
                "and report the unmet energy"
            )
        if short.size:
            unmet[short] += deficit[short]
            P_req[short] = pmax_hi + gmax[short]
        self.P_req_W = P_req
        self.unmet_energy_J = float(np.sum(unmet * self.h_s))
        # friction brakes: with SOE-independent storage limits, what neither storage nor genset
        # can absorb at any SOE is fixed; beyond that, at every regenerating step, the brakes may
        # take the rest of the regenerative power (needed when the storage is full)
        regen = np.maximum(0.0, -road.P_em_W)
        brake_need = np.maximum(0.0, pmin_hi + gmin - P_req)
        if self.soe_dependent_bounds:
            self.P_brake_fixed_W = np.zeros_like(P_req)
        else:
            self.P_brake_fixed_W = np.minimum(brake_need, regen)
        self.brake_max_W = np.maximum(0.0, regen - self.P_brake_fixed_W)
        self.brake_steps = np.flatnonzero(self.brake_max_W > 0)
        self.P_bus_W = P_req + self.P_brake_fixed_W
        self.motor_brake_energy_J = float(np.sum(road.P_em_brake_W * self.h_s))
        # per-step control bounds without the SOE-dependent storage limits
        self.P_lo_W = np.maximum(self.P_bus_W - gmax, pmin_lo)
        self.P_hi_W = np.minimum(self.P_bus_W + self.brake_max_W - gmin, pmax_hi)
        #: the upper bound without braking beyond the fixed part (where good controls lie)
        self.P_hi_nobrake_W = np.minimum(self.P_bus_W - gmin, pmax_hi)
        if not self.soe_dependent_bounds:
            self.P_lo_W = np.maximum(self.P_lo_W, pmin_hi)
        self._functions = None
        self._check_reachable()
        self.build_s = time.perf_counter() - t_start

    # -- sizes and labels ----------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self.cycle.n_steps

    @property
    def mode(self) -> str:
        return self.formulation.mode

    @property
    def zeta_final_target(self) -> float | None:
        """The imposed final SOE (charge-sustaining), or None if free."""
        return self.zeta_initial if self.formulation.final_soe == "fixed" else None

    def exogenous(self) -> np.ndarray:
        """Exogenous signals per step, shape (len(EXOGENOUS), n_steps)."""
        return np.vstack([self.P_req_W, self.speed_mps, self.accel_mps2, self.P_pto_W, self.P_acc_W])

    def soe_correction_g(self, zeta_final):
        """SOE correction (4.62)-(4.64) of this problem (:func:`soe_correction_g`)."""
        return soe_correction_g(self.model, self.zeta_initial, zeta_final, self.soe_correction_eps)

    # -- the model as CasADi Functions of this problem -----------------------------------
    def functions(self) -> dict[str, ca.Function]:
        """CasADi Functions shared by every method (built once per problem).

        ``ode(zeta, P_ress, P_bus, t, exo) -> [zeta_dot, cost_rate, fuel_rate]``,
        ``terminal(zeta_f) -> cost``, ``hamiltonian_x(zeta, P, P_bus, t, exo, lam) -> dH/dzeta``,
        ``simulate``: RK4 over every step (``mapaccum``); ``rk4_step`` / ``rk4_increment`` one
        step of it; ``arc_increment``: the increments of one step, exact in one evaluation when
        the rates depend on neither zeta nor t (else the RK4 increment); and the model Functions.
        """
        if self._functions is not None:
            return self._functions
        base = self.model.functions()
        z = ca.SX.sym("zeta")
        p = ca.SX.sym("P_ress_W")
        bus = ca.SX.sym("P_bus_W")
        t = ca.SX.sym("t_s")
        exo = ca.SX.sym("exo", len(EXOGENOUS))
        lam = ca.SX.sym("lam")
        named = {k: exo[i] for i, k in enumerate(EXOGENOUS)}
        named["t_s"] = t
        s = signals(self.model, z, p, bus, named)
        cost = self.formulation.running_cost(s, self)
        cost = ca.SX(cost) if not isinstance(cost, ca.SX) else cost
        if cost.numel() != 1:
            raise ParameterError(f"the running cost must be a scalar expression, got shape {cost.shape}")
        fdot = base["soe_rate"](z, p)
        fuel = s.fuel_rate_gps
        ode = ca.Function("ode", [z, p, bus, t, exo], [fdot, cost, fuel])
        zf = ca.SX.sym("zeta_f")
        term = self.formulation.terminal_cost(zf, self)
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
        self._functions = dict(
            base,
            soe_rate_du=ca.Function("soe_rate_du", [z, p], [ca.gradient(fdot, p)]),
            ode=ode,
            terminal=terminal,
            hamiltonian_x=hx,
            hamiltonian_u=hp,
            running_cost_bus=hbus,
            rk4_step=step,
            rk4_increment=increment,
            arc_increment=exact,
            simulate=step.mapaccum("simulate", self.n_steps),
        )
        return self._functions

    def rk4_increment(self, substeps: int) -> ca.Function:
        """``(zeta, P, P_bus, t, h, exo) -> (d zeta, cost, fuel)`` over one step by RK4 with
        ``substeps`` substeps (``functions()["rk4_increment"]`` has 4), cached."""
        cache = self.__dict__.setdefault("_rk4", {})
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
        n = self.n_steps if n is None else int(n)
        key = (name, n)
        cache = self.__dict__.setdefault("_mapped", {})
        if key not in cache:
            cache[key] = self.functions()[name].map(n)
        return cache[key]

    def brake_W(self, P_ress_W, steps=None):
        """Total friction-brake power for storage powers ``P_ress_W`` at ``steps`` (default: all):
        the fixed part plus the least extra braking that keeps the genset at or above its minimum
        power (4.55 with the brakes). Arrays broadcast; this is the one place the rule is written."""
        steps = slice(None) if steps is None else steps
        bus = self.P_bus_W[steps]
        need = np.maximum(0.0, self.model.genset.power_min_W + np.asarray(P_ress_W, dtype=float) - bus)
        return self.P_brake_fixed_W[steps] + np.minimum(need, self.brake_max_W[steps])

    def numpy(self, name: str):
        """``functions()[name]`` as a numpy function (:func:`hevoc.numeric.numpy_function`), cached.

        Inputs are arrays over points (a multi-row input such as ``exo`` as ``(rows, points)``).
        """
        cache = self.__dict__.setdefault("_numpy", {})
        if name not in cache:
            from .numeric import numpy_function

            cache[name] = numpy_function(self.functions()[name])
        return cache[name]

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
        """
        P = np.asarray(P_ress_W, dtype=float).ravel()
        if P.size != self.n_steps:
            raise ParameterError(f"P_ress_W must have {self.n_steps} values (one per step), got {P.size}")
        bus = self.P_req_W + (self.P_brake_fixed_W if P_brake_W is None else np.asarray(P_brake_W, float))
        f = self.functions()["simulate"]
        zs, cost, fuel = f(self.zeta_initial, row(P), row(bus), row(self.t_s[:-1]), row(self.h_s), self.exogenous())
        zeta = np.concatenate([[self.zeta_initial], np.asarray(zs).ravel()])
        return types.SimpleNamespace(
            zeta=zeta,
            fuel_g=np.asarray(fuel).ravel(),
            cost=np.asarray(cost).ravel(),
            P_bus_W=bus,
        )

    def _check_reachable(self) -> None:
        """Raise if a fixed final SOE lies outside what the extreme policies can reach."""
        if self.formulation.final_soe != "fixed":
            return
        f = self.model.functions()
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
        nxt = ca.fmin(self.zeta_max, ca.fmax(self.zeta_min, ca.vertcat(
            zz[0] + h * f["soe_rate"](zz[0], ca.fmax(bus - gmax, lo_c)),
            zz[1] + h * f["soe_rate"](zz[1], ca.fmin(top, hi_d)),
        )))
        run = ca.Function("extreme", [zz, bus, top, h, gmax], [nxt]).mapaccum("extremes", self.n_steps)
        out = np.asarray(run(ca.DM([self.zeta_initial] * 2), row(self.P_bus_W), row(self.P_hi_W), row(self.h_s),
                             row(self.P_gen_max_W)))
        z_hi, z_lo = float(out[0, -1]), float(out[1, -1])
        target = self.zeta_initial
        if not (np.isfinite(z_hi) and np.isfinite(z_lo)):
            return  # the model is undefined on an extreme policy: leave the verdict to the method
        if not z_lo - 1e-9 <= target <= z_hi + 1e-9:
            raise InfeasibleProblemError(
                f"charge-sustaining target zeta(tf) = {target} is out of reach on cycle "
                f"'{self.cycle.name}': from zeta0 = {target} the powertrain can end anywhere in "
                f"[{z_lo:.4f}, {z_hi:.4f}] at best (genset at full power throughout gives the upper "
                "end, all-electric with the brakes taking the regeneration the lower); change the SOE "
                "target or the genset limits"
            )

    def __repr__(self) -> str:
        return (
            f"Problem({self.name!r}, {self.n_steps} steps, mode={self.mode!r}, "
            f"zeta in [{self.zeta_min}, {self.zeta_max}], zeta0={self.zeta_initial})"
        )
