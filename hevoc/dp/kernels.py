"""Compiled inner loops of the dynamic programme (numba, cached on disk).

These loops only interpolate and compare numbers: every model quantity they see (SOE
increments, arc costs) comes from the problem's CasADi Functions, evaluated by the arc
evaluators of :mod:`hevoc.dp.arcs`. ``BIG`` marks an infeasible state or arc; a value
``>= BIG / 2`` is infeasible wherever it appears.
"""

from __future__ import annotations

import math

import numpy as np
from .._numba_cache import njit, prange

BIG = 1e30
HALF_BIG = 0.5e30


@njit(cache=True, inline="always")
def _grid_cell(z0, dz, nz, z):
    """The cell ``j`` of the grid ``z0 + i dz`` (``nz`` nodes) holding ``z`` and the weight ``w`` of
    its upper node; ``j = -1`` outside the grid (1e-9 cells of slack). Scalars only: the inlined
    kernels that call it count no array references."""
    x = (z - z0) / dz
    if x < -1e-9 or x > nz - 1 + 1e-9:
        return -1, 0.0
    j = int(math.floor(x))
    if j < 0:
        j = 0
    if j > nz - 2:
        j = nz - 2
    w = x - j
    if w < 0.0:
        w = 0.0
    if w > 1.0:
        w = 1.0
    return j, w


@njit(cache=True, inline="always")
def _clamped_cell(z0, dz, nz, z):
    """As :func:`_grid_cell` with ``z`` clamped to the grid (the storage's limits at an end state)."""
    xn = (min(max(z, z0), z0 + (nz - 1) * dz) - z0) / dz
    jn = int(math.floor(xn))
    if jn > nz - 2:
        jn = nz - 2
    return jn, xn - jn


@njit(cache=True, inline="always")
def _blend(a, b, w):
    """The tail of :func:`_interp` for the neighbours ``a``, ``b`` at weight ``w`` in [0, 1]."""
    if w <= 1e-12:
        return a
    if w >= 1.0 - 1e-12:
        return b
    if a >= HALF_BIG or b >= HALF_BIG:
        return BIG
    return (1.0 - w) * a + w * b


@njit(cache=True, inline="always")
def _interp(V, z0, dz, nz, z):
    """Linear interpolation of the grid values V at z; BIG outside the grid or next to an
    infeasible node (conservative: an arc is feasible only if both neighbours are)."""
    j, w = _grid_cell(z0, dz, nz, z)
    if j < 0:
        return BIG
    return _blend(V[j], V[j + 1], w)


@njit(cache=True, parallel=True)
def backward_separable(Vn, z0, dz, d, c, out):
    """One backward step when the arcs do not depend on the state.

    ``out[i] = min_m c[m] + V(z_i + d[m])``; ``d``, ``c``: (M,) SOE increments and arc costs
    (``c >= BIG/2``: infeasible control). The offset ``d[m] / dz`` in cells is the same for
    every state, so its integer part and interpolation weight are computed once per control.
    """
    nz = Vn.size
    M = d.size
    jm = np.empty(M, dtype=np.int64)
    wm = np.empty(M)
    for m in range(M):
        e = d[m] / dz
        f = math.floor(e)
        w = e - f
        if w > 1.0 - 1e-9:  # snap near-integer offsets (rounding of d / dz)
            f += 1.0
            w = 0.0
        elif w < 1e-9:
            w = 0.0
        jm[m] = int(f)
        wm[m] = w
    for i in prange(nz):
        best = BIG
        for m in range(M):
            cm = c[m]
            if cm >= HALF_BIG:
                continue
            j = i + jm[m]
            w = wm[m]
            if j < 0 or j > nz - 1 or (w > 0.0 and j > nz - 2):
                continue
            a = Vn[j]
            if w > 0.0:
                b = Vn[j + 1]
                if a >= HALF_BIG or b >= HALF_BIG:
                    continue
                v = a + w * (b - a)
            else:
                if a >= HALF_BIG:
                    continue
                v = a
            tot = cm + v
            if tot < best:
                best = tot
        out[i] = best


@njit(cache=True, parallel=True)
def backward_general(Vn, z0, dz, d, c, out):
    """One backward step with state-dependent arcs: ``d``, ``c`` of shape (nz, M)."""
    nz = Vn.size
    M = d.shape[1]
    for i in prange(nz):
        z = z0 + i * dz
        best = BIG
        for m in range(M):
            cm = c[i, m]
            if cm >= HALF_BIG:
                continue
            v = _interp(Vn, z0, dz, nz, z + d[i, m])
            if v >= HALF_BIG:
                continue
            tot = cm + v
            if tot < best:
                best = tot
        out[i] = best


@njit(cache=True)
def choose(Vn, z0, dz, z, d, c):
    """Index of the best of the candidate arcs (d, c) from the state z, and its total cost
    (-1 and BIG if none is feasible)."""
    nz = Vn.size
    best = BIG
    arg = -1
    for m in range(d.size):
        if c[m] >= HALF_BIG:
            continue
        v = _interp(Vn, z0, dz, nz, z + d[m])
        if v >= HALF_BIG:
            continue
        tot = c[m] + v
        if tot < best:
            best = tot
            arg = m
    return arg, best


