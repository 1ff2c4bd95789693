"""The compiled forward pass of the tabulated path as it was at 3659687 (hevoc/dp/kernels.py), kept
as the reference tests/integration/test_fast_paths.py holds the faster one to, to the bit: since
then the forward pass takes the increments of the first, the last and the chosen candidate from
the four-lane map instead of the scalar arc, and its landing bisection skips the arc where the
midpoint rounds to an end of the bracket."""

import math

import numpy as np

from hevoc._numba_cache import njit
from hevoc.dp.kernels import BIG, HALF_BIG, blend, grid_cell


@njit(cache=True, inline="always")
def _interp(V, z0, dz, nz, z):
    """hevoc.dp.kernels' interpolation of the grid values at the time of this copy."""
    j, w = grid_cell(z0, dz, nz, z)
    if j < 0:
        return BIG
    return blend(V[j], V[j + 1], w)


def make_forward_before(arc, arc_map, bounds, brake, check_bounds: bool, extras: bool):
    """A compiled forward pass for state-dependent arcs: from the actual (off-grid) state, each
    step evaluates its candidates with the model, chooses against the stored cost-to-go, refines
    between the neighbours of the choice (``R`` points), with ``extras`` tries the storage's own
    limits and the controls that land on an SOE bound, and integrates the chosen arc.

    ``arc_map``: the arc's increment and cost (outputs 0 and 1 of ``arc_increment``,
    :func:`hevoc.numeric.compiled_map`), with which the candidates and the refinement's points are
    evaluated four at a time: the floats of ``arc``, which the sequential parts (the limits' and
    the landings' searches, the chosen arc) call.

    The choice minimises what the backward step minimised (4.69)-(4.70): the arc cost plus the
    cost-to-go read by the same linear interpolation (:func:`_interp`), among controls within the
    storage limits of the start and the end state. ``extras`` only where the backward step offers
    those controls too (:func:`backward_table`).

    ``brake(u, P_req, P_regen) -> (P_brake,)``: the problem's friction-brake rule (the CasADi
    ``brake`` Function, :meth:`hevoc.Problem.brake_W`, compiled by
    :func:`hevoc.numeric.compiled_scalar`); the arc of ``u`` sees ``bus = P_req + P_brake``.
    Returns the first step with no feasible candidate, or -1.
    """

    @njit(inline="always")
    def increment(z, u, req, regen, t, h, exo):
        """The arc (d, c) of control u at state z, with the step's brake rule."""
        bus = req + brake(u, req, regen)[0]
        d, c, _f = arc(z, u, bus, t, h, exo)
        return d, c

    @njit(inline="always")
    def judge(Vn, z0, dz, nz, z, u, d, c, lo_i, hi_i, zmin, zmax, snap):
        """:func:`candidate` of control ``u`` whose arc ``(d, c)`` is given."""
        if not (math.isfinite(d) and math.isfinite(c)):
            return BIG, 1, -math.inf, math.inf
        zn = min(max(z + d, zmin), zmax)
        lo_n = -math.inf
        hi_n = math.inf
        if check_bounds:
            lo_n, hi_n = bounds(zn)
            if u < max(lo_i, lo_n) - 1e-6 or u > min(hi_i, hi_n) + 1e-6:
                return BIG, 2, lo_n, hi_n
        v = _interp(Vn, z0, dz, nz, zn if snap else z + d)
        if v >= HALF_BIG:
            return BIG, 3, lo_n, hi_n
        return c + v, 0, lo_n, hi_n

    @njit(inline="always")
    def candidate(Vn, z0, dz, nz, z, u, lo_i, hi_i, req, regen, t, h, exo, zmin, zmax, snap):
        """(arc cost + cost-to-go, status, lo_n, hi_n) of control u from z: status 0 feasible,
        1 arc not finite, 2 outside the storage limits of the start or end state (lo_n, hi_n: the
        end state's), 3 infeasible cost-to-go. ``snap``: read the cost-to-go at the end state
        clipped into the bounds (a control that lands on a bound)."""
        d, c = increment(z, u, req, regen, t, h, exo)
        return judge(Vn, z0, dz, nz, z, u, d, c, lo_i, hi_i, zmin, zmax, snap)

    @njit(inline="always")
    def arcs_at(X, O, z, U, n, req, regen, t, h, exo):
        """The arcs ``(d, c)`` of the ``n`` controls ``U`` from ``z`` in ``O[0]``, ``O[1]`` (the inputs
        in ``X``: state, control, bus power with the step's brake rule, time, step)."""
        for m in range(n):
            u = U[m]
            X[0, m] = z
            X[1, m] = u
            X[2, m] = req + brake(u, req, regen)[0]
            X[3, m] = t
            X[4, m] = h
        arc_map(X, exo, O, n)

    @njit(cache=True)
    def forward(V, k0, z0, dz, zeta_start, U, P_req, P_regen, t, h, exo, R, zmin, zmax, out_u, out_z):
        nz = V.shape[1]
        z = zeta_start
        M = U.shape[1]
        X = np.empty((5, max(M, R)))
        O = np.empty((2, max(M, R)))
        Ur = np.empty(R)
        for j in range(U.shape[0]):
            Vn = V[k0 + j + 1]
            req, regen, tj, hj, ex = P_req[j], P_regen[j], t[j], h[j], exo[j]
            lo_i = -math.inf
            hi_i = math.inf
            if check_bounds:
                lo_i, hi_i = bounds(z)
            best = BIG
            arg = -1
            arcs_at(X, O, z, U[j], M, req, regen, tj, hj, ex)
            for m in range(M):
                tot, st, _l, _h = judge(Vn, z0, dz, nz, z, U[j, m], O[0, m], O[1, m], lo_i, hi_i, zmin, zmax, False)
                if st == 0 and tot < best:
                    best = tot
                    arg = m
            if arg < 0:
                return k0 + j
            ua = U[j, max(arg - 1, 0)]
            ub = U[j, min(arg + 1, M - 1)]
            uk = U[j, arg]
            for r in range(R):
                Ur[r] = ua + (ub - ua) * r / (R - 1)
            arcs_at(X, O, z, Ur, R, req, regen, tj, hj, ex)
            for r in range(R):
                u = Ur[r]
                tot, st, _l, _h = judge(Vn, z0, dz, nz, z, u, O[0, r], O[1, r], lo_i, hi_i, zmin, zmax, False)
                if st == 0 and tot < best:
                    best = tot
                    uk = u
            # the storage's power limits at this state (see backward_table); where the end state's
            # limit binds, move to it and try again
            if check_bounds and extras:
                for u0 in (lo_i, hi_i):
                    u = min(max(u0, U[j, 0]), U[j, M - 1])
                    for _it in range(3):
                        tot, st, lo_n, hi_n = candidate(Vn, z0, dz, nz, z, u, lo_i, hi_i, req, regen, tj, hj, ex, zmin, zmax, False)
                        if st != 2:
                            if st == 0 and tot < best:
                                best = tot
                                uk = u
                            break
                        u = min(max(min(max(u, max(lo_i, lo_n)), min(hi_i, hi_n)), U[j, 0]), U[j, M - 1])
            # the controls that end exactly on an SOE bound (see backward_table), by bisection
            for side in range(2 if extras else 0):
                target = zmax if side == 0 else zmin
                ua = U[j, 0]
                ub = U[j, M - 1]
                fa = z + increment(z, ua, req, regen, tj, hj, ex)[0] - target
                fb = z + increment(z, ub, req, regen, tj, hj, ex)[0] - target
                if not (fa >= 0.0 >= fb):
                    continue
                for _ in range(60):
                    um = 0.5 * (ua + ub)
                    if z + increment(z, um, req, regen, tj, hj, ex)[0] - target >= 0.0:
                        ua = um
                    else:
                        ub = um
                u = ua if side == 0 else ub  # the side that stays within the bound
                tot, st, _l, _h = candidate(Vn, z0, dz, nz, z, u, lo_i, hi_i, req, regen, tj, hj, ex, zmin, zmax, True)
                if st == 0 and tot < best:
                    best = tot
                    uk = u
            z = z + increment(z, uk, req, regen, tj, hj, ex)[0]
            out_u[j] = uk
            out_z[j] = z
        return -1

    return forward
