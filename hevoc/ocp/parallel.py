"""The P2 parallel hybrid (gears, engine on/off, torque split) on the general model interface.

:class:`ParallelHybrid` holds the components of the data (``hevoc/data/p2/data.json``: DynaProg's
P2 example on ADVISOR components) and :meth:`ParallelHybrid.model` writes the model once, as
CasADi expressions every method evaluates:

- state ``zeta``, the battery SOC (a fraction);
- continuous control ``split``: the machine's share of the requested shaft torque (the data's
  ``u2``), in ``[-1, 1]`` with the engine on, fixed at 1 (pure electric) with it off;
- discrete controls ``gear`` in 1..5 and ``engine_on`` in {0, 1}. ``engine_on = 0`` is the data's
  ``u2 = 1``: engine unfuelled, zero engine torque and fuel, no engine inertia. ``engine_on = 1``
  frees the split; the engine is *fuelled* where its torque is positive (the output
  ``engine_fuelled``): a positive request and ``split < 1`` (while braking, ``split`` in (0, 1] is
  the regenerated share of the braking torque and the engine stays unfuelled);
- signals per stage (:meth:`ParallelHybrid.stage_signals`): ``speed_mps``, ``accel_mps2`` and the
  gearbox efficiency of each gear ``eta_gearbox_<g>`` (the data's map is queried at the gearbox
  *output*, so it depends on the cycle only: the lookup is made once per stage, not per candidate);
- running cost: the fuel rate ``fuel_rate_gps``; one explicit Euler step per stage
  (``Model(step="euler")``): ``SOC_next = SOC - I dt / (3600 Q)``, the stage's fuel ``mdot dt``.

**The published convention** (``variant="published"``, the default) is MODEL.md exactly: each
stage at the speed at its start with the forward-difference acceleration (the last one 0), the
gearbox's braking-loss sign, the engine inertia dropped only for pure-electric operation
(``split == 1``), the fuel map clamped and zero at zero torque, the 0.9 coulombic factor on
charge, and the data's infeasibility rules as path constraints (each ``>= 0`` or ``<= 0``):

========================================  =====================================================
``motoring_while_braking_Nm`` (<= 0)       machine torque at the shaft while the request is < 0
``engine_torque_margin_Nm``                ``T_max,eng(w) - T_eng`` (even unfuelled, as the code)
``engine_speed_low_margin_radps``          ``w - 104.5`` where fuelled
``engine_speed_high_margin_radps``         ``596.9 - w`` where fuelled
``em_torque_min_margin_Nm``                ``T_em - T_min(w_em)`` where ``T_em < 0``
``em_torque_max_margin_Nm``                ``T_max(w_em) - T_em`` where ``T_em >= 0``
``charge_current_margin_A``                ``I - I_min(SOC)`` where ``P_b <= 0``
``discharge_power_margin_W``               ``P_max(SOC) - P_b`` where ``P_b > 0``
========================================  =====================================================

and the SOC within ``[0.4, 0.7]`` at every node (the OCP's state bounds: DynaProg's
``EnforceStateGrid``).

``variant="smooth"`` is the same model for an NLP with a fixed discrete schedule: the engine and
machine maps with rounded kinks (:meth:`~hevoc.components.lookup.Table2D.smooth`), the machine's
motoring/generating switch and the inverter's and battery's charge/discharge switches blended over
:data:`SMOOTH_TORQUE_NM` and :data:`SMOOTH_POWER_W`, the engine on means *fuelled and turning its
inertia* wherever the request is positive, at any split (no isolated jump at ``split == 1``: that
point is ``engine_on = 0``), and no path constraint sits exactly on its bound where it is inactive
(the limits of one direction hold by themselves in the other, so they are imposed ungated).
:func:`smooth_deviation` reports how far its maps lie from the linear ones;
:func:`schedule_collocation` solves it on a DP or PMP schedule (collocation, issue 16 method 3a).

Examples
--------
>>> hy = ParallelHybrid.from_data()
>>> m = hy.model()
>>> m.discrete_names, m.control_names, m.step
(['gear', 'engine_on'], ['split'], 'euler')
>>> t, w = hy.stage_signals([0.0, 5.0, 6.0], dt_s=1.0)
>>> t.tolist(), w["speed_mps"].tolist(), w["accel_mps2"].tolist()
([0.0, 1.0, 2.0, 3.0], [0.0, 5.0, 6.0], [5.0, 1.0, 0.0])
"""

from __future__ import annotations

import dataclasses
import functools
import time

import casadi as ca
import numpy as np

from ..components import p2_data
from ..components.driveline import FinalDrive, Gearbox, RoadLoad, TorqueCoupler
from ..components.electric_machine import MapMachine, PowerElectronics
from ..components.map_engine import TorqueMapEngine
from ..components.tabulated_battery import TabulatedBattery
from ..errors import CycleError, ParameterError
from ..options import OcpCollocationOptions
from .model import Model
from .problem import OCP

