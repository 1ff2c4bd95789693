"""The causal strategies of issue 17 (rules, MPC, stochastic DP) in closed loop on short cycles.

Known answers: a receding horizon with perfect preview covering the whole cycle is the open-loop
optimum (collocation's); the plant keeps the SOE window wherever an admissible power does, and a
Solution that leaves it says so; a saved and reloaded SDP policy drives the same closed loop.
"""

from __future__ import annotations

import numpy as np
import pytest

import hevoc
from hevoc.closed_loop import Plant
from hevoc.errors import ParameterError
from hevoc.mpc import make_predictor
from hevoc.options import MPCOptions, RuleOptions, SDPOptions
from hevoc.sdp import SDPPolicy, default_training_cycles, train_policy


def _short(cycle="udds", n=250, **kw):
    return hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load(cycle).head(n), mode="cs", **kw)


@pytest.fixture(scope="module")
def udds250():
    return _short()


@pytest.fixture(scope="module")
def udds250_collocation(udds250):
    return hevoc.solve(udds250)


@pytest.fixture(scope="module")
def udds250_dp(udds250):
    return hevoc.solve(udds250, method="dp")


def _inside(sol, p):
    z = sol.table["zeta"].to_numpy()
    return bool(np.all(z >= p.zeta_min - 1e-12) and np.all(z <= p.zeta_max + 1e-12))


# -- rules ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("rule", ["thermostat", "follower"])
def test_rules_keep_the_soe_window(udds250, rule):
    p = udds250
    sol = hevoc.solve(p, method="rule", rule=rule)
    assert sol.success and sol.status == "completed"
    assert _inside(sol, p) and sol.soe_bound_violation == 0.0
    assert abs(sol.delta_zeta) < p.zeta_max - p.zeta_min
    # the fuel is the continuous model's under the powers applied: the plant's SOE is the re-simulated one
    assert sol.soe_model_error < 1e-12


def test_thermostat_switches_with_hysteresis(udds250):
    p = udds250
    z_on, z_off, g_on = 0.345, 0.352, 20e3  # a band narrow enough to switch several times in 250 s
    sol = hevoc.solve(p, method="rule", zeta_on=z_on, zeta_off=z_off, genset_on_W=g_on)
    assert sol.success and sol.diagnostics["bms_steps"] == 0
    z = sol.table["zeta"].to_numpy()
    P = sol.table["P_ress_W"].to_numpy()[:-1]
    # replay the hysteresis on the SOE the plant reached: on at or below zeta_on until zeta_off
    initial = z[0] <= z_on
    on, state = np.empty(p.n_steps, dtype=bool), initial
    for k in range(p.n_steps):
        if state and z[k] >= z_off or not state and z[k] <= z_on:
            state = not state
        on[k] = state
    assert sol.diagnostics["genset_switches"] == int(np.count_nonzero(on[1:] != on[:-1])) + int(on[0] != initial) >= 3
    # the storage takes what the genset leaves (g_on while on, its minimum 0 W while off), within the step's bounds
    expected = np.clip(p.P_bus_W - np.where(on, g_on, 0.0), p.P_lo_W, p.P_hi_W)
    np.testing.assert_allclose(P, expected, rtol=0, atol=1e-9)


def test_a_forced_violation_is_flagged():
    # a 60 kW genset on US06 from zeta0 = 0.33: the thermostat arrives at the high-power stretch low and
    # the storage must discharge at zeta_min (the genset at its maximum cannot take the request over)
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("us06").head(150), mode="cs",
                           params={"genset.power_max_W": 60e3}, zeta_initial=0.33)
    sol = hevoc.solve(p, method="rule", rule="thermostat")
    z = sol.table["zeta"].to_numpy()
    assert not sol.success and "the SOE leaves its bounds [0.32, 0.38]" in sol.status
    assert sol.soe_bound_violation == pytest.approx(p.zeta_min - z.min(), abs=1e-12) and sol.soe_bound_violation > 1e-4
    # where it left the window the plant did what it could: the genset at its maximum
    left = np.flatnonzero(z[1:] < p.zeta_min - 1e-9)
    assert np.allclose(sol.table["P_gen_W"].to_numpy()[left], p.P_gen_max_W[left], atol=1e-6)
    # the follower keeps the window on the same problem
    assert hevoc.solve(p, method="rule", rule="follower").success


