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
def grid_cell(z0, dz, nz, z):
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
def clamped_cell(z0, dz, nz, z):
    """As :func:`grid_cell` with ``z`` clamped to the grid (the storage's limits at an end state)."""
    xn = (min(max(z, z0), z0 + (nz - 1) * dz) - z0) / dz
    jn = int(math.floor(xn))
    if jn > nz - 2:
        jn = nz - 2
    return jn, xn - jn


@njit(cache=True, inline="always")
def blend(a, b, w):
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
    j, w = grid_cell(z0, dz, nz, z)
    if j < 0:
        return BIG
    return blend(V[j], V[j + 1], w)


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
def _outside_end_limits(z0, dz, nz, zn, u, lo_z, hi_z):
    """Whether the storage power ``u`` lies outside the limits at the end state ``zn`` (the limits
    interpolated on the grid, ``zn`` clamped to it; 1e-6 W of slack as at the start state)."""
    jn, wn = clamped_cell(z0, dz, nz, zn)
    lo_n = lo_z[jn] + wn * (lo_z[jn + 1] - lo_z[jn])
    hi_n = hi_z[jn] + wn * (hi_z[jn + 1] - hi_z[jn])
    return u < lo_n - 1e-6 or u > hi_n + 1e-6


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
def table_candidate(Vn, z0, dz, nz, i, z, m, U, C, D, jm, wm, lo_z, hi_z, lo_safe, hi_safe, check_bounds):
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
    """The parts of every step's extras (the extras loop of :func:`hevoc.dp.walk.walk_block`) that do not depend on the step, once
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
    those controls too (:func:`hevoc.dp.walk.backward_table`).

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
        """(arc cost + cost-to-go, status, lo_n, hi_n, d) of control u from z: status 0 feasible,
        1 arc not finite, 2 outside the storage limits of the start or end state (lo_n, hi_n: the
        end state's), 3 infeasible cost-to-go; d the arc's SOE increment. ``snap``: read the
        cost-to-go at the end state clipped into the bounds (a control that lands on a bound)."""
        d, c = increment(z, u, req, regen, t, h, exo)
        tot, st, lo_n, hi_n = judge(Vn, z0, dz, nz, z, u, d, c, lo_i, hi_i, zmin, zmax, snap)
        return tot, st, lo_n, hi_n, d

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
            # the increments of the first and the last candidate (the landings' brackets) and of the
            # chosen control (the step taken): the map's floats are the scalar arc's
            d_first = O[0, 0]
            d_last = O[0, M - 1]
            dk = O[0, arg]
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
                    dk = O[0, r]
            # the storage's power limits at this state (see walk.backward_table); where the end state's
            # limit binds, move to it and try again
            if check_bounds and extras:
                for u0 in (lo_i, hi_i):
                    u = min(max(u0, U[j, 0]), U[j, M - 1])
                    for _it in range(3):
                        tot, st, lo_n, hi_n, d = candidate(Vn, z0, dz, nz, z, u, lo_i, hi_i, req, regen, tj, hj, ex,
                                                           zmin, zmax, False)
                        if st != 2:
                            if st == 0 and tot < best:
                                best = tot
                                uk = u
                                dk = d
                            break
                        u = min(max(min(max(u, max(lo_i, lo_n)), min(hi_i, hi_n)), U[j, 0]), U[j, M - 1])
            # the controls that end exactly on an SOE bound (see walk.backward_table), by bisection
            for side in range(2 if extras else 0):
                target = zmax if side == 0 else zmin
                ua = U[j, 0]
                ub = U[j, M - 1]
                fa = z + d_first - target
                fb = z + d_last - target
                if not (fa >= 0.0 >= fb):
                    continue
                # the test holds at ua (fa >= 0, then every um it moved to) and at ub as fb says until
                # ub moves (then it fails there): a midpoint that rounds to either end (the last dozen
                # of the 60 halvings, at the floats' resolution) needs no arc, its answer is known
                holds_b = fb >= 0.0
                for _ in range(60):
                    um = 0.5 * (ua + ub)
                    if um == ua:
                        ua = um
                    elif um == ub:
                        if holds_b:
                            ua = um
                        else:
                            ub = um
                    elif z + increment(z, um, req, regen, tj, hj, ex)[0] - target >= 0.0:
                        ua = um
                    else:
                        ub = um
                        holds_b = False
                u = ua if side == 0 else ub  # the side that stays within the bound
                tot, st, _l, _h, d = candidate(Vn, z0, dz, nz, z, u, lo_i, hi_i, req, regen, tj, hj, ex, zmin, zmax,
                                               True)
                if st == 0 and tot < best:
                    best = tot
                    uk = u
                    dk = d
            z = z + dk
            out_u[j] = uk
            out_z[j] = z
        return -1

    return forward
