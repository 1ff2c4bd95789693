"""PMP on the general model interface (hevoc.ocp.pmp): the one-state figures through the general
path, the pack temperature without and with R(T), discrete controls, and the errors it raises.

Solutions are cached per module; the compiled kernel of the thermal model is built once (a few
seconds) and shared by the problems built on the same expressions."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest

import hevoc
from hevoc.components.thermal import PackThermal
from hevoc.config import build_model, read_problem_file
from hevoc.errors import ParameterError, SolverError
from hevoc.ocp import OCP, Model, from_problem, series_hybrid_model
from hevoc.ocp.pmp import analyse, solve_pmp

from conftest import UDDS_CS_FUEL_G, UDDS_CS_LAMBDA_G, voc_problem


@functools.lru_cache(maxsize=None)
def one_state(cycle, mode="cs", method="pmp"):
    problem = hevoc.load_problem("ecocar_phev", cycle=cycle, mode=mode)
    return problem, hevoc.solve(problem, method=method)


@functools.lru_cache(maxsize=None)
def general(cycle, mode="cs"):
    problem, _ = one_state(cycle, mode)
    return solve_pmp(from_problem(problem))


def thermal_without_rt(cycle):
    """EcoCAR with a pack temperature whose resistance does not depend on it."""
    model = series_hybrid_model(build_model(read_problem_file("ecocar_thermal")),
                                PackThermal(2.0e5, 20.0, 298.15, activation_K=0.0))
    return OCP(model, hevoc.cycles.load(cycle), initial={"zeta": 0.35, "T_K": 298.15},
               final={"zeta": "fixed", "T_K": "free"}, bounds={"zeta": (0.32, 0.38), "T_K": (200.0, 333.15)})


@functools.lru_cache(maxsize=None)
def thermal(cycle, mode="cs", **overrides):
    problem = hevoc.load_problem("ecocar_thermal", cycle=cycle, mode=mode, **overrides)
    return problem, solve_pmp(problem)


@functools.lru_cache(maxsize=None)
def thermal_collocation(cycle, mode="cs"):
    from hevoc.ocp.collocation import solve_collocation

    return solve_collocation(thermal(cycle, mode)[0], transcription="trapezoidal")


# -- the one-state problem through the general path ------------------------------------------------
def test_udds_cs_matches_the_reference_and_the_one_state_pmp():
    sol = general("udds")
    _, ref = one_state("udds")
    assert sol.success and sol.method == "pmp" and sol.states == ["zeta"]
    assert sol.fuel_g == pytest.approx(UDDS_CS_FUEL_G, rel=1e-4)
    assert sol.fuel_g == pytest.approx(ref.fuel_g, rel=1e-8)  # measured 1e-9
    assert sol.lambda0_g == pytest.approx(UDDS_CS_LAMBDA_G, rel=1e-3)
    lam = sol.table["lambda_g"].to_numpy()
    assert np.ptp(lam) == 0.0  # nothing depends on zeta: the co-state is constant, exactly
    assert sol.final_state["zeta"] == pytest.approx(0.35, abs=1e-9)
    d = sol.diagnostics
    assert d["rollout"] == "vectorised" and d["unknowns"] == ["zeta"] and d["arcs"] == 1
    assert sol.iterations == d["shooting_evaluations"] > 0


def test_us06_cs_touches_the_soe_bound_as_the_one_state_pmp():
    sol = general("us06")
    _, ref = one_state("us06")
    _, coll = one_state("us06", method="collocation")
    assert sol.success
    assert sol.fuel_g == pytest.approx(ref.fuel_g, rel=1e-6)  # measured 5e-10
    assert sol.fuel_g == pytest.approx(coll.fuel_g, rel=1e-3)
    assert sol.diagnostics["touch_steps"] == ref.diagnostics["touch_steps"]  # [469]: zeta_max
    lam = sol.table["lambda_g"].to_numpy()
    assert len(np.unique(lam)) == 2  # two arcs, a jump at the touch
    assert sol.table["zeta"].max() <= 0.38 + 1e-9


def test_plugin_mode_free_final_soe():
    sol = general("udds", "cd")
    _, ref = one_state("udds", "cd")
    assert sol.success
    assert sol.cost_g == pytest.approx(ref.cost_g, rel=1e-8)
    assert sol.lambda_final["zeta"] == pytest.approx(ref.lambda_final_g, rel=1e-9)  # dphi/dzeta = -821.80 g


def test_a_final_window_by_the_complementarity_form():
    base = from_problem(one_state("udds")[0])
    spec = dict(time_s=base.t_s, signals=dict(zip(base.model.signal_names, base.W)), initial={"zeta": 0.35},
                final={"zeta": (0.34, 0.36)}, bounds={"zeta": (0.32, 0.38)})
    # no terminal cost: the storage is worth nothing at tf, the window's lower edge is active
    edge = solve_pmp(OCP(base.model, **spec))
    assert edge.success and edge.final_state["zeta"] == pytest.approx(0.34, abs=1e-9)
    assert edge.lambda_final["zeta"] < 0  # lambda(tf) = dphi/dx - nu, nu > 0
    assert edge.fuel_g < general("udds").fuel_g
    # priced at the charge-sustaining co-state: the free optimum lies inside, lambda = dphi/dx
    inside = solve_pmp(OCP(base.model, **spec, terminal_cost=lambda xf: (0.35 - xf.zeta) * 2385.6))
    assert 0.34 < inside.final_state["zeta"] < 0.36
    assert inside.lambda0["zeta"] == pytest.approx(-2385.6, rel=1e-9)


def test_a_costate_that_evolves_matches_collocation():
    """V_oc(zeta): the SOE enters its own rate, the co-state follows lambda' = -dH/dzeta (compiled
    rollouts, trapezoidal), the SOE touches its upper bound on US06."""
    problem = voc_problem("cs", "us06")
    sol = solve_pmp(from_problem(problem))
    coll = hevoc.solve(problem)
    assert sol.success and sol.diagnostics["rollout"] == "compiled"
    assert sol.fuel_g == pytest.approx(coll.fuel_g, rel=1e-6)  # measured 1.4e-9
    lam, ref = sol.table["lambda_g"].to_numpy(), coll.table["lambda_g"].to_numpy()
    assert np.ptp(lam[:400]) > 1e-3  # it moves
    keep = np.abs(np.arange(lam.size) - sol.diagnostics["touch_steps"][0]) > 3
    assert np.max(np.abs(lam - ref)[keep]) <= 1e-4 * np.max(np.abs(ref))  # measured 5e-6


def test_hevoc_solve_dispatches_an_ocp():
    problem = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(200), mode="cs")
    sol = hevoc.solve(from_problem(problem), method="pmp", control_points=51)
    assert sol.method == "pmp" and sol.diagnostics["control_points"] == 51
    assert sol.fuel_g == pytest.approx(hevoc.solve(problem, method="pmp").fuel_g, rel=1e-6)


# -- a pack temperature ----------------------------------------------------------------------------
@pytest.mark.parametrize("cycle", ["udds", "us06"])
def test_thermal_without_resistance_change_equals_the_one_state_optimum(cycle):
    ocp = thermal_without_rt(cycle)
    sol = solve_pmp(ocp)
    _, ref = one_state(cycle)
    assert analyse(ocp).sinks.tolist() == [False, True]
    assert sol.success and sol.diagnostics["sink_states"] == ["T_K"]
    assert sol.fuel_g == pytest.approx(ref.fuel_g, rel=1e-6)
    assert np.all(sol.table["lambda_T_K_g"].to_numpy() == 0.0)  # exactly
    assert sol.lambda0["zeta"] == pytest.approx(ref.lambda0_g, rel=1e-6)
    T = sol.table["T_K"].to_numpy()
    assert np.all(np.isfinite(T)) and T[-1] > 298.2  # the temperature is integrated (RK4)
    assert sol.scalars["state_model_error"]["T_K"] == 0.0


def test_thermal_costate_of_the_temperature():
    """R(T): lambda_T non-zero and negative (a hotter pack loses less), zero at tf (free, unpriced)."""
    problem, sol = thermal("us06")
    assert sol.success, sol.status
    assert sol.diagnostics["rollout"] == "compiled" and sol.diagnostics["unknowns"] == ["zeta", "T_K"]
    lam_T = sol.table["lambda_T_K_g"].to_numpy()
    assert lam_T[0] < -1.0  # measured -1.2914 g/K
    assert np.all(lam_T[:-1] < 0)
    assert abs(lam_T[-1]) < 1e-6 * abs(lam_T[0])
    _, ref = one_state("us06")
    assert sol.fuel_g < ref.fuel_g  # measured 1197.07 g against 1198.70 g
    assert sol.final_state["zeta"] == pytest.approx(0.35, abs=1e-9)
    assert sol.diagnostics["arcs"] == 2  # zeta touches its upper bound once
    # the co-state report (computed from the model, not from PMP's integration) agrees
    from hevoc.ocp.costate import ocp_costate_report

    checks = ocp_costate_report(problem, sol).checks.set_index("check")
    for name in ("lambda' = -dH/dx [T_K]", "lambda' = -dH/dx [zeta]", "lambda(tf) = dphi/dx [T_K]"):
        assert checks.loc[name, "applicable"] and checks.loc[name, "passed"], (name, checks.loc[name, "error"])


def test_thermal_agrees_with_collocation():
    problem, sol = thermal("us06")
    coll = thermal_collocation("us06")
    assert sol.fuel_g == pytest.approx(coll.fuel_g, rel=1e-3)  # measured 3e-9
    # co-states away from the touch (where the jump sits at a node in one, between nodes in the other)
    keep = np.ones(problem.n_steps + 1, dtype=bool)
    for k in sol.diagnostics["touch_steps"]:
        keep[max(0, k - 3):k + 4] = False
    for col in ("lambda_g", "lambda_T_K_g"):
        a, b = sol.table[col].to_numpy()[keep], coll.table[col].to_numpy()[keep]
        assert np.max(np.abs(a - b)) <= 0.02 * np.max(np.abs(b)), col  # measured 1e-5
    assert sol.lambda0["T_K"] == pytest.approx(coll.lambda0["T_K"], rel=0.02)


def _us06_cd_head(n, temperature_initial_K=298.15):
    return hevoc.load_problem("ecocar_thermal", cycle=hevoc.cycles.load("us06").head(n), mode="cd",
                              temperature_initial_K=temperature_initial_K)


def test_thermal_costate_on_the_current_limits():
    """Plug-in US06 (first 300 s): the pack discharges at its 150 A limit for long stretches, a
    control bound that depends on the temperature through R(T), so lambda_T' carries the mixed
    term H_u dB/dT there. The co-state agrees with collocation's multipliers away from the limits,
    and lambda_T(0) is the sensitivity dJ*/dT0 of PMP's own optimum (central differences, +-0.05 K).
    Before the fix: a control left on the grid's end point lo + 1 (hi - lo), an ulp off the bound,
    was not flagged on it (the mixed term dropped on about half the limited steps), and the
    trapezoidal rule evaluated the held step's rates where the control has left the moving bound."""
    from hevoc.ocp.collocation import solve_collocation
    from hevoc.ocp.costate import ocp_costate_report

    problem = _us06_cd_head(300)
    sol = solve_pmp(problem)
    coll = solve_collocation(problem, transcription="trapezoidal")
    assert sol.success and coll.success
    assert sol.fuel_g == pytest.approx(coll.fuel_g, rel=1e-4)
    current = sol.table["current_A"].to_numpy()[:-1]
    limited = np.abs(current - 150.0) < 1e-6
    assert limited.sum() > 40  # long stretches on the discharge limit (measured 77 steps)
    lam, ref = sol.table["lambda_T_K_g"].to_numpy(), coll.table["lambda_T_K_g"].to_numpy()
    near = np.convolve(np.r_[limited, False].astype(float), np.ones(5), mode="same") > 0  # within 2 steps
    assert (~near).sum() > 100
    assert np.max(np.abs(lam - ref)[~near]) <= 0.02 * np.max(np.abs(ref))  # measured 1.7e-4; 7.9 % before
    checks = ocp_costate_report(problem, coll, pmp=sol).checks.set_index("check")
    assert checks.loc["pmp agrees with collocation [T_K]", "passed"]
    J = [solve_pmp(_us06_cd_head(300, 298.15 + dT)).cost_g for dT in (-0.05, 0.05)]
    fd = (J[1] - J[0]) / 0.1
    assert sol.lambda0["T_K"] == pytest.approx(fd, rel=1e-4)  # measured 4e-7; 7.8 % before (8e-4 with the
    # flags fixed but the trapezoidal rule on the limited steps)
    assert sol.lambda0["T_K"] == pytest.approx(coll.lambda0["T_K"], rel=1e-3)  # measured 1.7e-4


