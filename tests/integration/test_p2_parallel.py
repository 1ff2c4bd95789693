"""The P2 parallel hybrid (issue 16): components against values computed by hand from data.json,
the model against the plain-numpy MODEL.md evaluation (tools/p2_reference.py), and the grid
methods on short horizons.

Tolerances: interpolation is exact, so the SX lookups agree with the hand formula to round-off
(1e-12 relative); the model's fuel and SOC to 1e-12 (one explicit step, the same arithmetic in
another order); DP and PMP agree to what the SOC grid and the split grid leave (see each test).
"""

from __future__ import annotations

import pathlib
import sys

import casadi as ca
import numpy as np
import pytest

import hevoc
from hevoc.components import p2_data
from hevoc.components.driveline import Gearbox, RoadLoad
from hevoc.components.electric_machine import MapMachine
from hevoc.components.map_engine import TorqueMapEngine
from hevoc.components.tabulated_battery import TabulatedBattery
from hevoc.errors import HevocError, ParameterError
from hevoc.ocp import solve_dp
from hevoc.ocp.parallel import ParallelHybrid, parallel_ocp

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "tools"))
import p2_reference as R  # noqa: E402

DATA = p2_data.load()
REF = R.P2(DATA)
V_ALL, A_ALL = R.stage_inputs(DATA)
SPLITS = np.array(DATA["optimal_control_problem"]["controls"]["u2_torque_split"]["grid"])


def _f(expr_fn, n):
    syms = [ca.SX.sym(f"a{i}") for i in range(n)]
    return ca.Function("f", syms, [expr_fn(*syms)])


# -- components against hand-computed values --------------------------------------------------------
def test_engine_map_by_hand():
    e = DATA["engine"]
    eng = TorqueMapEngine.from_data()
    f = _f(eng.fuel_rate_gps, 2)
    w0, w1 = e["speed_breakpoints_rad_s"][2:4]
    T0, T1 = e["torque_breakpoints_Nm"][4:6]
    F = np.array(e["fuel_map_g_per_s"])
    w, T = w0 + 0.25 * (w1 - w0), T0 + 0.6 * (T1 - T0)
    hand = (0.75 * (0.4 * F[2, 4] + 0.6 * F[2, 5]) + 0.25 * (0.4 * F[3, 4] + 0.6 * F[3, 5]))
    assert float(f(w, T)) == pytest.approx(hand, rel=1e-12)
    # nearest extrapolation: below the torque axis and above the speed axis, the clamped value
    assert float(f(800.0, 1.0)) == pytest.approx(F[-1, 0], rel=1e-12)
    assert float(f(w, 0.0)) == 0.0  # engine off: zero torque burns nothing
    # max torque: linear extrapolation below the first breakpoint
    tm = _f(eng.torque_max_Nm, 1)
    bp, t = e["speed_breakpoints_rad_s"], e["max_torque_Nm"]
    slope = (t[1] - t[0]) / (bp[1] - bp[0])
    assert float(tm(50.0)) == pytest.approx(t[0] + slope * (50.0 - bp[0]), rel=1e-12)
    # the CasADi interpolant of the same data agrees
    I = eng.fuel_interpolant()
    assert float(I(w, T)) == pytest.approx(hand, rel=1e-12)
    dev = eng.smooth_deviation_gps(0.1)
    assert 0 < dev < 0.05  # reported, and small against fuel rates of 0.1-3 g/s