__all__ = ["ParallelHybrid", "VARIANTS", "MODES", "parallel_ocp", "fixed_schedule", "smooth_deviation",
           "schedule_collocation", "relaxed_collocation", "p2_collocation",
           "SPLIT_VALUES", "COMPARE_METHODS", "problem_from_file", "dp_settings", "DATA_CYCLE"]

VARIANTS = ("published", "smooth")
#: final-SOC conditions: ``cs`` the initial SOC, ``window`` the data's [0.599, 0.601]
MODES = ("cs", "window")
#: the methods of a comparison of the P2 (``hevoc compare``), the Table 4.8-style one
COMPARE_METHODS = ("dp", "pmp", "ecms", "iecms", "collocation")
#: the data's split grid, -1:0.1:1 (21 values), as the DP candidates place it between the bounds
SPLIT_VALUES = 21
#: variant "smooth": the machine's motoring/generating switch blended over this torque (N m) and the
#: inverter's and battery's charge/discharge switches over this power (W), so that Ipopt sees
#: derivatives there (assumed widths: 0.5 N m is 0.2 % of the machine's peak torque, 50 W is
#: 0.07 % of its peak power; :func:`smooth_deviation` reports what they change)
SMOOTH_TORQUE_NM = 0.5
SMOOTH_POWER_W = 50.0


