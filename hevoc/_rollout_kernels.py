"""Compiled forward rollouts of PMP and the ECMS family on state-dependent models (numba).

The model enters as the problem's CasADi Functions compiled to scalar code
(:func:`hevoc.numeric.compiled_scalar`): ``arc(z, u, bus, t, h, exo) -> (d, c, fuel)``
(the RK4 arc of one step), ``bounds(z) -> (P_min, P_max)``, the friction-brake rule
``brake(u, P_req, P_regen) -> P_brake`` (:meth:`hevoc.Problem.brake_W`; the bus of control ``u`` is
``P_req + P_brake``) and its derivative ``brake_du(u, P_req, P_regen) -> dP_brake/du``,
``hx(z, u, bus, t, exo, lam) -> dH/dzeta``, ``hu(...) -> (dH/du, H)``,
``hbus(z, u, bus, t, exo) -> dL/dbus`` and
``dbounds(z) -> (dP_min/dzeta, dP_max/dzeta)``. A batch of strategies (co-states, pairs of
equivalence factors) runs in parallel; each one, at every step, minimises
``c(u) + Lambda(u) d(u)`` over the step's candidate grid, refines by golden-section
search between the neighbours of the best candidate, and integrates the chosen arc.

``kind`` selects how ``Lambda`` is formed (``par`` holds one row per strategy):

- 0, co-state (PMP, i-ECMS): ``Lambda = lambda``; ``par = [lambda0, evolve]``; with
  ``evolve`` the co-state follows ``lambda' = -dH/dzeta`` (trapezoidal over each step, the step's
  control held); optionally
  ``par = [lambda0, evolve, use_penalty, zeta_ref, n_p1, n_p2]``: ``Lambda = lambda p(zeta)``;
  a seventh column ``> 0`` takes the penalty's reference per step from ``ref_k``.
- 1, ECMS (4.80)-(4.82): ``Lambda = -s p(zeta) scale`` with ``s = s_dis`` for ``u >= 0`` and
  ``s_chg`` otherwise; ``par = [s_dis, s_chg, use_penalty, zeta_ref, n_p1, n_p2, scale]``.
- 2, adaptive ECMS: ``Lambda = lam_cs + k_p e + k_i int e`` with ``e = zeta - ref_k``;
  ``par = [lam_cs, k_p, k_i, cd, lam_prior]`` (``cd``: deplete at ``lam_prior`` above the
  reference, :func:`hevoc.ecms.solve_aecms`).

With ``clamp`` a candidate whose step leaves ``[zlo[j + 1], zmax]`` is inadmissible (``zlo``: the
lower SOE bound per node, ``zmin`` or a reserve above it; the penalty keeps ``zmin``) (if none is
admissible, the one that misses least is taken, preferring those within ``[zmin, zmax]``);
``out_clamp`` marks the steps where the unconstrained choice would have left the bounds;
``out_cost`` is the running cost of each rollout (the sum of its arc costs). ``out_first`` is each rollout's first such step (``n`` if
none) and ``out_side`` the bound it pressed on (+1 upper, -1 lower, 0 none). ``stop_after``
ends a rollout early, for the contact search of PMP: 1 right after its first clamped step, 2
at the first step after its first stretch on a bound (0: never); ``out_stop`` is the number of
steps taken (``out_z`` and ``out_l`` are valid up to that index).
"""

from __future__ import annotations

import math

from ._numba_cache import njit, prange

GOLDEN = 0.5 * (5.0**0.5 - 1.0)