def test_machine_battery_gearbox_by_hand():
    m = DATA["electric_machine"]
    em = MapMachine.from_data()
    E = np.array(m["efficiency_map"])
    bw, bT = m["speed_breakpoints_rad_s"], m["torque_breakpoints_Nm"]
    eta = _f(em.efficiency, 2)
    # linear extrapolation beyond 10000 rpm: the last speed cell's line
    w = bw[-1] + 0.5 * (bw[-1] - bw[-2])
    hand = 1.5 * E[-1, 15] - 0.5 * E[-2, 15]
    assert float(eta(w, bT[15])) == pytest.approx(hand, rel=1e-12)
    assert float(eta(0.0, 50.0)) == 1.0
    P = _f(em.electric_power_W, 2)
    e_at = float(eta(bw[3], bT[16]))
    assert float(P(bw[3], bT[16])) == pytest.approx(bw[3] * bT[16] / e_at, rel=1e-12)
    assert float(P(bw[3], bT[4])) == pytest.approx(bw[3] * bT[4] * float(eta(bw[3], bT[4])), rel=1e-12)
    b = DATA["battery"]
    bat = TabulatedBattery.from_data()
    cur = _f(bat.current_A, 2)
    soc, Pb = 0.65, -8000.0
    V = 0.5 * (b["ocv_V_pack"][6] + b["ocv_V_pack"][7])
    Rc = 0.5 * (b["R_charge_ohm_pack"][6] + b["R_charge_ohm_pack"][7])
    hand = 0.9 * (V - np.sqrt(V * V - 4 * Rc * Pb)) / (2 * Rc)
    assert float(cur(soc, Pb)) == pytest.approx(hand, rel=1e-12)
    Rd = 0.5 * (b["R_discharge_ohm_pack"][6] + b["R_discharge_ohm_pack"][7])
    assert float(cur(soc, 20e3)) == pytest.approx((V - np.sqrt(V * V - 4 * Rd * 20e3)) / (2 * Rd), rel=1e-12)
    imin = _f(bat.current_min_A, 1)
    assert float(imin(0.65)) == pytest.approx(0.5 * (b["min_current_A"][6] + b["min_current_A"][7]), rel=1e-12)
    gb = Gearbox.from_data()
    g = DATA["gearbox"]["efficiency_map"]
    Eg = np.array(g["values"])
    eta_g = gb.efficiency_values(3, [g["speed_axis_rad_s"][5]], [g["torque_axis_Nm"][30]])[0]
    assert eta_g == pytest.approx(min(max(Eg[5, 30, 2], 2.0 ** -52), 1.0), rel=1e-12)
    rl = RoadLoad.from_data()
    v = DATA["vehicle"]
    T = _f(rl.wheel_torque_Nm, 2)
    hand = (v["mass_kg"] * 9.81 * 0.009 + 0.402 * 100.0 + v["mass_kg"] * 0.5) * 0.282 + v["axle_loss_Nm"]
    assert float(T(10.0, 0.5)) == pytest.approx(hand, rel=1e-12)
    assert float(T(0.0, 0.5)) == 0.0


def test_component_errors_name_the_value():
    with pytest.raises(ParameterError, match="gear 7 does not exist; valid gears: 1..5"):
        Gearbox.from_data().gear_index(7)
    with pytest.raises(HevocError, match="variant 'exact'"):
        ParallelHybrid.from_data().model("exact")
    with pytest.raises(ParameterError, match="mode 'cd'"):
        parallel_ocp(speed_mps=[0.0, 1.0], mode="cd")


# -- the model against the plain-numpy MODEL.md evaluation --------------------------------------------
@pytest.fixture(scope="module")
def udds_ocp():
    return hevoc.load_problem("p2_parallel", cycle="udds_p2", mode="window")


def test_problem_file_loads(udds_ocp):
    assert udds_ocp.n_steps == 1370  # one stage per sample, the last at rest with acceleration 0
    assert udds_ocp.x_final_lo[0] == 0.599 and udds_ocp.x_final_hi[0] == 0.601
    assert udds_ocp.x_lo[0, 0] == 0.4 and udds_ocp.x_hi[0, 0] == 0.7
    np.testing.assert_array_equal(udds_ocp.W[0], V_ALL)
    np.testing.assert_array_equal(udds_ocp.W[1], A_ALL)
    cs = hevoc.load_problem("p2_parallel", cycle="udds_p2", mode="cs")
    assert cs.final_kind == {"zeta": "fixed"} and cs.x_final_lo[0] == 0.6