@dataclasses.dataclass(frozen=True)
class ParallelHybrid:
    """The P2 parallel hybrid's components (each from :mod:`hevoc.components`)."""

    road: RoadLoad
    final_drive: FinalDrive
    gearbox: Gearbox
    coupler: TorqueCoupler
    engine: TorqueMapEngine
    machine: MapMachine
    electronics: PowerElectronics
    battery: TabulatedBattery

    @classmethod
    def from_data(cls, data: dict | None = None) -> "ParallelHybrid":
        """Every component from a parsed ``data.json`` (the packaged copy by default: built once per
        process and shared, as every component is immutable; what its lookups compile is then
        compiled once)."""
        if not data and cls is ParallelHybrid:
            return _packaged_hybrid()
        d = data or p2_data.load()
        return cls(RoadLoad.from_data(d), FinalDrive.from_data(d), Gearbox.from_data(d), TorqueCoupler.from_data(d),
                   TorqueMapEngine.from_data(d), MapMachine.from_data(d), PowerElectronics.from_data(d),
                   TabulatedBattery.from_data(d))

    @property
    def gears(self) -> tuple:
        return tuple(range(1, self.gearbox.n_gears + 1))

    # -- the cycle ---------------------------------------------------------------------------
    def stage_signals(self, speed_mps, dt_s: float = 1.0):
        """``(time_s, signals)`` of the published convention: one stage per speed sample, at the
        speed at its start with the forward-difference acceleration (the last stage's 0), and the
        gearbox efficiency of each gear at the stage's final-drive speed and torque.

        ``time_s`` has one node more than there are samples (``OCP(time_s=..., signals=...)``).
        """
        v = np.asarray(speed_mps, dtype=float).ravel()
        if v.size < 1 or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise CycleError(f"speed_mps: need finite speeds >= 0, got {speed_mps!r}")
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise CycleError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
        a = np.append(np.diff(v) / dt_s, 0.0)
        vs, as_ = ca.SX.sym("v"), ca.SX.sym("a")
        wh = self._wheel(vs, as_)
        f = ca.Function("fd", [vs, as_], [wh["w_fd"], wh["T_fd"]])
        w_fd, T_fd = (np.asarray(o, dtype=float).ravel() for o in f.map(v.size)(v.reshape(1, -1), a.reshape(1, -1)))
        signals = {"speed_mps": v, "accel_mps2": a}
        for g in self.gears:
            signals[f"eta_gearbox_{g}"] = self.gearbox.efficiency_values(g, w_fd, T_fd)
        return dt_s * np.arange(v.size + 1, dtype=float), signals

    def cycle_signals(self, cycle):
        """:meth:`stage_signals` of a :class:`hevoc.cycles.Cycle` (its speed samples, uniform step),
        and the cycle's start time added to the nodes."""
        dt = cycle.uniform_step_s()
        t, w = self.stage_signals(cycle.speed_mps, dt)
        return float(cycle.time_s[0]) + t, w

    # -- the model ---------------------------------------------------------------------------
    def _wheel(self, v, a):
        r, fd = self.road, self.final_drive
        T_wh = r.wheel_torque_Nm(v, a)
        return {"w_fd": fd.input_speed_radps(r.wheel_speed_radps(v)),
                "alpha_fd": fd.ratio * r.wheel_accel_radps2(a), "T_fd": fd.input_torque_Nm(T_wh)}

    def model(self, variant: str = "published", *, smoothing: float = 0.1, name: str = "p2_parallel") -> Model:
        """The model on the general interface (module docstring).

        Parameters
        ----------
        variant : {"published", "smooth"}
        smoothing : float
            For ``smooth``: the rounding width of the maps' kinks as a fraction of each axis's
            smallest breakpoint spacing.
        name : str
        """
        if variant not in VARIANTS:
            raise ParameterError(f"variant {variant!r} is not one of {', '.join(VARIANTS)}")
        smooth = variant == "smooth"
        eng, em, bat, gb = self.engine, self.machine, self.battery, self.gearbox
        m = Model(name, step="euler")
        z = m.state("zeta", unit="-", lower=0.0, upper=1.0)
        v = m.signal("speed_mps", unit="m/s")
        a = m.signal("accel_mps2", unit="m/s^2")
        etas = [m.signal(f"eta_gearbox_{g}", unit="-") for g in self.gears]
        gear = m.discrete_control("gear", self.gears)
        on = m.discrete_control("engine_on", (0, 1))
        u = m.control("split", unit="-", lower=1 - 2 * on, upper=1.0)
        wh = self._wheel(v, a)
        sel = [gear == g for g in self.gears]
        ratio = sum((s * r for s, r in zip(sel, gb.ratios)), ca.SX(0.0))
        eta = sum((s * e for s, e in zip(sel, etas)), ca.SX(0.0))
        w_s = ratio * wh["w_fd"]
        alpha_s = ratio * wh["alpha_fd"]
        T_s = gb.shaft_torque_Nm(wh["T_fd"], eta, ratio, alpha_s, gb.inertia_kgm2)
        J_eng = eng.inertia_kgm2 * alpha_s
        if smooth:
            T_req = ca.if_else(on == 1, J_eng, 0.0) + em.inertia_kgm2 * alpha_s + T_s
        else:
            T_req = ca.if_else(u != 1, J_eng, 0.0) + em.inertia_kgm2 * alpha_s + T_s
        drive = ca.logic_and(w_s > 0, T_req > 0)
        T_eng = ca.if_else(drive, (1 - u) * T_req, 0.0)
        T_em_s = ca.if_else(w_s > 0, u * T_req, 0.0)
        w_em = self.coupler.machine_speed_radps(w_s)
        T_em = self.coupler.machine_torque_Nm(T_em_s)
        if smooth:
            fuelled = ca.logic_and(on == 1, drive)
            fuel = ca.if_else(fuelled, eng.fuel_table.smooth(w_s, T_eng, smoothing), 0.0)
            P_em = em.electric_power_W(w_em, T_em, smooth=smoothing, smooth_Nm=SMOOTH_TORQUE_NM)
            P_b = self.electronics.battery_power_W(P_em, smooth_W=SMOOTH_POWER_W)
            I = bat.current_A(z, P_b, smooth_W=SMOOTH_POWER_W)
        else:
            fuelled = T_eng > 0
            fuel = eng.fuel_rate_gps(w_s, T_eng)
            P_em = em.electric_power_W(w_em, T_em)
            P_b = self.electronics.battery_power_W(P_em)
            I = bat.current_A(z, P_b)
        m.dynamics(zeta=-I / (3600.0 * bat.capacity_Ah))
        m.cost("fuel_rate_gps", fuel, fuel=True)
        if smooth:
            # for an NLP no constraint may sit exactly on its bound where it is inactive (a gate's
            # 0 would: a zero Jacobian row on an active bound, the barrier's log(0)). The limits
            # of one direction hold by themselves in the other (a charging current is above the
            # charge limit's negative current, a discharging one's power below P_max, a positive
            # machine torque above the negative lower limit, a negative one below the positive
            # upper limit: so wherever the speed keeps T_min <= 0 <= T_max), so they are imposed
            # ungated; the gates on the schedule (fuelled, braking) give a strictly feasible value
            # where off.
            def gate(cond, expr, off):
                return ca.if_else(cond, expr, off)
            em_min, em_max = T_em - em.torque_min_Nm(w_em), em.torque_max_Nm(w_em) - T_em
            chg, dis = I - bat.current_min_A(z), bat.power_max_W(z) - P_b
        else:
            def gate(cond, expr, off):
                return ca.if_else(cond, expr, 0.0)
            em_min = ca.if_else(T_em < 0, T_em - em.torque_min_Nm(w_em), 0.0)
            em_max = ca.if_else(T_em >= 0, em.torque_max_Nm(w_em) - T_em, 0.0)
            chg = ca.if_else(P_b <= 0, I - bat.current_min_A(z), 0.0)
            dis = ca.if_else(P_b > 0, bat.power_max_W(z) - P_b, 0.0)
        m.path("motoring_while_braking_Nm", gate(T_req < 0, T_em_s, -1.0), upper=0.0)
        m.path("engine_torque_margin_Nm", eng.torque_max_Nm(w_s) - T_eng, lower=0.0)
        m.path("engine_speed_low_margin_radps", gate(fuelled, w_s - eng.speed_min_fuelled_radps, 1.0), lower=0.0)
        m.path("engine_speed_high_margin_radps", gate(fuelled, eng.speed_max_fuelled_radps - w_s, 1.0), lower=0.0)
        m.path("em_torque_min_margin_Nm", em_min, lower=0.0)
        m.path("em_torque_max_margin_Nm", em_max, lower=0.0)
        m.path("charge_current_margin_A", chg, lower=0.0)
        m.path("discharge_power_margin_W", dis, lower=0.0)
        m.output("T_req_Nm", T_req)
        m.output("T_eng_Nm", T_eng)
        m.output("w_eng_radps", w_s)
        m.output("T_em_Nm", T_em)
        m.output("w_em_radps", w_em)
        m.output("P_em_W", P_em)
        m.output("P_batt_W", P_b)
        m.output("current_A", I)
        m.output("engine_fuelled", ca.if_else(fuelled, 1.0, 0.0))
        m.signal_source = lambda cycle: self.cycle_signals(cycle)[1]
        return m