def make_rollout(arc, bounds, brake, brake_du, hx, hu, hbus, dbounds, check_bounds: bool):
    """The compiled rollout for one problem's model (see the module notes)."""

    @njit(inline="always")
    def penalty(z, zref, zmin, zmax, n1, n2):
        if z < zref:
            return 1.0 + ((zref - z) / max(zref - zmin, 1e-9)) ** (2 * n1 + 1)
        return 1.0 - ((z - zref) / max(zmax - zref, 1e-9)) ** (2 * n2 + 1)

    @njit(inline="always")
    def evaluate(z, u, ld, lc, lo_i, hi_i, req, regen, t, h, exo, zmin, zmax, clamp):
        """(H, d, miss, unconstrained H) of control u at state z."""
        bus = req + brake(u, req, regen)[0]
        d, c, _f = arc(z, u, bus, t, h, exo)
        inf = math.inf
        if not (math.isfinite(d) and math.isfinite(c)):
            return inf, 0.0, inf, inf
        if check_bounds and (u < lo_i - 1e-6 or u > hi_i + 1e-6):
            return inf, d, inf, inf
        H = c + (ld if u >= 0.0 else lc) * d
        zn = z + d
        miss = max(zmin - zn, zn - zmax)
        if clamp and miss > 1e-12:
            return inf, d, miss, H
        return H, d, miss, H

    @njit(inline="always")
    def costate_rate(z, u, bus, t, exo, lam, side, req, regen):
        """-lambda' at (z, lam) with control u: H_zeta, plus H_u dP_lim/dzeta on a storage limit (side
        -1: the charge limit P_min(zeta), +1: the discharge limit; 0: none). A mixed state-control
        constraint's multiplier mu = |dH/du| adds mu dg/dzeta to the co-state's rate."""
        rate = hx(z, u, bus, t, exo, lam)[0]
        if side != 0:
            dlo, dhi = dbounds(z)
            Hu = hu(z, u, bus, t, exo, lam)[0]
            dbrake = brake_du(u, req, regen)[0]
            if dbrake != 0.0:
                # where the brakes take the margin the bus follows the control (d bus/du = d brake/du)
                Hu += dbrake * hbus(z, u, bus, t, exo)[0]
            rate += Hu * (dlo if side < 0 else dhi)
        return rate

    @njit(parallel=True, cache=True)  # found again by the next process (closure cells by fingerprint)
    def rollout(kind, par, z0, U, P_req, P_regen, t, h, exo, zmin, zmax, spacing, lo, hi,
                iters, ref_k, zlo, clamp, out_z, out_u, out_l, out_clamp, out_cost, stop_after, out_first, out_side, out_stop):
        B = par.shape[0]
        n = U.shape[0]
        C = U.shape[1]
        for b in prange(B):
            z = z0
            lam = par[b, 0]
            integ = 0.0
            total = 0.0
            out_z[b, 0] = z
            out_first[b] = n
            out_side[b] = 0
            out_stop[b] = n
            for j in range(n):
                if kind == 0:
                    ld = lam
                    if par.shape[1] > 2 and par[b, 2] > 0:  # i-ECMS with the SOE penalty (4.82)
                        zr = ref_k[j] if par.shape[1] > 6 and par[b, 6] > 0 else par[b, 3]
                        ld = lam * penalty(z, zr, zmin, zmax, par[b, 4], par[b, 5])
                    lc = ld
                elif kind == 1:
                    pen = penalty(z, par[b, 3], zmin, zmax, par[b, 4], par[b, 5]) if par[b, 2] > 0 else 1.0
                    ld = -par[b, 0] * pen * par[b, 6]
                    lc = -par[b, 1] * pen * par[b, 6]
                else:
                    err = z - ref_k[j]
                    if j > 0:
                        integ += err * h[j - 1]
                    lv = par[b, 0] + par[b, 1] * err + par[b, 2] * integ
                    if par[b, 3] > 0:
                        if err > 0:
                            lv = par[b, 4]
                            integ = 0.0
                        else:
                            lv = min(lv, par[b, 4])
                    ld = lv
                    lc = lv
                if check_bounds:
                    lo_i, hi_i = bounds(z)
                else:
                    lo_i = -math.inf
                    hi_i = math.inf
                best = math.inf
                arg = -1
                free_best = math.inf
                free_miss = 0.0
                free_up = False
                least = math.inf
                arg_least = -1
                for m in range(C):
                    H, d, miss, Hf = evaluate(z, U[j, m], ld, lc, lo_i, hi_i, P_req[j], P_regen[j],
                                              t[j], h[j], exo[j], zlo[j + 1], zmax, clamp)
                    if H < best:
                        best = H
                        arg = m
                    if Hf < free_best:
                        free_best = Hf
                        free_miss = miss
                        free_up = z + d > zmax
                    if math.isfinite(Hf):
                        # the fallback: inside [zmin, zmax] first (a reserve above them yields), then
                        # the least miss (misses are below 10 in SOE units)
                        zn = z + d
                        rank = miss + (10.0 if max(zmin - zn, zn - zmax) > 1e-12 else 0.0)
                        if rank < least:
                            least = rank
                            arg_least = m
                # the storage's own limits at this state, exactly (charging at the current limit
                # while braking hard); the grid would miss them by up to a spacing
                u_lim = math.nan
                if check_bounds and arg >= 0:
                    for side in range(2):
                        ul = lo_i if side == 0 else hi_i
                        if ul < lo[j] or ul > hi[j]:
                            continue
                        H, d, miss, Hf = evaluate(z, ul, ld, lc, lo_i, hi_i, P_req[j], P_regen[j],
                                                  t[j], h[j], exo[j], zlo[j + 1], zmax, clamp)
                        if H < best:
                            best = H
                            u_lim = ul
                if arg < 0:
                    # nothing keeps the SOE within bounds: the control that leaves them least
                    uk = U[j, max(arg_least, 0)]
                else:
                    ub = U[j, arg]
                    a = max(lo[j], ub - spacing[j])
                    c_ = min(hi[j], ub + spacing[j])
                    x1 = c_ - GOLDEN * (c_ - a)
                    x2 = a + GOLDEN * (c_ - a)
                    f1 = evaluate(z, x1, ld, lc, lo_i, hi_i, P_req[j], P_regen[j], t[j], h[j],
                                  exo[j], zlo[j + 1], zmax, clamp)[0]
                    f2 = evaluate(z, x2, ld, lc, lo_i, hi_i, P_req[j], P_regen[j], t[j], h[j],
                                  exo[j], zlo[j + 1], zmax, clamp)[0]
                    for _ in range(iters):
                        if f1 < f2:
                            c_ = x2
                            x2 = x1
                            f2 = f1
                            x1 = c_ - GOLDEN * (c_ - a)
                            f1 = evaluate(z, x1, ld, lc, lo_i, hi_i, P_req[j], P_regen[j], t[j],
                                          h[j], exo[j], zlo[j + 1], zmax, clamp)[0]
                        else:
                            a = x1
                            x1 = x2
                            f1 = f2
                            x2 = a + GOLDEN * (c_ - a)
                            f2 = evaluate(z, x2, ld, lc, lo_i, hi_i, P_req[j], P_regen[j], t[j],
                                          h[j], exo[j], zlo[j + 1], zmax, clamp)[0]
                    xm = 0.5 * (a + c_)
                    fm = evaluate(z, xm, ld, lc, lo_i, hi_i, P_req[j], P_regen[j], t[j], h[j],
                                  exo[j], zlo[j + 1], zmax, clamp)[0]
                    uk = xm if fm <= best else (ub if math.isnan(u_lim) else u_lim)
                    if check_bounds:
                        # the search converges onto a storage limit from inside: that is the limit
                        tol_u = 1e-3 * spacing[j] + 1e-3
                        if abs(uk - lo_i) <= tol_u and lo[j] <= lo_i:
                            uk = lo_i
                            u_lim = lo_i
                        elif abs(uk - hi_i) <= tol_u and hi_i <= hi[j]:
                            uk = hi_i
                            u_lim = hi_i
                bus = P_req[j] + brake(uk, P_req[j], P_regen[j])[0]
                d, ck, _f = arc(z, uk, bus, t[j], h[j], exo[j])
                total += ck
                out_clamp[b, j] = free_miss > 1e-12
                if out_clamp[b, j] and out_first[b] == n:
                    out_first[b] = j
                    out_side[b] = 1 if free_up else -1
                out_u[b, j] = uk
                if kind == 0:
                    out_l[b, j] = lam
                    if par[b, 1] > 0:
                        # lambda' = -(H_zeta + [H_u dP_lim/dzeta on a storage limit]) with the step's
                        # control held: trapezoidal over the step (the rate is affine in lambda, so
                        # the implicit end value is explicit); Euler's one-sided rate overshoots
                        # where lambda moves fast (charging at the current limit)
                        side = 0
                        if check_bounds and uk == u_lim:
                            side = -1 if uk == lo_i else 1
                        t1 = t[j] + h[j]
                        z1 = z + d
                        r0 = costate_rate(z, uk, bus, t[j], exo[j], lam, side, P_req[j], P_regen[j])
                        a1 = costate_rate(z1, uk, bus, t1, exo[j], 0.0, side, P_req[j], P_regen[j])
                        b1 = costate_rate(z1, uk, bus, t1, exo[j], 1.0, side, P_req[j], P_regen[j]) - a1
                        lam = (lam - 0.5 * h[j] * (r0 + a1)) / (1.0 + 0.5 * h[j] * b1)
                else:
                    out_l[b, j] = ld if uk >= 0.0 else lc
                    lam = out_l[b, j]
                if stop_after == 2 and out_first[b] < j and not out_clamp[b, j]:
                    # the first stretch on a bound ended at step j - 1: stop at the state leaving it
                    out_stop[b] = j
                    break
                z = z + d
                out_z[b, j + 1] = z
                if stop_after == 1 and out_first[b] == j:
                    out_l[b, j + 1] = lam
                    out_stop[b] = j + 1
                    break
            if out_stop[b] == n:
                out_l[b, n] = lam
            out_cost[b] = total

    return rollout


