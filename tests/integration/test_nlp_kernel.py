"""The collocation NLP assembled from per-interval kernels (hevoc.collocation.kernel) is CasADi's NLP.

Its gradient, Jacobian and Hessian are checked against CasADi's algorithmic differentiation of
the very same f and g at a random interior point (exact arithmetic up to rounding: 1e-9 relative
to the largest entry), the compiled kernels against the virtual machine's, and the solutions
against the transcription built from CasADi's derivatives of the mapped interval Function.
"""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import hevoc
from hevoc.collocation import rk4
from hevoc.collocation.base import objective_scale
from hevoc.collocation.kernel import nodal_nlp
from hevoc.collocation.transcriptions import make_transcription
from hevoc.guess import constant_power_guess
from hevoc import cycles
from hevoc._ccompile import compile_functions


def truck(n=300):
    return hevoc.load_problem("refuse_truck", cycle=cycles.load("route1").head(n), mode="free")


def ecocar(n=None):
    cycle = "udds" if n is None else cycles.load("udds").head(n)
    return hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")


def built(p, transcription, compile_kernels=False, intervals_per_step=1, genset_variables=False):
    tr = make_transcription(p, transcription, intervals_per_step=intervals_per_step)
    tr.genset_variables = genset_variables
    u, z = constant_power_guess(p)
    scale = objective_scale(p, u)
    nlp, opts, how, n_path, _ = nodal_nlp(tr, tr.interval_function(), scale, compile_kernels)
    return tr, nlp, opts, how, n_path, tr.nlp_point({"x0": tr.guess_from(u, z)})["x0"]


def close(a, b, rel=1e-9):
    a, b = np.asarray(ca.DM(a).full()), np.asarray(ca.DM(b).full())
    assert a.shape == b.shape
    assert np.max(np.abs(a - b)) <= rel * max(1.0, float(np.max(np.abs(b))))


@pytest.mark.parametrize("case", ["truck-rk4", "truck-rk4-genset", "truck-trapezoidal-genset", "truck-trapezoidal",
                                  "ecocar-trapezoidal", "ecocar-fine"])
def test_kernel_derivatives_are_casadis(case):
    """Every derivative of the kernel NLP equals CasADi's of the same f and g, on the first 300 s of
    each cycle (the check is per interval: a longer cycle repeats the same kernels); also with the
    genset power as the braking steps' variable (``genset``: the storage power ``bus - g`` there, no
    genset rows), whose chain rule the scatter applies."""
    name, kind, *genset = case.split("-")
    p = truck() if name == "truck" else ecocar(300)
    n = 2 if kind == "fine" else 1
    tr, nlp, opts, _, n_path, x0 = built(p, "trapezoidal" if kind == "fine" else kind, intervals_per_step=n,
                                         genset_variables=bool(genset))
    w, f, g = nlp["x"], nlp["f"], nlp["g"]
    rng = np.random.default_rng(1)
    # an interior point near the guess (the storage limits stay positive there)
    x = x0 * (1 + 1e-3 * rng.standard_normal(x0.size))
    lam_f, lam_g = 0.7, rng.standard_normal(g.numel())
    par = ca.DM(0, 1)
    ref_grad = ca.Function("rg", [w], [ca.gradient(f, w)])(x)
    ref_jac = ca.Function("rj", [w], [ca.jacobian(g, w)])(x)
    lag = lam_f * f + ca.dot(ca.DM(lam_g), g)
    ref_hess = ca.Function("rh", [w], [ca.triu(ca.hessian(lag, w)[0])])(x)
    fv, grad = opts["grad_f"](x, par)
    gv, jac = opts["jac_g"](x, par)
    hess = opts["hess_lag"](x, par, lam_f, lam_g)
    close(grad, ref_grad)
    close(jac, ref_jac)
    close(hess, ref_hess)
    close(fv, ca.Function("f", [w], [f])(x))
    close(gv, ca.Function("g", [w], [g])(x))
    # every row is one of: defect per interval, genset row per braking step (unless the genset power is
    # the variable), path row
    assert p.brake_steps.size > 0
    assert g.numel() == tr.S + (0 if genset else p.brake_steps.size) + n_path
    if name == "truck":
        assert tr.ends_bind and 0 < n_path < 2 * tr.S  # redundant path rows dropped
    else:
        assert n_path == 0  # a constant V_oc: the storage limits do not depend on the SOE