def _final(mode: str, zeta_initial: float, window):
    if mode not in MODES:
        raise ParameterError(f"mode {mode!r} is not one of {', '.join(MODES)} (cs: final SOC = initial; window: "
                             "the final SOC within the data's window)")
    if mode == "cs":
        return "fixed"
    lo, hi = (float(x) for x in window)
    if not lo < hi:
        raise ParameterError(f"final SOC window must have lo < hi, got {window!r}")
    return (lo, hi)


@functools.lru_cache(maxsize=1)
def _packaged_hybrid() -> ParallelHybrid:
    """The P2 of the packaged data (:meth:`ParallelHybrid.from_data`'s default), built once."""
    return ParallelHybrid.from_data(p2_data.load())


def parallel_ocp(hybrid: ParallelHybrid | None = None, speed_mps=None, *, cycle=None, dt_s: float = 1.0,
                 mode: str = "window", zeta_initial: float = 0.6, zeta_bounds=(0.4, 0.7), window=(0.599, 0.601),
                 variant: str = "published", smoothing: float = 0.1, name: str | None = None) -> OCP:
    """The P2 problem as an :class:`~hevoc.ocp.OCP` (defaults: the data's initial SOC, SOC bounds
    and final window).

    Parameters
    ----------
    hybrid : ParallelHybrid, optional
        The components (the packaged data by default).
    speed_mps : array, optional
        Speed samples, one stage each (``dt_s`` apart); or give ``cycle``.
    cycle : hevoc.cycles.Cycle, optional
        Its speed samples and uniform step (the data's UDDS by default, :func:`hevoc.components.p2_data.cycle`).
    mode : {"cs", "window"}
    zeta_initial : float
    zeta_bounds : (float, float)
        SOC bounds at every node.
    window : (float, float)
        Final SOC window of mode ``window``.
    variant : {"published", "smooth"}
    smoothing : float
    name : str, optional

    Examples
    --------
    >>> ocp = parallel_ocp(speed_mps=[0.0, 2.0, 4.0, 4.0], mode="cs")
    >>> ocp.n_steps, ocp.final_kind
    (4, {'zeta': 'fixed'})
    """
    hy = hybrid or ParallelHybrid.from_data()
    model = hy.model(variant, smoothing=smoothing)
    if speed_mps is not None and cycle is not None:
        raise ParameterError("give speed_mps or cycle, not both")
    if speed_mps is None:
        cycle = cycle if cycle is not None else p2_data.cycle()
        t, w = hy.cycle_signals(cycle)
        label = cycle.name
    else:
        t, w = hy.stage_signals(speed_mps, dt_s)
        label = "speed"
    z0 = float(zeta_initial)
    final = _final(mode, z0, window)
    ocp = OCP(model, time_s=t, signals=w, initial={"zeta": z0}, final={"zeta": final},
              bounds={"zeta": tuple(float(b) for b in zeta_bounds)}, mode=mode,
              name=name or f"{model.name}:{label}:{mode}")
    #: how this problem was made (:func:`schedule_collocation` builds its smooth twin from it)
    ocp.parallel_args = dict(hybrid=hy, speed_mps=speed_mps, cycle=cycle if speed_mps is None else None, dt_s=dt_s,
                             mode=mode, zeta_initial=zeta_initial, zeta_bounds=zeta_bounds, window=window,
                             variant=variant, smoothing=smoothing, name=name)
    #: the methods of hevoc.solve this problem does its own way
    ocp.method_solvers = {"collocation": p2_collocation}
    #: what a comparison runs by default (hevoc.ocp.compare.default_methods): the grid methods, the
    #: equivalent-consumption ones and the relaxation (causal rules of the series hybrid do not apply)
    ocp.compare_methods = COMPARE_METHODS
    #: the problem collocation solves (the smooth twin), for the co-state report of a comparison
    ocp.collocation_problem = lambda: parallel_ocp(**dict(ocp.parallel_args, variant="smooth"))
    return ocp


