"""Compiled inner loops of the general dynamic programme (numba, cached on disk).

These loops only interpolate and compare numbers: every model quantity they see (state
increments, arc costs) comes from the model's CasADi Functions, evaluated by
:mod:`hevoc.ocp.dp.arcs`. The state grid is a tensor grid of at most two axes; a one-state problem
runs with a second axis of one node (``n1 = 1``), which every kernel reads as "no second state".
Each axis has its own nodes at every time node (``A0[k]``, ``A1[k]``), uniform (``inv`` its
inverse spacing) or not (``inv = 0``: binary search).

``BIG`` marks an infeasible state or arc; a value ``>= HALF_BIG`` is infeasible wherever it
appears. After each backward step the infeasible nodes carry a steep penalty from the nearest
feasible node instead (:func:`soften`), with a slope ``kappa`` per axis that only grows along the
recursion and is measured on nodes free of penalties (so it cannot compound from step to step):
a rule "infeasible next to an infeasible node" erodes the feasible set by up to a cell at every
step where the states move less than a cell per step (a pack temperature below its bound), and
guessing the edge inside the cell (e.g. at its middle) is optimistic where it is wrong: the
optimal path rides an active edge, so it rides the guess, into states from which no arc stays
feasible. The penalty is pessimistic instead: within the last cell the path pays to go further.
``P`` flags the penalised nodes and those whose best arc reads one (with any weight: their
slopes do not set ``kappa``); ``S`` those penalised or whose best arc reads such nodes with a
weight above one half: the edge of the feasible set, where no co-state is resolved. The forward
pass weighs edge cells as any other (the penalty being pessimistic, they never look better than
they are; the flags also cover interior bands of genuine values, nodes whose best arc leads to the
edge): keeping it off them where it could cost the P2 (UDDS cs, 301 x 81 refined) 9 % of its fuel.
"""

from __future__ import annotations

import math

import numpy as np
from ..._numba_cache import njit

BIG = 1e30
HALF_BIG = 0.5e30
#: interpolation weights below this read one node only (a state on a node needs no neighbour)
_W_EPS = 1e-12


@njit(cache=True)
def arc_within_bounds(o, nx, nu, glo, ghi, tol):
    """Whether the fused arc's outputs ``o`` (``dx`` (nx), cost, fuel, ``u`` (nu), their lower and
    upper bounds (nu each), the path values) make a feasible arc: ``dx`` and the cost finite, every
    control finite and within its bounds (to ``tol`` relative, bounds ordered to the same), every
    path value within ``[glo, ghi]``. The one test of the numpy-free arc evaluations (the compiled
    and the split backends)."""
    for i in range(nx):
        if not math.isfinite(o[i]):
            return False
    if not math.isfinite(o[nx]):
        return False
    for j in range(nu):
        uj = o[nx + 2 + j]
        lo = o[nx + 2 + nu + j]
        hi = o[nx + 2 + 2 * nu + j]
        th = tol * max(1.0, abs(hi))
        if not (lo <= hi + th and uj >= lo - tol * max(1.0, abs(lo)) and uj <= hi + th and math.isfinite(uj)):
            return False
    for q in range(glo.size):
        g = o[nx + 2 + 3 * nu + q]
        if not (g >= glo[q] and g <= ghi[q]):
            return False
    return True


@njit(cache=True)
def _locate(a, inv, x):
    """Cell ``j`` and weight ``w`` of ``x`` on the axis ``a`` (``ok`` False outside it); ``inv``:
    the inverse spacing of a uniform axis, 0 for a non-uniform one (binary search). An axis of
    one node is the absent second state: always (0, 0, True)."""
    n = a.size
    if n == 1:
        return 0, 0.0, True
    lo = a[0]
    hi = a[n - 1]
    tol = 1e-9 * (hi - lo)
    if x < lo - tol or x > hi + tol:
        return 0, 0.0, False
    if inv > 0.0:
        t = (x - lo) * inv
        j = int(t)
        if j > n - 2:
            j = n - 2
        w = t - j
    else:
        j = 0
        b = n - 1
        while b - j > 1:
            mid = (j + b) // 2
            if a[mid] <= x:
                j = mid
            else:
                b = mid
        w = (x - a[j]) / (a[j + 1] - a[j])
    if w < 0.0:
        w = 0.0
    if w > 1.0:
        w = 1.0
    return j, w, True


@njit(cache=True)
def _pair(j, w, n):
    """The two nodes and the weight of the second that an interpolation in cell ``j`` reads; a
    negligible weight reads one node twice (a state on a node needs no neighbour)."""
    if n == 1:
        return 0, 0, 0.0
    if w <= _W_EPS:
        return j, j, 0.0
    if w >= 1.0 - _W_EPS:
        return j + 1, j + 1, 0.0
    return j, j + 1, w