def test_plant_lands_a_step_on_the_bound(udds250):
    p = udds250
    plant = Plant(p)
    k = int(np.argmin(p.P_req_W))  # a braking step: the largest charge
    z0 = p.zeta_max - 1e-4
    P, z1, adjusted = plant.step(k, z0, -1e9)
    assert adjusted and z1 <= p.zeta_max
    # within the search's resolution of the bound: 3 rounds of 32 intervals of the admissible range
    lo, hi = plant.admissible(k, z0)
    dz_per_W = 2.0 * p.h_s[k] / p.model.energy_J  # charging: eps < 1, d(zeta)/dP below h / E
    assert p.zeta_max - z1 <= (hi - lo) / 32**3 * dz_per_W


# -- MPC ----------------------------------------------------------------------------------------------
def test_mpc_full_preview_is_the_open_loop_optimum(udds250, udds250_collocation):
    """A horizon that covers the cycle with perfect preview is the collocation NLP itself: the plan of
    the first solve, followed by re-solves from the states it reaches (the principle of optimality),
    is collocation's optimum to solver tolerance."""
    p, col = udds250, udds250_collocation
    sol = hevoc.solve(p, method="mpc", horizon_s=p.t_s[-1], every_s=100.0, tol=1e-10)
    assert sol.success and sol.diagnostics["failed_solves"] == 0 and sol.diagnostics["solves"] == 3
    # Ipopt's tolerance 1e-10 on the scaled NLP: the fuel agrees far below any method's error
    assert sol.fuel_g == pytest.approx(col.fuel_g, rel=1e-7)
    P_mpc = sol.table["P_ress_W"].to_numpy()[:-1]
    P_col = col.table["P_ress_W"].to_numpy()[:-1]
    assert np.max(np.abs(P_mpc - P_col)) < 1.0  # W
    assert sol.zeta_final == pytest.approx(p.zeta_initial, abs=1e-9)
    # the first plan's co-state is collocation's (constant for a constant V_oc)
    assert sol.lambda0_g == pytest.approx(col.lambda0_g, rel=1e-6)


def test_mpc_short_horizon_near_dp(udds250, udds250_dp):
    p, dp = udds250, udds250_dp
    sol = hevoc.solve(p, method="mpc", horizon_s=30.0)
    assert sol.success and _inside(sol, p)
    # issue 17's target tolerance (1 %) for a perfect preview; measured 0.1 % here
    assert sol.fuel_corrected_g <= 1.01 * dp.fuel_corrected_g
    assert sol.fuel_corrected_g >= 0.999 * dp.fuel_corrected_g  # no causal strategy beats DP by more than its grid error
    assert sol.zeta_final == pytest.approx(p.zeta_initial, abs=1e-9)  # the last horizon holds the fixed end
    d = sol.diagnostics
    assert d["solves"] == p.n_steps and d["horizon_steps"] == 30
    assert set(d["solve_time"]) == {"median_ms", "p95_ms", "max_ms"}
    assert 0 < d["solve_time"]["median_ms"] <= d["solve_time"]["p95_ms"] <= d["solve_time"]["max_ms"]


@pytest.mark.parametrize("predictor", ["constant", "decay"])
def test_mpc_causal_predictors_keep_the_window(udds250, predictor):
    p = udds250
    sol = hevoc.solve(p, method="mpc", horizon_s=20.0, every_s=2.0, predictor=predictor, lambda0_g=-2385.6)
    assert sol.success and _inside(sol, p)
    assert sol.diagnostics["predictor"] == predictor and sol.diagnostics["solves"] == p.n_steps // 2


def test_predictor_knows_the_current_step_only(udds250):
    p = udds250
    k = 40  # accelerating from a stop
    for name in ("constant", "decay"):
        data = make_predictor(p, name).horizon(k, 10)
        assert data.P_req_W[0] == pytest.approx(p.P_req_W[k], rel=1e-12)  # the current step is measured
        assert not np.allclose(data.P_req_W[1:], p.P_req_W[k + 1:k + 10])  # the future is predicted
    seen = []
    pred = make_predictor(p, lambda t, v, th: (seen.append(t.size), np.full(th.size, v[-1]))[1])
    pred.horizon(k, 10)
    assert seen == [k + 2]  # the callable sees the trace up to the end of the current step