def test_model_matches_model_md_on_a_control_trajectory(udds_ocp):
    """Fuel and SOC of a whole control trajectory (every gear, split and engine state met) against
    the independent numpy evaluation, over the stages where it is feasible."""
    rng = np.random.default_rng(16)
    n = udds_ocp.n_steps
    gear = rng.integers(1, 6, n)
    split = SPLITS[rng.integers(0, 21, n)]
    on = np.where(split == 1.0, rng.integers(0, 2, n), 1)
    fn = udds_ocp.functions
    out = udds_ocp.simulate(split[None], np.vstack([gear, on]).astype(float))
    fuel_ref, soc_ref, _ = R.rollout(REF, 0.6, gear, split, V_ALL, A_ALL)
    np.testing.assert_allclose(out.fuel_g, fuel_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.x[0], soc_ref, rtol=0, atol=1e-13)
    # feasibility: the path constraints fire exactly where MODEL.md's rules do (state bounds aside)
    g = np.asarray(fn.numpy("path")(out.x[:, :-1], split[None], np.vstack([gear, on]).astype(float), udds_ocp.W)[0])
    ok = np.all((g >= fn.path_lower[:, None]) & (g <= fn.path_upper[:, None]), axis=0)
    bad = np.array([REF.stage(np.array([soc_ref[k]]), np.array([gear[k]]), np.array([split[k]]), V_ALL[k],
                              A_ALL[k])[2][0] for k in range(n)])
    np.testing.assert_array_equal(ok, ~bad)
    assert bad.any() and (~bad).any()


def test_engine_off_burns_nothing(udds_ocp):
    fn = udds_ocp.functions
    n = udds_ocp.n_steps
    for gear in (1, 3, 5):
        D = np.vstack([np.full(n, gear), np.zeros(n)])
        L = fn.numpy("running")(np.full((1, n), 0.6), np.ones((1, n)), D, udds_ocp.W)[1]
        assert np.all(np.asarray(L) == 0.0)
        lo, hi = fn.numpy("control_bounds")(np.full((1, n), 0.6), D, udds_ocp.W)
        assert np.all(np.asarray(lo) == 1.0) and np.all(np.asarray(hi) == 1.0)


# -- methods on short horizons -------------------------------------------------------------------------
#: a stretch of UDDS accelerating to its top speed (stages 200-239): gear 1 becomes infeasible at 223
K0, K1 = 200, 240


@pytest.fixture(scope="module")
def short_dp():
    v = V_ALL[K0:K1]
    ocp = parallel_ocp(speed_mps=v, mode="window", window=(0.598, 0.601))
    # the default (split) backend: the numpy backend's decisions (test_p2_tables), 15x faster
    sol = solve_dp(ocp, grid={"zeta": 61}, control_points=21, refine=1)
    return ocp, sol


def test_dp_trajectory_reevaluated_by_numpy(short_dp):
    ocp, sol = short_dp
    tab = sol.table
    gear, split = tab["gear"].to_numpy()[:-1], tab["split"].to_numpy()[:-1]
    v = V_ALL[K0:K1]
    fuel, soc, bad = R.rollout(REF, 0.6, gear.astype(int), split, v, np.append(np.diff(v), 0.0))
    assert not bad.any()
    assert sol.fuel_g == pytest.approx(fuel.sum(), rel=1e-12)
    np.testing.assert_allclose(tab["zeta"].to_numpy(), soc, atol=1e-13)
    assert 0.598 - 1e-9 <= soc[-1] <= 0.601 + 1e-9


def test_dp_never_chooses_an_infeasible_gear(short_dp):
    """At every stage, each gear DP chose has a feasible split; the gears that have none (gear 1
    beyond the engine's and the machine's speeds) are never chosen."""
    ocp, sol = short_dp
    tab = sol.table
    gear = tab["gear"].to_numpy()[:-1].astype(int)
    zeta = tab["zeta"].to_numpy()[:-1]
    v = V_ALL[K0:K1]
    a = np.append(np.diff(v), 0.0)
    infeasible_gears = 0
    for k in range(v.size):
        for g in range(1, 6):
            _, _, bad = REF.stage(np.full(21, zeta[k]), np.full(21, g), SPLITS, v[k], a[k])
            if bad.all():
                infeasible_gears += 1
                assert gear[k] != g
    assert infeasible_gears > 0  # the stretch does make some gears infeasible


@pytest.mark.slow  # PMP's compiled rollout of this model takes ~80 s of numba compilation (288 s wall shared)
def test_dp_and_pmp_agree(short_dp):
    """PMP (Hamiltonian minimised over gear x engine x split, shooting on lambda0) against DP on the
    same short horizon. The tolerance: DP's SOC grid of 61 nodes over its reachable band and its
    split grid of 0.1 against PMP's refined split; 1 % of the fuel on 40 s."""
    pytest.importorskip("numba")
    from hevoc.ocp import solve_pmp

    ocp, dp = short_dp
    pmp = solve_pmp(ocp, control_points=21)
    assert pmp.success
    assert pmp.fuel_g == pytest.approx(dp.fuel_g, rel=1e-2)
    assert 0.598 - 1e-9 <= pmp.final_state["zeta"] <= 0.601 + 1e-9


