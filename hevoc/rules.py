"""Rule-based energy management (seed chapter 3, 3.13): the baselines a strategy is compared against.

Both rules decide the genset's electric power from the current SOE and the current power request;
the storage takes the rest, through the closed-loop plant (:class:`hevoc.closed_loop.Plant`: the
step's admissible powers, the friction brakes, the SOE window kept where an admissible power
does). Their parameters are on the problem's own scales, with defaults derived from the problem:

``thermostat``
    The genset is on or off with SOE hysteresis: it switches on when the SOE falls to ``zeta_on``
    and off when it rises to ``zeta_off`` (defaults: a quarter of the SOE window inside each
    bound), runs at ``genset_on_W`` while on (default: a quarter of the way up the genset's power
    range, ``P_gen_min + 0.25 (P_gen_max - P_gen_min)``) and at its minimum while off. Where the
    storage cannot deliver the rest, the genset covers it (the plant's bounds). The fuel model
    charges ``m0`` whenever the genset runs at all (the affine map (4.60) has no engine-off state),
    so "off" is the genset at its minimum power.
``follower``
    Power follower: the genset follows the request, corrected by the SOE error,
    ``P_gen = P_bus + E (zeta_ref(t) - zeta) / recharge_s`` within its limits; the storage takes the
    regenerative braking and the correction. The reference anticipates regeneration from the
    current speed (:func:`hevoc.ecms.regen_reference`: ``zeta_ref`` less the SOE a stop would
    return, 0.8 m v^2 / 2E; ``zeta_ref`` the initial SOE by default). The default time constant
    ``recharge_s`` makes the correction a quarter of the genset's power range at half a window of
    SOE error, ``E (window / 2) / (0.25 (P_gen_max - P_gen_min))``: 31 s on the EcoCAR (a 24.8 MJ
    battery, a 0.06 window, 95 kW), 15 s on the refuse truck (a 2 MJ ultracapacitor, 0.75, 200 kW).
    A fixed minute instead lets each of the truck's stops (a 15 t truck at 11 m/s returns ~0.45 of
    its storage) fill the ultracapacitor: 1.20 times the optimum on Route 1, against 1.02.

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(300), mode="cs")
>>> sol = hevoc.solve(p, method="rule", rule="thermostat")
>>> sol.success, sol.diagnostics["zeta_on"], sol.diagnostics["zeta_off"]
(True, 0.335, 0.365)
"""

from __future__ import annotations

import time

import numpy as np

from ._checks import finite
from .closed_loop import Plant, closed_loop_solution
from .errors import ParameterError
from .options import RuleOptions, takes

__all__ = ["solve_rule", "RULES", "THRESHOLD_SHARE", "GENSET_ON_SHARE", "CORRECTION_SHARE", "follower_settings"]

#: the rules of :func:`solve_rule`
RULES = ("thermostat", "follower")
#: thermostat defaults: the switching SOEs lie this share of the SOE window inside the bounds
THRESHOLD_SHARE = 0.25
#: thermostat default: the genset's power while on, as a share of its power range above its minimum
GENSET_ON_SHARE = 0.25
#: follower default: the SOE correction at half a window of error, as a share of the genset's power range
CORRECTION_SHARE = 0.25


def _inside(value, name, problem, strict=True):
    v = finite(value, name)
    lo, hi = problem.zeta_min, problem.zeta_max
    if not (lo < v < hi if strict else lo <= v <= hi):
        raise ParameterError(f"{name}={v!r} must lie {'strictly ' if strict else ''}inside the SOE bounds "
                             f"[{lo}, {hi}]")
    return v


def thermostat_settings(problem, zeta_on=None, zeta_off=None, genset_on_W=None) -> tuple[float, float, float]:
    """The thermostat's ``(zeta_on, zeta_off, genset_on_W)`` on ``problem``: the given values, checked
    against its SOE window and genset range, or the defaults of the module notes."""
    p = problem
    window = p.zeta_max - p.zeta_min
    z_on = p.zeta_min + THRESHOLD_SHARE * window if zeta_on is None else _inside(zeta_on, "zeta_on", p)
    z_off = p.zeta_max - THRESHOLD_SHARE * window if zeta_off is None else _inside(zeta_off, "zeta_off", p)
    if not z_on < z_off:
        raise ParameterError(f"the thermostat switches on at zeta_on={z_on!r} and off at zeta_off={z_off!r}: "
                             "zeta_on must be below zeta_off (the hysteresis band)")
    gmin, gmax = p.model.genset.power_min_W, float(np.max(p.P_gen_max_W))
    if genset_on_W is None:
        g_on = gmin + GENSET_ON_SHARE * (gmax - gmin)
    else:
        g_on = finite(genset_on_W, "genset_on_W")
        if not gmin < g_on <= gmax:
            raise ParameterError(f"genset_on_W={g_on!r} must lie in the genset's range ({gmin:g}, {gmax:g}] W")
    return round(z_on, 12), round(z_off, 12), g_on