@njit(cache=True)
def forward_separable(V, k0, z0, dz, zeta, d, c, out_m, out_z):
    """Sequential forward choice over the steps ``k0 .. k0 + len(d) - 1`` from the state ``zeta``.

    ``V``: (N + 1, nz) cost-to-go; ``d``, ``c``: (steps, M) candidate arcs. Writes the chosen
    candidate of each step and the states after it; returns the first step with no feasible
    candidate, or -1.
    """
    z = zeta
    for j in range(d.shape[0]):
        arg, best = choose(V[k0 + j + 1], z0, dz, z, d[j], c[j])
        if arg < 0:
            return k0 + j
        out_m[j] = arg
        z = z + d[j, arg]
        out_z[j] = z
    return -1


@njit(cache=True)
def value_at(V, z0, dz, z):
    """The interpolated cost-to-go at z (BIG if infeasible)."""
    return _interp(V, z0, dz, V.size, z)


def warm_up() -> None:
    """Compile (or load from the disk cache) every kernel once."""
    V = np.zeros(3)
    d = np.zeros(2)
    c = np.zeros(2)
    out = np.zeros(3)
    backward_separable(V, 0.0, 1.0, d, c, out)
    backward_general(V, 0.0, 1.0, np.zeros((3, 2)), np.zeros((3, 2)), out)
    choose(V, 0.0, 1.0, 0.5, d, c)
    value_at(V, 0.0, 1.0, 0.5)
    forward_separable(np.zeros((2, 3)), 0, 0.0, 1.0, 0.5, np.zeros((1, 2)), np.zeros((1, 2)),
                      np.zeros(1, dtype=np.int64), np.zeros(1))


def make_general_backward(arc, bounds, check_bounds: bool):
    """A compiled backward step for state-dependent arcs: ``arc(z, u, bus, t, h, exo) ->
    (d, c, fuel)`` and ``bounds(z) -> (P_min, P_max)`` are the problem's CasADi Functions
    compiled by :func:`hevoc.numeric.compiled_scalar`; the arcs are evaluated inside the loop
    (no (grid x controls) arrays)."""

    @njit(parallel=True, cache=True)  # found again by the next process (closure cells by fingerprint)
    def step(Vn, z0, dz, U, BUS, t, h, exo, out):
        nz = Vn.size
        M = U.size
        for i in prange(nz):
            z = z0 + i * dz
            if check_bounds:
                lo_i, hi_i = bounds(z)
            best = BIG
            for m in range(M):
                u = U[m]
                d, c, _f = arc(z, u, BUS[m], t, h, exo)
                if not (math.isfinite(d) and math.isfinite(c)):
                    continue
                if check_bounds:
                    lo_n, hi_n = bounds(min(max(z + d, z0), z0 + (nz - 1) * dz))
                    if u < max(lo_i, lo_n) - 1e-6 or u > min(hi_i, hi_n) + 1e-6:
                        continue
                v = _interp(Vn, z0, dz, nz, z + d)
                if v >= HALF_BIG:
                    continue
                tot = c + v
                if tot < best:
                    best = tot
            out[i] = best

    return step


@njit(cache=True, inline="always")
def _segment(U, u):
    """Index m of the segment [U[m], U[m + 1]] of the sorted array U that holds u."""
    a = 0
    b = U.size - 1
    while b - a > 1:
        mid = (a + b) // 2
        if U[mid] <= u:
            a = mid
        else:
            b = mid
    return a


@njit(cache=True, inline="always")
def _outside_end_limits(z0, dz, nz, zn, u, lo_z, hi_z):
    """Whether the storage power ``u`` lies outside the limits at the end state ``zn`` (the limits
    interpolated on the grid, ``zn`` clamped to it; 1e-6 W of slack as at the start state)."""
    jn, wn = _clamped_cell(z0, dz, nz, zn)
    lo_n = lo_z[jn] + wn * (lo_z[jn + 1] - lo_z[jn])
    hi_n = hi_z[jn] + wn * (hi_z[jn + 1] - hi_z[jn])
    return u < lo_n - 1e-6 or u > hi_n + 1e-6


@njit(cache=True, inline="always")
def _table_total(Vn, z0, dz, nz, i, u, U, C, D, P0, dP, lo_z, hi_z, check_bounds):
    """Total cost (arc + interpolated cost-to-go) of power ``u`` from grid state ``i`` on the
    tabulated path, with the arc cost interpolated between the candidates; BIG if infeasible."""
    M = U.size
    if u < U[0] or u > U[M - 1]:
        return BIG
    m = _segment(U, u)
    if C[m] >= HALF_BIG or C[m + 1] >= HALF_BIG:
        return BIG
    return _table_total_dm(Vn, z0, dz, nz, i, u, m, U, C, _table_increment(D, i, u, P0, dP), lo_z, hi_z,
                           check_bounds)


@njit(cache=True, inline="always")
def _table_increment(D, i, u, P0, dP):
    """The SOE increment from grid state ``i`` under power ``u``: the table's row ``i`` interpolated
    linearly in the power."""
    nP = D.shape[1]
    x = (u - P0) / dP
    j = int(math.floor(x))
    if j < 0:
        j = 0
    if j > nP - 2:
        j = nP - 2
    w = x - j
    return D[i, j] + w * (D[i, j + 1] - D[i, j])


