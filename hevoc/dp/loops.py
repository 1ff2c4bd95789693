"""The loops of the one-state DP's separable path in C (loaded with ctypes), with a monotone search.

The separable path (:class:`hevoc.dp.arcs.SeparableArcs`: arcs that do not depend on the SOE)
needs four loops: the backward step ``out[i] = min_m c[m] + V(z_i + d[m])``, the forward choice,
one choice and one interpolation. Here they are plain C, compiled once per machine into hevoc's
cache (:func:`hevoc._ccompile.compile_c`, verified and healed like every compiled library) and
called through ctypes: a command-line DP neither imports numba (0.3 s) nor pays its first
dispatch (0.3 s, loading the on-disk kernels). They do what the numba kernels of
:mod:`hevoc.dp.kernels` do, operation for operation (the same interpolation, the same snapping of
near-integer offsets, the same strict ``<``), so both give the same floats; without a C compiler
(or with ``HEVOC_COMPILE=0``) the numba kernels run.

**The monotone backward step.** The brute-force step costs ``grid_soe x candidates`` per step.
When ``V_{k+1}`` is convex on its feasible nodes (an interval of the grid; checked on every step:
second differences ``>= -1e-12`` of the values' scale), the matrix ``A[i, m] = c[m] + V(z_i + d[m])``
with the candidates sorted by ``d`` satisfies the inverse quadrangle inequality (``c`` cancels;
the linear interpolation of convex samples is convex): the row minima sit at non-increasing
columns, and the infeasible entries (an arc leaving the feasible nodes) form a staircase shifting
the same way. The rows' minima are then found by divide and conquer on the rows (the middle row
searched over its admissible columns, the halves above and below over the columns on their side
of its argmin): ``O((grid_soe + candidates) log grid_soe)`` per step. Each minimum is an entry
``A[i, m]`` computed as the brute force computes it, so the cost-to-go is the brute force's, to
the bit where no tie is broken otherwise. A step whose ``V_{k+1}`` fails the check (a penalised
node, a non-convex tail near a fixed final SOE) runs the brute force; the Solution reports how
many steps ran each way (``monotone_steps``).
"""

from __future__ import annotations

import ctypes

import numpy as np

__all__ = ["BIG", "HALF_BIG", "backward_separable", "backward_chunk", "forward_separable", "choose", "value_at",
           "warm_up", "backend", "CONVEX_TOL"]

BIG = 1e30
HALF_BIG = 0.5e30
#: relative tolerance of the convexity check of V_{k+1} (second differences against the values' scale)
CONVEX_TOL = 1e-12

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#define BIG 1e30
#define HALF_BIG 0.5e30

static double interp(const double *V, double z0, double dz, int64_t nz, double z) {
    double x = (z - z0) / dz;
    if (x < -1e-9 || x > (double)(nz - 1) + 1e-9) return BIG;
    int64_t j = (int64_t)floor(x);
    if (j < 0) j = 0;
    if (j > nz - 2) j = nz - 2;
    double w = x - (double)j;
    if (w < 0.0) w = 0.0;
    if (w > 1.0) w = 1.0;
    double a = V[j], b = V[j + 1];
    if (w <= 1e-12) return a;
    if (w >= 1.0 - 1e-12) return b;
    if (a >= HALF_BIG || b >= HALF_BIG) return BIG;
    return (1.0 - w) * a + w * b;
}

double hevoc_value_at(const double *V, int64_t nz, double z0, double dz, double z) {
    return interp(V, z0, dz, nz, z);
}

static void offsets(const double *d, int64_t M, double dz, int64_t *jm, double *wm) {
    for (int64_t m = 0; m < M; m++) {
        double e = d[m] / dz;
        double f = floor(e);
        double w = e - f;
        if (w > 1.0 - 1e-9) { f += 1.0; w = 0.0; }
        else if (w < 1e-9) { w = 0.0; }
        jm[m] = (int64_t)f;
        wm[m] = w;
    }
}