@njit(cache=True)
def _bilinear(V, j0, w0, j1, w1):
    """Bilinear (linear with one axis) interpolation of the node values; BIG if a node it reads
    is infeasible."""
    a, b, u = _pair(j0, w0, V.shape[0])
    c, d, t = _pair(j1, w1, V.shape[1])
    v00 = V[a, c]
    v10 = V[b, c]
    v01 = V[a, d]
    v11 = V[b, d]
    if v00 >= HALF_BIG or v10 >= HALF_BIG or v01 >= HALF_BIG or v11 >= HALF_BIG:
        return BIG
    return (1.0 - u) * ((1.0 - t) * v00 + t * v01) + u * ((1.0 - t) * v10 + t * v11)


@njit(cache=True)
def _weight(F, j0, w0, j1, w1):
    """The interpolation weight of the nodes flagged in ``F`` in the cell."""
    a, b, u = _pair(j0, w0, F.shape[0])
    c, d, t = _pair(j1, w1, F.shape[1])
    return (1.0 - u) * ((1.0 - t) * F[a, c] + t * F[a, d]) + u * ((1.0 - t) * F[b, c] + t * F[b, d])


@njit(cache=True)
def _cubic(a, vals, j, w):
    """Cubic Hermite interpolation on the cell ``[a[j], a[j+1]]`` with finite-difference node
    slopes (Catmull-Rom on a uniform axis; one-sided at the axis ends). ``vals``: the values at
    nodes ``j-1 .. j+2`` (entries beyond the axis ignored)."""
    n = a.size
    h = a[j + 1] - a[j]
    d = (vals[2] - vals[1]) / h
    m0 = (vals[2] - vals[0]) / (a[j + 1] - a[j - 1]) if j >= 1 else d
    m1 = (vals[3] - vals[1]) / (a[j + 2] - a[j]) if j + 2 <= n - 1 else d
    t = w
    t2 = t * t
    t3 = t2 * t
    return ((2 * t3 - 3 * t2 + 1) * vals[1] + (t3 - 2 * t2 + t) * h * m0 + (-2 * t3 + 3 * t2) * vals[2]
            + (t3 - t2) * h * m1)


@njit(cache=True)
def _smooth(V, A0, A1, j0, w0, j1, w1):
    """Tensor cubic Hermite interpolation (C1, so a forward choice is not pulled to the grid
    lines by the kinks of the bilinear interpolant); NaN where its stencil reads an infeasible
    node (the caller falls back to bilinear)."""
    n0, n1 = V.shape
    rows = np.empty(4)
    vals = np.empty(4)
    for r in range(4):
        l = j1 - 1 + r
        if n1 == 1:
            if r != 1:
                continue
            l = 0
        elif l < 0 or l > n1 - 1:
            continue
        for q in range(4):
            i = j0 - 1 + q
            if i < 0 or i > n0 - 1:
                vals[q] = 0.0
                continue
            v = V[i, l]
            if v >= HALF_BIG:
                return math.nan
            vals[q] = v
        rows[r] = _cubic(A0, vals, j0, w0)
    if n1 == 1:
        return rows[1]
    return _cubic(A1, rows, j1, w1)


@njit(cache=True)
def _box(xlo, xhi, tol):
    """The state bounds (lo0, hi0, lo1, hi1), tolerances included."""
    return (xlo[0] - tol[0], xhi[0] + tol[0], xlo[1] - tol[1], xhi[1] + tol[1])


@njit(cache=True)
def _cell(A0n, A1n, inv0, inv1, box, y0, y1):
    """The cell of the end state (y0, y1), ``ok`` False outside the state bounds ``box`` or the
    grid."""
    j0, w0, ok0 = _locate(A0n, inv0, y0)
    j1, w1, ok1 = _locate(A1n, inv1, y1)
    ok = ok0 and ok1 and y0 >= box[0] and y0 <= box[1] and y1 >= box[2] and y1 <= box[3]
    return j0, w0, j1, w1, ok


@njit(cache=True, inline="always")
def value_at(Vn, A0n, A1n, inv0, inv1, box, y0, y1):
    """Cost-to-go at the end state (y0, y1), bilinear; BIG outside the state bounds ``box``
    (:func:`_box`) or the grid."""
    j0, w0, j1, w1, ok = _cell(A0n, A1n, inv0, inv1, box, y0, y1)
    if ok:
        return _bilinear(Vn, j0, w0, j1, w1)
    return BIG


@njit(cache=True)
def value_start(Vn, Sn, A0n, A1n, inv0, inv1, y0, y1):
    """The interpolated cost-to-go at a state (no bounds), and the weight of edge nodes it reads."""
    j0, w0, ok0 = _locate(A0n, inv0, y0)
    j1, w1, ok1 = _locate(A1n, inv1, y1)
    if not (ok0 and ok1):
        return BIG, 1.0
    return _bilinear(Vn, j0, w0, j1, w1), _weight(Sn, j0, w0, j1, w1)


@njit(cache=True)
def value_smooth(Vn, A0n, A1n, inv0, inv1, box, y0, y1):
    """As :func:`value_at`, cubic where the stencil is feasible (the forward pass)."""
    j0, w0, j1, w1, ok = _cell(A0n, A1n, inv0, inv1, box, y0, y1)
    if not ok:
        return BIG
    v = _bilinear(Vn, j0, w0, j1, w1)
    if v >= HALF_BIG:
        return v
    c = _smooth(Vn, A0n, A1n, j0, w0, j1, w1)
    return v if math.isnan(c) else c