def p2_collocation(ocp, *, schedule=None, **options):
    """``hevoc.solve(p2, method="collocation")``: the NLP cannot pick the discrete controls itself,
    so without a ``schedule`` it is :func:`relaxed_collocation` (their relaxation, sum-up rounding
    and a solve on the rounded schedule: ``lower_bound_g`` and ``gap``); with ``schedule="dp"`` or
    ``"pmp"`` :func:`schedule_collocation` on that method's schedule; with a schedule (a dict of the
    discrete controls per step, or a Solution) :func:`hevoc.ocp.solve_collocation` on ``ocp`` itself."""
    from .collocation import solve_collocation

    if schedule is None or (isinstance(schedule, str) and schedule in ("dp", "pmp")):
        if options.get("warm_start") is None:
            options.pop("warm_start", None)  # the schedule's solution warm-starts it
        if schedule is None:
            return relaxed_collocation(ocp, **options)
        return schedule_collocation(ocp, schedule=schedule, **options)
    return solve_collocation(ocp, schedule=schedule, **options)


#: hevoc.solve validates an options object against it (p2_collocation takes the collocation's options)
p2_collocation.options_class = OcpCollocationOptions


def schedule_collocation(ocp, *, schedule="dp", schedule_options: dict | None = None, **options):
    """Collocation on a fixed discrete schedule (issue 16, method 3a): the gears and engine states of
    a DP or PMP solution of ``ocp`` held, the continuous split and the SOC trajectory solved by
    Ipopt on the ``smooth`` variant of the same problem (its maps' kinks rounded: the NLP needs
    derivatives), warm-started from that solution.

    Parameters
    ----------
    ocp : OCP
        A problem of :func:`parallel_ocp` (any variant: the NLP is solved on its smooth twin).
    schedule : {"dp", "pmp"} or Solution
        Where the schedule comes from: a solve of ``ocp`` by that method (with ``schedule_options``,
        default the problem file's settings or the data's grids), or a Solution of it.
    **options
        Of :func:`hevoc.ocp.solve_collocation`.

    Returns
    -------
    Solution
        ``method="collocation"`` on the smooth twin; ``diagnostics`` add ``schedule_from``,
        ``schedule_fuel_g`` (the source's fuel, published model), ``smooth_deviation``
        (:func:`smooth_deviation`), and ``published_fuel_g`` / ``published_zeta_final``: the
        collocation's controls re-evaluated on ``ocp``'s own model.
    """
    from ..solution import Solution
    from .collocation import solve_collocation

    args = getattr(ocp, "parallel_args", None)
    if args is None:
        raise ParameterError("schedule_collocation needs a problem made by hevoc.ocp.parallel.parallel_ocp")
    if isinstance(schedule, Solution):
        src, where = schedule, schedule.method
    elif schedule in ("dp", "pmp"):
        src, where = _schedule_source(ocp, schedule, schedule_options), schedule
    else:
        raise ParameterError(f"schedule must be 'dp', 'pmp' or a Solution, got {schedule!r}")
    smooth = parallel_ocp(**dict(args, variant="smooth"))
    sol = solve_collocation(smooth, schedule=fixed_schedule(src), warm_start=src, **options)
    sol.diagnostics.update(schedule_from=where, schedule_fuel_g=float(src.fuel_g),
                           smooth_deviation=smooth_deviation(args["hybrid"], args["smoothing"]), **_published(ocp, sol))
    return sol


def _schedule_source(ocp, schedule, schedule_options):
    """A DP or PMP solution of ``ocp`` (the problem file's settings, else the data's grids)."""
    defaults = dict(getattr(ocp, "method_defaults", {}).get(schedule, {}))
    defaults.setdefault("control_points", SPLIT_VALUES)
    if schedule == "dp":
        from .dp import solve_dp

        defaults.setdefault("grid", {"zeta": 301})
        return solve_dp(ocp, **dict(defaults, **(schedule_options or {})))
    from .pmp import solve_pmp

    return solve_pmp(ocp, **dict(defaults, **(schedule_options or {})))


#: where :func:`relaxed_collocation` starts the relaxation from
STARTS = ("best", "dp", "pmp")