def test_an_active_temperature_bound_is_reported_not_hidden():
    """In the plug-in mode US06 heats the pack to 317 K: a 35 C bound is active, which PMP does
    not treat; the Solution says so."""
    problem, sol = thermal("us06", "cd", temperature_max_K=308.15)
    assert not sol.success
    assert sol.status.startswith("state constraint of T_K active")
    assert "PMP treats the bounds of zeta only" in sol.status
    assert sol.table["T_K"].max() > 308.15  # the unconstrained-temperature trajectory, reported as such


# -- two storages: two fixed final states, two gridded controls -------------------------------------
def test_two_storages_nested_shooting_meets_the_analytic_optimum():
    """Affine fuel and two storages with quadratic losses, both charge-sustaining: the optimum
    leaves both idle (P1 = P2 = 0), so lambda_i = -m1 E_i exactly (-2000 g, -500 g) and the fuel is
    the genset carrying the whole request."""
    m = Model("two_storages")
    m.state("zeta", unit="-", lower=0.3, upper=0.9)
    m.state("soc2", unit="-", lower=0.2, upper=0.8)
    P_req = m.signal("P_req_W", unit="W")
    P1 = m.control("P1_W", unit="W", lower=-20e3, upper=20e3)
    P2 = m.control("P2_W", unit="W", lower=-10e3, upper=10e3)
    m.dynamics(zeta=-(P1 + P1**2 / 2e5) / 20e6, soc2=-(P2 + P2**2 / 5e4) / 5e6)
    m.cost("fuel_rate_gps", 0.15 + 1e-4 * (P_req - P1 - P2), fuel=True)
    m.path("P_gen_W", P_req - P1 - P2, lower=0.0, upper=60e3)
    t = np.arange(201.0)
    req = 15e3 + 12e3 * np.sin(t[:-1] / 9.0)
    ocp = OCP(m, time_s=t, signals={"P_req_W": req}, initial={"zeta": 0.6, "soc2": 0.5},
              final={"zeta": "fixed", "soc2": "fixed"})
    sol = solve_pmp(ocp, control_points=41)
    assert sol.success and sol.diagnostics["unknowns"] == ["zeta", "soc2"]
    assert sol.diagnostics["shooting"].startswith("nested")
    assert sol.lambda0["zeta"] == pytest.approx(-2000.0, rel=1e-8)
    assert sol.lambda0["soc2"] == pytest.approx(-500.0, rel=1e-8)
    assert sol.fuel_g == pytest.approx(np.sum(0.15 + 1e-4 * req), rel=1e-10)
    assert sol.final_state["soc2"] == pytest.approx(0.5, abs=1e-9)