@njit(cache=True)
def _landing(Vn, A0n, A1n, inv0, inv1, box, x0, x1, da0, da1, ca, db0, db1, cb, s, b):
    """The arc that ends exactly on ``x_s = b`` between two arcs ``a`` and ``b`` of a line whose
    end states bracket it (linear interpolation of increments and costs): (total, end state);
    total BIG if they do not bracket it."""
    xs = x0 if s == 0 else x1
    r0 = xs + (da0 if s == 0 else da1) - b
    r1 = xs + (db0 if s == 0 else db1) - b
    if ca >= HALF_BIG or cb >= HALF_BIG or r0 == 0.0 or r1 == 0.0 or (r0 > 0.0) == (r1 > 0.0):
        return BIG, 0.0, 0.0
    w = r0 / (r0 - r1)
    y0 = b if s == 0 else x0 + da0 + w * (db0 - da0)
    y1 = b if s == 1 else x1 + da1 + w * (db1 - da1)
    v = value_at(Vn, A0n, A1n, inv0, inv1, box, y0, y1)
    if v >= HALF_BIG:
        return BIG, 0.0, 0.0
    return ca + w * (cb - ca) + v, y0, y1


@njit(cache=True, inline="always")
def _landings_beside(Vn, A0n, A1n, inv0, inv1, box, x0, x1, DX, COST, a, arg, lo, hi, line,
                     target_state, target_value, best, y0, y1):
    """Lower ``best`` (moving the end state ``y0, y1``) by the landings (:func:`_landing`) on each
    target between the neighbouring candidates ``c, c + 1`` of row ``a`` around its best ``arg``,
    for ``c`` from ``max(arg - 1, lo)`` below ``min(arg + 1, hi - 1)``, a pair across the end of a
    line (``c + 1 - lo`` a multiple of ``line``) left out: (best, y0, y1)."""
    for c in range(max(arg - 1, lo), min(arg + 1, hi - 1)):
        if (c + 1 - lo) % line == 0:
            continue
        for q in range(target_state.size):
            tot, z0, z1 = _landing(Vn, A0n, A1n, inv0, inv1, box, x0, x1, DX[a, c, 0], DX[a, c, 1],
                                   COST[a, c], DX[a, c + 1, 0], DX[a, c + 1, 1], COST[a, c + 1],
                                   target_state[q], target_value[q])
            if tot < best:
                best = tot
                y0 = z0
                y1 = z1
    return best, y0, y1


@njit(cache=True)
def backward_step(X0, X1, act0, act1, DX, COST, line, A0n, A1n, inv0, inv1, Vn, xlo, xhi, tol,
                  target_state, target_value, out_V, out_Y, out_arg):
    """One backward step: ``out_V[i0, i1] = min_c COST[a, c] + V_{k+1}(x + DX[a, c])``.

    ``X0``, ``X1``: the grid nodes of step k; ``DX`` ``(Pa, C, 2)`` and ``COST`` ``(Pa, C)``: the
    candidates' state increments and arc costs (``>= HALF_BIG``: infeasible) at the *active*
    grid points: a grid point ``(i0, i1)`` reads ``a = i0' * n1' + i1'`` with ``i0' = i0`` if
    ``act0`` else 0 (a passive state, on which no arc depends), likewise for the second axis.
    Besides the candidates, the arcs that land exactly on each ``target_value`` of
    ``target_state`` (the state bounds and grid edges of step k+1) are read between two
    neighbours of the best candidate on its line (``line`` consecutive candidates vary the
    innermost gridded control) that bracket it (:func:`_landing`): holding a full storage while
    the brakes take the rest, no candidate of the grid does in general, and the cell lost at every
    such step adds up over a cycle. ``out_Y`` ``(n0, n1, 2)``: the best arc's end state;
    ``out_arg``: the best candidate (-1: none feasible).
    """
    n0 = X0.size
    n1 = X1.size
    C = COST.shape[1]
    box = _box(xlo, xhi, tol)
    for i0 in range(n0):
        for i1 in range(n1):
            a = (i0 if act0 else 0) * (n1 if act1 else 1) + (i1 if act1 else 0)
            x0 = X0[i0]
            x1 = X1[i1]
            best = BIG
            arg = -1
            for c in range(C):
                cc = COST[a, c]
                if cc >= HALF_BIG:
                    continue
                v = value_at(Vn, A0n, A1n, inv0, inv1, box, x0 + DX[a, c, 0], x1 + DX[a, c, 1])
                if v < HALF_BIG and cc + v < best:
                    best = cc + v
                    arg = c
            y0 = x0
            y1 = x1
            if arg >= 0:
                best, y0, y1 = _landings_beside(Vn, A0n, A1n, inv0, inv1, box, x0, x1, DX, COST, a, arg, 0, C,
                                                line, target_state, target_value, best,
                                                x0 + DX[a, arg, 0], x1 + DX[a, arg, 1])
            out_V[i0, i1] = best
            out_Y[i0, i1, 0] = y0
            out_Y[i0, i1, 1] = y1
            out_arg[i0, i1] = arg