def test_mpc_user_callable_predictor(udds250):
    p = udds250
    sol = hevoc.solve(p, method="mpc", horizon_s=10.0, every_s=5.0, lambda0_g=-2385.6,
                      predictor=lambda t, v, th: np.full(th.size, v[-1]))
    ref = hevoc.solve(p, method="mpc", horizon_s=10.0, every_s=5.0, lambda0_g=-2385.6, predictor="constant")
    # the callable above is the constant-speed predictor: the same closed loop
    np.testing.assert_allclose(sol.table["P_ress_W"], ref.table["P_ress_W"], rtol=0, atol=1e-6)


# -- options ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cls, kwargs, text", [
    (MPCOptions, {"horizon_s": -5.0}, "horizon_s must be a finite number > 0, got -5.0"),
    (MPCOptions, {"predictor": "constnt"}, "unknown predictor 'constnt' (did you mean 'constant'?)"),
    (MPCOptions, {"every_s": 40.0, "horizon_s": 30.0}, "every_s=40.0 exceeds horizon_s=30.0"),
    (MPCOptions, {"costate_source": "pmp"}, "unknown costate_source 'pmp'"),
    (MPCOptions, {"transcription": "radau"}, "unknown transcription 'radau'"),
    (RuleOptions, {"rule": "thermo"}, "unknown rule 'thermo' (did you mean 'thermostat'?)"),
    (RuleOptions, {"zeta_on": 0.36, "zeta_off": 0.34}, "zeta_on=0.36 must be below zeta_off=0.34"),
    (RuleOptions, {"rule": "follower", "genset_on_W": 1e4}, "genset_on_W=10000.0: an option of rule 'thermostat'"),
    (RuleOptions, {"genset_on_W": -1.0}, "genset_on_W must be a finite number > 0 or None, got -1.0"),
    (SDPOptions, {"train_cycles": "udds"}, "train_cycles must be a non-empty list of cycles"),
    (SDPOptions, {"policy": "p.npz", "bins": 8}, "bins: training options, but a trained policy is given"),
    (SDPOptions, {"bins": 0}, "bins must be an integer >= 1, got 0"),
])
def test_option_errors_name_the_bad_value(cls, kwargs, text):
    with pytest.raises(ParameterError) as err:
        cls(**kwargs)
    assert text in str(err.value)


def test_problem_dependent_errors_name_the_bad_value(udds250):
    with pytest.raises(ParameterError, match=r"zeta_on=0\.2 must lie strictly inside the SOE bounds \[0\.32, 0\.38\]"):
        hevoc.solve(udds250, method="rule", zeta_on=0.2)
    with pytest.raises(ParameterError, match=r"zeta_ref=0\.5 must lie inside the SOE bounds"):
        hevoc.solve(udds250, method="mpc", zeta_ref=0.5, lambda0_g=-2385.6)
    with pytest.raises(ParameterError, match=r"genset_on_W=200000\.0 must lie in the genset's range"):
        hevoc.solve(udds250, method="rule", genset_on_W=200e3)