@njit(cache=True, inline="always")
def _table_total_dm(Vn, z0, dz, nz, i, u, m, U, C, dm, lo_z, hi_z, check_bounds):
    """:func:`_table_total` of power ``u`` in the candidates' segment ``m`` with its SOE increment
    ``dm`` given."""
    gap = U[m + 1] - U[m]
    wc = (u - U[m]) / gap if gap > 0 else 0.0
    cm = C[m] + wc * (C[m + 1] - C[m])
    zn = z0 + i * dz + dm
    if check_bounds:
        if u < lo_z[i] - 1e-6 or u > hi_z[i] + 1e-6:
            return BIG
        if _outside_end_limits(z0, dz, nz, zn, u, lo_z, hi_z):
            return BIG
    v = _interp(Vn, z0, dz, nz, zn)
    if v >= HALF_BIG:
        return BIG
    return cm + v


@njit(cache=True, inline="always")
def _table_candidate(Vn, z0, dz, nz, i, z, m, U, C, D, jm, wm, lo_z, hi_z, lo_safe, hi_safe, check_bounds):
    """The total (arc cost + interpolated cost-to-go) of candidate ``m`` from grid state ``i`` (at
    ``z``) on the tabulated path, BIG if infeasible; ``jm``, ``wm``: the candidates' table column
    and weight (:func:`table_columns`)."""
    cm = C[m]
    if cm >= HALF_BIG:
        return BIG
    u = U[m]
    if check_bounds and (u < lo_z[i] - 1e-6 or u > hi_z[i] + 1e-6):
        return BIG
    # inside the limits of every end state one step can reach: no end-state check needed
    safe = lo_safe[i] <= u <= hi_safe[i]
    j = jm[m]
    w = wm[m]
    a = D[i, j]
    dm = a + w * (D[i, j + 1] - a)
    if not math.isfinite(dm):
        return BIG
    zn = z + dm
    if check_bounds and not safe:
        if _outside_end_limits(z0, dz, nz, zn, u, lo_z, hi_z):
            return BIG
    v = _interp(Vn, z0, dz, nz, zn)
    if v >= HALF_BIG:
        return BIG
    return cm + v


@njit(cache=True)
def table_columns(U, P0, dP, nP, jm, wm):
    """Each candidate's column ``j`` of the increment table and its weight ``w`` (``U = P0 + (j + w) dP``),
    the same for every grid state."""
    for m in range(U.size):
        x = (U[m] - P0) / dP
        j = int(math.floor(x))
        if j < 0:
            j = 0
        if j > nP - 2:
            j = nP - 2
        jm[m] = j
        wm[m] = x - j


@njit(cache=True)
def table_extras_prepare(D, z0, dz, P0, dP, lo_z, hi_z, check_bounds, land, lim_u, lim_dm):
    """The parts of every step's extras (:func:`_table_extras`) that do not depend on the step, once
    per table: ``land[i, side]``, the power whose increment from grid state ``i`` ends exactly on the
    upper (side 0) or the lower (side 1) SOE bound (inverted on the table's row by bisection), NaN
    where no power of the table does or where it leaves the storage's limits at either end;
    ``lim_u[i]``, the storage's own limits tried (``lo``, ``hi``, ``hi - 1e-3 (hi - lo)`` at the
    state), and ``lim_dm[i]`` the table's increment at each (with ``check_bounds``). The same floats
    a step computes from the row: a step then reads them instead of searching a row of the table
    (a 19 MB table: two bisections of cache misses per state and step)."""
    nz = D.shape[0]
    nP = D.shape[1]
    for i in range(nz):
        z = z0 + i * dz
        row = D[i]
        for side in range(2):
            land[i, side] = math.nan
            target = z0 + (nz - 1) * dz if side == 0 else z0
            need = target - z
            # D decreases with the power: find j with row[j] >= need >= row[j + 1]
            if not (row[0] >= need >= row[nP - 1]):
                continue
            a_ = 0
            b_ = nP - 1
            while b_ - a_ > 1:
                mid = (a_ + b_) // 2
                if row[mid] >= need:
                    a_ = mid
                else:
                    b_ = mid
            span = row[a_] - row[b_]
            w = (row[a_] - need) / span if span > 0 else 0.0
            u = P0 + (a_ + w) * dP
            if check_bounds:
                if u < max(lo_z[i], lo_z[nz - 1 if side == 0 else 0]) - 1e-6:
                    continue
                if u > min(hi_z[i], hi_z[nz - 1 if side == 0 else 0]) + 1e-6:
                    continue
            land[i, side] = u
        if check_bounds:
            lim_u[i, 0] = lo_z[i]
            lim_u[i, 1] = hi_z[i]
            lim_u[i, 2] = hi_z[i] - 1e-3 * (hi_z[i] - lo_z[i])
            for q in range(3):
                lim_dm[i, q] = _table_increment(D, i, lim_u[i, q], P0, dP)


#: rows of the walk's per-state array ``S`` (one value per grid state each): the cost-to-go's
#: convex minorant and the cost-to-go, the storage's limits at the states, the limits safe for every
#: end state of a step (the walk's candidates read every array through ``S``, ``Q`` and the table:
#: numba counts a reference per array argument of an inlined helper, two atomic operations per
#: array and call, which took a third of the walk's time with fourteen arrays)
_S_VC, _S_VN, _S_LO, _S_HI, _S_LO_SAFE, _S_HI_SAFE = 0, 1, 2, 3, 4, 5
#: rows of the walk's per-candidate array ``Q`` (one value per candidate each): power, arc cost,
#: table column (an integer held as a float) and weight, the totals kept on ``Vc`` and ``Vn`` and
#: the stamp of the (state, run) they were computed for
_Q_U, _Q_C, _Q_J, _Q_W, _Q_KEPT_C, _Q_KEPT_N, _Q_STAMP = 0, 1, 2, 3, 4, 5, 6