def test_compiled_kernels_evaluate_as_the_virtual_machine():
    p = truck(200)
    _, _, vm, how_vm, _, x0 = built(p, "rk4", compile_kernels=False)
    _, _, cc, how, _, _ = built(p, "rk4", compile_kernels=True)
    assert how_vm.startswith("virtual machine")
    if how != "compiled":
        pytest.skip(f"no compiled kernels on this machine: {how}")
    lam_g = np.random.default_rng(2).standard_normal(cc["jac_g"].size1_out(0))
    for key, args in (("grad_f", (x0, [])), ("jac_g", (x0, [])), ("hess_lag", (x0, [], 1.3, lam_g))):
        for a, b in zip(cc[key](*args) if key != "hess_lag" else [cc[key](*args)],
                        vm[key](*args) if key != "hess_lag" else [vm[key](*args)]):
            close(a, b, rel=1e-12)



@pytest.mark.parametrize("compile_kernels", [False, True])
def test_one_nlp_holds_the_presolve_twin(compile_kernels):
    """The NLP built with the rk4 presolve twin's interval equations as a variant is, at ``p = 0``,
    the NLP of the transcription alone and, at ``p = 1``, the twin's own NLP: the same objective,
    rows, gradient and Jacobian to the bit (the same kernels, scatter patterns and sums); its
    Hessian is the twin's at both (``HESSIAN_OF_LAST_VARIANT``: the solve's one Newton step from the
    presolve's point needs no exact one)."""
    p = truck(200)
    tr = make_transcription(p, "rk4")
    twin = type(tr)(p, tr.mesh, rk4.PRESOLVE_SUBSTEPS)  # the presolve's twin (presolve() only on long meshes)
    u, z = constant_power_guess(p)
    scale = objective_scale(p, u)
    joint, jopts, how, _, _ = nodal_nlp(tr, tr.interval_function(), scale, compile_kernels,
                                        variants=(twin.interval_function(),))
    if compile_kernels and how != "compiled":
        pytest.skip(f"no compiled kernels on this machine: {how}")
    assert joint["p"].numel() == 1
    x = tr.guess_from(u, z)
    lam_g = np.random.default_rng(3).standard_normal(joint["g"].numel())
    _, twin_opts, _, _, _ = nodal_nlp(twin, twin.interval_function(), scale, compile_kernels)
    for which, alone in ((0.0, tr), (1.0, twin)):
        nlp, opts, _, _, _ = nodal_nlp(alone, alone.interval_function(), scale, compile_kernels)
        assert nlp["p"].numel() == 0
        fg = ca.Function("fg", [nlp["x"]], [nlp["f"], nlp["g"]])(x)
        jfg = ca.Function("jfg", [joint["x"], joint["p"]], [joint["f"], joint["g"]])(x, which)
        pairs = list(zip(jfg, fg))
        for key, args in (("grad_f", ()), ("jac_g", ()), ("hess_lag", (1.3, lam_g))):
            own = twin_opts if key == "hess_lag" else opts
            a, b = jopts[key](x, which, *args), own[key](x, [], *args)
            pairs += list(zip(a, b)) if isinstance(a, tuple) else [(a, b)]
        for a, b in pairs:
            a, b = ca.DM(a), ca.DM(b)
            assert a.sparsity() == b.sparsity()
            assert np.array_equal(np.array(a.nonzeros()), np.array(b.nonzeros()))
    # and the two variants differ (their substeps), so p does pick
    g0, g1 = (ca.Function("g", [joint["x"], joint["p"]], [joint["g"]])(x, v) for v in (0.0, 1.0))
    assert np.max(np.abs(np.array(g0) - np.array(g1))) > 0


def test_compile_functions_caches_by_code(tmp_path, monkeypatch):
    monkeypatch.setenv("HEVOC_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x")
    f = ca.Function("hevoc_test_cube", [x], [x**3 - 2 * x])
    (g,), how = compile_functions([f], "test", with_jacobian=(0,))
    if how != "compiled":
        pytest.skip(how)
    assert float(g(2.0)) == 4.0
    assert float(ca.Function("d", [x], [ca.jacobian(g(x), x)])(2.0)) == pytest.approx(10.0)
    assert len(list(tmp_path.glob("test_*.so"))) == 1
    monkeypatch.setenv("HEVOC_COMPILE", "0")
    (h,), how = compile_functions([f])
    assert how == "virtual machine: HEVOC_COMPILE=0" and h is f