@njit(cache=True)
def backward_step_1d(X0, cols, umap, DX, COST, line, A0n, inv0, Vn, xlo, xhi, tol, target_state, target_value,
                     out_V, out_Y, out_arg):
    """:func:`backward_step` for one active state (``n1 = 1``) on the *distinct* candidates:
    ``DX`` ``(n0, U, 2)`` and ``COST`` ``(n0, U)`` hold the arcs of the candidates ``cols``
    (``U``, ascending); ``umap`` ``(C,)`` gives every candidate's column among them (-1: infeasible
    at every state). A candidate left out is infeasible or equal at every state to an earlier one
    of ``cols``, so the minimum and its first candidate are those over all ``C``; the landings read
    the neighbours through ``umap``. The same arithmetic as :func:`backward_step` (the linear
    interpolation of :func:`_bilinear` on one axis), so the same values."""
    n0 = X0.size
    C = umap.size
    nt = target_state.size
    box = _box(xlo, xhi, tol)
    A1n = np.zeros(1)
    for i0 in range(n0):
        x0 = X0[i0]
        best = BIG
        arg = -1
        argu = -1
        for q in range(cols.size):
            cc = COST[i0, q]
            if cc >= HALF_BIG:
                continue
            y0 = x0 + DX[i0, q, 0]
            if y0 < box[0] or y0 > box[1]:
                continue
            j0, w0, ok0 = _locate(A0n, inv0, y0)
            if not ok0:
                continue
            a, b, u = _pair(j0, w0, n0)
            va = Vn[a, 0]
            vb = Vn[b, 0]
            if va >= HALF_BIG or vb >= HALF_BIG:
                continue
            v = (1.0 - u) * va + u * vb
            if cc + v < best:
                best = cc + v
                arg = cols[q]
                argu = q
        y0 = x0
        if arg >= 0:
            y0 = x0 + DX[i0, argu, 0]
            for c in range(max(arg - 1, 0), min(arg + 1, C - 1)):
                if (c + 1) % line == 0:
                    continue
                ma = umap[c]
                mb = umap[c + 1]
                da = DX[i0, ma, 0] if ma >= 0 else 0.0
                ca = COST[i0, ma] if ma >= 0 else BIG
                db = DX[i0, mb, 0] if mb >= 0 else 0.0
                cb = COST[i0, mb] if mb >= 0 else BIG
                for q in range(nt):
                    tot, z0, _z1 = _landing(Vn, A0n, A1n, inv0, 0.0, box, x0, 0.0, da, 0.0, ca, db, 0.0, cb,
                                            target_state[q], target_value[q])
                    if tot < best:
                        best = tot
                        y0 = z0
        out_V[i0, 0] = best
        out_Y[i0, 0, 0] = y0
        out_Y[i0, 0, 1] = 0.0
        out_arg[i0, 0] = arg


@njit(cache=True)
def backward_step_passive0(X0, X1, act1, DX, COST, line, A0n, A1n, inv0, inv1, Vn, xlo, xhi, tol,
                           target_state, target_value, out_V, out_Y, out_arg):
    """:func:`backward_step` where the first state is passive (its increments and costs do not
    depend on it): the candidates are taken in the outer loop and the first axis in the inner
    one, so the second state's cell of each candidate is found once for the whole axis."""
    n0 = X0.size
    n1 = X1.size
    C = COST.shape[1]
    box = _box(xlo, xhi, tol)
    for i1 in range(n1):
        a = i1 if act1 else 0
        x1 = X1[i1]
        for i0 in range(n0):
            out_V[i0, i1] = BIG
            out_arg[i0, i1] = -1
        for c in range(C):
            cc = COST[a, c]
            if cc >= HALF_BIG:
                continue
            y1 = x1 + DX[a, c, 1]
            if y1 < box[2] or y1 > box[3]:
                continue
            j1, w1, ok1 = _locate(A1n, inv1, y1)
            if not ok1:
                continue
            d0 = DX[a, c, 0]
            for i0 in range(n0):
                y0 = X0[i0] + d0
                if y0 < box[0] or y0 > box[1]:
                    continue
                j0, w0, ok0 = _locate(A0n, inv0, y0)
                if not ok0:
                    continue
                v = _bilinear(Vn, j0, w0, j1, w1)
                if v < HALF_BIG and cc + v < out_V[i0, i1]:
                    out_V[i0, i1] = cc + v
                    out_arg[i0, i1] = c
        for i0 in range(n0):
            x0 = X0[i0]
            arg = out_arg[i0, i1]
            out_Y[i0, i1, 0] = x0
            out_Y[i0, i1, 1] = x1
            if arg < 0:
                continue
            best, y0, y1 = _landings_beside(Vn, A0n, A1n, inv0, inv1, box, x0, x1, DX, COST, a, arg, 0, C, line,
                                            target_state, target_value, out_V[i0, i1],
                                            x0 + DX[a, arg, 0], x1 + DX[a, arg, 1])
            out_V[i0, i1] = best
            out_Y[i0, i1, 0] = y0
            out_Y[i0, i1, 1] = y1