def relaxed_collocation(ocp, *, start: str = "best", dp_options: dict | None = None, pmp_options: dict | None = None,
                        check_schedules: tuple = ("dp", "pmp"), transcription: str = "auto", degree: int = 3,
                        tol: float = 1e-8, max_iter: int = 3000, ipopt_options: dict | None = None,
                        verbose: bool = False, jit: bool | None = None, dual: bool = True,
                        dual_options: dict | None = None):
    """Collocation (b) of issue 16: the gears and engine states relaxed by partial outer
    convexification (:func:`hevoc.ocp.relaxation.relax`: a convex multiplier per gear x
    engine state and step, the split per mode), solved by Ipopt on the ``smooth`` twin of ``ocp``
    from DP's solution, the multipliers rounded by sum-up rounding, and the split solved again on
    the rounded schedule.

    Parameters
    ----------
    ocp : OCP
        A problem of :func:`parallel_ocp`.
    start : {"best", "dp", "pmp"}
        The integer solution the relaxation starts from (its SOC trajectory, its modes as the
        multipliers, its split): DP's, PMP's, or the one of lower fuel (``best``; the relaxed NLP is
        not convex, and its local optimum depends on where Ipopt starts).
    dp_options, pmp_options : dict, optional
        Of the DP and the PMP whose schedules check the bound (and may start the relaxation; default
        the problem file's settings, else the data's grids).
    check_schedules : tuple of {"dp", "pmp"}
        The integer solutions the bound is compared with besides the rounded one: each of these
        methods' schedules held on the smooth twin, the split by Ipopt (:func:`schedule_collocation`:
        integer solutions of the model the relaxation bounds; PMP's is solved only where it is named
        here or starts the relaxation). ``()``: the rounded solution only.
    transcription, degree
        Only ``"auto"`` (the model's explicit Euler step, which the relaxation writes too).
    tol, max_iter, ipopt_options, verbose
        Ipopt's (the final solve takes a tolerance of at least 1e-10, the collocation's default).
    jit : bool, optional
        Compile the relaxed NLP to C (default: where it is large, :data:`hevoc.ocp.relaxation.JIT_PAIRS`).
    dual : bool
        Also bound ``ocp``'s own (published) problem by :func:`hevoc.ocp.dual_bound.dual_bound` (a
        Lagrangian dual bound on its own model: ~70 s on the UDDS) and compare it with DP's and PMP's
        solutions of that model.
    dual_options : dict, optional
        Of :func:`hevoc.ocp.dual_bound.dual_bound` (``split_points``, ``state_points``).

    Returns
    -------
    Solution
        The rounded schedule's solution (:func:`hevoc.ocp.solve_collocation` on the smooth twin, from
        the relaxation's states and controls) on the smooth twin (``fuel_g``, ``zeta_final``) with
        ``lower_bound_g``, ``gap`` (relative to the bound) and what the bound is
        (:func:`hevoc.ocp.relaxation.bound_report`): ``bound_model`` (the smooth twin: the bound is
        of the problem on the smoothed maps, *not* of ``ocp``'s published one, where PMP and ECMS
        may lie below it), ``bound_status`` / ``bound_text`` / ``bound_rigorous``
        (:data:`hevoc.ocp.relaxation.BOUND_STATUS`: ``below_integers`` where it lies at or below
        every integer solution of the twin compared, ``contradicted`` where one lies below it),
        ``bound_checks`` (those solutions' fuel, g) and ``bound_margin_g``; ``diagnostics`` add the
        relaxation's figures, ``dp_fuel_g`` (published model), ``twin_schedule_fuel_g`` (the
        checked schedules on the twin), ``smooth_deviation`` and ``published_fuel_g`` /
        ``published_zeta_final`` (the rounded solution's controls on ``ocp``'s own model). With
        ``dual``: ``published_lower_bound_g`` (the dual bound of ``ocp``'s problem as stated),
        ``published_bound_checks`` (DP's and PMP's fuel on ``ocp``'s model, where they meet its final
        condition), ``published_gap`` (the least of them over the bound, minus 1), ``published_bound_status``
        (``dual_grid``, or ``contradicted`` where one lies below it) and ``published_bound_text``;
        ``diagnostics["dual_bound"]`` its grids and times. ``related``: each checked schedule held on
        the twin (``"dp_schedule"``, ``"pmp_schedule"``: Solutions, with the NLP's multipliers).
    """
    from .collocation import solve_collocation
    from .relaxation import bound_report, relax

    args = getattr(ocp, "parallel_args", None)
    if args is None:
        raise ParameterError("relaxed_collocation needs a problem made by hevoc.ocp.parallel.parallel_ocp")
    if transcription != "auto":
        raise ParameterError(f"transcription {transcription!r}: the relaxation writes the model's own explicit "
                             "Euler step; only 'auto' applies")
    if start not in STARTS:
        raise ParameterError(f"start {start!r} is not one of {', '.join(STARTS)}")
    bad = [c for c in check_schedules if c not in ("dp", "pmp")]
    if bad:
        raise ParameterError(f"check_schedules: {bad[0]!r} is not one of dp, pmp")
    t0 = time.perf_counter()
    dp = _schedule_source(ocp, "dp", dp_options)
    src = dp
    sources = {"dp": dp}
    if start in ("best", "pmp") or "pmp" in check_schedules:
        pmp = sources["pmp"] = _schedule_source(ocp, "pmp", pmp_options)
        if start == "pmp" or (start == "best" and pmp.success and pmp.fuel_g < dp.fuel_g):
            src = pmp
    smooth = parallel_ocp(**dict(args, variant="smooth"))
    rel = relax(smooth, warm_start=src, warm_schedule=fixed_schedule(src), tol=tol, max_iter=max_iter,
                ipopt_options=ipopt_options, verbose=verbose, jit=jit)
    sol = solve_collocation(smooth, schedule=rel.schedule, warm_start=rel.rounded, tol=max(tol, 1e-10),
                            max_iter=max_iter, ipopt_options=ipopt_options, verbose=verbose)
    # like with like: integer solutions of the twin (the published DP's fuel is of another model)
    held, related = {}, {}
    for name in check_schedules:
        twin = solve_collocation(smooth, schedule=fixed_schedule(sources[name]), warm_start=sources[name],
                                 tol=max(tol, 1e-10), max_iter=max_iter, ipopt_options=ipopt_options, verbose=verbose)
        if twin.success:
            held[name] = float(twin.cost_g)
            related[f"{name}_schedule"] = twin
    integers = {"rounded schedule": float(sol.cost_g), **{f"{m}'s schedule held": f for m, f in held.items()}}
    sol.scalars.update(bound_report(rel.lower_bound_g, sol.cost_g, integers=integers,
                                    model=f"the smooth twin (variant 'smooth', smoothing {args['smoothing']:g})"))
    sol.diagnostics.update(schedule_from="relaxation", relaxation=dict(rel.diagnostics, started_from=src.method,
                                                                       start_fuel_g=float(src.fuel_g)),
                           dp_fuel_g=float(dp.fuel_g), twin_schedule_fuel_g=held,
                           smooth_deviation=smooth_deviation(args["hybrid"], args["smoothing"]), **_published(ocp, sol))
    sol.related.update(related)
    if dual:
        sol.scalars.update(_published_bound(ocp, sources, sol, dual_options))
    sol.scalars["solve_s"] = time.perf_counter() - t0
    sol.scalars["wall_s"] = ocp.build_s + sol.scalars["solve_s"]
    return sol


