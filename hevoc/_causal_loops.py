"""The step of the causal rollouts' batch on a separable model in C (loaded with ctypes).

:meth:`hevoc.rollout.CausalRollout.run` chooses, at every step and for every strategy of a batch,
the candidate control that minimises ``c + price`` among those that keep the SOE within its
bounds. When the arcs do not depend on the SOE and the price is linear in the SOE increment with a
coefficient per strategy and per sign of the control (ECMS: ``-s p(zeta) E / Q_lhv``, ``s`` the
discharge or the charge factor), that choice is the loop here: for a batch of 169 equivalence
factor pairs and 2,000 candidates, the ECMS sweep's 340,000 comparisons per step, which in numpy
take ten array passes. The coefficients are computed by the caller in numpy, in the order numpy
computes the price, and the loop adds ``c[m] + K * d[m]`` and keeps the first least value as
``numpy.argmin`` does, so the choices are numpy's to the bit. Without a C compiler (or with
``HEVOC_COMPILE=0``) :func:`choose` returns None and the caller stays in numpy.
"""

from __future__ import annotations

import ctypes

import numpy as np

__all__ = ["choose"]

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* for each strategy b: the first candidate m with the least c[m] + K d[m] among those with c[m]
   finite and lo <= z[b] + d[m] <= hi, K = Kd[b] if U[m] >= 0 else Kc[b]; -1 if none.

   The step's candidates are split once into the runs of one sign of U (a sorted grid has two), and
   the loop over a run is branch-light: an inadmissible candidate's value is +inf, and a strict <
   keeps the first least value. A strategy whose admissible candidates all have an infinite value
   (none in practice) is taken again by the plain loop, which keeps the first admissible one. */
static int64_t plain(int64_t C, double zb, const double *U, const double *d, const double *c, double kd,
                     double kc, double lo, double hi) {
    double best = INFINITY;
    int64_t arg = -1;
    for (int64_t m = 0; m < C; m++) {
        double cm = c[m];
        if (!isfinite(cm)) continue;
        double nxt = zb + d[m];
        if (!(nxt >= lo && nxt <= hi)) continue;
        double H = cm + (U[m] >= 0.0 ? kd : kc) * d[m];
        if (H < best || arg < 0) { best = H; arg = m; }
    }
    return arg;
}

int64_t hevoc_causal_choose(int64_t B, int64_t C, const double *z, const double *U, const double *d,
                            const double *c, const double *Kd, const double *Kc, double lo, double hi,
                            int64_t *out) {
    double *cc = (double *)malloc((size_t)(C > 0 ? C : 1) * sizeof(double));
    int64_t *start = (int64_t *)malloc((size_t)(C + 1) * sizeof(int64_t));
    if (!cc || !start) {
        free(cc); free(start);
        int64_t missing = 0;
        for (int64_t b = 0; b < B; b++) { out[b] = plain(C, z[b], U, d, c, Kd[b], Kc[b], lo, hi); missing += out[b] < 0; }
        return missing;
    }
    int64_t runs = 0;
    for (int64_t m = 0; m < C; m++) {
        cc[m] = isfinite(c[m]) ? c[m] : INFINITY;
        if (m == 0 || ((U[m] >= 0.0) != (U[m - 1] >= 0.0))) start[runs++] = m;
    }
    start[runs] = C;
    int64_t missing = 0;
    for (int64_t b = 0; b < B; b++) {
        double best = INFINITY;
        int64_t arg = -1, any = 0;
        double zb = z[b];
        for (int64_t r = 0; r < runs; r++) {
            int64_t m0 = start[r], m1 = start[r + 1];
            double K = U[m0] >= 0.0 ? Kd[b] : Kc[b];
            for (int64_t m = m0; m < m1; m++) {
                double nxt = zb + d[m];
                int ok = (nxt >= lo) & (nxt <= hi) & (cc[m] < INFINITY);
                any |= ok;
                double H = ok ? cc[m] + K * d[m] : INFINITY;
                if (H < best) { best = H; arg = m; }
            }
        }
        if (arg < 0 && any) arg = plain(C, zb, U, d, c, Kd[b], Kc[b], lo, hi);
        out[b] = arg;
        if (arg < 0) missing++;
    }
    free(cc); free(start);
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