@njit(cache=True)
def backward_rows(X0, X1, DX, COST, segments, A0n, A1n, inv0, inv1, Vn, xlo, xhi, tol, target_state, target_value,
                  out_V, out_Y):
    """The refinement of :func:`backward_step`: ``DX`` ``(P, M W, 2)``, ``COST`` ``(P, M W)``
    with ``M = segments``: for every grid node (second axis fastest), ``M`` segments one after the
    other, each ``W`` consecutive positions of a line of candidates (a finer grid between the
    neighbours of one of its best candidates, ``refine_minima``); lowers ``out_V`` (and moves
    ``out_Y``) where a position of a segment, or a landing next to the best of that segment, does
    better, segment by segment in their order (the segments of a node in one call: the same
    arithmetic as one call per segment)."""
    n1 = X1.size
    W = COST.shape[1] // segments
    box = _box(xlo, xhi, tol)
    for p in range(COST.shape[0]):
        i0 = p // n1
        i1 = p - i0 * n1
        x0 = X0[i0]
        x1 = X1[i1]
        best = out_V[i0, i1]
        y0 = out_Y[i0, i1, 0]
        y1 = out_Y[i0, i1, 1]
        for m in range(segments):
            o = m * W
            arg = W // 2
            for r in range(W):
                cc = COST[p, o + r]
                if cc >= HALF_BIG:
                    continue
                v = value_at(Vn, A0n, A1n, inv0, inv1, box, x0 + DX[p, o + r, 0], x1 + DX[p, o + r, 1])
                if v < HALF_BIG and cc + v < best:
                    best = cc + v
                    arg = r
                    y0 = x0 + DX[p, o + r, 0]
                    y1 = x1 + DX[p, o + r, 1]
            best, y0, y1 = _landings_beside(Vn, A0n, A1n, inv0, inv1, box, x0, x1, DX, COST, p, o + arg, o, o + W, W,
                                            target_state, target_value, best, y0, y1)
        out_V[i0, i1] = best
        out_Y[i0, i1, 0] = y0
        out_Y[i0, i1, 1] = y1


@njit(cache=True)
def line_minima(X0, X1, act0, act1, umap, DX, COST, line, A0n, A1n, inv0, inv1, Vn, xlo, xhi, tol, out_arg):
    """The ``m`` least local minima of the totals ``COST + V_{k+1}`` along the lines of candidates,
    at every grid node (the local refinement of :func:`backward_rows` is made around each,
    ``refine_minima``): ``out_arg`` ``(n0 * n1, m)`` (second axis fastest), least first (ties: the
    first candidate), -1 where there are fewer. A line is ``line`` consecutive candidates (one
    combination of the discrete controls and the outer gridded ones); a local minimum a feasible
    candidate whose line neighbours are infeasible or not below it (a plateau counts once, at its
    first candidate). ``DX`` ``(Pa, U, 2)`` and ``COST`` ``(Pa, U)`` hold the arcs of the columns
    ``umap`` ``(C,)`` maps every candidate to (-1: infeasible at every state) at the active grid
    points, read as in :func:`backward_step`. The least minimum is :func:`backward_step`'s best
    candidate, so ``m = 1`` refines as before."""
    n0 = X0.size
    n1 = X1.size
    C = umap.size
    U = COST.shape[1]
    L = C // line
    m = out_arg.shape[1]
    box = _box(xlo, xhi, tol)
    tq = np.empty(max(U, 1))
    lb = np.empty(max(C, 1))
    la = np.empty(max(C, 1), dtype=np.int64)
    for i0 in range(n0):
        for i1 in range(n1):
            a = (i0 if act0 else 0) * (n1 if act1 else 1) + (i1 if act1 else 0)
            x0 = X0[i0]
            x1 = X1[i1]
            for q in range(U):
                cc = COST[a, q]
                tq[q] = BIG
                if cc < HALF_BIG:
                    v = value_at(Vn, A0n, A1n, inv0, inv1, box, x0 + DX[a, q, 0], x1 + DX[a, q, 1])
                    if v < HALF_BIG:
                        tq[q] = cc + v
            # the local minima along each line (a plateau counts once, at its first candidate)
            nm = 0
            for c in range(C):
                q = umap[c]
                if q < 0 or tq[q] >= HALF_BIG:
                    continue
                t = tq[q]
                pos = c % line
                if pos > 0:
                    qp = umap[c - 1]
                    if qp >= 0 and tq[qp] <= t:
                        continue
                if pos < line - 1:
                    qn = umap[c + 1]
                    if qn >= 0 and tq[qn] < t:
                        continue
                lb[nm] = t
                la[nm] = c
                nm += 1
            p = i0 * n1 + i1
            for j in range(m):
                bj = BIG
                lj = -1
                for l in range(nm):
                    if la[l] >= 0 and lb[l] < bj:
                        bj = lb[l]
                        lj = l
                if lj < 0:
                    out_arg[p, j] = -1
                else:
                    out_arg[p, j] = la[lj]
                    la[lj] = -1