@njit(cache=True, inline="always")
def _segment_row(A, r, n, u):
    """:func:`_segment` on the first ``n`` entries of row ``r`` of ``A``."""
    a = 0
    b = n - 1
    while b - a > 1:
        mid = (a + b) // 2
        if A[r, mid] <= u:
            a = mid
        else:
            b = mid
    return a


@njit(cache=True, inline="always")
def _segment_near(A, r, n, u, seg, q):
    """:func:`_segment_row` of ``u`` (``A[r, 0] <= u <= A[r, n - 1]``), ``min(the last index with
    A[r, a] <= u, n - 2)``, found by stepping from the previous answer ``seg[q]`` (the states
    of a step read powers that move little from one to the next) and kept there; by bisection where
    ``seg[q] < 0`` (no previous answer)."""
    a = seg[q]
    if a < 0:
        a = _segment_row(A, r, n, u)
    else:
        while a < n - 2 and A[r, a + 1] <= u:
            a += 1
        while a > 0 and A[r, a] > u:
            a -= 1
        seg[q] = a
    return a


@njit(cache=True, inline="always")
def _total_rows(S, Q, z0, dz, nz, i, u, m, dm, check_bounds):
    """:func:`_table_total_dm` on the rows of ``S`` (the cost-to-go ``Vn``, the limits) and ``Q``
    (the candidates and their costs): :func:`_outside_end_limits` and :func:`_interp` on those rows, their cell
    arithmetic by the scalar helpers :func:`_clamped_cell` and :func:`_grid_cell`."""
    gap = Q[_Q_U, m + 1] - Q[_Q_U, m]
    wc = (u - Q[_Q_U, m]) / gap if gap > 0 else 0.0
    cm = Q[_Q_C, m] + wc * (Q[_Q_C, m + 1] - Q[_Q_C, m])
    zn = z0 + i * dz + dm
    if check_bounds:
        if u < S[_S_LO, i] - 1e-6 or u > S[_S_HI, i] + 1e-6:
            return BIG
        jn, wn = _clamped_cell(z0, dz, nz, zn)
        lo_n = S[_S_LO, jn] + wn * (S[_S_LO, jn + 1] - S[_S_LO, jn])
        hi_n = S[_S_HI, jn] + wn * (S[_S_HI, jn + 1] - S[_S_HI, jn])
        if u < lo_n - 1e-6 or u > hi_n + 1e-6:
            return BIG
    j, w = _grid_cell(z0, dz, nz, zn)
    if j < 0:
        return BIG
    v = _blend(S[_S_VN, j], S[_S_VN, j + 1], w)
    if v >= HALF_BIG:
        return BIG
    return cm + v


#: columns of the extras' prepared parts ``X`` (:func:`table_extras_prepare`, one row per grid state):
#: the landings on the upper and the lower SOE bound, the three storage limits tried, their increments
_X_LAND, _X_LIM_U, _X_LIM_DM = 0, 2, 5


@njit(cache=True)
def _extras_rows(land, lim_u, lim_dm):
    """The extras' prepared parts as one array ``X`` (grid states x 8, columns ``_X_*``)."""
    X = np.empty((land.shape[0], 8))
    X[:, _X_LAND:_X_LAND + 2] = land
    X[:, _X_LIM_U:_X_LIM_U + 3] = lim_u
    X[:, _X_LIM_DM:_X_LIM_DM + 3] = lim_dm
    return X


@njit(cache=True, inline="always")
def _table_extras(S, Q, X, D, z0, dz, nz, i, best, M, P0, dP, check_bounds, seg):
    """``best`` lowered by the controls of state ``i`` that end exactly on an SOE bound and by the
    storage's own power limits (the extra candidates of :func:`backward_table`), on the rows of ``S``
    (``Vn``, the limits) and ``Q`` (the ``M`` candidates and costs); their step-independent parts in
    ``X`` (:func:`table_extras_prepare`). ``seg``: the candidates' segments of the five powers at the
    previous state (:func:`_segment_near`; -1: none)."""
    # the controls that end exactly on an SOE bound (holding a full storage while the brakes
    # take the rest of the regeneration; emptying it before a stop): no candidate of the grid
    # does in general, and the cell lost at every such step adds up over a cycle
    for side in range(2):
        u = X[i, _X_LAND + side]
        if not (u == u):  # none
            continue
        if u < Q[_Q_U, 0] or u > Q[_Q_U, M - 1]:
            continue
        m = _segment_near(Q, _Q_U, M, u, seg, side)
        if Q[_Q_C, m] >= HALF_BIG or Q[_Q_C, m + 1] >= HALF_BIG:
            continue
        gap = Q[_Q_U, m + 1] - Q[_Q_U, m]
        wc = (u - Q[_Q_U, m]) / gap if gap > 0 else 0.0
        cm = Q[_Q_C, m] + wc * (Q[_Q_C, m + 1] - Q[_Q_C, m])
        v = S[_S_VN, nz - 1] if side == 0 else S[_S_VN, 0]
        if v >= HALF_BIG:
            continue
        if cm + v < best:
            best = cm + v
    # the storage's own power limits at this state (charging at the current limit while
    # braking hard): between the candidates otherwise, one spacing lost per such step
    if check_bounds:
        for q in range(3):
            u0 = X[i, _X_LIM_U + q]
            u = min(max(u0, Q[_Q_U, 0]), Q[_Q_U, M - 1])
            if u < Q[_Q_U, 0] or u > Q[_Q_U, M - 1]:
                continue
            m = _segment_near(Q, _Q_U, M, u, seg, 2 + q)
            if Q[_Q_C, m] >= HALF_BIG or Q[_Q_C, m + 1] >= HALF_BIG:
                continue
            # not clamped into the candidates: the prepared increment, else the table's
            dm = X[i, _X_LIM_DM + q] if u == u0 else _table_increment(D, i, u, P0, dP)
            tot = _total_rows(S, Q, z0, dz, nz, i, u, m, dm, check_bounds)
            if tot < best:
                best = tot
    return best