# -- the end of the horizon, the jump of lambda0, a model's jump at a control bound -------------------
#: UDDS stages 270-339: cruising at ~23 m/s, braking to rest at 333, at rest for the last 7 stages
T0, T1 = 270, 340


@pytest.fixture(scope="module")
def tail_ocps():
    v = V_ALL[T0:T1]
    return {mode: parallel_ocp(speed_mps=v, mode=mode) for mode in ("cs", "window")}


@pytest.fixture(scope="module")
def tail_dp(tail_ocps):
    return {mode: solve_dp(ocp, grid={"zeta": 61}, control_points=21, refine=1)  # the default (split) backend
            for mode, ocp in tail_ocps.items()}


def test_dp_lands_before_the_final_standstill(tail_ocps, tail_dp):
    """At rest every control drains the pack alike (the accessories): DP lands on the final SOC at
    the last step that moves it, and the re-evaluation by numpy ends on 0.6 to the landing's
    tolerance (1e-9 of the SOC bounds' span, 3e-10) in cs mode, inside the window otherwise."""
    from hevoc.ocp.dp.tail import uncontrolled_tail

    assert uncontrolled_tail(tail_ocps["cs"]) == 7
    v = V_ALL[T0:T1]
    for mode, sol in tail_dp.items():
        assert sol.diagnostics["uncontrolled_tail_steps"] == 7
        tab = sol.table
        gear, split = tab["gear"].to_numpy()[:-1].astype(int), tab["split"].to_numpy()[:-1]
        fuel, soc, bad = R.rollout(REF, 0.6, gear, split, v, np.append(np.diff(v), 0.0))
        assert not bad.any()
        assert sol.fuel_g == pytest.approx(fuel.sum(), rel=1e-12)
        if mode == "cs":
            assert soc[-1] == pytest.approx(0.6, abs=3e-10)
        else:
            assert 0.599 - 3e-10 <= soc[-1] <= 0.601 + 3e-10
    # the window holds the cs trajectory: its optimum is no worse, to the grid's error (61 nodes over
    # a reachable band of ~0.01: the cost-to-go's interpolation, ~2 g per 0.01 of SOC per node)
    assert tail_dp["window"].fuel_g <= tail_dp["cs"].fuel_g + 0.05


def test_dp_costate_at_the_window_edge_is_not_resolved(tail_dp):
    """In mode window DP lands (at the last step that moves the SOC, before the standstill) a few
    1e-6 inside the window's mapped lower edge, a fraction of a cell (0.3 / 60): the grid cannot tell
    whether the window binds there, so its co-state at that node is not resolved and the last resolved
    value is held over the end (it was taken as a free final state's dphi/dx = 0, and the stretch
    before it interpolated down to 0: on the UDDS, -2042 g to 0 over 400 s)."""
    tab = tail_dp["window"].table
    lam, ok = tab["lambda_g"].to_numpy(), tab["lambda_resolved"].to_numpy()
    m = len(tab) - 1 - tail_dp["window"].diagnostics["uncontrolled_tail_steps"]  # where DP landed
    assert tab["zeta"].iloc[m] - 0.599 < 0.3 / 60
    assert not ok[m:].any()
    last = np.flatnonzero(ok)[-1]
    np.testing.assert_allclose(lam[last:m + 1], lam[last], rtol=1e-12)
    assert lam[m] < -1000.0


def test_dp_penalty_floor_is_the_exchange_rate(tail_ocps):
    """The penalty slope's floor is ten times the fuel-for-SOC exchange rate of the candidates at
    x0: on this stretch between 1000 and 1e5 g per unit SOC (the co-state is ~-2000 g)."""
    from hevoc.ocp.dp.arcs import Arcs
    from hevoc.ocp.dp.backward import penalty_floor

    ocp = tail_ocps["cs"]
    kappa = penalty_floor(ocp, Arcs(ocp, (21,), 1, "numpy", 1))
    assert 1e4 < kappa[0] < 1e6 and kappa[1] == 0.0