@njit(cache=True)
def edge_weights(Y, V, A0n, A1n, inv0, inv1, Pn, Sn, out_P, out_S):
    """Flags of step k from the best arcs' end states ``Y``: ``out_P`` where the end state reads
    a node of ``Pn`` (penalised or penalty-derived at step k+1) with any weight, ``out_S`` where
    it reads nodes of ``Sn`` (the edge) with a weight above one half; both where ``V`` is
    infeasible."""
    n0, n1 = V.shape
    for i0 in range(n0):
        for i1 in range(n1):
            if V[i0, i1] >= HALF_BIG:
                out_P[i0, i1] = True
                out_S[i0, i1] = True
                continue
            j0, w0, ok0 = _locate(A0n, inv0, Y[i0, i1, 0])
            j1, w1, ok1 = _locate(A1n, inv1, Y[i0, i1, 1])
            if not (ok0 and ok1):
                out_P[i0, i1] = True
                out_S[i0, i1] = True
                continue
            out_P[i0, i1] = _weight(Pn, j0, w0, j1, w1) > 0.0
            out_S[i0, i1] = _weight(Sn, j0, w0, j1, w1) > 0.5


@njit(cache=True)
def bracket_pairs(X, DX, COST, line, ts, tv, include_exact, out_p, out_c, out_r0, out_r1, out_t):
    """The pairs of consecutive candidates of a line (``line`` candidates each) whose end states
    bracket a target value strictly (feasible both, ``r0 r1 < 0``, ``r`` the end state of state
    ``ts[q]`` minus ``tv[q]``), target by target and, per target, point by point and candidate by
    candidate; with ``include_exact`` then, for the target, every feasible candidate that ends on
    it exactly (``r == 0``), point by point and candidate by candidate, as the pair it starts
    (``c``, ``r0 = 0``) or, the last candidate, ends (``c - 1``, ``r1 = 0``): into ``out_*``
    (``P (2 C - 1) len(ts)`` entries each), the target's index in ``out_t``
    (:func:`~hevoc.ocp.dp.terminal.brackets`). Returns the number of pairs."""
    P, C = COST.shape
    n = 0
    for q in range(ts.size):
        s = ts[q]
        b = tv[q]
        for p in range(P):
            for c in range(C - 1):
                if (c + 1) % line == 0 or COST[p, c] >= HALF_BIG or COST[p, c + 1] >= HALF_BIG:
                    continue
                r0 = X[p, s] + DX[p, c, s] - b
                r1 = X[p, s] + DX[p, c + 1, s] - b
                if r0 * r1 < 0:
                    out_p[n] = p
                    out_c[n] = c
                    out_r0[n] = r0
                    out_r1[n] = r1
                    out_t[n] = q
                    n += 1
        if not include_exact:
            continue
        for p in range(P):
            for c in range(C):
                if COST[p, c] >= HALF_BIG or X[p, s] + DX[p, c, s] - b != 0.0:
                    continue
                lo = min(c, C - 2)
                out_p[n] = p
                out_c[n] = lo
                if c == lo:  # the pair (c, c + 1), the root at its start
                    out_r0[n] = 0.0
                    out_r1[n] = X[p, s] + DX[p, min(c + 1, C - 1), s] - b
                else:  # the last candidate: the pair (c - 1, c), the root at its end
                    out_r0[n] = X[p, s] + DX[p, lo % C, s] - b
                    out_r1[n] = 0.0
                out_t[n] = q
                n += 1
    return n


@njit(cache=True)
def totals(Vn, A0n, A1n, inv0, inv1, xlo, xhi, tol, x0, x1, DX, COST, out):
    """Arc cost plus cost-to-go of each row ``(DX[r], COST[r])`` from the actual state (x0, x1)
    (the forward pass: cubic interpolation where its stencil is feasible, :func:`value_smooth`)."""
    box = _box(xlo, xhi, tol)
    for r in range(COST.size):
        if COST[r] >= HALF_BIG:
            out[r] = BIG
            continue
        v = value_smooth(Vn, A0n, A1n, inv0, inv1, box, x0 + DX[r, 0], x1 + DX[r, 1])
        out[r] = BIG if v >= HALF_BIG else COST[r] + v


@njit(cache=True)
def _fill_line(V, S, coords, kappa, l, along0):
    """Fill the infeasible nodes of one line from its nearest feasible node, ``kappa`` per unit."""
    n = coords.size
    left = np.full(n, -1)
    last = -1
    for i in range(n):
        if (V[i, l] if along0 else V[l, i]) < HALF_BIG:
            last = i
        left[i] = last
    nxt = -1
    for i in range(n - 1, -1, -1):
        v = V[i, l] if along0 else V[l, i]
        if v < HALF_BIG:
            nxt = i
            continue
        g = left[i]
        if nxt >= 0 and (g < 0 or coords[nxt] - coords[i] < coords[i] - coords[g]):
            g = nxt
        if g < 0:
            continue
        val = (V[g, l] if along0 else V[l, g]) + kappa * abs(coords[i] - coords[g])
        if along0:
            V[i, l] = val
            S[i, l] = True
        else:
            V[l, i] = val
            S[l, i] = True