# -- discrete controls -----------------------------------------------------------------------------
def _engine_on_off(n=60):
    """A storage with an on/off engine (off, the storage carries the whole request), its final
    energy priced by a terminal cost (a fixed final state would be met only up to the jump of one
    step's switch: PMP's residual is a staircase in the co-state with discrete controls)."""
    m = Model("on_off")
    z = m.state("zeta", unit="-", lower=0.3, upper=0.9)
    P_req = m.signal("P_req_W", unit="W")
    e = m.discrete_control("engine_on", [0, 1])
    P = m.control("P_ress_W", unit="W", lower=ca.fmax(-40e3, P_req - 50e3 * e),
                  upper=ca.fmin(30e3, P_req))
    m.dynamics(zeta=-(P + P**2 / 1e5) / 24.8e6)
    m.cost("fuel_rate_gps", e * (0.25 + 1e-4 * (P_req - P)), fuel=True)
    t = np.arange(n + 1.0)
    req = 12e3 + 10e3 * np.sin(t[:-1] / 7.0)
    return OCP(m, time_s=t, signals={"P_req_W": req}, initial={"zeta": 0.6},
               terminal_cost=lambda xf: (0.6 - xf.zeta) * 2500.0)


@functools.lru_cache(maxsize=None)
def on_off(rollout):
    return solve_pmp(_engine_on_off(), rollout=rollout)