/* the arc (i, m) as the brute force evaluates it; BIG if infeasible */
static double entry(const double *Vn, int64_t nz, int64_t i, double cm, int64_t jmm, double w) {
    int64_t j = i + jmm;
    if (j < 0 || j > nz - 1 || (w > 0.0 && j > nz - 2)) return BIG;
    double a = Vn[j], v;
    if (w > 0.0) {
        double b = Vn[j + 1];
        if (a >= HALF_BIG || b >= HALF_BIG) return BIG;
        v = a + w * (b - a);
    } else {
        if (a >= HALF_BIG) return BIG;
        v = a;
    }
    return cm + v;
}

static void brute(const double *Vn, int64_t nz, const double *c, int64_t M, const int64_t *jm,
                  const double *wm, double *out) {
    for (int64_t i = 0; i < nz; i++) {
        double best = BIG;
        for (int64_t m = 0; m < M; m++) {
            double cm = c[m];
            if (cm >= HALF_BIG) continue;
            double tot = entry(Vn, nz, i, cm, jm[m], wm[m]);
            if (tot < best) best = tot;
        }
        out[i] = best;
    }
}

typedef struct { int64_t j; double w; double c; int64_t m; } cand;

static int by_offset(const void *pa, const void *pb) {
    const cand *a = (const cand *)pa, *b = (const cand *)pb;
    if (a->j != b->j) return a->j < b->j ? -1 : 1;
    if (a->w != b->w) return a->w < b->w ? -1 : 1;
    if (a->m != b->m) return a->m < b->m ? -1 : 1;
    return 0;
}

typedef struct {
    const double *Vn; int64_t nz; const cand *s; const int64_t *fa; const int64_t *fb; double *out; int64_t *arg;
} problem;

/* rows ilo..ihi, their minima among the sorted candidates mlo..mhi (non-increasing argmin) */
static void rows(const problem *P, int64_t ilo, int64_t ihi, int64_t mlo, int64_t mhi) {
    while (ilo <= ihi) {
        int64_t mid = ilo + (ihi - ilo) / 2;
        int64_t lo = P->fa[mid] > mlo ? P->fa[mid] : mlo;
        int64_t hi = P->fb[mid] < mhi ? P->fb[mid] : mhi;
        double best = BIG;
        int64_t arg = -1;
        for (int64_t q = lo; q <= hi; q++) {
            double tot = entry(P->Vn, P->nz, mid, P->s[q].c, P->s[q].j, P->s[q].w);
            if (tot < best) { best = tot; arg = q; }
        }
        P->out[mid] = best;
        P->arg[mid] = arg;
        if (arg < 0) {  /* nothing admissible in the range: both halves keep the whole range */
            rows(P, ilo, mid - 1, mlo, mhi);
            ilo = mid + 1;
            continue;
        }
        rows(P, ilo, mid - 1, arg, mhi);  /* rows above: argmin at or after this one */
        ilo = mid + 1;
        mhi = arg;
    }
}

/* returns the rows the monotone search left to the brute force (0 .. nz), nz + 1 if the whole step
   ran by brute force (the feasible nodes are not one interval), -1 if out of memory */
