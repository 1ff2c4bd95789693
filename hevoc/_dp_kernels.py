"""Compiled inner loops of the dynamic programme (numba, cached on disk).

These loops only interpolate and compare numbers: every model quantity they see (SOE
increments, arc costs) comes from the problem's CasADi Functions, evaluated by
:mod:`hevoc.dp`. ``BIG`` marks an infeasible state or arc; a value ``>= BIG / 2`` is
infeasible wherever it appears.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

BIG = 1e30
HALF_BIG = 0.5e30


@njit(cache=True, inline="always")
def _interp(V, z0, dz, nz, z):
    """Linear interpolation of the grid values V at z; BIG outside the grid or next to an
    infeasible node (conservative: an arc is feasible only if both neighbours are)."""
    x = (z - z0) / dz
    if x < -1e-9 or x > nz - 1 + 1e-9:
        return BIG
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
    a = V[j]
    b = V[j + 1]
    if w <= 1e-12:
        return a
    if w >= 1.0 - 1e-12:
        return b
    if a >= HALF_BIG or b >= HALF_BIG:
        return BIG
    return (1.0 - w) * a + w * b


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
    """A compiled backward step for state-dependent arcs: ``arc(z, u, bus, t, h, e0, e1, e2) ->
    (d, c, fuel)`` and ``bounds(z) -> (P_min, P_max)`` are the problem's CasADi Functions
    compiled by :func:`hevoc.numeric.compiled_scalar`; the arcs are evaluated inside the loop
    (no (grid x controls) arrays)."""

    @njit(parallel=True)
    def step(Vn, z0, dz, U, BUS, t, h, e0, e1, e2, out):
        nz = Vn.size
        M = U.size
        for i in prange(nz):
            z = z0 + i * dz
            if check_bounds:
                lo_i, hi_i = bounds(z)
            best = BIG
            for m in range(M):
                u = U[m]
                d, c, _f = arc(z, u, BUS[m], t, h, e0, e1, e2)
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