@njit(cache=True)
def soften(V, P, A0, A1, kappa):
    """Give the infeasible nodes a steep penalty from the nearest feasible node of their line,
    along the first axis and then the second (for what stays infeasible); flag them in ``P``
    (which flags on entry the nodes whose value reads a penalised node).

    ``kappa`` (per axis, updated in place): ten times the steepest slope of the cost-to-go along
    the axis between nodes free of penalties (not in ``P``), and at least ten times their spread
    over the axis' range, never lower than at the steps after (see the module docstring).
    Returns the number of nodes left infeasible (all, if none was feasible).
    """
    n0, n1 = V.shape
    vmin = BIG
    vmax = -BIG
    nbad = 0
    for i in range(n0):
        for l in range(n1):
            if V[i, l] >= HALF_BIG:
                nbad += 1
            elif not P[i, l]:
                vmin = min(vmin, V[i, l])
                vmax = max(vmax, V[i, l])
    spread = vmax - vmin if vmax >= vmin else 0.0
    for axis in range(2):
        n = n0 if axis == 0 else n1
        if n == 1:
            continue
        a = A0 if axis == 0 else A1
        slope = 0.0
        for l in range(n1 if axis == 0 else n0):
            for i in range(n - 1):
                p, q = (V[i, l], V[i + 1, l]) if axis == 0 else (V[l, i], V[l, i + 1])
                fp, fq = (P[i, l], P[i + 1, l]) if axis == 0 else (P[l, i], P[l, i + 1])
                if not (fp or fq or p >= HALF_BIG or q >= HALF_BIG):
                    slope = max(slope, abs(q - p) / (a[i + 1] - a[i]))
        kappa[axis] = max(kappa[axis], 10.0 * slope, 10.0 * spread / (a[n - 1] - a[0]))
    if nbad == 0 or nbad == n0 * n1:
        return nbad
    for axis in range(2):
        n = n0 if axis == 0 else n1
        if n == 1:
            continue
        for l in range(n1 if axis == 0 else n0):
            _fill_line(V, P, A0 if axis == 0 else A1, kappa[axis], l, axis == 0)
    left = 0
    for i in range(n0):
        for l in range(n1):
            if V[i, l] >= HALF_BIG:
                left += 1
    return left


@njit(cache=True)
def _node_slope(V, S, a, i, l, axis):
    """Slope of V at node (i, l) along ``axis`` (coordinates ``a``): the mean of the adjacent
    cell slopes whose nodes are feasible and not at the edge (S); NaN if none."""
    n = a.size
    tot = 0.0
    cnt = 0
    for side in range(2):
        p = i - 1 + side
        q = p + 1
        if p < 0 or q > n - 1:
            continue
        vp = V[p, l] if axis == 0 else V[l, p]
        vq = V[q, l] if axis == 0 else V[l, q]
        sp = S[p, l] if axis == 0 else S[l, p]
        sq = S[q, l] if axis == 0 else S[l, q]
        if vp >= HALF_BIG or vq >= HALF_BIG or sp or sq:
            continue
        tot += (vq - vp) / (a[q] - a[p])
        cnt += 1
    return tot / cnt if cnt else math.nan


@njit(cache=True)
def _smooth_slopes(sl, m, kink, floor):
    """False where consecutive cell slopes ``sl[:m]`` show a kink: with three, the two slope
    changes differ by more than half the larger plus ``kink`` of the slope (a constant curvature
    changes the slope evenly; a kink in one cell does not); with two (at the grid's edge, where
    curvature and kink look alike), they differ by more than ``5 kink`` of the slope. False too
    where one cell changes the slope by more than ``5 kink`` of it (a curvature the grid does not
    resolve: the slope then depends on where in the cell the trajectory runs, and a trajectory a
    fraction of a cell from the optimum's reads a co-state that differs by more than ``kink``;
    e.g. the pack temperature's over the approach to its bound). Slopes all below ``floor`` are
    smooth (a co-state of zero)."""
    big = 0.0
    for i in range(m):
        big = max(big, abs(sl[i]))
    if big <= floor or m < 2:
        return True
    if m == 2:
        return abs(sl[1] - sl[0]) <= 5.0 * kink * big
    d1 = sl[1] - sl[0]
    d2 = sl[2] - sl[1]
    if max(abs(d1), abs(d2)) > 5.0 * kink * big:
        return False
    return abs(d1 - d2) <= kink * big + 0.5 * max(abs(d1), abs(d2))