int64_t hevoc_backward_separable(const double *Vn, int64_t nz, double z0, double dz, const double *d,
                                 const double *c, int64_t M, double *out, int64_t allow_monotone,
                                 double tol) {
    (void)z0;
    size_t MM = (size_t)(M > 0 ? M : 1), NZ = (size_t)(nz > 0 ? nz : 1);
    int64_t *jm = (int64_t *)malloc(sizeof(int64_t) * MM);
    double *wm = (double *)malloc(sizeof(double) * MM);
    cand *s = (cand *)malloc(sizeof(cand) * MM);
    int64_t *fa = (int64_t *)malloc(sizeof(int64_t) * NZ);
    int64_t *fb = (int64_t *)malloc(sizeof(int64_t) * NZ);
    int64_t *arg = (int64_t *)malloc(sizeof(int64_t) * NZ);
    int64_t *h = (int64_t *)malloc(sizeof(int64_t) * NZ);
    double *Vc = (double *)malloc(sizeof(double) * NZ);
    char *same = (char *)malloc(NZ);
    int64_t ret = -1;
    if (!jm || !wm || !s || !fa || !fb || !arg || !h || !Vc || !same) goto done;
    offsets(d, M, dz, jm, wm);
    int64_t a = -1, b = -1;
    for (int64_t i = 0; i < nz; i++)
        if (Vn[i] < HALF_BIG) { if (a < 0) a = i; b = i; }  /* the first and last feasible nodes */
    int64_t ok = allow_monotone && a >= 0;
    for (int64_t i = a; ok && i <= b; i++)
        if (Vn[i] >= HALF_BIG) ok = 0;  /* the feasible nodes are not one interval */
    if (!ok) {
        brute(Vn, nz, c, M, jm, wm, out);
        ret = nz + 1;
        goto done;
    }
    /* Vc: Vn where it lies within tol of its lower convex hull, the hull where it lies above */
    int64_t top = 0;
    for (int64_t i = a; i <= b; i++) {
        while (top >= 2) {
            int64_t p = h[top - 2], q = h[top - 1];
            if ((Vn[q] - Vn[p]) * (double)(i - p) >= (Vn[i] - Vn[p]) * (double)(q - p)) top--;
            else break;
        }
        h[top++] = i;
    }
    for (int64_t i = 0; i < nz; i++) { Vc[i] = Vn[i]; same[i] = 1; }
    for (int64_t t = 0; t + 1 < top; t++) {
        int64_t p = h[t], q = h[t + 1];
        for (int64_t i = p + 1; i < q; i++) {
            double line = Vn[p] + (Vn[q] - Vn[p]) * (double)(i - p) / (double)(q - p);
            double scale = fabs(Vn[i]) > 1.0 ? fabs(Vn[i]) : 1.0;
            if (Vn[i] - line > tol * scale) { Vc[i] = line < Vn[i] ? line : Vn[i]; same[i] = 0; }
        }
    }
    int64_t n = 0;
    for (int64_t m = 0; m < M; m++)
        if (c[m] < HALF_BIG) { s[n].j = jm[m]; s[n].w = wm[m]; s[n].c = c[m]; s[n].m = m; n++; }
    qsort(s, (size_t)n, sizeof(cand), by_offset);
    /* admissible candidates of row i: a <= i + j and i + j + (w > 0) <= b, an interval [fa, fb]
       of the sorted list whose ends do not increase with i */
    int64_t lo = 0, hi = n - 1;
    while (lo < n && s[lo].j < a) lo++;
    while (hi >= 0 && s[hi].j + (s[hi].w > 0.0) > b) hi--;
    for (int64_t i = 0; i < nz; i++) {
        while (lo > 0 && s[lo - 1].j >= a - i) lo--;
        while (hi >= 0 && s[hi].j + (s[hi].w > 0.0) > b - i) hi--;
        fa[i] = lo;
        fb[i] = hi;
        out[i] = BIG;
        arg[i] = -1;
    }
    problem P = {Vc, nz, s, fa, fb, out, arg};
    if (n > 0) rows(&P, 0, nz - 1, 0, n - 1);
    /* a row whose minimum on Vc lands where Vc is Vn has its minimum on Vn (Vc <= Vn): the same
       entry; any other row is searched in full on Vn */
    ret = 0;
    for (int64_t i = 0; i < nz; i++) {
        int64_t q = arg[i];
        if (q < 0) {
            if (fa[i] > fb[i]) continue;  /* no admissible candidate: BIG */
        } else {
            int64_t j = i + s[q].j;
            if (same[j] && (s[q].w <= 0.0 || same[j + 1])) continue;
        }
        double best = BIG;
        for (int64_t m = 0; m < M; m++) {
            if (c[m] >= HALF_BIG) continue;
            double tot = entry(Vn, nz, i, c[m], jm[m], wm[m]);
            if (tot < best) best = tot;
        }
        out[i] = best;
        ret++;
    }
done:
    free(jm); free(wm); free(s); free(fa); free(fb); free(arg); free(h); free(Vc); free(same);
    return ret;
}