def test_discrete_controls_are_enumerated_and_each_step_minimises_h():
    ocp = _engine_on_off()
    sol = on_off("vectorised")
    assert sol.success
    e = sol.table["engine_on"].to_numpy()[:-1]
    assert 0 < e.sum() < e.size  # both values used
    # every step's choice minimises the step's RK4 Hamiltonian over a dense grid of both values
    lam = sol.lambda0["zeta"]
    f = ocp.functions.numpy("rk4")
    P = sol.table["P_ress_W"].to_numpy()[:-1]
    for k in range(ocp.n_steps):
        w = ocp.W[:, k:k + 1]
        xn, c, _ = f(np.array([[0.6]]), np.array([[P[k]]]), np.array([[e[k]]]), w, np.array([[1.0]]))
        H = c[0, 0] + lam * (xn[0, 0] - 0.6)
        best = np.inf
        for on in (0.0, 1.0):
            lo = max(-40e3, w[0, 0] - 50e3 * on)
            hi = min(30e3, w[0, 0])
            us = np.linspace(lo, hi, 20001)[None]
            xn, c, _ = f(np.full((1, us.size), 0.6), us, np.full((1, us.size), on), w, np.ones((1, us.size)))
            best = min(best, np.min(c[0] + lam * (xn[0] - 0.6)))
        assert H <= best + 1e-12 * abs(best), k