@njit(cache=True)
def _state_rows(Vc, Vn, lo_z, hi_z, lo_safe, hi_safe):
    """The walk's per-state array ``S`` (rows ``_S_*``)."""
    S = np.empty((6, Vn.size))
    S[_S_VC] = Vc
    S[_S_VN] = Vn
    S[_S_LO] = lo_z
    S[_S_HI] = hi_z
    S[_S_LO_SAFE] = lo_safe
    S[_S_HI_SAFE] = hi_safe
    return S


@njit(cache=True)
def _candidate_rows(U, C, jm, wm):
    """The walk's per-candidate array ``Q`` (rows ``_Q_*``), nothing kept yet."""
    M = U.size
    Q = np.empty((7, M))
    Q[_Q_U] = U
    Q[_Q_C] = C
    for m in range(M):
        Q[_Q_J, m] = jm[m]
    Q[_Q_W] = wm
    Q[_Q_STAMP] = -1.0
    return Q


@njit(cache=True, parallel=True)
def backward_table(Vn, z0, dz, U, C, D, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land, lim_u, lim_dm, out):
    """One backward step with state-dependent SOE increments read from a table.

    ``D[i, j]``: the SOE increment of the arc from grid state ``i`` under the storage power
    ``P0 + j dP`` (one uniform-step RK4 arc of the model, the same for every step: the increment
    depends on the state and the power only); linear interpolation in the power. ``C``: the arc
    costs of the candidates ``U`` (independent of the state). ``lo_z``, ``hi_z``: the storage
    power limits at the grid states, interpolated at the arc's end state; ``lo_safe``, ``hi_safe``
    (:func:`safe_limits`): the limits that hold at every end state reachable in one step; ``land``,
    ``lim_u``, ``lim_dm``: the extras' parts prepared per table (:func:`table_extras_prepare`).
    """
    nz = Vn.size
    nP = D.shape[1]
    jm = np.empty(U.size, dtype=np.int64)
    wm = np.empty(U.size)
    table_columns(U, P0, dP, nP, jm, wm)
    S = _state_rows(Vn, Vn, lo_z, hi_z, lo_safe, hi_safe)
    Q = _candidate_rows(U, C, jm, wm)
    X = _extras_rows(land, lim_u, lim_dm)
    for i in prange(nz):
        z = z0 + i * dz
        best = BIG
        for m in range(U.size):
            tot = _table_candidate(Vn, z0, dz, nz, i, z, m, U, C, D, jm, wm, lo_z, hi_z, lo_safe, hi_safe,
                                   check_bounds)
            if tot < best:
                best = tot
        out[i] = _table_extras(S, Q, X, D, z0, dz, nz, i, best, U.size, P0, dP, check_bounds, np.full(5, -1))


@njit(cache=True)
def convex_minorant(Vn, tol, Vc):
    """``Vc``: ``Vn`` where it lies within ``tol`` (relative) of its lower convex hull over its
    feasible nodes, the hull where it lies above (``Vc <= Vn``; BIG where ``Vn`` is). Returns 1 if
    the feasible nodes are one interval on which ``Vn`` does not increase (within ``tol``), else 0
    (then ``Vc`` is not set)."""
    nz = Vn.size
    a = -1
    b = -1
    for i in range(nz):
        if Vn[i] < HALF_BIG:
            if a < 0:
                a = i
            b = i
    if a < 0:
        return 0
    for i in range(a, b):
        if Vn[i + 1] >= HALF_BIG:
            return 0
        if Vn[i + 1] - Vn[i] > tol * max(1.0, abs(Vn[i])):
            return 0
    h = np.empty(b - a + 1, dtype=np.int64)
    top = 0
    for i in range(a, b + 1):
        while top >= 2:
            p = h[top - 2]
            q = h[top - 1]
            if (Vn[q] - Vn[p]) * (i - p) >= (Vn[i] - Vn[p]) * (q - p):
                top -= 1
            else:
                break
        h[top] = i
        top += 1
    for i in range(nz):
        Vc[i] = Vn[i]
    for t in range(top - 1):
        p = h[t]
        q = h[t + 1]
        for i in range(p + 1, q):
            line = Vn[p] + (Vn[q] - Vn[p]) * (i - p) / (q - p)
            if line < Vc[i]:
                Vc[i] = line
    return 1


