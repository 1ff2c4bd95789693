"""Causal strategies: ECMS, i-ECMS and adaptive ECMS (seed 4.9 and 4.10).

All three choose, at each step and from the *current* SOE only, the storage power that
minimises an equivalent cost over the step's admissible set (4.59)/(4.81):

- **ECMS** (4.79)-(4.82): ``m_eqv = c(u) + s p(zeta) P_int h / Q_lhv`` with ``s = s_dis`` when
  discharging (``u >= 0``) and ``s = s_chg`` when charging, and the SOE penalty ``p`` of
  (4.82) (exponents ``2 n_p1 + 1`` below and ``2 n_p2 + 1`` above ``zeta_ref``); in the
  plug-in mode no penalty is used (``p = 1``, seed 4.9.4). One deliberate difference from
  (4.80): the equivalent term is written with the storage's *internal* power
  ``P_int = eps(zeta, P) P`` (the energy actually drawn from or stored in the RESS, as in the
  seed's own link to PMP, (4.83)-(4.84)) rather than the terminal power ``P``. With the
  terminal power and an affine fuel map the equivalent cost is piecewise linear in ``P`` and
  ECMS degenerates into bang-bang control at the power limits, where the battery losses are
  largest; with ``P_int`` the losses enter the decision and the factors keep their meaning
  (``s = -lambda Q_lhv / E``).
- **i-ECMS** (4.84): the equivalence factor ``s(t) = -lambda0 eps(zeta, u) Q_lhv / E``, i.e.
  the equivalent cost ``c(u) + lambda0 d(u)`` with the SOE increment ``d`` of the model and
  ``lambda0`` from Pontryagin shooting on the same cycle. Where the co-state varies with the SOE
  (an ultracapacitor) ``lambda0`` is multiplied by the penalty (4.82) around a reference that
  anticipates regeneration (``zeta0 - 0.8 m v^2 / 2E``, the anticipation of adaptive ECMS below,
  kept 2 % of the SOE window inside both bounds). Its knowledge of
  the future: ``lambda0``, and a 60-s preview of the power request for a reserve
  (:func:`discharge_reserve`): the SOE the discharges the genset cannot spare ahead will take.
- **Adaptive ECMS**: the same equivalent cost with a co-state that needs no knowledge of
  the future cycle (only the reserve of i-ECMS, from the same 60-s preview; ``preview_s=0``
  drops it): ``lambda(t) = lambda_prior + k_p (zeta - zeta_ref) + k_i int (zeta - zeta_ref) dt``
  (SOE feedback, PI). ``lambda_prior`` comes from the powertrain alone: ``-m1 E`` (the fuel a
  joule of genset electricity costs, times the storage energy) when charge-sustaining, and
  ``dphi/dzeta`` (the price of grid electricity) in the plug-in mode, where the feedback acts
  only below ``zeta_min + cd_margin`` (deplete, then sustain). The reference anticipates
  regeneration from the current speed alone: ``zeta_ref(t) = zeta_ref - 0.8 (m v(t)^2 / 2) / E``
  (a moving vehicle keeps room for the energy its next stop returns). Defaults:
  ``k_p = 40 |m1 E| (0.06 / window)`` per unit SOE (on the EcoCAR's 0.06 window a 0.01 SOE error
  moves lambda by 40 %; the window is the SOE range, or three ``cd_margin`` in the plug-in mode),
  ``k_i = k_p / 200 s``; the anticipating reference never goes below ``zeta_min``;
  they are the same for every cycle.

The minimisation is the shared causal rollout :class:`hevoc.rollout.CausalRollout` (grid over
the admissible set, ``u = 0`` included for the ECMS kink, then golden-section refinement);
candidate controls whose step would leave ``[zeta_min, zeta_max]`` are excluded (a battery
management system would refuse them). :func:`ecms_sweep` runs many ``(s_dis, s_chg)`` pairs at once (vectorised)
and returns the maps of the seed's Figs 4.44-4.49 and the best pair (Table 4.7).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from ._checks import finite, nonnegative, positive_int
from .errors import InfeasibleProblemError, ParameterError
from .rollout import ArcModel, CausalRollout, linear_price
from .solution import build_solution
from .options import AECMSOptions, ECMSOptions, IECMSOptions, takes
from .progress import progress

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["solve_ecms", "solve_iecms", "solve_aecms", "ecms_sweep", "penalty", "discharge_reserve",
           "regen_reference", "kinetic_soe"]

def penalty(zeta, zeta_ref, zeta_min, zeta_max, n_p1=1, n_p2=1):
    """SOE penalty p(zeta) of (4.82): 1 at ``zeta_ref``, 2 at ``zeta_min``, 0 at ``zeta_max``."""
    zeta = np.asarray(zeta, dtype=float)
    below = 1.0 + ((zeta_ref - zeta) / (zeta_ref - zeta_min)) ** (2 * n_p1 + 1)
    above = 1.0 - ((zeta - zeta_ref) / (zeta_max - zeta_ref)) ** (2 * n_p2 + 1)
    return np.where(zeta < zeta_ref, below, above)


def _solution(problem, method, zeta, u, lam, t0, extra):
    p = problem
    brake = p.brake_W(u)
    grams = p.formulation.grams_per_unit(p)
    return build_solution(
        p, method, zeta, u, lam * grams, P_brake_W=brake, status="completed", success=True, iterations=0,
        transcription_s=0.0, solve_s=time.perf_counter() - t0, extra=extra,
    )


def _ecms_price(problem, s_dis, s_chg, use_penalty, zeta_ref, n_p1, n_p2, q):
    """The ECMS term for batches of (s_dis, s_chg): ``s p(zeta) P_int h / Q_lhv = Lambda d`` with
    the SOE increment ``d = -P_int h / E`` and ``Lambda = -s p E / Q_lhv`` (cost units per SOE)."""
    s_dis = np.asarray(s_dis, dtype=float)[:, None]
    s_chg = np.asarray(s_chg, dtype=float)[:, None]
    E = problem.model.energy_J
    grams = problem.formulation.grams_per_unit(problem)

    def price(k, z, U, d):
        pz = penalty(z, zeta_ref, problem.zeta_min, problem.zeta_max, n_p1, n_p2)[:, None] if use_penalty else 1.0
        s = np.where(U >= 0, s_dis, s_chg)
        return -(s * pz * E / q / grams) * d

    def coefficients(k, z):
        """``price = K * d``: ``K`` of each strategy for a discharging and a charging control,
        computed as :func:`price` computes it (so the C loop of a rollout chooses as numpy does)."""
        pz = penalty(z, zeta_ref, problem.zeta_min, problem.zeta_max, n_p1, n_p2)[:, None] if use_penalty else 1.0
        return -(s_dis * pz * E / q / grams)[:, 0], -(s_chg * pz * E / q / grams)[:, 0]

    price.coefficients = coefficients
    return price


def _ecms_par(problem, s_dis, s_chg, use_penalty, zeta_ref, n_p1, n_p2, q):
    """Rows ``[s_dis, s_chg, use_penalty, zeta_ref, n_p1, n_p2, E / (Q_lhv grams)]`` of the compiled
    ECMS rollout (the same price as :func:`_ecms_price`)."""
    s_dis = np.atleast_1d(np.asarray(s_dis, dtype=float))
    s_chg = np.atleast_1d(np.asarray(s_chg, dtype=float))
    scale = problem.model.energy_J / q / problem.formulation.grams_per_unit(problem)
    rest = np.array([1.0 if use_penalty else 0.0, zeta_ref, n_p1, n_p2, scale])
    return np.column_stack([s_dis, s_chg, np.tile(rest, (s_dis.size, 1))])


def _ecms_settings(problem, zeta_ref, n_p1, n_p2, use_penalty):
    if zeta_ref is None:
        zeta_ref = problem.zeta_initial if problem.mode != "cd" else 0.5 * (problem.zeta_min + problem.zeta_max)
    zeta_ref = finite(zeta_ref, "zeta_ref")
    if not problem.zeta_min < zeta_ref < problem.zeta_max:
        raise ParameterError(
            f"zeta_ref={zeta_ref} must lie strictly inside the SOE bounds [{problem.zeta_min}, {problem.zeta_max}]"
        )
    if use_penalty is None:
        use_penalty = problem.mode != "cd"
    return zeta_ref, positive_int(n_p1 + 1, "n_p1 + 1") - 1, positive_int(n_p2 + 1, "n_p2 + 1") - 1, bool(use_penalty)


@takes(ECMSOptions)
def solve_ecms(problem, *, s_dis: float = 2.8, s_chg: float = 2.8, penalty_on: bool | None = None,
               zeta_ref: float | None = None, n_p1: int = 1, n_p2: int = 1, grid_control: int = 201):
    """ECMS with constant equivalence factors (4.80)-(4.82).

    Parameters
    ----------
    s_dis, s_chg : float
        Equivalence factors for discharge and charge (>= 0).
    penalty_on : bool, optional
        Use the SOE penalty (4.82); default: yes unless the mode is plug-in ("cd").
    zeta_ref : float, optional
        Reference SOE of the penalty (default: the initial SOE; mid-range in "cd").
    n_p1, n_p2 : int
        Penalty exponents ``2 n + 1`` below and above ``zeta_ref``.
    grid_control : int
        Candidate controls per step before refinement.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> sol = hevoc.solve(p, method="ecms", s_dis=2.8, s_chg=2.8)
    >>> abs(sol.delta_zeta) < 0.01
    True
    """
    t0 = time.perf_counter()
    zeta_ref, n_p1, n_p2, use = _ecms_settings(problem, zeta_ref, n_p1, n_p2, penalty_on)
    eng = CausalRollout(problem, grid_control)
    if eng.model.compiled:
        zeta, u, lam = eng.run_compiled(1, _ecms_par(problem, [s_dis], [s_chg], use, zeta_ref, n_p1, n_p2,
                                                     eng.q_lhv_Jpg))
    else:
        price = _ecms_price(problem, [s_dis], [s_chg], use, zeta_ref, n_p1, n_p2, eng.q_lhv_Jpg)
        zeta, u, lam = eng.run(price, 1)
    return _solution(problem, "ecms", zeta[0], u[0], lam[0], t0, {
        "s_dis": float(s_dis), "s_chg": float(s_chg), "penalty": use, "zeta_ref": zeta_ref,
        "n_p1": n_p1, "n_p2": n_p2, "grid_control": grid_control,
    })


def ecms_sweep(problem, s_dis_values, s_chg_values, *, penalty_on: bool | None = None,
               zeta_ref: float | None = None, n_p1: int = 1, n_p2: int = 1, grid_control: int = 101,
               max_delta_zeta: float = 0.01, batch: int = 256):
    """Run ECMS for every pair of equivalence factors (vectorised over pairs).

    Returns
    -------
    table : pandas.DataFrame
        One row per pair: ``s_dis, s_chg, fuel_g, fuel_corrected_g, delta_zeta, feasible``
        (the maps of seed Figs 4.44-4.49).
    best : dict
        The pair with the lowest SOE-corrected fuel among those that keep the SOE bounds and, when
        the final SOE is fixed (charge-sustaining), ``|delta_zeta| <= max_delta_zeta``; any final SOE
        when a terminal cost prices it (free SOE with the correction as its cost, or the plug-in
        mode, whose criterion is the plug-in cost) -- seed Table 4.7; ``on_grid_edge`` says
        whether it lies on the border of the swept ranges.
    """
    import pandas as pd

    zeta_ref, n_p1, n_p2, use = _ecms_settings(problem, zeta_ref, n_p1, n_p2, penalty_on)
    sd, sc = np.meshgrid(np.asarray(s_dis_values, float), np.asarray(s_chg_values, float), indexing="ij")
    sd, sc = sd.ravel(), sc.ravel()
    eng = CausalRollout(problem, grid_control)
    rows = []
    bar = progress(sd.size, "ECMS sweep", unit="pair")
    for i in range(0, sd.size, batch):
        j = slice(i, min(sd.size, i + batch))
        if eng.model.compiled:
            zeta, u, _ = eng.run_compiled(1, _ecms_par(problem, sd[j], sc[j], use, zeta_ref, n_p1, n_p2,
                                                       eng.q_lhv_Jpg))
        else:
            price = _ecms_price(problem, sd[j], sc[j], use, zeta_ref, n_p1, n_p2, eng.q_lhv_Jpg)
            zeta, u, _ = eng.run(price, sd[j].size)
        for b, sim in enumerate(problem.simulate_rows(u, problem.brake_W(u))):
            zf = float(sim.zeta[-1])
            fuel = float(np.sum(sim.fuel_g))
            cost = (float(np.sum(sim.cost)) + float(problem.functions()["terminal"](zf))) * problem.formulation.grams_per_unit(problem)
            rows.append({
                "s_dis": sd[j][b], "s_chg": sc[j][b], "fuel_g": fuel,
                "fuel_corrected_g": fuel + float(problem.soe_correction_g(zf)),
                "cost_g": cost, "delta_zeta": zf - problem.zeta_initial,
                "soe_bound_violation": float(max(0.0, sim.zeta.max() - problem.zeta_max,
                                                 problem.zeta_min - sim.zeta.min())),
            })
        bar.update(j.stop - j.start)
    bar.close()
    table = pd.DataFrame(rows)
    cd = problem.mode == "cd"
    table["feasible"] = table["soe_bound_violation"] <= 1e-6
    if problem.formulation.final_soe == "fixed":
        # charge-sustaining: the corrected fuel is only a first-order account of a final-SOE miss
        table["feasible"] &= table["delta_zeta"].abs() <= max_delta_zeta
    key = "cost_g" if cd else "fuel_corrected_g"
    cand = table[table["feasible"]]
    if cand.empty:
        raise ParameterError(
            "no (s_dis, s_chg) pair of the sweep keeps the SOE bounds"
            + (f" and |delta_zeta| <= {max_delta_zeta}" if problem.formulation.final_soe == "fixed" else "")
            + "; widen the ranges"
        )
    best = cand.loc[cand[key].idxmin()].to_dict()
    best["criterion"] = key
    # a best pair on the edge of the grid may not be the best pair: widen the ranges then
    best["on_grid_edge"] = bool(best["s_dis"] in (sd.min(), sd.max()) or best["s_chg"] in (sc.min(), sc.max()))
    return table, best


#: share of the kinetic energy a stop returns to the storage (drivetrain and charge efficiency)
REGEN_FRACTION = 0.8
#: i-ECMS defaults: the preview of its reserve (:func:`discharge_reserve`), long enough for the
#: longest stretch where the genset alone cannot meet the request on the shipped cycles (33 s, the
#: loaded truck's highway on-ramp in Return) and the recharge before it
PREVIEW_S = 60.0
#: the anticipating reference keeps this share of the SOE window from either bound (the penalty
#: (4.82) needs zeta_min < zeta_ref < zeta_max)
REF_MARGIN = 0.02
#: i-ECMS's default penalty exponent n (the power 2 n + 1), see :func:`solve_iecms`
IECMS_EXPONENT = 2


def kinetic_soe(problem) -> np.ndarray:
    """The vehicle's kinetic energy at each step's start in units of the storage energy,
    ``m v^2 / (2 E)`` (the cycle's own mass where it carries one)."""
    v = problem.cycle.speed_mps[:-1]
    mass = problem.model.vehicle.mass_kg if problem.cycle.mass_kg is None else problem.cycle.mass_kg[:-1]
    return 0.5 * np.broadcast_to(mass, v.shape) * v**2 / problem.model.energy_J


def regen_reference(problem, zeta_ref: float) -> np.ndarray:
    """SOE reference that anticipates regeneration from the current speed alone, per step:
    ``zeta_ref - REGEN_FRACTION m v^2 / (2 E)`` (room for what the next stop returns), kept
    ``REF_MARGIN`` of the window inside the bounds."""
    p = problem
    room = REF_MARGIN * (p.zeta_max - p.zeta_min)
    return np.clip(zeta_ref - REGEN_FRACTION * kinetic_soe(p), p.zeta_min + room, p.zeta_max - room)


def discharge_reserve(problem, preview_s: float) -> np.ndarray:
    """The reserve a preview of ``preview_s`` seconds asks for: at each node, the lowest SOE from
    which the discharges forced within the next ``preview_s`` seconds are met without charging.

    A discharge is forced where the genset at its maximum cannot meet the request
    (``P_lo_W > 0``: the storage must supply at least that); the reserve is the SOE those
    discharges take, integrated backwards on the model's own arcs from ``zeta_min``. It looks at
    the power request only (what a navigation preview of speed, grade and load predicts).

    Returns
    -------
    ndarray (N+1,)
        ``zeta_min`` where nothing is forced ahead; may exceed ``zeta_max`` if a stretch needs more
        than the storage holds.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.ecms import discharge_reserve
    >>> p = hevoc.load_problem("refuse_truck", cycle="return", mode="free")
    >>> r = discharge_reserve(p, 60.0)  # the on-ramp at t = 149-181 s: 33 s at ~15 kW beyond the genset
    >>> round(float(r[149]), 3), bool(r[182] == p.zeta_min)
    (0.502, True)
    """
    p = problem
    preview_s = nonnegative(preview_s, "preview_s")
    N = p.n_steps
    need = np.full(N + 1, float(p.zeta_min))
    forced = np.maximum(p.P_lo_W, 0.0)
    if preview_s == 0.0 or not (forced > 0).any():
        return need
    m = ArcModel(p, 3)
    bounds = p.numpy("power_bounds")
    t = p.t_s
    ks = np.arange(N)
    # offsets j whose step k + j starts within the preview of node k
    j_max = int(np.max(np.searchsorted(t, t[:N] + preview_s, side="left") - ks))
    acc = need[:N].copy()
    for j in range(j_max - 1, -1, -1):
        kk = np.minimum(ks + j, N - 1)
        inside = (ks + j < N) & (t[kk] < t[:N] + preview_s) & (forced[kk] > 0)
        if not inside.any():
            continue
        idx = np.flatnonzero(inside)
        steps = kk[idx]
        z_end = acc[idx]
        # the step's start state z solves z + d(z) = z_end; one correction of d(z_end) suffices
        # (d changes by dd/dzeta * d ~ 1e-5 of a step's SOE change)
        # (above zeta_max, where the storage model ends, the arc of zeta_max stands in)
        d = _forced_arc(p, m, bounds, np.minimum(z_end, p.zeta_max), forced[steps], steps)
        d = _forced_arc(p, m, bounds, np.clip(z_end - d, p.zeta_min, p.zeta_max), forced[steps], steps)
        acc[idx] = np.maximum(p.zeta_min, z_end - d)
    need[:N] = acc
    return need


def _forced_arc(p, m, bounds, z, P, steps):
    """SOE change of the forced discharges ``P`` at steps ``steps`` from states ``z``; an error if
    the storage cannot deliver them there (its discharge limit at that SOE, or no finite arc)."""
    d, c = m.arcs(z, P, steps)
    _, hi = bounds(z)
    bad = np.flatnonzero(~np.isfinite(c) | (P > np.broadcast_to(hi, np.shape(P)) + 1e-6))
    if bad.size:
        i = bad[0]
        raise InfeasibleProblemError(
            f"step {steps[i]} (t = {p.t_s[steps[i]]:.1f} s) needs {P[i] / 1e3:.1f} kW from the storage (the genset "
            f"at its maximum), more than it can deliver at SOE {z[i]:.4f} (limit "
            f"{float(np.broadcast_to(hi, np.shape(P))[i]) / 1e3:.1f} kW); {bad.size} such steps in the preview")
    return d


@takes(IECMSOptions)
def solve_iecms(problem, *, lambda0_g: float | None = None, penalty_on: bool | None = None,
                zeta_ref=None, n_p1: int | None = None, n_p2: int | None = None, preview_s: float = PREVIEW_S,
                grid_control: int = 201):
    """i-ECMS (4.84): the equivalent cost ``c(u) + lambda0 p(zeta) d(u)`` with ``lambda0`` from PMP.

    Two pieces of knowledge of the future: ``lambda0`` (PMP on the same cycle, as the seed's
    i-ECMS) and a short preview of the power request, from which the strategy keeps the reserve
    :func:`discharge_reserve` (a hard lower SOE bound, as ``zeta_min``), so that a stretch the
    genset alone cannot drive (a loaded truck's on-ramp) finds the storage charged enough. The
    reserve applies to every model (on the EcoCAR it keeps US06's few forced discharges feasible);
    where it exceeds ``zeta_max`` (more than the storage holds without charging in between) the
    strategy keeps the storage full there, and ``reserve_above_zeta_max_nodes`` counts those nodes.

    Parameters
    ----------
    lambda0_g : float, optional
        The co-state in grams; by default Pontryagin shooting on the same problem provides it.
    penalty_on : bool, optional
        Multiply the co-state by the SOE penalty (4.82), as the seed does for i-ECMS (4.12: "the
        same correction is implemented in i-ECMS"). Default: on when the co-state of the model
        varies with the SOE (an ultracapacitor: a constant ``lambda0`` alone fills it up or empties
        it), off when it is constant (then ``lambda0`` is the optimal co-state throughout).
    zeta_ref : float or array (N,), optional
        The penalty's reference: a constant, one value per step, or by default the reference
        :func:`regen_reference` that anticipates regeneration from the current speed, around the
        initial SOE (mid-range in the plug-in mode "cd") (the optimum empties an ultracapacitor
        before each stop it refills; about a time-varying ``zeta_ref(t)`` see seed 4.9.4). Only
        with the penalty on (else an error).
    n_p1, n_p2 : int, optional
        Penalty exponents ``2 n + 1`` below and above the reference; default 2 (a fifth power: flat
        near a reference that only estimates the optimal profile; the cubic, n = 1, already bends
        the co-state by 4 % a third of the way to a bound). Route 3, corrected fuel / DP: n = 1
        1.0061, n = 2 1.0040, n = 3 1.0234.
    preview_s : float
        Seconds of power request the reserve looks ahead (0: no preview, the reserve is ``zeta_min``).
    grid_control : int
        Candidate controls per step before refinement.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("return").head(200), mode="free")
    >>> sol = hevoc.solve(p, method="iecms", lambda0_g=-114.5)  # the on-ramp at t = 149-181 s
    >>> sol.soe_bound_violation, round(sol.diagnostics["reserve_max"], 3)
    (0.0, 0.502)
    """
    t0 = time.perf_counter()
    p = problem
    grams = p.formulation.grams_per_unit(p)
    if lambda0_g is None:
        from .pmp import solve_pmp

        lambda0_g = solve_pmp(p).lambda0_g
    lam0 = finite(lambda0_g, "lambda0_g") / grams
    if penalty_on is None:
        penalty_on = not p.structure.costate_constant
    if not penalty_on:
        given = [k for k, v in (("zeta_ref", zeta_ref), ("n_p1", n_p1), ("n_p2", n_p2)) if v is not None]
        if given:
            raise ParameterError(f"{', '.join(given)} shape the SOE penalty, which is off here (penalty_on="
                                 f"{penalty_on!r}, or the default for a model whose co-state is constant); "
                                 f"pass penalty_on=True to use them, or drop them")
        ref_const, ref_k, ref_name, n_p1, n_p2 = 0.0, None, None, None, None
    else:
        n_p1 = IECMS_EXPONENT if n_p1 is None else n_p1
        n_p2 = IECMS_EXPONENT if n_p2 is None else n_p2
        if zeta_ref is not None and np.ndim(zeta_ref) > 0:
            ref_k, ref_name = _reference_per_step(p, zeta_ref), "per_step"
            _, n_p1, n_p2, _ = _ecms_settings(p, float(ref_k[0]), n_p1, n_p2, True)
            ref_const = float(ref_k[0])
        else:
            ref_const, n_p1, n_p2, _ = _ecms_settings(p, zeta_ref, n_p1, n_p2, True)
            if zeta_ref is None:
                ref_k, ref_name = regen_reference(p, ref_const), "regen_reference"
            else:
                ref_k, ref_name = np.full(p.n_steps, ref_const), "constant"
    floor, reserve_info = _reserve_floor(p, preview_s)
    eng = CausalRollout(p, grid_control)
    if eng.model.compiled:
        zeta, u, lam = eng.run_compiled(0, [[lam0, 0.0, 1.0 if penalty_on else 0.0, ref_const, n_p1 or 0,
                                             n_p2 or 0, 1.0]], ref_k=ref_k, floor=floor)
    elif penalty_on:
        zeta, u, lam = eng.run(linear_price(lambda k, z: lam0 * penalty(z, ref_k[k], p.zeta_min, p.zeta_max,
                                                                        n_p1, n_p2)), 1, floor=floor)
    else:
        zeta, u, lam = eng.run(linear_price(lambda k, z: lam0), 1, floor=floor)
    q = eng.q_lhv_Jpg
    return _solution(p, "iecms", zeta[0], u[0], lam[0], t0, {
        "lambda0_source": "pmp", "lambda0_used_g": float(lam0 * grams), "penalty": bool(penalty_on),
        "zeta_ref": ref_name, "n_p1": n_p1, "n_p2": n_p2, **reserve_info,
        # the equivalent factor (4.84) for eps = 1
        "s_equivalent": float(-lam0 * grams * q / p.model.energy_J), "grid_control": grid_control,
    })


def _reserve_floor(p, preview_s):
    """The lower SOE bound per node a causal strategy keeps (:func:`discharge_reserve`) and what to
    report of it. A reserve above ``zeta_max`` (the stretch ahead takes more than the storage holds
    without charging between its forced steps) keeps the storage full there; those nodes are counted."""
    reserve = discharge_reserve(p, preview_s)
    info = {"preview_s": float(preview_s), "reserve_max": float(reserve.max()),
            "reserve_above_zeta_max_nodes": int(np.count_nonzero(reserve > p.zeta_max))}
    return np.minimum(reserve, p.zeta_max), info


def _reference_per_step(problem, zeta_ref) -> np.ndarray:
    p = problem
    try:
        ref = np.asarray(zeta_ref, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"zeta_ref={zeta_ref!r:.80} is not numeric; pass a float or {p.n_steps} floats "
                             f"(one per step) strictly inside the SOE bounds [{p.zeta_min}, {p.zeta_max}]") from None
    if ref.shape != (p.n_steps,):
        raise ParameterError(f"zeta_ref has shape {ref.shape}; a per-step reference needs one value per step, "
                             f"shape ({p.n_steps},)")
    bad = np.flatnonzero(~((ref > p.zeta_min) & (ref < p.zeta_max)))
    if bad.size:
        raise ParameterError(f"zeta_ref[{bad[0]}]={ref[bad[0]]} ({bad.size} values) must lie strictly inside the "
                             f"SOE bounds [{p.zeta_min}, {p.zeta_max}]")
    return ref


#: adaptive ECMS defaults (the same for every cycle): k_p = K_P_PER_LAMBDA |lambda_cs| per unit SOE
#: for a regulated window of 0.06 (the EcoCAR's), scaled by 0.06 / window for other windows (the SOE
#: range in cs/free, three cd margins in cd): an error of the same share of the window moves lambda as much,
#: k_i = k_p / T_I_S
K_P_PER_LAMBDA = 40.0
T_I_S = 200.0


@takes(AECMSOptions)
def solve_aecms(problem, *, k_p: float | None = None, k_i: float | None = None, zeta_ref: float | None = None,
                cd_margin: float = 0.02, preview_s: float = PREVIEW_S, grid_control: int = 201):
    """Adaptive ECMS: PI feedback on the SOE, no knowledge of the cycle beyond a short preview of the
    power request for its reserve (see the module notes).

    Parameters
    ----------
    k_p : float, optional
        Proportional gain, cost units per unit SOE per unit SOE (default ``40 m1 E 0.06 / window``).
    k_i : float, optional
        Integral gain per second (default ``k_p / 200``).
    zeta_ref : float, optional
        SOE reference (default: the initial SOE; ``zeta_min + cd_margin`` in the plug-in mode).
    cd_margin : float
        Plug-in mode: the feedback acts below ``zeta_min + cd_margin``.
    preview_s : float
        Seconds of power request the reserve :func:`discharge_reserve` looks ahead, as in
        :func:`solve_iecms`; 0 for a strategy that knows nothing of the future (on the truck's
        Approach and Return it then runs the pack empty on an on-ramp the genset cannot drive).
    grid_control : int
        Candidate controls per step before refinement.
    """
    t0 = time.perf_counter()
    p = problem
    cd = p.mode == "cd" or p.formulation.final_soe == "free" and p.mode != "free"
    if cd:
        import casadi as ca

        zf = ca.SX.sym("zf")
        dphi = ca.Function("dphi", [zf], [ca.gradient(p.functions()["terminal"](zf), zf)])
        lam_prior = float(dphi(p.zeta_initial))
        ref = p.zeta_min + nonnegative(cd_margin, "cd_margin") if zeta_ref is None else finite(zeta_ref, "zeta_ref")
    else:
        lam_prior = -p.model.genset.marginal_gpJ * p.model.energy_J / p.formulation.grams_per_unit(p)
        ref = p.zeta_initial if zeta_ref is None else finite(zeta_ref, "zeta_ref")
    lam_cs = -p.model.genset.marginal_gpJ * p.model.energy_J / p.formulation.grams_per_unit(p)
    window = 3.0 * cd_margin if cd else p.zeta_max - p.zeta_min
    kp = K_P_PER_LAMBDA * 0.06 / window * abs(lam_cs) if k_p is None else nonnegative(k_p, "k_p")
    ki = kp / T_I_S if k_i is None else nonnegative(k_i, "k_i")
    state = {"integral": 0.0, "k": -1}
    h = p.h_s

    # kinetic-energy anticipation: while moving, aim below the reference by the energy a stop would
    # regenerate (current speed only, no look-ahead), so the last stop does not end the trip high
    # (a stop can return more than the storage holds, e.g. a loaded truck at highway speed into an
    # ultracapacitor: the reference then stays at the bottom of the window)
    ref_k = np.maximum(p.zeta_min, ref - REGEN_FRACTION * kinetic_soe(p))

    def lam_at(k, z):
        err = z - ref_k[k]
        if state["k"] != k:  # integrate once per step (the golden search calls this repeatedly)
            if state["k"] >= 0:
                state["integral"] = state["integral"] + err * h[state["k"]]
            state["k"] = k
        lam = lam_cs + kp * err + ki * state["integral"]
        if cd:
            # deplete at the price of grid electricity while above the reference, then sustain
            lam = np.where(err > 0, lam_prior, np.minimum(lam, lam_prior))
            state["integral"] = np.where(err > 0, 0.0, state["integral"])
        return lam

    floor, reserve_info = _reserve_floor(p, preview_s)
    eng = CausalRollout(p, grid_control)
    if eng.model.compiled:
        zeta, u, lam = eng.run_compiled(2, [[lam_cs, kp, ki, 1.0 if cd else 0.0, lam_prior]], ref_k=ref_k,
                                        floor=floor)
    else:
        zeta, u, lam = eng.run(lambda k, z, U, d: lam_at(k, z)[:, None] * d, 1, floor=floor)
    return _solution(p, "aecms", zeta[0], u[0], lam[0], t0, {
        "lambda_prior_g": float(lam_prior * p.formulation.grams_per_unit(p)), "k_p": kp, "k_i": ki,
        "zeta_ref": ref, "grid_control": grid_control, **reserve_info,
    })