_ROLLOUTS: dict = {}


def cached_rollout(problem):
    """The compiled rollout of ``problem``'s model, built once per model in the process."""
    from .numeric import compiled_scalar

    f = problem.functions()
    import casadi as ca

    arc = compiled_scalar(f["arc_increment"])
    bounds = compiled_scalar(f["power_bounds"])
    brake = compiled_scalar(f["brake"])
    u, req, regen = ca.SX.sym("P_ress_W"), ca.SX.sym("P_req_W"), ca.SX.sym("P_regen_W")
    brake_du = compiled_scalar(ca.Function("brake_du", [u, req, regen], [ca.jacobian(f["brake"](u, req, regen), u)]))
    hx = compiled_scalar(f["hamiltonian_x"])
    hu = compiled_scalar(f["hamiltonian_u"])
    hbus = compiled_scalar(f["running_cost_bus"])
    z = ca.SX.sym("z")
    lo, hi = f["power_bounds"](z)
    dbounds = compiled_scalar(ca.Function("power_bounds_dzeta", [z], [ca.gradient(lo, z), ca.gradient(hi, z)]))
    key = (arc, bounds, brake, brake_du, hx, hu, hbus, dbounds, bool(problem.soe_dependent_bounds))
    if key not in _ROLLOUTS:
        _ROLLOUTS[key] = make_rollout(*key)
    return _ROLLOUTS[key]