@njit(cache=True)
def convex_runs(U, c, slope_tol, half_big, out):
    """The starts of the runs of candidates along which ``U`` increases and ``c`` is finite and
    convex in ``U`` (:func:`hevoc.dp.arcs.convex_runs`), then ``U.size``, in ``out``; returns how
    many entries were written."""
    M = U.size
    smax = 0.0
    for m in range(M - 1):
        du = U[m + 1] - U[m]
        if du > 0 and c[m] < half_big and c[m + 1] < half_big:
            smax = max(smax, abs((c[m + 1] - c[m]) / du))
    tol = slope_tol * smax
    n = 0
    out[n] = 0
    n += 1
    have = False  # the current run has a slope
    last = 0.0
    for m in range(1, M):
        du = U[m] - U[m - 1]
        if not (c[m] < half_big and c[m - 1] < half_big) or du < 0:
            out[n] = m
            n += 1
            have = False
            continue
        if du == 0:
            if c[m] != c[m - 1]:
                out[n] = m
                n += 1
                have = False
            continue
        sl = (c[m] - c[m - 1]) / du
        if have and sl < last - tol:
            if out[n - 1] != m - 1:  # the kink's candidate closes this run and opens the next
                out[n] = m - 1
                n += 1
        have = True
        last = sl
    out[n] = M
    n += 1
    return n


@njit(cache=True, inline="always")
def _walk_pair(S, Q, DT, z0, dz, nz, i, z, m, check_bounds, cur):
    """The totals of candidate ``m`` from grid state ``i`` (at ``z``) on ``Vc`` and on ``Vn``: what
    :func:`_table_candidate` computes for each (the same floats: its end-limit test and
    :func:`_interp` written out on the rows of ``S``), the arc, its limits and its end state once;
    kept in ``Q`` under the stamp ``cur`` of the current (state, run) and read from there when the
    walk asks again. ``DT``: the increment table transposed (power x state), so that the states the
    walk takes one after the other read neighbouring memory at a candidate's column (the table's
    rows are 32 KB apart: a cache miss per candidate and state). Returns them and 1 if they were
    computed, 0 if read."""
    if Q[_Q_STAMP, m] == cur:
        return Q[_Q_KEPT_C, m], Q[_Q_KEPT_N, m], 0
    fc = BIG
    fn = BIG
    cm = Q[_Q_C, m]
    u = Q[_Q_U, m]
    ok = cm < HALF_BIG
    if ok and check_bounds and (u < S[_S_LO, i] - 1e-6 or u > S[_S_HI, i] + 1e-6):
        ok = False
    if ok:
        # inside the limits of every end state one step can reach: no end-state check needed
        safe = S[_S_LO_SAFE, i] <= u <= S[_S_HI_SAFE, i]
        j = int(Q[_Q_J, m])
        w = Q[_Q_W, m]
        a = DT[j, i]
        dm = a + w * (DT[j + 1, i] - a)
        if not math.isfinite(dm):
            ok = False
        else:
            zn = z + dm
            if check_bounds and not safe:  # _outside_end_limits
                jn, wn = _clamped_cell(z0, dz, nz, zn)
                lo_n = S[_S_LO, jn] + wn * (S[_S_LO, jn + 1] - S[_S_LO, jn])
                hi_n = S[_S_HI, jn] + wn * (S[_S_HI, jn + 1] - S[_S_HI, jn])
                if u < lo_n - 1e-6 or u > hi_n + 1e-6:
                    ok = False
            if ok:  # _interp of both rows at zn
                jz, wz = _grid_cell(z0, dz, nz, zn)
                if jz >= 0:
                    vc = _blend(S[_S_VC, jz], S[_S_VC, jz + 1], wz)
                    vn = _blend(S[_S_VN, jz], S[_S_VN, jz + 1], wz)
                    if vc < HALF_BIG:
                        fc = cm + vc
                    if vn < HALF_BIG:
                        fn = cm + vn
    Q[_Q_STAMP, m] = cur
    Q[_Q_KEPT_C, m] = fc
    Q[_Q_KEPT_N, m] = fn
    return fc, fn, 1