def follower_settings(problem, zeta_ref=None, recharge_s=None) -> tuple[np.ndarray, float, float]:
    """The follower's reference per step (:func:`hevoc.ecms.regen_reference` around ``zeta_ref``), its
    ``zeta_ref`` and time constant ``recharge_s`` on ``problem`` (the defaults of the module notes)."""
    from .ecms import regen_reference

    p = problem
    ref = p.zeta_initial if zeta_ref is None else _inside(zeta_ref, "zeta_ref", p)
    if recharge_s is None:
        window = p.zeta_max - p.zeta_min
        power = CORRECTION_SHARE * (float(np.max(p.P_gen_max_W)) - p.model.genset.power_min_W)
        recharge_s = p.model.energy_J * 0.5 * window / power
    return regen_reference(p, ref), ref, float(recharge_s)


@takes(RuleOptions)
def solve_rule(problem, *, rule: str = "thermostat", zeta_on: float | None = None, zeta_off: float | None = None,
               genset_on_W: float | None = None, zeta_ref: float | None = None, recharge_s: float | None = None):
    """A rule-based strategy in closed loop on the continuous model (see the module notes).

    Parameters
    ----------
    problem : hevoc.Problem
    rule : {"thermostat", "follower"}
    zeta_on, zeta_off : float, optional
        Thermostat: the SOE at which the genset switches on, and off (``zeta_on < zeta_off``, inside
        the SOE bounds); defaults a quarter of the window inside each bound.
    genset_on_W : float, optional
        Thermostat: the genset's electric power while on, W (default a quarter of its range).
    zeta_ref : float, optional
        Follower: the SOE it steers to, less the SOE the current kinetic energy would return (default
        the initial SOE).
    recharge_s : float, optional
        Follower: time constant of the SOE correction, s (default from the SOE window and the genset's
        range, see the module notes).

    Returns
    -------
    Solution
        ``method="rule"``; no co-state (``lambda_g`` NaN, ``lambda_resolved`` False);
        ``success`` False with a status naming the violation if the SOE left its bounds.
        Diagnostics: the rule and its parameters, ``genset_switches`` (thermostat),
        ``bms_steps`` (steps the plant shortened to keep the SOE window).
    """
    t0 = time.perf_counter()
    p = problem
    plant = Plant(p)
    N = p.n_steps
    zeta = np.empty(N + 1)
    P = np.empty(N)
    zeta[0] = p.zeta_initial
    gmin = p.model.genset.power_min_W
    bus, gmax = p.P_bus_W, p.P_gen_max_W
    if rule == "thermostat":
        z_on, z_off, g_on = thermostat_settings(p, zeta_on, zeta_off, genset_on_W)
        on = p.zeta_initial <= z_on
        switches = 0
        for k in range(N):
            z = zeta[k]
            if on and z >= z_off or not on and z <= z_on:
                on = not on
                switches += 1
            gen = min(g_on, gmax[k]) if on else gmin
            P[k], zeta[k + 1], _ = plant.step(k, z, bus[k] - gen)
        extra = {"rule": rule, "zeta_on": z_on, "zeta_off": z_off, "genset_on_W": g_on, "genset_switches": switches}
    else:
        ref_k, ref, tau = follower_settings(p, zeta_ref, recharge_s)
        gain = p.model.energy_J / tau  # W per unit SOE
        for k in range(N):
            gen = min(max(bus[k] + gain * (ref_k[k] - zeta[k]), gmin), gmax[k])
            P[k], zeta[k + 1], _ = plant.step(k, zeta[k], bus[k] - gen)
        extra = {"rule": rule, "zeta_ref": ref, "recharge_s": tau, "gain_W_per_soe": gain}
    extra["bms_steps"] = plant.bms_steps
    return closed_loop_solution(p, "rule", zeta, P, np.full(N + 1, np.nan), t0, extra)