@njit(cache=True)
def gradient_at(V, S, A0, A1, inv0, inv1, y0, y1, kink, floor, out):
    """``dV/dx`` at the state (y0, y1) (node slopes by central differences, bilinearly
    interpolated) into ``out[0:2]``, and into ``out[2:4]`` 1.0 where the slope is resolved: every
    node of the stencil feasible and not at the edge (S), and no kink between the cell slopes around the
    state (:func:`_smooth_slopes`; a kink of the cost-to-go, e.g. where a bound starts to bind, has
    no single slope)."""
    n0, n1 = V.shape
    j0, w0, ok0 = _locate(A0, inv0, y0)
    j1, w1, ok1 = _locate(A1, inv1, y1)
    for axis in range(2):
        out[axis] = math.nan
        out[2 + axis] = 0.0
    if not (ok0 and ok1):
        return
    for axis in range(2):
        if axis == 1 and n1 == 1:
            out[1] = 0.0
            out[3] = 1.0
            continue
        a = A0 if axis == 0 else A1
        j = j0 if axis == 0 else j1
        tot = 0.0
        wsum = 0.0
        ok = True
        for p in range(2):
            for q in range(2):
                if q == 1 and n1 == 1:
                    continue
                wp = 1.0 - w0 if p == 0 else w0
                wq = (1.0 - w1 if q == 0 else w1) if n1 > 1 else 1.0
                i, l = j0 + p, j1 + q
                s = _node_slope(V, S, a, i if axis == 0 else l, l if axis == 0 else i, axis)
                if math.isnan(s):
                    ok = False
                    continue
                tot += wp * wq * s
                wsum += wp * wq
        if wsum <= 0.0:
            continue
        out[axis] = tot / wsum
        other_lo = j1 if axis == 0 else j0
        other_hi = (j1 + 1 if n1 > 1 else j1) if axis == 0 else j0 + 1
        sl = np.empty(3)
        for l in range(other_lo, other_hi + 1):
            m = 0
            for c in range(max(j - 1, 0), min(j + 1, a.size - 2) + 1):
                vp = V[c, l] if axis == 0 else V[l, c]
                vq = V[c + 1, l] if axis == 0 else V[l, c + 1]
                sp = S[c, l] if axis == 0 else S[l, c]
                sq = S[c + 1, l] if axis == 0 else S[l, c + 1]
                if vp >= HALF_BIG or vq >= HALF_BIG or sp or sq:
                    ok = False
                    continue
                sl[m] = (vq - vp) / (a[c + 1] - a[c])
                m += 1
            if ok and not _smooth_slopes(sl, m, kink, floor[axis]):
                ok = False
        out[2 + axis] = 1.0 if ok else 0.0


def warm_up() -> None:
    """Compile (or load from the disk cache) every kernel once."""
    a = np.linspace(0.0, 1.0, 4)
    b = np.zeros(1)
    V = np.zeros((4, 1))
    S = np.zeros((4, 1), dtype=np.bool_)
    lo = np.array([0.0, -np.inf])
    hi = np.array([1.0, np.inf])
    tol = np.zeros(2)
    DX = np.zeros((1, 2, 2))
    COST = np.zeros((1, 2))
    targets = (np.zeros(1, dtype=np.int64), np.ones(1))
    out = (np.empty((4, 1)), np.zeros((4, 1, 2)))
    backward_step(a, b, False, False, DX, COST, 2, a, b, 3.0, 0.0, V, lo, hi, tol, *targets, *out,
                  np.empty((4, 1), dtype=np.int64))
    backward_step_passive0(a, b, True, DX, COST, 2, a, b, 3.0, 0.0, V, lo, hi, tol, *targets, *out,
                           np.empty((4, 1), dtype=np.int64))
    backward_step_1d(a, np.arange(2), np.arange(2), np.zeros((4, 2, 2)), np.zeros((4, 2)), 2, a, 3.0, V, lo, hi, tol,
                     *targets, *out, np.empty((4, 1), dtype=np.int64))
    backward_rows(a, b, np.zeros((4, 2, 2)), np.zeros((4, 2)), 1, a, b, 3.0, 0.0, V, lo, hi, tol, *targets, *out)
    line_minima(a, b, True, True, np.arange(2), np.zeros((4, 2, 2)), np.zeros((4, 2)), 2, a, b, 3.0, 0.0, V, lo, hi,
              tol, np.empty((4, 1), dtype=np.int64))
    edge_weights(out[1], V, a, b, 3.0, 0.0, S, S, S.copy(), S.copy())
    soften(V.copy(), S.copy(), a, b, np.ones(2))
    totals(V, a, b, 3.0, 0.0, lo, hi, tol, 0.5, 0.0, DX[0], COST[0], np.empty(2))
    idx = np.empty(1, dtype=np.int64)
    bracket_pairs(np.zeros((1, 1)), DX, COST, 2, *targets, True, idx, idx.copy(), np.empty(1), np.empty(1), idx.copy())
    gradient_at(V, S, a, b, 3.0, 0.0, 0.5, 0.0, 0.02, np.zeros(2), np.empty(4))
    value_start(V, S, a, b, 3.0, 0.0, 0.5, 0.0)
