"""The tabulated path's walk: one backward step searched along each row of candidates, a few
candidates per grid state instead of all of them (numba, cached on disk).

:func:`backward_table_walk` gives the minima of :func:`backward_table` (the full
search) under the certificates its docstring states; the argument is there. What this module
adds is how the walk runs: every array it reads is an argument of one function, read in place
(no helper takes an array: the walk before, in :mod:`hevoc.dp.kernels`, read its arrays through
inlined helpers that did, its optimised code held ~300 calls of numba's reference-counting
runtime, and it copied its fourteen arrays into three each step; this one is 2-3x faster on the
truck's shift), the candidate's totals come from a single place in a small state machine (start,
scan for an admissible candidate, down, up, the band on either side), and the grid states of a
step are cut into blocks, one per thread (:func:`walk_blocks`), each with its own warm start. The
totals are the floats of :func:`hevoc.dp.kernels.table_candidate` and the full search is the same
function told to search every candidate (:func:`backward_table`), so the cost-to-go is the full
search's to the bit (``tests/integration/test_fast_paths.py``) whatever the blocks.
"""

from __future__ import annotations

import math

import numpy as np

from .._numba_cache import njit, prange
from .kernels import (BIG, HALF_BIG, blend, clamped_cell, convex_minorant, convex_runs, grid_cell, soften,
                      table_candidate, table_columns)

__all__ = ["backward_table", "backward_table_walk", "backward_table_chunk", "walk_block", "walk_blocks"]

# the walk's phases on one (state, run)
_START, _SCAN, _DOWN, _UP, _BAND, _BAND_DOWN, _BAND_UP, _DONE = 0, 1, 2, 3, 4, 5, 6, 7