/* Grid.soften (hevoc.dp.grid), operation for operation: the infeasible nodes of Vk (>= HALF_BIG)
   replaced in place by V_edge + kappa |z - z_edge| from the nearest feasible node (the left one on a
   tie), kappa ten times the largest of the steepest slope between neighbouring feasible nodes, the
   feasible values' spread over the grid's width, and 1; bad[i] = 1 where node i was replaced */
static void soften(double *Vk, const double *zg, int64_t nz, unsigned char *bad) {
    int64_t nbad = 0, first = -1, last = -1;
    for (int64_t i = 0; i < nz; i++) {
        bad[i] = Vk[i] >= BIG / 2;
        if (bad[i]) nbad++;
        else { if (first < 0) first = i; last = i; }
    }
    if (nbad == 0 || first < 0) return;
    double dzg = zg[1] - zg[0], slope = 0.0, vmax = -INFINITY, vmin = INFINITY;
    for (int64_t i = first; i <= last; i++) {
        if (bad[i]) continue;
        if (Vk[i] > vmax) vmax = Vk[i];
        if (Vk[i] < vmin) vmin = Vk[i];
        if (i + 1 < nz && !bad[i + 1]) {
            double s = fabs(Vk[i + 1] - Vk[i]) / dzg;
            if (s > slope) slope = s;
        }
    }
    double kappa = slope, spread = (vmax - vmin) / (zg[nz - 1] - zg[0]);
    if (spread > kappa) kappa = spread;
    if (1.0 > kappa) kappa = 1.0;
    kappa = 10.0 * kappa;
    int64_t left = first;  /* the last feasible node before i (the first one before any) */
    for (int64_t i = 0; i < nz; i++) {
        if (!bad[i]) { left = i; continue; }
        int64_t right = i + 1;
        while (right < nz && bad[right]) right++;
        if (right >= nz) right = last;
        int64_t near = fabs(zg[i] - zg[left]) <= fabs(zg[i] - zg[right]) ? left : right;
        Vk[i] = Vk[near] + kappa * fabs(zg[i] - zg[near]);
    }
}

/* the backward steps k1 - 1 down to k0 of a chunk whose candidates' arcs (d, c: one row of M per step)
   start at step c0: V[k] from V[k + 1] (hevoc_backward_separable), then softened (soften, mask in
   soft[k]); V and soft are (steps + 1) x nz. Returns the rows searched in full (as the Python loop
   adds them), -1 if out of memory. */
int64_t hevoc_backward_chunk(double *V, unsigned char *soft, int64_t nz, double z0, double dz, const double *zg,
                             const double *d, const double *c, int64_t M, int64_t c0, int64_t k0, int64_t k1,
                             int64_t allow_monotone, double tol) {
    int64_t full = 0;
    for (int64_t k = k1 - 1; k >= k0; k--) {
        int64_t r = hevoc_backward_separable(V + (k + 1) * nz, nz, z0, dz, d + (k - c0) * M, c + (k - c0) * M, M,
                                             V + k * nz, allow_monotone, tol);
        if (r < 0) return -1;
        full += r < nz ? r : nz;
        soften(V + k * nz, zg, nz, soft + k * nz);
    }
    return full;
}