def test_ties_land_a_causal_trajectory_on_the_target(tail_ocps, tail_dp):
    """:func:`break_ties` from a constant-co-state rollout that ends 0.005 above the target lands on
    it (to the shooting's tolerance) and burns no more than DP's optimum on the grid plus the grid's
    error (the ties are priced at the Hamiltonian's own exchange rate)."""
    from hevoc.ocp import solve_ecms
    from hevoc.ocp.pmp.kernels import pmp_functions
    from hevoc.ocp.pmp.structure import analyse
    from hevoc.ocp.pmp.ties import break_ties

    ocp = tail_ocps["cs"]
    lam = -1800.0
    tab = solve_ecms(ocp, costate_g={"zeta": lam}, control_points=21).table
    X = tab["zeta"].to_numpy()[None]
    U, D = tab["split"].to_numpy()[None, :-1], tab[["gear", "engine_on"]].to_numpy()[:-1].T
    assert X[0, -1] > 0.604
    st = analyse(ocp)
    Xn, Un, Dn, switched = break_ties(ocp, pmp_functions(ocp.functions, st.sinks), st, X, U, D,
                                      np.full_like(X, lam), control_points=21, tol_x=1e-12)
    assert Xn[0, -1] == pytest.approx(0.6, abs=1e-9)
    assert 0 < len(switched) < ocp.n_steps
    fuel = float(ocp.simulate(Un, Dn).fuel_g.sum())
    assert fuel <= tail_dp["cs"].fuel_g * 1.01


def test_pmp_keeps_a_control_off_its_bound_where_the_model_jumps_there():
    """A refined control within SNAP of its bound is put on it only where H is no worse there: a
    cost with a jump at ``u == 1`` (as the P2's engine inertia at split 1) keeps ``u`` just below 1,
    in both rollouts."""
    from hevoc.ocp import Model, OCP, solve_pmp

    for rollout, state_dependent in (("vectorised", False), ("compiled", True)):
        m = Model("jump", step="euler")
        z = m.state("zeta", unit="-", lower=0.0, upper=1.0)
        u = m.control("u", unit="-", lower=0.0, upper=1.0)
        m.dynamics(zeta=0.001 * (u - 0.5) * ((1 + 0.1 * z) if state_dependent else 1.0))
        m.cost("fuel_rate_gps", (1 - u) ** 2 + ca.if_else(u == 1, 1.0, 0.0), fuel=True)
        sol = solve_pmp(OCP(m, time_s=np.arange(6.0), initial={"zeta": 0.5}), control_points=11, rollout=rollout)
        assert sol.diagnostics["rollout"] == rollout
        u_k = sol.table["u"].to_numpy()[:-1]
        # golden section from two spacings (0.2) by 30 iterations: within ~2e-7 of the bound
        assert np.all(u_k < 1.0) and np.all(u_k > 1.0 - 1e-6)
        assert sol.fuel_g < 5 * 1e-12  # (1 - u)^2 over 5 steps, not the jump's 1 g per step


def test_collocation_on_the_dp_schedule(tail_ocps, tail_dp):
    """Collocation (a): DP's gears and engine states held, the split by Ipopt on the smooth twin.
    It converges, lands on 0.6 to Ipopt's tolerance (1e-10 on the scaled defects: 1e-8 of SOC), and
    burns no more than the DP it started from plus what the smoothing can explain (the engine map's
    largest deviation on every stage: 0.031 g/s x 70 s = 2.1 g)."""
    from hevoc.ocp.parallel import schedule_collocation

    ocp, dp = tail_ocps["cs"], tail_dp["cs"]
    sol = schedule_collocation(ocp, schedule=dp)
    assert sol.success and sol.diagnostics["schedule_from"] == "dp"
    assert sol.final_state["zeta"] == pytest.approx(0.6, abs=1e-8)
    dev = sol.diagnostics["smooth_deviation"]["engine_fuel_gps"] * ocp.n_steps
    assert sol.fuel_g <= dp.fuel_g + dev
    assert np.all(sol.table["gear"].to_numpy()[:-1] == dp.table["gear"].to_numpy()[:-1])