@njit(cache=True)
def walk_block(i0, i1, Vn, Vc, z0, dz, U, C, jm, wm, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds,
               land, lim_u, lim_dm, row_ok, runs, tau_rel, full, out):
    """The walk of :func:`backward_table_walk` on the grid states ``i0 .. i1 - 1`` (their values in
    ``out``), warm-started at each run's first candidate; ``jm``, ``wm``: the candidates' table
    columns (:func:`hevoc.dp.kernels.table_columns`); ``full``: every state searched in full, as
    :func:`backward_table` does (``Vc``, ``row_ok``, ``runs`` unread). Returns the candidates
    evaluated."""
    nz = Vn.size
    M = U.size
    nr = runs.size - 1
    starts = runs[:nr].copy()  # each run's warm start: the previous state's least candidate
    # the totals on Vc and Vn of the candidates evaluated for the current (state, run), under its
    # stamp (the walk down and the band around its end visit some candidates twice)
    FC = np.empty(M)
    FN = np.empty(M)
    stamp = np.full(M, -1, dtype=np.int64)
    seg = np.full(5, -1 if full else 0, dtype=np.int64)  # the extras' segments, from state to state
    # candidates that repeat the last one (the same power and cost: the braking stretch of a step
    # without regeneration is five copies of its top) have its totals, floats that depend on
    # nothing else; the band around a least candidate with copies would evaluate each of them
    same = np.zeros(M, dtype=np.bool_)
    for m in range(1, M):
        same[m] = U[m] == U[m - 1] and C[m] == C[m - 1]
    cur = 0
    evaluated = 0
    u_first = U[0]
    u_last = U[M - 1]
    for i in range(i0, i1):
        z = z0 + i * dz
        best = BIG
        if full or not row_ok[i]:  # searched in full
            for m in range(M):
                tot = table_candidate(Vn, z0, dz, nz, i, z, m, U, C, D, jm, wm, lo_z, hi_z, lo_safe, hi_safe,
                                       check_bounds)
                if tot < best:
                    best = tot
            evaluated += M
        else:
            lo_i = lo_z[i]
            hi_i = hi_z[i]
            lo_s = lo_safe[i]
            hi_s = hi_safe[i]
            for r in range(nr):
                m0 = runs[r]
                m1 = runs[r + 1]
                g = starts[r]
                cur += 1  # a new (state, run): the totals kept from the last one are stale
                fg = BIG
                fng = BIG
                least = BIG
                tau = 0.0
                phase = _START
                m = g
                while phase != _DONE:
                    # the totals of candidate m, kept or computed (the floats of table_candidate on
                    # Vc and on Vn: the arc, its limits and its end state once)
                    if stamp[m] == cur:
                        f = FC[m]
                        fn = FN[m]
                    elif same[m] and stamp[m - 1] == cur:  # a copy of the last candidate: its totals
                        f = FC[m - 1]
                        fn = FN[m - 1]
                        stamp[m] = cur
                        FC[m] = f
                        FN[m] = fn
                    elif m + 1 < M and same[m + 1] and stamp[m + 1] == cur:  # of the next one
                        f = FC[m + 1]
                        fn = FN[m + 1]
                        stamp[m] = cur
                        FC[m] = f
                        FN[m] = fn
                    else:
                        f = BIG
                        fn = BIG
                        cm = C[m]
                        u = U[m]
                        ok = cm < HALF_BIG
                        if ok and check_bounds and (u < lo_i - 1e-6 or u > hi_i + 1e-6):
                            ok = False
                        if ok:
                            # inside the limits of every end state one step can reach: no end-state check
                            safe = lo_s <= u <= hi_s
                            j = jm[m]
                            w = wm[m]
                            a = DT[j, i]
                            dm = a + w * (DT[j + 1, i] - a)
                            if not math.isfinite(dm):
                                ok = False
                            else:
                                zn = z + dm
                                if check_bounds and not safe:  # _outside_end_limits
                                    jn, wn = clamped_cell(z0, dz, nz, zn)
                                    lo_n = lo_z[jn] + wn * (lo_z[jn + 1] - lo_z[jn])
                                    hi_n = hi_z[jn] + wn * (hi_z[jn + 1] - hi_z[jn])
                                    if u < lo_n - 1e-6 or u > hi_n + 1e-6:
                                        ok = False
                                if ok:  # _interp of both rows at zn
                                    jz, wz = grid_cell(z0, dz, nz, zn)
                                    if jz >= 0:
                                        vc = blend(Vc[jz], Vc[jz + 1], wz)
                                        vn = blend(Vn[jz], Vn[jz + 1], wz)
                                        if vc < HALF_BIG:
                                            f = cm + vc
                                        if vn < HALF_BIG:
                                            fn = cm + vn
                        stamp[m] = cur
                        FC[m] = f
                        FN[m] = fn
                        evaluated += 1
                    # what the walk does with them
                    if phase == _START or phase == _SCAN:
                        if f < HALF_BIG:  # the walk's first admissible candidate
                            g = m
                            fg = f
                            fng = fn
                            phase = _DOWN
                        elif phase == _START:  # else the first admissible one of the run
                            phase = _SCAN
                            m = m0
                            continue
                        elif m + 1 < m1:
                            m += 1
                            continue
                        else:  # nothing admissible on this run
                            phase = _DONE
                            continue
                    elif phase == _DOWN:  # down Fc to its least value (convex along the run)
                        if f < fg:
                            g = m
                            fg = f
                            fng = fn
                        else:
                            phase = _UP
                    elif phase == _UP:
                        if f < fg:
                            g = m
                            fg = f
                            fng = fn
                        else:
                            phase = _BAND
                    else:  # outward: every candidate with Fc within the band of the least or of the least Fn
                        if f > least + tau and f > best + tau:
                            if phase == _BAND_DOWN:
                                phase = _BAND_UP
                                m = g
                            else:
                                phase = _DONE
                                continue
                        else:
                            if f < least:
                                least = f
                            if fn < best:
                                best = fn
                    # the next candidate
                    if phase == _DOWN:
                        if g > m0:
                            m = g - 1
                            continue
                        phase = _UP
                    if phase == _UP:
                        if g < m1 - 1:
                            m = g + 1
                            continue
                        phase = _BAND
                    if phase == _BAND:
                        starts[r] = g
                        tau = tau_rel * max(1.0, abs(fg))
                        least = fg
                        if fng < best:
                            best = fng
                        phase = _BAND_DOWN
                        m = g
                    if phase == _BAND_DOWN:
                        if m - 1 >= m0:
                            m -= 1
                            continue
                        phase = _BAND_UP
                        m = g
                    if m + 1 < m1:  # _BAND_UP
                        m += 1
                    else:
                        phase = _DONE
        # the extras: the controls that end exactly on an SOE bound (q = 0: the upper, 1: the lower;
        # holding a full storage while the brakes take the rest of the regeneration, emptying it
        # before a stop: no candidate of the grid does in general, and the cell lost at every such
        # step adds up over a cycle) and the storage's own power limits at this state (q = 2, 3, 4:
        # charging at the current limit while braking hard; between the candidates otherwise, one
        # spacing lost per such step), the parts that do not depend on the step prepared per table
        # (kernels.table_extras_prepare)
        clamped = math.nan  # the last limit clamped into the candidates
        for q in range(5 if check_bounds else 2):
            if q < 2:
                u = land[i, q]
                if not (u == u):  # none
                    continue
                u0 = u
            else:
                u0 = lim_u[i, q - 2]
                u = min(max(u0, u_first), u_last)
                if u != u0 and not full:
                    # clamped onto the first candidate: its own total (its cost, its increment, the
                    # same tests; or BIG), never below the walk's least; onto the power of the last
                    # clamped limit: that one's total again (the full search tries them: the
                    # reference the tests hold the walk to)
                    if u == u_first or u == clamped:
                        continue
                    clamped = u
            if u < u_first or u > u_last:
                continue
            # the candidates' segment of u: stepped from the previous state's (the states of a step
            # read powers that move little from one to the next), by bisection in a full search
            a = seg[q]
            if a < 0:
                a = 0
                b = M - 1
                while b - a > 1:
                    mid = (a + b) // 2
                    if U[mid] <= u:
                        a = mid
                    else:
                        b = mid
            else:
                while a < M - 2 and U[a + 1] <= u:
                    a += 1
                while a > 0 and U[a] > u:
                    a -= 1
                seg[q] = a
            if C[a] >= HALF_BIG or C[a + 1] >= HALF_BIG:
                continue
            gap = U[a + 1] - U[a]
            wc = (u - U[a]) / gap if gap > 0 else 0.0
            cm = C[a] + wc * (C[a + 1] - C[a])
            if q < 2:
                v = Vn[nz - 1] if q == 0 else Vn[0]
            else:
                # the increment: prepared where u is not clamped into the candidates, else the
                # table's at the first or the last candidate (kernels._table_increment: the floats of
                # that candidate's column and weight, read in the transposed table)
                if u == u0:
                    dm = lim_dm[i, q - 2]
                else:
                    mc = 0 if u == u_first else M - 1
                    jt = jm[mc]
                    dm = DT[jt, i] + wm[mc] * (DT[jt + 1, i] - DT[jt, i])
                zn = z0 + i * dz + dm
                if u < lo_z[i] - 1e-6 or u > hi_z[i] + 1e-6:
                    continue
                jn, wn = clamped_cell(z0, dz, nz, zn)
                lo_n = lo_z[jn] + wn * (lo_z[jn + 1] - lo_z[jn])
                hi_n = hi_z[jn] + wn * (hi_z[jn + 1] - hi_z[jn])
                if u < lo_n - 1e-6 or u > hi_n + 1e-6:
                    continue
                jz, wz = grid_cell(z0, dz, nz, zn)
                if jz < 0:
                    continue
                v = blend(Vn[jz], Vn[jz + 1], wz)
            if v >= HALF_BIG:
                continue
            if cm + v < best:
                best = cm + v
        out[i] = best
    return evaluated