@njit(cache=True)
def backward_table_walk(Vn, Vc, z0, dz, U, C, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe, check_bounds, land,
                        lim_u, lim_dm, row_ok, runs, tau_rel, out):
    """:func:`backward_table` by a walk along each row: the same minima, a few candidates per row.

    Preconditions (the caller's certificate, :meth:`hevoc.dp.arcs.TabulatedArcs.backward_step`): the
    candidates ``U`` do not decrease; ``runs`` (starts, then ``U.size``) splits them into runs
    along which the costs ``C`` are finite and convex in the power (a candidate of infinite cost is
    a run of its own); ``Vc`` (:func:`convex_minorant`) is convex, does not increase and lies below
    ``Vn``; ``row_ok[i]``: the finite part of the table's row ``i`` is contiguous, decreasing and
    concave in the power. Then from state ``i`` the total on ``Vc``,
    ``Fc(u) = C(u) + Vc(z_i + D_i(u))``, is convex in ``u`` along a run (a convex non-increasing
    function of a concave one, plus a convex one) on the candidates it admits, which form an
    interval (the end state decreases with ``u``; the storage's limits are monotone in the SOE:
    ``ProblemStructure.limits_bind_at_step_ends``). On each run the walk starts at the previous
    row's least candidate (it moves by a candidate or two per row) and goes down ``Fc`` to its
    least value; then outward both ways it evaluates the total on ``Vn``, ``Fn >= Fc``, at every
    candidate whose ``Fc`` is within ``tau = tau_rel max(1, |Fc|)`` of the least or of the least
    ``Fn`` found so far (``tau``: far above the rounding of one total). Every candidate left out has
    ``Fc``, hence ``Fn``, above that least ``Fn`` (``Fc`` grows away from its minimum), so the
    row's minimum is :func:`backward_table`'s. Rows that are not ``row_ok`` are searched in full; the
    extras (bound landings, the storage's limits) are added as :func:`backward_table` adds them.
    Returns the candidates evaluated."""
    nz = Vn.size
    M = U.size
    nP = D.shape[1]
    nr = runs.size - 1
    jm = np.empty(M, dtype=np.int64)
    wm = np.empty(M)
    table_columns(U, P0, dP, nP, jm, wm)
    starts = runs[:nr].copy()  # each run's warm start
    # the arrays the candidates read, as rows of S (per state) and Q (per candidate; with the totals
    # on Vc and Vn of the candidates evaluated for the current (state, run): the walk down and the
    # band around its end visit some candidates twice)
    S = _state_rows(Vc, Vn, lo_z, hi_z, lo_safe, hi_safe)
    Q = _candidate_rows(U, C, jm, wm)
    X = _extras_rows(land, lim_u, lim_dm)
    seg = np.zeros(5, dtype=np.int64)  # the extras' segments, from state to state
    cur = 0.0
    evaluated = 0
    for i in range(nz):
        z = z0 + i * dz
        best = BIG
        if not row_ok[i]:
            for m in range(M):
                tot = _table_candidate(Vn, z0, dz, nz, i, z, m, U, C, D, jm, wm, lo_z, hi_z, lo_safe, hi_safe,
                                       check_bounds)
                if tot < best:
                    best = tot
            evaluated += M
            out[i] = _table_extras(S, Q, X, D, z0, dz, nz, i, best, M, P0, dP, check_bounds, seg)
            continue
        for r in range(nr):
            m0 = runs[r]
            m1 = runs[r + 1]
            g = starts[r]
            cur += 1  # a new (state, run): the totals kept from the last one are stale
            # start from the previous row's least candidate, else the first admissible one
            fg, fng, new = _walk_pair(S, Q, DT, z0, dz, nz, i, z, g, check_bounds, cur)
            evaluated += new
            if fg >= HALF_BIG:
                g = -1
                for m in range(m0, m1):
                    fg, fng, new = _walk_pair(S, Q, DT, z0, dz, nz, i, z, m, check_bounds, cur)
                    evaluated += new
                    if fg < HALF_BIG:
                        g = m
                        break
                if g < 0:  # nothing admissible on this run
                    continue
            # down Fc to its least value (convex along the run: a local minimum is the minimum)
            while g > m0:
                f, fn, new = _walk_pair(S, Q, DT, z0, dz, nz, i, z, g - 1, check_bounds, cur)
                evaluated += new
                if not f < fg:
                    break
                g -= 1
                fg = f
                fng = fn
            while g < m1 - 1:
                f, fn, new = _walk_pair(S, Q, DT, z0, dz, nz, i, z, g + 1, check_bounds, cur)
                evaluated += new
                if not f < fg:
                    break
                g += 1
                fg = f
                fng = fn
            starts[r] = g
            # outward: every candidate with Fc within the band of the least or of the least Fn
            tau = tau_rel * max(1.0, abs(fg))
            least = fg
            if fng < best:
                best = fng
            for side in range(2):
                step = -1 if side == 0 else 1
                m = g + step
                while m0 <= m < m1:
                    f, fn, new = _walk_pair(S, Q, DT, z0, dz, nz, i, z, m, check_bounds, cur)
                    evaluated += new
                    if f > least + tau and f > best + tau:
                        break
                    if f < least:
                        least = f
                    if fn < best:
                        best = fn
                    m += step
        out[i] = _table_extras(S, Q, X, D, z0, dz, nz, i, best, M, P0, dP, check_bounds, seg)
    return evaluated


