"""The step of the causal rollouts' batch on a separable model in C (loaded with ctypes).

:meth:`hevoc.rollout.CausalRollout.run` chooses, at every step and for every strategy of a batch,
the candidate control that minimises ``c + price`` among those that keep the SOE within its
bounds. When the arcs do not depend on the SOE and the price is linear in the SOE increment with a
coefficient per strategy and per sign of the control (ECMS: ``-s p(zeta) E / Q_lhv``, ``s`` the
discharge or the charge factor), that choice is the loop here. The coefficients are computed by
the caller in numpy, in the order numpy computes the price, and the loop adds ``c[m] + K * d[m]``
and keeps the first least value as ``numpy.argmin`` does, so the choices are numpy's to the bit.
Without a C compiler (or with ``HEVOC_COMPILE=0``) :func:`choose` returns None and the caller
stays in numpy.

**The search.** For a batch of four strategies or more (the ECMS sweep: 169 pairs, 2,000
candidates, 340,000 comparisons per step by the plain loop) the step's candidates are split once
into runs of one sign of the control along which ``d`` strictly decreases (a grid of increasing
powers has two, the appended ``u = 0`` a third), and a run whose points ``(d, c)`` are convex (the
slopes ``dc/dd`` do not increase along it, within 1e-9 of their size) is searched in O(log C) per
strategy: its admissible candidates form an interval (``z + d`` decreases), found by bisection
with the plain loop's own test; on it ``H = c + K d`` is unimodal, and bisection on the sign of
its differences lands next to the least value; every candidate within ``tau = 1e-9 (max |c| + |K|
max |d|)`` of the least value found is then evaluated either side, and the first least kept. Every
candidate left out has an exact value more than ``tau`` above the least (unimodality: the
candidates between it and the least value found lie above it), far beyond the rounding of one
``c + K d`` (~1e-16 of that scale), so the loop's float choice is among those evaluated: the
plain loop's choice to the bit. A run that is not convex (a non-convex model) runs the plain
loop, and so does a batch of fewer than four strategies, where sorting the step out costs more
than it saves.
"""

from __future__ import annotations

import ctypes

import numpy as np