@njit(cache=True, parallel=True)
def _walk_parallel(edges, Vn, Vc, z0, dz, U, C, jm, wm, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds,
                   land, lim_u, lim_dm, row_ok, runs, tau_rel, full, out):
    """:func:`walk_block` on the blocks ``edges[b] .. edges[b + 1] - 1``, one per thread."""
    nb = edges.size - 1
    counts = np.zeros(nb, dtype=np.int64)
    for b in prange(nb):
        counts[b] = walk_block(edges[b], edges[b + 1], Vn, Vc, z0, dz, U, C, jm, wm, D, DT, P0, dP, lo_z, hi_z,
                               lo_safe, hi_safe, check_bounds, land, lim_u, lim_dm, row_ok, runs, tau_rel, full, out)
    return counts.sum()


@njit(cache=True)
def walk_blocks(nz, blocks):
    """The edges of ``blocks`` blocks of about equal size over ``nz`` grid states (int64,
    ``blocks + 1`` entries from 0 to ``nz``)."""
    edges = np.empty(blocks + 1, dtype=np.int64)
    for b in range(blocks + 1):
        edges[b] = (b * nz) // blocks
    return edges


@njit(cache=True)
def backward_table_walk(Vn, Vc, z0, dz, U, C, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land,
                        lim_u, lim_dm, row_ok, runs, tau_rel, out, blocks=1):
    """:func:`backward_table` by a walk along each row: the same minima, a few
    candidates per row.

    Preconditions (the caller's certificate, :meth:`hevoc.dp.arcs.TabulatedArcs.backward_step`): the
    candidates ``U`` do not decrease; ``runs`` (starts, then ``U.size``) splits them into runs
    along which the costs ``C`` are finite and convex in the power (a candidate of infinite cost is
    a run of its own); ``Vc`` (:func:`hevoc.dp.kernels.convex_minorant`) is convex, does not
    increase and lies below ``Vn``; ``row_ok[i]``: the finite part of the table's row ``i`` is
    contiguous, decreasing and concave in the power. Then from state ``i`` the total on ``Vc``,
    ``Fc(u) = C(u) + Vc(z_i + D_i(u))``, is convex in ``u`` along a run (a convex non-increasing
    function of a concave one, plus a convex one) on the candidates it admits, which form an
    interval (the end state decreases with ``u``; the storage's limits are monotone in the SOE:
    ``ProblemStructure.limits_bind_at_step_ends``). On each run the walk starts at the previous
    row's least candidate (it moves by a candidate or two per row) and goes down ``Fc`` to its
    least value; then outward both ways it evaluates the total on ``Vn``, ``Fn >= Fc``, at every
    candidate whose ``Fc`` is within ``tau = tau_rel max(1, |Fc|)`` of the least or of the least
    ``Fn`` found so far (``tau``: far above the rounding of one total). Every candidate left out has
    ``Fc``, hence ``Fn``, above that least ``Fn`` (``Fc`` grows away from its minimum), so the
    row's minimum is the full search's. Rows that are not ``row_ok`` are searched in full; the
    extras (bound landings, the storage's limits) are added as the full search adds them.

    ``blocks`` > 1: the states cut into that many blocks (:func:`walk_blocks`) walked in parallel
    (numba's threads; each block warm-starts at its first state), the same values. Returns the
    candidates evaluated."""
    return _blocks(Vn, Vc, z0, dz, U, C, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land, lim_u,
                   lim_dm, row_ok, runs, tau_rel, False, out, blocks)