def test_compiled_and_vectorised_rollouts_agree():
    a, b = on_off("vectorised"), on_off("compiled")
    assert b.diagnostics["rollout"] == "compiled"
    assert b.fuel_g == pytest.approx(a.fuel_g, rel=1e-9)
    assert b.lambda0["zeta"] == pytest.approx(a.lambda0["zeta"], rel=1e-9)
    np.testing.assert_array_equal(a.table["engine_on"], b.table["engine_on"])


def test_each_rollout_strategy_runs_alone_behind_one_interface():
    """The two rollout strategies of hevoc.ocp.pmp.rollouts, built and called without the solver:
    a batch of co-states from a step, the same choices from both."""
    from hevoc.ocp.pmp.kernels import pmp_functions
    from hevoc.ocp.pmp.rollouts import CompiledRollout, SeparableRollout, make_rollout
    from hevoc.options import OcpPMPOptions

    ocp = _engine_on_off()
    st = analyse(ocp)
    pf = pmp_functions(ocp.functions, st.sinks)
    opts = OcpPMPOptions()
    assert isinstance(make_rollout(ocp, pf, st, opts), SeparableRollout)
    lam = on_off("vectorised").lambda0["zeta"] * np.array([[1.02], [1.0], [0.98]])
    a = SeparableRollout(ocp, pf, st, opts)(10, ocp.x0, lam)
    b = CompiledRollout(ocp, pf, st, opts)(10, ocp.x0, lam)
    n = ocp.n_steps - 10
    assert a.X.shape == b.X.shape == (3, 1, n + 1) and a.U.shape == b.U.shape
    np.testing.assert_array_equal(a.fail, np.full(3, n))
    np.testing.assert_array_equal(b.fail, a.fail)
    np.testing.assert_array_equal(b.D, a.D)
    np.testing.assert_allclose(b.X, a.X, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(b.Lam, a.Lam)  # nothing depends on zeta: constant co-states, exactly


def test_candidates_of_every_step_at_once_are_the_shared_ones():
    """The vectorised rollout evaluates step_candidates once with every step as a point."""
    from hevoc.ocp.candidates import step_candidates

    ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("us06").head(50), mode="cs"))
    X0 = np.repeat(ocp.x0[:, None], ocp.n_steps, axis=1)
    every = step_candidates(ocp, np.arange(ocp.n_steps), X0, points=21)
    for k in (0, 17, 49):
        one = step_candidates(ocp, k, ocp.x0[:, None], points=21)
        np.testing.assert_array_equal(every.U[:, k], one.U[:, 0])
        np.testing.assert_array_equal(every.feasible[k], one.feasible[0])
        np.testing.assert_array_equal(every.spacing[:, k], one.spacing[:, 0])


