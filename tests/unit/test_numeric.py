"""numpy evaluation of CasADi Functions: identical to CasADi on every Function of a problem."""

import casadi as ca
import numpy as np
import pytest

import hevoc
from hevoc.numeric import numpy_function


def random_inputs(f, n, rng):
    args = []
    for i in range(f.n_in()):
        name = f.name_in(i)
        rows = f.nnz_in(i)
        if "zeta" in name or name in ("i0",) and f.n_in() <= 2:
            a = rng.uniform(0.3, 0.4, (rows, n))
        elif "P" in name:
            a = rng.uniform(-5e4, 2.5e4, (rows, n))
        else:
            a = rng.uniform(0.0, 2.0, (rows, n))
        args.append(a[0] if rows == 1 else a)
    return args


@pytest.mark.parametrize("voc_table", [False, True])
def test_matches_casadi_on_every_problem_function(voc_table):
    from conftest import voc_problem

    p = voc_problem(cycle="us06") if voc_table else hevoc.load_problem("ecocar_phev", cycle="us06", mode="cd")
    rng = np.random.default_rng(1)
    n = 257
    for name, f in p.functions().items():
        if name in ("simulate",):
            continue
        args = random_inputs(f, n, rng)
        got = numpy_function(f)(*args)
        want = f.map(n)(*[a.reshape(1, -1) if a.ndim == 1 else a for a in args])
        want = want if isinstance(want, (list, tuple)) else [want]
        for g, w in zip(got, want):
            np.testing.assert_allclose(np.asarray(g).reshape(-1), np.asarray(w).T.reshape(-1) if np.asarray(g).ndim > 1 else np.asarray(w).reshape(-1), rtol=1e-12, atol=1e-12, err_msg=name)


def test_a_function_built_again_reuses_its_translation():
    """Two Functions of the same graph (a problem built again) share one translation; another
    graph, or the same graph under another name, gets its own."""
    def make(c, name="g"):
        x = ca.SX.sym("x")
        return ca.Function(name, [x], [ca.sin(x) * c + x**2])

    a, b, other, renamed = (numpy_function(f) for f in (make(2.0), make(2.0), make(3.0), make(2.0, "h")))
    assert a is b and other is not a and renamed is not a
    x = np.linspace(-1.0, 1.0, 7)
    np.testing.assert_array_equal(a(x)[0], np.asarray(make(2.0)(x.reshape(1, -1))).ravel())
    np.testing.assert_array_equal(other(x)[0], np.asarray(make(3.0)(x.reshape(1, -1))).ravel())


def test_unknown_operation_is_reported():
    x = ca.SX.sym("x")
    interp = ca.interpolant("t", "linear", [[0.0, 1.0]], [0.0, 2.0])
    f = ca.Function("f", [x], [interp(x)])
    with pytest.raises((NotImplementedError, RuntimeError)):
        numpy_function(f)


def test_compiled_scalar_matches_casadi():
    from conftest import voc_problem

    from hevoc.numeric import compiled_scalar

    p = voc_problem(cycle="us06")
    f = p.functions()["arc_increment"]
    g = compiled_scalar(f)
    rng = np.random.default_rng(2)
    for _ in range(20):
        z, u = rng.uniform(0.32, 0.38), rng.uniform(-4e4, 2.5e4)
        bus, t, h = rng.uniform(0, 5e4), rng.uniform(0, 600), 1.0
        e = rng.uniform(0, 2, f.size1_in(5))
        want = [float(x) for x in f(z, u, bus, t, h, e)]
        np.testing.assert_allclose(g(z, u, bus, t, h, e), want, rtol=1e-13, atol=1e-15)
    lo, hi = compiled_scalar(p.functions()["power_bounds"])(0.35)
    np.testing.assert_allclose([lo, hi], [float(x) for x in p.functions()["power_bounds"](0.35)], rtol=1e-14)