@njit(cache=True)
def backward_table(Vn, z0, dz, U, C, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land, lim_u, lim_dm,
                   out, blocks=1):
    """One backward step with state-dependent SOE increments read from a table, every candidate
    of every state searched (the definition the walk keeps to).

    ``D[i, j]``: the SOE increment of the arc from grid state ``i`` under the storage power
    ``P0 + j dP`` (one uniform-step RK4 arc of the model, the same for every step: the increment
    depends on the state and the power only), ``DT`` its transpose; linear interpolation in the
    power. ``C``: the arc costs of the candidates ``U`` (independent of the state). ``lo_z``,
    ``hi_z``: the storage power limits at the grid states, interpolated at the arc's end state;
    ``lo_safe``, ``hi_safe`` (:func:`hevoc.dp.kernels.safe_limits`): the limits that hold at every
    end state reachable in one step; ``land``, ``lim_u``, ``lim_dm``: the extras' parts prepared per
    table (:func:`hevoc.dp.kernels.table_extras_prepare`), tried beside the candidates: the controls
    that end exactly on an SOE bound and the storage's own power limits. ``blocks``: the states
    cut into blocks walked in parallel, as :func:`backward_table_walk`.
    """
    none = np.empty(0, dtype=np.int64)
    return _blocks(Vn, Vn, z0, dz, U, C, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land, lim_u,
                   lim_dm, np.zeros(1, dtype=np.bool_), none, 0.0, True, out, blocks)