__all__ = ["choose", "Chooser"]

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* for each strategy b: the first candidate m with the least c[m] + K d[m] among those with c[m]
   finite and lo <= z[b] + d[m] <= hi, K = Kd[b] if U[m] >= 0 else Kc[b]; -1 if none (the module
   notes give the search and why it is the plain loop's choice) */
static int64_t plain(int64_t m0, int64_t m1, double zb, const double *U, const double *d, const double *c,
                     double kd, double kc, double lo, double hi, double *best_io, int64_t arg) {
    double best = *best_io;
    for (int64_t m = m0; m < m1; m++) {
        double cm = c[m];
        if (!isfinite(cm)) continue;
        double nxt = zb + d[m];
        if (!(nxt >= lo && nxt <= hi)) continue;
        double H = cm + (U[m] >= 0.0 ? kd : kc) * d[m];
        if (H < best || arg < 0) { best = H; arg = m; }
    }
    *best_io = best;
    return arg;
}

/* the step's candidates in runs of one sign of U along which d strictly decreases; a run is
   searchable (flag 1) when its c and d are finite and its points (d, c) convex (the slopes
   dc/dd do not increase with m, within 1e-9 of their size); tau: the run's value scale */
static int64_t runs_of(int64_t C, const double *U, const double *d, const double *c, int64_t *start,
                       char *convex, double *cmax, double *dmax) {
    int64_t n = 0;
    for (int64_t m = 0; m < C; m++) {
        if (m == 0 || ((U[m] >= 0.0) != (U[m - 1] >= 0.0)) || !(d[m] < d[m - 1])) start[n++] = m;
    }
    start[n] = C;
    for (int64_t r = 0; r < n; r++) {
        int64_t m0 = start[r], m1 = start[r + 1];
        char ok = m1 - m0 >= 8;
        double prev = INFINITY, cm = 0.0, dm = 0.0;
        for (int64_t m = m0; ok && m < m1; m++) {
            if (!isfinite(c[m]) || !isfinite(d[m])) { ok = 0; break; }
            if (fabs(c[m]) > cm) cm = fabs(c[m]);
            if (fabs(d[m]) > dm) dm = fabs(d[m]);
            if (m + 1 < m1) {
                double sl = (c[m + 1] - c[m]) / (d[m + 1] - d[m]);
                if (!(sl <= prev + 1e-9 * (fabs(sl) + (isfinite(prev) ? fabs(prev) : 0.0)))) { ok = 0; break; }
                prev = sl;
            }
        }
        convex[r] = ok;
        cmax[r] = cm;
        dmax[r] = dm;
    }
    return n;
}

/* a searchable run [m0, m1): the admissible candidates (z + d within [lo, hi], an interval since d
   decreases) by bisection, the least c + K d on them by bisection on its differences, then every
   candidate within tau of the least value either side; updates (best, arg) as the plain loop does */
static int64_t search(int64_t m0, int64_t m1, double zb, const double *d, const double *c, double K, double lo,
                      double hi, double tau, double *best_io, int64_t arg) {
    int64_t a = m0, b = m1;  /* first m with z + d[m] <= hi */
    while (a < b) { int64_t mid = a + (b - a) / 2; if (zb + d[mid] <= hi) b = mid; else a = mid + 1; }
    int64_t ma = a;
    a = m0; b = m1;  /* first m with z + d[m] < lo */
    while (a < b) { int64_t mid = a + (b - a) / 2; if (zb + d[mid] >= lo) a = mid + 1; else b = mid; }
    int64_t mb = a - 1;
    if (ma > mb) return arg;
    int64_t L = ma, R = mb;
    while (L < R) {
        int64_t mid = L + (R - L) / 2;
        if (c[mid + 1] + K * d[mid + 1] < c[mid] + K * d[mid]) L = mid + 1; else R = mid;
    }
    double best = c[L] + K * d[L];
    int64_t at = L;
    for (int64_t m = L - 1; m >= ma; m--) {
        double H = c[m] + K * d[m];
        if (H > best + tau) break;
        if (H <= best) { best = H; at = m; }
    }
    for (int64_t m = L + 1; m <= mb; m++) {
        double H = c[m] + K * d[m];
        if (H > best + tau) break;
        if (H < best) { best = H; at = m; }
    }
    if (arg < 0 || best < *best_io) { *best_io = best; return at; }
    return arg;
}

int64_t hevoc_causal_choose(int64_t B, int64_t C, const double *z, const double *U, const double *d,
                            const double *c, const double *Kd, const double *Kc, double lo, double hi,
                            int64_t *out) {
    int64_t missing = 0;
    int64_t *start = B >= 4 ? (int64_t *)malloc((size_t)(C + 1) * sizeof(int64_t)) : NULL;
    char *convex = start ? (char *)malloc((size_t)(C + 1)) : NULL;
    double *cmax = convex ? (double *)malloc((size_t)(C + 1) * sizeof(double)) : NULL;
    double *dmax = cmax ? (double *)malloc((size_t)(C + 1) * sizeof(double)) : NULL;
    int64_t n = dmax ? runs_of(C, U, d, c, start, convex, cmax, dmax) : 0;
    for (int64_t b = 0; b < B; b++) {
        double best = INFINITY;
        int64_t arg = -1;
        if (!dmax) {
            arg = plain(0, C, z[b], U, d, c, Kd[b], Kc[b], lo, hi, &best, -1);
        } else {
            for (int64_t r = 0; r < n; r++) {
                int64_t m0 = start[r], m1 = start[r + 1];
                double K = U[m0] >= 0.0 ? Kd[b] : Kc[b];
                if (convex[r]) {
                    double tau = 1e-9 * (cmax[r] + fabs(K) * dmax[r]);
                    arg = search(m0, m1, z[b], d, c, K, lo, hi, tau, &best, arg);
                } else {
                    arg = plain(m0, m1, z[b], U, d, c, Kd[b], Kc[b], lo, hi, &best, arg);
                }
            }
        }
        out[b] = arg;
        if (arg < 0) missing++;
    }
    free(start); free(convex); free(cmax); free(dmax);
    return missing;
}
"""

_LIB = None
_TRIED = False


def _load():
    global _LIB, _TRIED
    if _TRIED:
        return _LIB
    _TRIED = True
    from ._ccompile import compile_c, drop_library

    path, _how = compile_c(_SOURCE, "causal_loops")
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        drop_library(path)
        return None
    vp, i64, f64 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    lib.hevoc_causal_choose.argtypes = [i64, i64, vp, vp, vp, vp, vp, vp, f64, f64, vp]
    lib.hevoc_causal_choose.restype = i64
    _LIB = lib
    return lib


def choose(z, U, d, c, Kd, Kc, lo: float, hi: float):
    """The chosen candidate of every strategy (``(B,)`` int64; see the module notes), or None if
    the C loop is not available or some strategy has no admissible candidate (the caller's numpy
    path then decides, with its fallback to the least violation). ``z``, ``Kd``, ``Kc``: ``(B,)``;
    ``U``, ``d``, ``c``: the step's ``(C,)`` candidates; ``lo``, ``hi``: the SOE window with its
    tolerance."""
    lib = _load()
    if lib is None:
        return None
    arrs = [np.ascontiguousarray(a, dtype=np.float64) for a in (z, U, d, c, Kd, Kc)]
    B, C = arrs[0].size, arrs[1].size
    out = np.empty(B, dtype=np.int64)
    missing = lib.hevoc_causal_choose(B, C, *(a.ctypes.data for a in arrs), float(lo), float(hi), out.ctypes.data)
    return None if missing else out


class Chooser:
    """:func:`choose` on the steps of whole candidate tables ``U``, ``d``, ``c`` (N, C), made once per
    rollout: the tables' addresses are taken once and the step's rows passed by offset, so a step of a
    one-strategy rollout (ECMS, i-ECMS) costs one C call, not six array conversions around it.
    ``available`` is False where the C loop is not (the caller stays in numpy)."""

    def __init__(self, U, d, c):
        self.lib = _load()
        self.available = self.lib is not None
        if not self.available:
            return
        self.tables = [np.ascontiguousarray(a, dtype=np.float64) for a in (U, d, c)]
        self.C = self.tables[0].shape[1]
        self.base = [a.ctypes.data for a in self.tables]
        self.out = None

    def choose(self, k: int, z, Kd, Kc, lo: float, hi: float):
        """:func:`choose` on step ``k`` (``z``, ``Kd``, ``Kc``: ``(B,)``, or numbers for ``Kd``, ``Kc``);
        the array returned is reused by the next call."""
        z = np.ascontiguousarray(z, dtype=np.float64)
        B = z.size
        Kd = np.full(B, Kd, dtype=np.float64) if np.ndim(Kd) == 0 else np.ascontiguousarray(Kd, dtype=np.float64)
        Kc = np.full(B, Kc, dtype=np.float64) if np.ndim(Kc) == 0 else np.ascontiguousarray(Kc, dtype=np.float64)
        if self.out is None or self.out.size != B:
            self.out = np.empty(B, dtype=np.int64)
        off = 8 * self.C * int(k)
        missing = self.lib.hevoc_causal_choose(B, self.C, z.ctypes.data, self.base[0] + off, self.base[1] + off,
                                               self.base[2] + off, Kd.ctypes.data, Kc.ctypes.data, float(lo),
                                               float(hi), self.out.ctypes.data)
        return None if missing else self.out
