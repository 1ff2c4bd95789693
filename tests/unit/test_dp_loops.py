"""The C loops of the one-state DP's separable path (hevoc.dp.loops): the brute force gives the
numba kernels' floats to the bit; the monotone search gives the brute force's minima (never
below them, within the convexity tolerance above them) on convex, nearly convex and non-convex
cost-to-go rows, with infeasible nodes and arcs leaving the grid; the library heals; a DP solve
on the separable path runs without numba and reports how its steps ran."""

import subprocess
import sys

import numpy as np
import pytest

import hevoc
import hevoc._ccompile as cc
from hevoc.dp import kernels, loops

pytestmark = pytest.mark.skipif(cc._compiler() is None, reason="no C compiler on the PATH")

BIG = loops.BIG


def _case(rng, nz=301, M=120, kind="convex"):
    z0, dz = 0.32, 0.06 / (nz - 1)
    x = np.arange(nz)
    if kind == "convex":
        V = 800.0 + 0.02 * (x - 170.0) ** 2 + 3.0 * x
    elif kind == "kinks":  # convex plus small dips (a landing's kink, a bound's penalty)
        V = 800.0 + 0.02 * (x - 170.0) ** 2
        V[[40, 41, 150, 290]] -= [0.3, 0.1, 2.0, 0.05]
    else:  # rough: far from convex
        V = 800.0 + rng.normal(0.0, 5.0, nz)
    V = V.astype(float)
    lo, hi = sorted(rng.integers(0, nz // 4, 2)) if kind != "convex" else (0, 0)
    V[:lo] = BIG
    if hi:
        V[nz - hi:] = BIG
    d = np.sort(rng.uniform(-40 * dz, 40 * dz, M))[::-1].copy()
    d[:3] = np.round(d[:3] / dz) * dz  # offsets on grid nodes (the snapping)
    c = 0.15 + 1e-4 * rng.uniform(0.0, 3e4, M) + 50.0 * (d / dz) ** 2 * 1e-3
    c[rng.integers(0, M, 4)] = BIG  # inadmissible controls
    return V, z0, dz, d, c


@pytest.mark.parametrize("kind", ["convex", "kinks", "rough"])
def test_brute_force_is_numbas_to_the_bit_and_monotone_is_the_brute_force(kind):
    rng = np.random.default_rng({"convex": 1, "kinks": 2, "rough": 3}[kind])
    for _ in range(20):
        V, z0, dz, d, c = _case(rng, kind=kind)
        ref, brute, fast = (np.empty_like(V) for _ in range(3))
        kernels.backward_separable(V, z0, dz, d, c, ref)
        assert loops.backward_separable(V, z0, dz, d, c, brute, monotone=False) == V.size
        full = loops.backward_separable(V, z0, dz, d, c, fast)
        assert np.array_equal(brute, ref)
        feasible = ref < BIG / 2
        assert np.array_equal(fast < BIG / 2, feasible)
        rel = (fast[feasible] - ref[feasible]) / np.maximum(1.0, np.abs(ref[feasible]))
        assert rel.min() >= -1e-15 and rel.max() <= 10 * loops.CONVEX_TOL
        if kind == "convex":
            assert full == 0  # every row by the monotone search


def test_forward_choose_and_value_match_numba():
    rng = np.random.default_rng(7)
    V, z0, dz, d, c = _case(rng, kind="kinks")
    Vs = np.vstack([V + k for k in range(6)])
    D, C = np.vstack([d] * 5), np.vstack([c + 0.01 * k for k in range(5)])
    out = [(np.empty(5, dtype=np.int64), np.empty(5)) for _ in range(2)]
    for z in (0.33, 0.35, 0.379):
        r0 = kernels.forward_separable(Vs, 0, z0, dz, z, D, C, *out[0])
        r1 = loops.forward_separable(Vs, 0, z0, dz, z, D, C, *out[1])
        assert r0 == r1 and np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
        assert tuple(kernels.choose(V, z0, dz, z, d, c)) == loops.choose(V, z0, dz, z, d, c)
        assert float(kernels.value_at(V, z0, dz, z)) == loops.value_at(V, z0, dz, z)


def test_a_damaged_loops_library_is_rebuilt(tmp_path):
    with hevoc.settings.override(cache_dir=str(tmp_path), compile_kernels=True):
        lib, how = cc.compile_c(loops._SOURCE, "dp_loops")
        assert how == "compiled" and lib.exists()
        with open(lib, "r+b") as fh:
            fh.truncate(lib.stat().st_size // 2)
        cc._FAILED.clear()
        again, how = cc.compile_c(loops._SOURCE, "dp_loops")
        assert how == "compiled" and again == lib and cc._verified(lib)


def test_separable_dp_runs_without_numba_and_says_how():
    code = ("import sys, hevoc\np = hevoc.load_problem('ecocar_phev', cycle='us06', mode='cs')\n"
            "s = hevoc.solve(p, method='dp', grid_soe=201, grid_control=101)\n"
            "with hevoc.settings.override(dp_monotone=False):\n"
            "    b = hevoc.solve(p, method='dp', grid_soe=201, grid_control=101)\n"
            "d = s.diagnostics\n"
            "print('numba' in sys.modules, d['loops'], d['backward_search'], b.diagnostics['backward_search'],"
            " d['full_rows'] < d['backward_rows'] // 10, abs(s.fuel_g / b.fuel_g - 1) < 1e-9)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "C", "monotone", "full", "True", "True"]


@pytest.mark.parametrize("kind", ["convex", "kinks", "rough"])
def test_the_chunk_in_one_call_is_the_step_by_step_loop_to_the_bit(kind):
    """backward_chunk (the steps of a chunk in one call of C, each softened in C) gives the cost-to-go,
    the penalty masks and the full-search count of backward_separable + Grid.soften step by step,
    with infeasible nodes at both ends of the last row (softened, then searched on)."""
    from hevoc.dp.grid import Grid

    rng = np.random.default_rng(7)
    V1, z0, dz, _d, _c = _case(rng, kind=kind)
    V1[:60] = BIG  # beyond the longest arc (40 cells): the first step's lowest nodes are infeasible
    grid = Grid(z0, z0 + dz * (V1.size - 1), V1.size)
    steps = 40
    d = np.empty((steps, 120))
    c = np.empty((steps, 120))
    for j in range(steps):
        _, _, d[j], c[j] = _case(np.random.default_rng(100 + j), kind=kind)[1:]
    Va = np.empty((steps + 1, V1.size))
    Va[steps] = V1
    Vb = Va.copy()
    sa = np.zeros(Va.shape, dtype=bool)
    sb = sa.copy()
    full_b, out = 0, np.empty(V1.size)
    for k in range(steps - 1, -1, -1):
        full_b += loops.backward_separable(Vb[k + 1], grid.lo, grid.step, d[k], c[k], out)
        Vb[k] = out
        sb[k] = grid.soften(Vb[k])
    full_a = loops.backward_chunk(Va, sa, grid.nodes, grid.lo, grid.step, d, c, 0, 0, steps)
    assert np.array_equal(Va, Vb) and np.array_equal(sa, sb) and full_a == full_b
    assert sb[steps - 1, :20].all()  # the softening ran