static int64_t pick(const double *Vn, int64_t nz, double z0, double dz, double z, const double *d,
                    const double *c, int64_t M, double *best_out) {
    double best = BIG;
    int64_t arg = -1;
    for (int64_t m = 0; m < M; m++) {
        if (c[m] >= HALF_BIG) continue;
        double v = interp(Vn, z0, dz, nz, z + d[m]);
        if (v >= HALF_BIG) continue;
        double tot = c[m] + v;
        if (tot < best) { best = tot; arg = m; }
    }
    *best_out = best;
    return arg;
}

int64_t hevoc_choose(const double *Vn, int64_t nz, double z0, double dz, double z, const double *d,
                     const double *c, int64_t M, double *best_out) {
    return pick(Vn, nz, z0, dz, z, d, c, M, best_out);
}

int64_t hevoc_forward_separable(const double *V, int64_t nz, int64_t k0, double z0, double dz, double zeta,
                                const double *d, const double *c, int64_t steps, int64_t M,
                                int64_t *out_m, double *out_z) {
    double z = zeta, best;
    for (int64_t j = 0; j < steps; j++) {
        int64_t arg = pick(V + (k0 + j + 1) * nz, nz, z0, dz, z, d + j * M, c + j * M, M, &best);
        if (arg < 0) return k0 + j;
        out_m[j] = arg;
        z = z + d[j * M + arg];
        out_z[j] = z;
    }
    return -1;
}
"""

_LIB = None
#: "C" (the compiled library), "numba" (hevoc.dp.kernels: no C compiler, or compiling off), or None
_BACKEND = None
_WHY = ""


def _load():
    """The ctypes library, or None (then the numba kernels run; :func:`backend` says why)."""
    global _LIB, _BACKEND, _WHY
    if _BACKEND is not None:
        return _LIB
    from .._ccompile import compile_c, drop_library

    path, how = compile_c(_SOURCE, "dp_loops")
    lib = None
    if path is not None:
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as exc:  # a verified library the loader refuses: rebuilt by the next process
            drop_library(path)
            how = f"loading failed ({exc})"
    if lib is None:
        _BACKEND, _WHY = "numba", how
        return None
    vp, i64, f64 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    lib.hevoc_backward_separable.argtypes = [vp, i64, f64, f64, vp, vp, i64, vp, i64, f64]
    lib.hevoc_backward_separable.restype = i64
    lib.hevoc_backward_chunk.argtypes = [vp, vp, i64, f64, f64, vp, vp, vp, i64, i64, i64, i64, i64, f64]
    lib.hevoc_backward_chunk.restype = i64
    lib.hevoc_forward_separable.argtypes = [vp, i64, i64, f64, f64, f64, vp, vp, i64, i64, vp, vp]
    lib.hevoc_forward_separable.restype = i64
    lib.hevoc_choose.argtypes = [vp, i64, f64, f64, f64, vp, vp, i64, vp]
    lib.hevoc_choose.restype = i64
    lib.hevoc_value_at.argtypes = [vp, i64, f64, f64, f64]
    lib.hevoc_value_at.restype = f64
    _LIB, _BACKEND, _WHY = lib, "C", "compiled"
    return lib


def backend() -> tuple[str, str]:
    """``(backend, reason)``: ``("C", "compiled")`` or ``("numba", why the C loops are not used)``."""
    _load()
    return _BACKEND, _WHY


def _f64(a):
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a, a.ctypes.data


def backward_separable(Vn, z0, dz, d, c, out, monotone: bool = True) -> int:
    """``out[i] = min_m c[m] + V(z_i + d[m])`` (:func:`hevoc.dp.kernels.backward_separable`);
    returns the rows searched in full (all of them, ``Vn.size``, where the monotone search did not
    run; see the module notes)."""
    lib = _load()
    if lib is None:
        from . import kernels

        kernels.backward_separable(Vn, z0, dz, d, c, out)
        return Vn.size
    Vn, pv = _f64(Vn)
    d, pd_ = _f64(d)
    c, pc = _f64(c)
    assert out.dtype == np.float64 and out.flags.c_contiguous and out.size == Vn.size
    r = lib.hevoc_backward_separable(pv, Vn.size, float(z0), float(dz), pd_, pc, d.size, out.ctypes.data,
                                     int(bool(monotone)), CONVEX_TOL)
    if r < 0:
        raise MemoryError("dynamic programming: no memory for a backward step's candidate table")
    return min(int(r), Vn.size)


def backward_chunk(V, soft, nodes, z0, dz, d, c, c0, k0, k1, monotone: bool = True):
    """The backward steps ``k1 - 1`` down to ``k0`` in one call of C: ``V[k]`` from ``V[k + 1]``
    (:func:`backward_separable` on the row ``k - c0`` of the chunk's arcs ``d``, ``c``), then
    softened in place as :meth:`hevoc.dp.grid.Grid.soften` does (``nodes``: the grid's), its mask in
    ``soft[k]``; the floats of the step-by-step loop. Returns the rows searched in full, or None
    where the C loops are not available (the caller then steps in Python)."""
    lib = _load()
    if lib is None:
        return None
    assert V.dtype == np.float64 and V.flags.c_contiguous and soft.dtype == np.bool_ and soft.flags.c_contiguous
    assert V.shape == soft.shape and V.shape[1] == nodes.size
    nodes, pn = _f64(nodes)
    d, pd_ = _f64(d)
    c, pc = _f64(c)
    assert d.shape == c.shape and c0 <= k0 <= k1 <= c0 + d.shape[0] and k1 < V.shape[0]
    r = lib.hevoc_backward_chunk(V.ctypes.data, soft.ctypes.data, V.shape[1], float(z0), float(dz), pn, pd_, pc,
                                 d.shape[1], int(c0), int(k0), int(k1), int(bool(monotone)), CONVEX_TOL)
    if r < 0:
        raise MemoryError("dynamic programming: no memory for a backward step's candidate table")
    return int(r)


def forward_separable(V, k0, z0, dz, zeta, d, c, out_m, out_z) -> int:
    """:func:`hevoc.dp.kernels.forward_separable`: the forward choice along the steps of ``d``, ``c``."""
    lib = _load()
    if lib is None:
        from . import kernels

        return int(kernels.forward_separable(V, k0, z0, dz, zeta, d, c, out_m, out_z))
    V, pv = _f64(V)
    d, pd_ = _f64(d)
    c, pc = _f64(c)
    assert out_m.dtype == np.int64 and out_m.flags.c_contiguous and out_z.flags.c_contiguous
    return int(lib.hevoc_forward_separable(pv, V.shape[1], int(k0), float(z0), float(dz), float(zeta), pd_, pc,
                                           d.shape[0], d.shape[1], out_m.ctypes.data, out_z.ctypes.data))


def choose(Vn, z0, dz, z, d, c):
    """:func:`hevoc.dp.kernels.choose`: ``(index, total)`` of the best candidate from ``z``."""
    lib = _load()
    if lib is None:
        from . import kernels

        return kernels.choose(Vn, z0, dz, z, d, c)
    Vn, pv = _f64(Vn)
    d, pd_ = _f64(d)
    c, pc = _f64(c)
    best = ctypes.c_double()
    arg = lib.hevoc_choose(pv, Vn.size, float(z0), float(dz), float(z), pd_, pc, d.size, ctypes.addressof(best))
    return int(arg), float(best.value)


def value_at(V, z0, dz, z) -> float:
    """:func:`hevoc.dp.kernels.value_at`: the interpolated cost-to-go at ``z``."""
    lib = _load()
    if lib is None:
        from . import kernels

        return float(kernels.value_at(V, z0, dz, z))
    V, pv = _f64(V)
    return float(lib.hevoc_value_at(pv, V.size, float(z0), float(dz), float(z)))


def warm_up() -> None:
    """Load the C loops (compiled once per machine), else compile or load the numba kernels."""
    if _load() is None:
        from . import kernels

        kernels.warm_up()