@njit(cache=True)
def _blocks(Vn, Vc, z0, dz, U, C, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land, lim_u, lim_dm,
            row_ok, runs, tau_rel, full, out, blocks):
    """:func:`walk_block` over every state, in ``blocks`` blocks (in parallel where > 1)."""
    M = U.size
    jm = np.empty(M, dtype=np.int64)
    wm = np.empty(M)
    table_columns(U, P0, dP, D.shape[1], jm, wm)
    if blocks <= 1:
        return walk_block(0, Vn.size, Vn, Vc, z0, dz, U, C, jm, wm, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe,
                          check_bounds, land, lim_u, lim_dm, row_ok, runs, tau_rel, full, out)
    return _walk_parallel(walk_blocks(Vn.size, blocks), Vn, Vc, z0, dz, U, C, jm, wm, D, DT, P0, dP, lo_z, hi_z,
                          lo_safe, hi_safe, check_bounds, land, lim_u, lim_dm, row_ok, runs, tau_rel, full, out)

@njit(cache=True)
def backward_table_chunk(V, soft, nodes, z0, dz, c0, k0, k1, U, C, Vc, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe,
                         check_bounds, land, lim_u, lim_dm, row_ok, walk, walk_tol, slope_tol, max_runs, tau_rel,
                         counts, blocks=1):
    """The tabulated path's backward steps ``k1 - 1`` down to ``k0`` on the grid ``nodes`` (``z0 + i
    dz``) in one call (no Python between the steps), each as :meth:`hevoc.dp.arcs.TabulatedArcs.backward_step` and
    :meth:`hevoc.dp.grid.Grid.soften` make it, the same floats: ``V[k]`` from ``V[k + 1]`` by
    :func:`backward_table_walk` where ``walk`` and the step's certificates hold (its candidates in at
    most ``max_runs`` convex runs, :func:`hevoc.dp.kernels.convex_runs`; ``V[k + 1]`` non-increasing on
    one interval of feasible nodes, :func:`hevoc.dp.kernels.convex_minorant`), else by
    :func:`backward_table`; then softened (:func:`hevoc.dp.kernels.soften`, the mask in
    ``soft[k]``). ``U``, ``C``: the chunk's candidates and costs, row ``k - c0`` for step ``k``.
    ``counts`` (int64) adds the steps, the walking steps and the candidates the walks evaluated;
    ``blocks``: the walk's blocks of states (:func:`backward_table_walk`)."""
    M = U.shape[1]
    runs = np.empty(M + 1, dtype=np.int64)
    out = np.empty(V.shape[1])
    for k in range(k1 - 1, k0 - 1, -1):
        j = k - c0
        Uk = U[j]
        Ck = C[j]
        Vn = V[k + 1]
        counts[0] += 1
        n = convex_runs(Uk, Ck, slope_tol, HALF_BIG, runs) if walk else 0
        if walk and n - 1 <= max_runs and convex_minorant(Vn, walk_tol, Vc):
            counts[2] += backward_table_walk(Vn, Vc, z0, dz, Uk, Ck, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe,
                                             check_bounds, land, lim_u, lim_dm, row_ok, runs[:n], tau_rel, out, blocks)
            counts[1] += 1
        else:
            backward_table(Vn, z0, dz, Uk, Ck, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land, lim_u,
                           lim_dm, out, blocks)
        V[k] = out
        soften(V[k], nodes, soft[k])