@pytest.mark.parametrize("name", ["truck", "ecocar"])
def test_kernel_and_graph_transcriptions_solve_alike(name):
    """The same optimum from both NLP assemblies (Ipopt tol 1e-10: 1e-8 relative in fuel)."""
    p = truck(400) if name == "truck" else ecocar()
    with hevoc.settings.override(compile_from_intervals=1):
        fast = hevoc.solve(p)
        with hevoc.settings.override(nlp_kernels=False):
            graph = hevoc.solve(p)
    assert graph.diagnostics["nlp_kernel"] == "casadi graph"
    assert fast.diagnostics["nlp_kernel"] == "compiled" or fast.diagnostics["nlp_kernel"].startswith("virtual machine")
    assert fast.fuel_g == pytest.approx(graph.fuel_g, rel=1e-8)
    assert np.max(np.abs(fast.table["zeta"] - graph.table["zeta"])) < 1e-6
    lam = graph.table["lambda_g"].to_numpy()
    assert np.max(np.abs(fast.table["lambda_g"].to_numpy() - lam)) < 1e-5 * np.max(np.abs(lam))


@pytest.mark.parametrize("mode", ["free", "cs"])
def test_genset_variables_reach_the_canonical_optimum(mode, monkeypatch):
    """With the genset power as the braking steps' variable the NLP loses its genset rows and keeps
    its optimum; the Solution's point is the canonical NLP's (storage power per step, brake per
    braking step, genset rows' multipliers), and started from it the same NLP converges at once."""
    from hevoc.collocation import nodal

    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("approach").head(400), mode=mode)
    sol = hevoc.solve(p)
    monkeypatch.setattr(nodal, "GENSET_VARIABLES", False)
    canonical = hevoc.solve(p)
    monkeypatch.setattr(nodal, "GENSET_VARIABLES", True)
    assert p.brake_steps.size > 0
    assert sol.diagnostics["nlp_constraints"] < canonical.diagnostics["nlp_constraints"]
    assert sol.cost_g == pytest.approx(canonical.cost_g, rel=1e-9)
    gen = sol.table["P_gen_W"].to_numpy()[:-1]
    assert np.min(gen - p.model.genset.power_min_W) > -1e-6 and np.min(p.P_gen_max_W - gen) > -1e-6
    ws = sol.warm_start
    assert ws.lam_g.size == sol.diagnostics["nlp_constraints"] + p.brake_steps.size  # the genset rows' too
    again = hevoc.solve(p, warm_start=sol)
    assert again.iterations <= 2 and again.cost_g == pytest.approx(sol.cost_g, rel=1e-10)


def test_limits_bind_at_step_ends_only_when_monotone(tmp_path):
    assert truck(50).structure.limits_bind_at_step_ends
    # a terminal-voltage ceiling makes charging a full pack harder than a half-full one: the charge
    # limit rises with zeta, so the four-row form (both ends of the step) is kept
    text = (Path(__file__).parents[2] / "problems" / "refuse_truck.toml").read_text()
    text = text.replace("[ultracapacitor]", "[ultracapacitor]\nterminal_voltage_max_V = 510.0", 1)
    (tmp_path / "capped.toml").write_text(text)
    capped = hevoc.load_problem(tmp_path / "capped.toml", cycle=cycles.load("route1").head(50), mode="free")
    assert not capped.structure.limits_bind_at_step_ends
    tr, nlp, _, _, n_path, _ = built(capped, "rk4")
    assert not tr.ends_bind and n_path == 4 * tr.S


def test_warm_start_from_a_problem_with_other_path_rows():
    """Which path rows exist depends on the step bounds: a warm start from a problem whose rows
    differ takes the primal values only (the multipliers would not line up)."""
    cyc = cycles.load("route1").head(200)
    with hevoc.settings.override(compile_from_intervals=10**9, compile_from_work=float("inf")):
        a = hevoc.solve(hevoc.load_problem("refuse_truck", cycle=cyc, mode="free"))
        q = hevoc.load_problem("refuse_truck", cycle=cyc, mode="free", zeta_min=0.35)
        b = hevoc.solve(q, warm_start=a)
        assert b.success
        assert b.fuel_corrected_g == pytest.approx(hevoc.solve(q).fuel_corrected_g, rel=1e-8)


def test_a_damaged_cached_library_is_rebuilt(tmp_path, monkeypatch):
    import hevoc._ccompile as cc

    monkeypatch.setenv("HEVOC_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x")
    f = ca.Function("hevoc_test_damaged", [x], [3 * x])
    compiler = cc._compiler()
    if compiler is None:
        pytest.skip("no C compiler")
    _, key = cc._source([f], compiler)
    lib = cc.library_path(key, "dmg")
    lib.write_bytes(b"not a library")  # (never loaded in this process before; no size and hash beside it)
    (h,), how = compile_functions([f], "dmg")
    assert how == "compiled" and float(h(2.0)) == 6.0 and cc._verified(lib)  # rebuilt, not loaded as it was