def _published_bound(ocp, sources: dict, sol, dual_options) -> dict:
    """The dual bound of ``ocp``'s own problem against its integer solutions ``sources`` (those that
    meet its final condition), as the Solution's ``published_*`` scalars."""
    from .dual_bound import DUAL_STATUS, dual_bound

    db = dual_bound(ocp, **(dual_options or {}))
    lo, hi = float(ocp.x_final_lo[0]), float(ocp.x_final_hi[0])
    tol = 1e-9
    checks = {m: float(s.fuel_g) for m, s in sources.items()
              if s.success and lo - tol <= float(s.scalars["final_state"]["zeta"]) <= hi + tol}
    lb = db.lower_bound_g
    below = [m for m, f in checks.items() if f < lb - 1e-9 * max(1.0, abs(lb))]
    gap = (min(checks.values()) - lb) / lb if checks and lb > 0 else float("nan")
    sol.diagnostics["dual_bound"] = {k: v for k, v in db.diagnostics.items() if k != "status_text"}
    return {"published_lower_bound_g": lb, "published_bound_checks": checks, "published_gap": gap,
            "published_bound_status": "contradicted" if below else "dual_grid",
            "published_bound_text": (f"not a bound: {', '.join(below)} lie below it" if below else DUAL_STATUS)}


def _published(ocp, sol) -> dict:
    """A smooth-twin solution's controls re-evaluated on ``ocp``'s own (published) model."""
    tab = sol.table
    U = tab["split"].to_numpy()[None, :-1]
    D = np.vstack([tab["gear"].to_numpy()[:-1], tab["engine_on"].to_numpy()[:-1]])
    pub = ocp.simulate(U, D)
    return {"published_fuel_g": float(np.sum(pub.fuel_g)), "published_zeta_final": float(pub.x[0, -1])}


def fixed_schedule(solution) -> dict:
    """The discrete schedule of a DP or PMP Solution, for collocation (``schedule=``): ``gear`` as
    chosen, and ``engine_on`` 0 wherever the split is 1 (pure electric: the same arc as engine on
    with split 1, and the NLP then keeps the split there), else 1."""
    tab = solution.table
    split = tab["split"].to_numpy()[:-1]
    gear = tab["gear"].to_numpy()[:-1]
    on = np.where(split == 1.0, 0.0, 1.0)
    return {"gear": gear.astype(float), "engine_on": on}


def smooth_deviation(hybrid: ParallelHybrid | None = None, smoothing: float = 0.1) -> dict:
    """Largest departure of the smooth maps from the linear ones (over each map and one cell
    beyond): ``engine_fuel_gps`` (g/s) and ``em_efficiency`` (-)."""
    hy = hybrid or ParallelHybrid.from_data()
    return {"engine_fuel_gps": hy.engine.smooth_deviation_gps(smoothing),
            "em_efficiency": hy.machine.efficiency_table.deviation(smoothing)}


# -- problem files (kind = "parallel") ----------------------------------------------------------------
_FILE_KEYS = ("name", "kind", "description", "data", "problem", "dp", "modes")
_PROBLEM_KEYS = ("variant", "zeta_min", "zeta_max", "zeta_initial", "smoothing")
_DP_KEYS = ("soc_points", "split_points", "refine", "refine_minima", "refine_limits")
_MODE_KEYS = {"cs": (), "window": ("zeta_final_min", "zeta_final_max")}


def file_table_keys(data: dict) -> dict[str, tuple[str, ...]]:
    """The keys each table of a parsed ``kind = "parallel"`` problem file may hold (``problem``,
    ``dp``, ``modes.<mode>``), for :mod:`hevoc.params`. The component data of ``data.json`` is not
    among them (it is a fixed published data set)."""
    return {"problem": _PROBLEM_KEYS, "dp": _DP_KEYS, **{f"modes.{m}": keys for m, keys in _MODE_KEYS.items()}}