def test_compiled_map_kept_on_disk_gives_the_floats_of_the_one_in_memory(tmp_path):
    """compiled_map(cache=True) writes its four-lane source as a module of the cache folder (loaded from
    there by the next process) and computes the floats of the map compiled in memory, for a count
    that is not a multiple of the lanes."""
    from hevoc.numeric import LANES, compiled_map

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("probe_lanes", [x, y], [ca.sqrt(x) / (1 + y * y), ca.atan2(y, x) - 0.125])
    n = 3 * LANES + 1
    X = np.vstack([np.linspace(0.1, 9.0, n), np.linspace(-2.0, 3.0, n)])
    with hevoc.settings.override(cache_dir=str(tmp_path)):
        disk = compiled_map(f, outputs=(1, 0), cache=True)
    memory = compiled_map(f, outputs=(1, 0))
    assert [p.name.startswith("hevoc_lanes_") for p in (tmp_path / "generated").glob("*.py")] == [True]
    assert disk is not memory and disk.py_func.__module__.startswith("hevoc_lanes_")
    a, b = np.empty((2, n)), np.empty((2, n))
    disk(X, a, n)
    memory(X, b, n)
    assert np.array_equal(a, b) and np.array_equal(a[1], np.sqrt(X[0]) / (1 + X[1] ** 2))


def test_compiled_dp_path_matches_numpy_path():
    """The state-dependent DP path gives the same result compiled or in numpy. Steps of unequal
    length (every seventh US06 sample dropped) keep the arcs from being tabulated, so the two
    solves take those two paths. (They differed by 0.016 % while the compiled forward pass read
    the cost-to-go by a cubic interpolation, and tried controls its backward pass never offered.)"""
    from conftest import voc_problem

    us06 = hevoc.cycles.load("us06")
    keep = np.arange(us06.time_s.size) % 7 != 3
    cycle = hevoc.cycles.Cycle("us06-uneven", us06.time_s[keep], us06.speed_mps[keep])
    p = voc_problem(cycle=cycle)
    a = hevoc.solve(p, method="dp", grid_soe=101, grid_control=31)
    with hevoc.settings.override(dp_compile_above=0):
        b = hevoc.solve(p, method="dp", grid_soe=101, grid_control=31)
    assert (a.diagnostics["arc_path"], b.diagnostics["arc_path"]) == ("numpy", "compiled")
    assert b.cost_g == pytest.approx(a.cost_g, rel=1e-10)


def test_problem_evaluate_numpy_and_fallback_agree_with_casadi(monkeypatch):
    """Problem.evaluate: the numpy translation, and CasADi's map where the translation does not know an
    operation, both equal the mapped Function; a scalar input broadcasts over the points."""
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    rng = np.random.default_rng(3)
    n = p.n_steps
    zeta, P = rng.uniform(0.32, 0.38, n), rng.uniform(-3e4, 2.5e4, n)
    lam = rng.uniform(-2500.0, -2000.0, n)
    args = (zeta, P, p.P_bus_W, p.t_s[:-1], p.exogenous(), lam)
    want = [np.asarray(w).ravel() for w in p.mapped("hamiltonian_u")(*[a.reshape(-1, n) for a in
                                                                         map(np.atleast_2d, args)])]
    got = p.evaluate("hamiltonian_u", *args)
    (rate_scalar_zeta,) = p.evaluate("soe_rate", 0.35, P)
    (rate,) = p.evaluate("soe_rate", np.full(n, 0.35), P)

    def untranslatable(name):
        raise NotImplementedError(name)

    monkeypatch.setattr(p.model_functions, "numpy", untranslatable)
    fallback = p.evaluate("hamiltonian_u", *args)
    (rate_fallback,) = p.evaluate("soe_rate", 0.35, P)
    for g, f, w in zip(got, fallback, want):
        np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(f, w, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(rate_scalar_zeta, rate)
    np.testing.assert_allclose(rate_fallback, rate, rtol=1e-13, atol=1e-18)


def test_unique_below_is_numpys_unique():
    """hevoc.numeric.unique_below gives numpy.unique's sorted values and inverse (any shape,
    repeats, the bound's last value, a single value)."""
    from hevoc.numeric import unique_below

    rng = np.random.default_rng(7)
    for shape, bound in [((3010,), 63210), ((301, 21), 2310), ((5, 4), 20), ((1,), 1)]:
        v = rng.integers(0, bound, size=shape)
        v.flat[0] = bound - 1
        u, inv = unique_below(v, bound)
        nu, ninv = np.unique(v, return_inverse=True)
        assert np.array_equal(u, nu) and np.array_equal(inv, ninv.reshape(shape)) and inv.shape == shape
        assert np.array_equal(u[inv], v)