# -- stochastic DP ------------------------------------------------------------------------------------------
def test_sdp_trains_on_other_cycles_and_keeps_the_window(udds250, udds250_dp):
    p, dp = udds250, udds250_dp
    assert default_training_cycles(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")) == ["hwfet", "us06"]
    pol = train_policy(p, ["hwfet", "us06"], bins=16, grid_soe=61, grid_control=61)
    assert pol.meta["train_cycles"] == ["hwfet", "us06"]
    rows = pol.transitions.sum(axis=1)
    assert np.allclose(rows, 1.0, atol=1e-12) and np.all(pol.transitions >= 0)
    sol = hevoc.solve(p, method="sdp", policy=pol)
    assert sol.success and _inside(sol, p) and not sol.diagnostics["trained_on_test_cycle"]
    # issue 17's targets (3 % of DP, |delta SOE| <= 0.02) on the short cycle
    assert sol.fuel_corrected_g <= 1.03 * dp.fuel_corrected_g and abs(sol.delta_zeta) <= 0.02
    # the value function falls with the SOE (stored energy saves fuel), by roughly the training co-states
    slope = np.diff(pol.value, axis=0) / np.diff(pol.zeta_grid)[:, None]
    assert np.all(np.median(slope, axis=0) < 0)


def test_sdp_policy_round_trip(udds250, tmp_path):
    p = udds250
    pol = train_policy(p, ["hwfet"], bins=10, grid_soe=41, grid_control=41, terminal_costate_g=-2400.0)
    path = pol.save(tmp_path / "policy.npz")
    back = SDPPolicy.load(path)
    for name in ("zeta_grid", "P_req_W", "genset_W", "value", "chain_edges_W", "transitions"):
        assert np.array_equal(getattr(back, name), getattr(pol, name))
    assert back.meta == pol.meta
    a = hevoc.solve(p, method="sdp", policy=pol)
    b = hevoc.solve(p, method="sdp", policy=str(path))
    assert np.array_equal(a.table["P_ress_W"].to_numpy(), b.table["P_ress_W"].to_numpy(), equal_nan=True)
    assert np.array_equal(a.table["zeta"].to_numpy(), b.table["zeta"].to_numpy())
    assert a.fuel_g == b.fuel_g


def test_sdp_policy_of_another_window_is_refused(udds250, tmp_path):
    pol = train_policy(udds250, ["hwfet"], bins=6, grid_soe=21, grid_control=21, terminal_costate_g=-2400.0)
    other = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(50), mode="cs", zeta_min=0.3)
    with pytest.raises(ParameterError, match=r"trained on the SOE window \[0\.32, 0\.38\]; this problem's is \[0\.3, 0\.38\]"):
        hevoc.solve(other, method="sdp", policy=pol)
    bad = tmp_path / "not_a_policy.npz"
    np.savez(bad, x=np.zeros(2))
    with pytest.raises(ParameterError, match="not an SDP policy file"):
        SDPPolicy.load(bad)


# -- wiring -----------------------------------------------------------------------------------------------
def test_solve_and_compare_take_the_causal_methods(udds250):
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(120), mode="cs")
    sol = hevoc.solve(p, method="mpc", options=MPCOptions(horizon_s=15.0, predictor="constant", lambda0_g=-2385.6))
    assert sol.options.predictor == "constant" and sol.scalars["options"]["method"] == "mpc"
    assert sol.to_json()  # strict JSON (the rules' NaN co-state becomes null)
    c = hevoc.compare(p, ["dp", "rule", "mpc"], costate=False)
    assert list(c.table["method"]) == ["dp", "rule", "mpc"]
    from hevoc.compare import DEFAULT_METHODS

    assert not {"rule", "mpc", "sdp"} & set(DEFAULT_METHODS)  # compare's default list is unchanged


def test_compare_runs_one_method_under_several_labels():
    """(label, method, options) entries: one row per label, each with its own options (the same
    solution as solve with those options), and labels that cannot name a row or a file refused."""
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(120), mode="cs")
    c = hevoc.compare(p, ["dp", ("thermostat", "rule", {"rule": "thermostat"}),
                          ("follower", "rule", RuleOptions(rule="follower")),
                          ("mpc_constant_15s", "mpc",
                           {"horizon_s": 15.0, "predictor": "constant", "lambda0_g": -2385.6})],
                      costate=False)
    assert list(c.table["method"]) == ["dp", "thermostat", "follower", "mpc_constant_15s"]
    t = c.table.set_index("method")
    for label, kw in [("thermostat", {"rule": "thermostat"}), ("follower", {"rule": "follower"})]:
        assert t.loc[label, "fuel_g"] == hevoc.solve(p, method="rule", **kw).fuel_g
    assert c.solutions["mpc_constant_15s"].options.predictor == "constant"
    assert t.loc["thermostat", "fuel_g"] != t.loc["follower", "fuel_g"]
    with pytest.raises(ParameterError, match="given twice"):
        hevoc.compare(p, [("a", "rule", {}), ("a", "rule", {"rule": "follower"})], costate=False)
    with pytest.raises(ParameterError, match="must be a word"):
        hevoc.compare(p, [("a b", "rule", {})], costate=False)
    with pytest.raises(ParameterError, match="did you mean 'rule'"):
        hevoc.compare(p, [("x", "rulez", {})], costate=False)