@pytest.mark.slow  # two numba kernels of the P2 model (PMP's and the constant-co-state one), ~80 s of compilation each
def test_pmp_and_ecms_land_on_the_cs_target(tail_ocps, tail_dp):
    """cs mode: PMP and the shot ECMS land on 0.6 across the jump of lambda0 (ties broken) and burn
    no more than DP at 61 nodes plus its grid error (PMP refines the split continuously: it is the
    lower one; on UDDS's first 340 s at the data's grids DP 129.24 g, PMP 128.17 g)."""
    pytest.importorskip("numba")
    from hevoc.ocp import solve_ecms, solve_pmp

    ocp, dp = tail_ocps["cs"], tail_dp["cs"]
    for sol in (solve_pmp(ocp, control_points=21), solve_ecms(ocp, control_points=21)):
        assert sol.final_state["zeta"] == pytest.approx(0.6, abs=1e-9)
        assert sol.fuel_g <= dp.fuel_g * 1.01


def test_solve_routes_p2_collocation_through_the_schedule(tail_ocps, monkeypatch):
    """hevoc.solve(p2, method="collocation") is the problem's own collocation: the relaxation without
    a schedule, DP's schedule with schedule="dp" (keywords or an options object alike: its
    warm_start=None left to the schedule's solution), the plain NLP with a schedule of values."""
    from hevoc.ocp import parallel
    from hevoc.options import OcpCollocationOptions

    calls = []
    monkeypatch.setattr(parallel, "relaxed_collocation", lambda ocp, **kw: calls.append(("relaxed", kw)) or "r")
    monkeypatch.setattr(parallel, "schedule_collocation", lambda ocp, **kw: calls.append(("schedule", kw)) or "s")
    monkeypatch.setattr("hevoc.ocp.collocation.solve_collocation",
                        lambda ocp, **kw: calls.append(("plain", kw)) or "p")
    ocp = tail_ocps["cs"]
    assert hevoc.solve(ocp, method="collocation", tol=1e-8) == "r"
    assert hevoc.solve(ocp, method="collocation", schedule="dp", tol=1e-8) == "s"
    assert hevoc.solve(ocp, method="collocation", options=OcpCollocationOptions(tol=1e-8, schedule="dp")) == "s"
    assert hevoc.solve(ocp, method="collocation", schedule={"gear": [1]}) == "p"
    assert calls[0] == ("relaxed", {"tol": 1e-8})
    assert calls[1] == ("schedule", {"schedule": "dp", "tol": 1e-8})
    assert calls[2][0] == "schedule" and "warm_start" not in calls[2][1] and calls[2][1]["tol"] == 1e-8
    assert calls[3] == ("plain", {"schedule": {"gear": [1]}})


def test_cli_dp_takes_the_problem_files_dp_settings(tmp_path, capsys):
    """`hevoc solve problems/p2_parallel.toml --method dp` runs the file's [dp] table whole (the
    data's grids and the split's refinement: refine, refine_minima, refine_limits), as compare does;
    it used to take the grids only (UDDS cs: 339.903 g instead of the comparison's 337.266 g)."""
    import json

    from hevoc.cli import main

    root = pathlib.Path(__file__).resolve().parents[2]
    rows = np.loadtxt(root / "hevoc" / "data" / "p2" / "udds.csv", delimiter=",", skiprows=1)[T0:T1 + 1]
    cyc = tmp_path / "udds_tail.csv"
    np.savetxt(cyc, np.column_stack([rows[:, 0] - rows[0, 0], rows[:, 1]]), delimiter=",",
               header="time_s,speed_mps", comments="", fmt="%.6f")
    rc = main(["solve", str(root / "problems" / "p2_parallel.toml"), "--cycle", str(cyc), "--mode", "cs",
               "--method", "dp", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    p = hevoc.load_problem("p2_parallel", cycle=str(cyc), mode="cs")
    file_dp = p.method_defaults["dp"]
    assert file_dp["refine_minima"] > 1 and file_dp["refine_limits"]  # the settings this checks
    assert rc == 0 and {k: out["options"][k] for k in file_dp} == file_dp
    # hevoc.solve from Python takes the file's settings too where the call is silent: the same DP, to the bit
    py = hevoc.solve(p, method="dp")
    assert {k: getattr(py.options, k) for k in file_dp} == file_dp
    assert out["fuel_g"] == py.fuel_g
    # and a keyword given wins over the file's
    assert hevoc.solve(p, method="dp", refine_minima=1, refine_limits=False).options.refine_minima == 1