@njit(cache=True)
def soften(Vk, zg, bad):
    """:meth:`hevoc.dp.grid.Grid.soften`, operation for operation (as the C loops' copy of it in
    :mod:`hevoc.dp.loops`): the infeasible nodes of ``Vk`` (``>= HALF_BIG``) replaced in place by
    ``V_edge + kappa |z - z_edge|`` from the nearest feasible node (the left one on a tie), ``kappa``
    ten times the largest of the steepest slope between neighbouring feasible nodes, the feasible
    values' spread over the grid's width, and 1; ``bad[i]`` set where node ``i`` was replaced."""
    nz = Vk.size
    nbad = 0
    first = -1
    last = -1
    for i in range(nz):
        bad[i] = Vk[i] >= HALF_BIG
        if bad[i]:
            nbad += 1
        else:
            if first < 0:
                first = i
            last = i
    if nbad == 0 or first < 0:
        return
    dzg = zg[1] - zg[0]
    slope = 0.0
    vmax = -math.inf
    vmin = math.inf
    for i in range(first, last + 1):
        if bad[i]:
            continue
        vmax = max(vmax, Vk[i])
        vmin = min(vmin, Vk[i])
        if i + 1 < nz and not bad[i + 1]:
            sl = abs(Vk[i + 1] - Vk[i]) / dzg
            if sl > slope:
                slope = sl
    kappa = slope
    spread = (vmax - vmin) / (zg[nz - 1] - zg[0])
    if spread > kappa:
        kappa = spread
    if 1.0 > kappa:
        kappa = 1.0
    kappa = 10.0 * kappa
    left = first
    for i in range(nz):
        if not bad[i]:
            left = i
            continue
        right = i + 1
        while right < nz and bad[right]:
            right += 1
        if right >= nz:
            right = last
        near = left if abs(zg[i] - zg[left]) <= abs(zg[i] - zg[right]) else right
        Vk[i] = Vk[near] + kappa * abs(zg[i] - zg[near])


@njit(cache=True)
def backward_table_chunk(V, soft, nodes, z0, dz, c0, k0, k1, U, C, Vc, D, DT, P0, dP, lo_z, hi_z, lo_safe, hi_safe,
                         check_bounds, land, lim_u, lim_dm, row_ok, walk, walk_tol, slope_tol, max_runs, tau_rel,
                         counts):
    """The tabulated path's backward steps ``k1 - 1`` down to ``k0`` on the grid ``nodes`` (``z0 + i
    dz``) in one call (no Python between the steps), each as :meth:`hevoc.dp.arcs.TabulatedArcs.backward_step` and
    :meth:`hevoc.dp.grid.Grid.soften` make it, the same floats: ``V[k]`` from ``V[k + 1]`` by
    :func:`backward_table_walk` where ``walk`` and the step's certificates hold (its candidates in at
    most ``max_runs`` convex runs, :func:`convex_runs`; ``V[k + 1]`` non-increasing on one interval of
    feasible nodes, :func:`convex_minorant`), else by :func:`backward_table`; then softened
    (:func:`soften`, the mask in ``soft[k]``). ``U``, ``C``: the chunk's candidates and costs, row
    ``k - c0`` for step ``k``. ``counts`` (int64) adds the steps, the walking steps and the
    candidates the walks evaluated."""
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
            counts[2] += backward_table_walk(Vn, Vc, z0, dz, Uk, Ck, D, DT, P0, dP, lo_z,
                                             hi_z, lo_safe, hi_safe, check_bounds, land, lim_u, lim_dm, row_ok,
                                             runs[:n], tau_rel, out)
            counts[1] += 1
        else:
            backward_table(Vn, z0, dz, Uk, Ck, D, P0, dP, lo_z, hi_z, lo_safe, hi_safe,
                           check_bounds, land, lim_u, lim_dm, out)
        V[k] = out
        soften(V[k], nodes, soft[k])


@njit(cache=True)
def safe_limits(D, z0, dz, lo_z, hi_z, lo_safe, hi_safe):
    """Per grid state, the tightest storage power limits over the grid cells that one step can
    reach (the table's extreme increments): a candidate within them needs no end-state check."""
    nz = lo_z.size
    nP = D.shape[1]
    for i in range(nz):
        a = i + int(math.floor(D[i, nP - 1] / dz)) - 1
        b = i + int(math.ceil(D[i, 0] / dz)) + 1
        a = max(a, 0)
        b = min(b, nz - 1)
        lo = lo_z[i]
        hi = hi_z[i]
        for q in range(a, b + 1):
            lo = max(lo, lo_z[q])
            hi = min(hi, hi_z[q])
        lo_safe[i] = lo
        hi_safe[i] = hi


_FACTORIES: dict = {}


def _cached(key, build):
    """One compiled kernel per (factory, compiled model functions, flags) in the process."""
    if key not in _FACTORIES:
        _FACTORIES[key] = build()
    return _FACTORIES[key]


def make_table_builder(arc_map):
    return _cached(("table", arc_map), lambda: _make_table_builder(arc_map))


def make_general_forward(arc, arc_map, bounds, brake, check_bounds: bool, extras: bool):
    return _cached(("forward", arc, arc_map, bounds, brake, check_bounds, extras),
                   lambda: _make_general_forward(arc, arc_map, bounds, brake, check_bounds, extras))


def _make_table_builder(arc_map):
    """``table(zg, Pt, h, exo, D)``: fill ``D[i, j]`` with the SOE increment of the problem's
    ``arc_increment`` from ``zg[i]`` under power ``Pt[j]``; ``arc_map``: its increment and cost
    (:func:`hevoc.numeric.compiled_map`, outputs 0 and 1: the forward pass's, one compilation for
    both), four powers at a time: the floats of the scalar function."""

    @njit(parallel=True, cache=True)
    def table(zg, Pt, h, exo, D):
        n = Pt.size
        for i in prange(zg.size):
            X = np.empty((5, n))
            O = np.empty((2, n))
            X[0] = zg[i]
            X[1] = Pt
            X[2] = 0.0
            X[3] = 0.0
            X[4] = h
            arc_map(X, exo, O, n)
            D[i] = O[0]
    return table


def _make_general_forward(arc, arc_map, bounds, brake, check_bounds: bool, extras: bool):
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