# -- errors ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("options, match", [
    ({"control_points": 1}, "control_points must be an integer >= 2"),
    ({"control_points": 10.5}, "control_points must be an integer >= 2"),
    ({"refine_iterations": -1}, "refine_iterations must be an integer >= 0"),
    ({"tol": 0.0}, "tol must be a number in"),
    ({"rollout": "gpu"}, "unknown rollout 'gpu'; valid: auto, vectorised, compiled"),
    ({"costate_guess": {"soc": -2000.0}}, "costate_guess: unknown state 'soc'"),
    ({"max_arcs": 0}, "max_arcs must be an integer >= 1"),
])
def test_bad_options_are_named(options, match):
    ocp = _engine_on_off(5)
    with pytest.raises(ParameterError, match=match):
        solve_pmp(ocp, **options)


def test_vectorised_rollout_of_a_state_dependent_model_is_refused():
    problem = hevoc.load_problem("ecocar_thermal", cycle=hevoc.cycles.load("us06").head(5), mode="cs")
    with pytest.raises(ParameterError, match="state-dependent"):
        solve_pmp(problem, rollout="vectorised")


def test_an_unreachable_target_raises_with_the_last_iterate():
    base = from_problem(hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(10), mode="cs"))
    ocp = OCP(base.model, time_s=base.t_s, signals=dict(zip(base.model.signal_names, base.W)),
              initial={"zeta": 0.35}, final={"zeta": 0.3799}, bounds={"zeta": (0.32, 0.38)})
    with pytest.raises(SolverError, match="could not bracket") as info:
        solve_pmp(ocp)
    assert info.value.status == "no_bracket" and info.value.iterations > 0
    last = info.value.last_iterate
    assert last is not None and not last.success and last.final_state["zeta"] < 0.3799


def test_more_than_two_costates_are_refused():
    m = Model("three")
    xs = [m.state(k, unit="-") for k in ("a", "b", "c")]
    u = m.control("u", unit="-", lower=-1.0, upper=1.0)
    m.dynamics(a=u, b=xs[0], c=xs[1])
    m.cost("c2", u**2 + xs[2] ** 2)
    ocp = OCP(m, time_s=np.arange(4.0), initial={"a": 0.0, "b": 0.0, "c": 0.0}, final={"a": "fixed"})
    with pytest.raises(ParameterError, match="at most two co-states"):
        solve_pmp(ocp)