_DATA_SETS = ("p2",)
#: the name of the data's own UDDS trace (``hevoc/data/p2/udds.csv``) as a cycle
DATA_CYCLE = "udds_p2"


def dp_settings(data: dict) -> dict:
    """The ``[dp]`` table of a parsed problem file as :func:`hevoc.ocp.solve_dp` keywords
    (``grid``, ``control_points``: the data's grids; ``refine``, ``refine_minima``, ``refine_limits``:
    the refinement of the split)."""
    dp = dict(data.get("dp", {}))
    out = {}
    if "soc_points" in dp:
        out["grid"] = {"zeta": int(dp["soc_points"])}
    if "split_points" in dp:
        out["control_points"] = int(dp["split_points"])
    for key in ("refine", "refine_minima"):
        if key in dp:
            v = dp[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"[dp] {key} must be an integer >= 1, got {v!r}")
            out[key] = v
    if "refine_limits" in dp:
        if not isinstance(dp["refine_limits"], bool):
            raise ParameterError(f"[dp] refine_limits must be true or false, got {dp['refine_limits']!r}")
        out["refine_limits"] = dp["refine_limits"]
    return out


def problem_from_file(data: dict, where: str, *, cycle="udds", mode: str = "cs", formulation=None, **overrides) -> OCP:
    """The OCP of a parsed problem file of ``kind = "parallel"`` (``where``: its path, for messages).

    ``cycle``: a :class:`hevoc.cycles.Cycle`, a name or path :func:`hevoc.cycles.load` takes, or
    ``"udds_p2"`` (the data's own trace); ``mode``: a mode the file declares (``cs``, ``window``);
    ``overrides``: keys of ``[problem]`` or of the mode's table.
    """
    from .._checks import reject_unknown
    from .. import cycles as _cycles

    reject_unknown(data.keys(), _FILE_KEYS, f"{where} (top level)")
    if data.get("data", "p2") not in _DATA_SETS:
        raise ParameterError(f"{where}: data = {data.get('data')!r}; known data sets: {', '.join(_DATA_SETS)}")
    if formulation is not None:
        raise ParameterError(f"{where}: the parallel hybrid takes no formulation (its cost is the fuel; the mode "
                             "sets the final SOC)")
    problem = dict(data.get("problem", {}))
    reject_unknown(problem, _PROBLEM_KEYS, f"{where} [problem]")
    reject_unknown(data.get("dp", {}), _DP_KEYS, f"{where} [dp]")
    modes = data.get("modes", {})
    reject_unknown(modes, tuple(_MODE_KEYS), f"{where} [modes]")
    if mode not in modes:
        raise ParameterError(f"{where} has no [modes.{mode}] table; modes it declares: {', '.join(modes) or 'none'}")
    table = dict(modes[mode])
    reject_unknown(table, _MODE_KEYS[mode], f"{where} [modes.{mode}]")
    reject_unknown(overrides, _PROBLEM_KEYS + _MODE_KEYS[mode], "load_problem overrides")
    for key, value in overrides.items():
        (problem if key in _PROBLEM_KEYS else table)[key] = value
    for key in ("zeta_min", "zeta_max", "zeta_initial"):
        if key not in problem:
            raise ParameterError(f"{where} [problem] needs {key}")
    window = (table.get("zeta_final_min"), table.get("zeta_final_max"))
    if mode == "window" and None in window:
        raise ParameterError(f"{where} [modes.window] needs zeta_final_min and zeta_final_max")
    def one(c):
        if isinstance(c, _cycles.Cycle):
            return c
        return p2_data.cycle() if str(c) == DATA_CYCLE else _cycles.load(c)

    if isinstance(cycle, (list, tuple)):  # several (the CLI's repeatable --cycle): a composite
        parts = [one(c) for c in cycle]
        cyc = parts[0] if len(parts) == 1 else _cycles.concatenate(parts)
    else:
        cyc = one(cycle)
    name = f"{data.get('name', 'p2_parallel')}:{cyc.name}:{mode}"
    ocp = parallel_ocp(cycle=cyc, mode=mode, zeta_initial=problem["zeta_initial"],
                        zeta_bounds=(problem["zeta_min"], problem["zeta_max"]),
                        window=window if mode == "window" else (0.0, 1.0),
                        variant=problem.get("variant", "published"), smoothing=problem.get("smoothing", 0.1),
                        name=name)
    #: the file's settings of each method (the CLI applies them where its flags are silent): DP at the
    #: data's grids; PMP and ECMS from the data's split grid (then refined)
    dp = dp_settings(data)
    split = {"control_points": dp["control_points"]} if "control_points" in dp else {}
    ocp.method_defaults = {"dp": dp, "pmp": dict(split), "ecms": dict(split), "iecms": dict(split)}
    return ocp
