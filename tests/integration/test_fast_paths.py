"""The faster paths of issue 15 give what the paths they replace give: the numpy and the compiled
re-evaluations of ``Problem.simulate`` against CasADi's mapaccum of the RK4 step, PMP's blocked tables and kept
rollouts, the finite-cost probe at one SOE, and DP's per-table extras (the SOE-bound landings and
the storage's limits) against the row searches every backward step made before."""

import copy

import numpy as np
import pytest

import hevoc
from hevoc.candidates import control_candidates
from hevoc.dp import kernels as K
from hevoc.dp import walk as W
from hevoc.dp.arcs import TabulatedArcs, arc_evaluator
from hevoc.dp.grid import Grid
from hevoc.dp.model import arc_costs, arcs
from hevoc.problem import row


def _mapaccum(p, u, brake):
    """The RK4 re-evaluation by CasADi's mapaccum (the path ``Problem.simulate`` took before)."""
    bus = p.P_req_W + brake
    zs, cost, fuel = p.functions()["simulate"](p.zeta_initial, row(u), row(bus), row(p.t_s[:-1]), row(p.h_s),
                                                p.exogenous())
    zeta = np.concatenate([[p.zeta_initial], np.asarray(zs).ravel()])
    return zeta, np.asarray(fuel).ravel(), np.asarray(cost).ravel()


@pytest.mark.parametrize("cycle, mode", [("us06", "cs"), ("hwfet", "cd")])
def test_simulate_by_numpy_is_the_mapaccum_to_the_bit(cycle, mode):
    p = hevoc.load_problem("ecocar_phev", cycle=cycle, mode=mode)
    assert p.structure.increments_free_of_soe
    assert "simulate" not in p.functions()  # built on first look-up only
    u = np.clip(np.sin(np.arange(p.n_steps) / 7.0) * 2e4, p.P_lo_W, p.P_hi_W)
    brake = p.brake_W(u)
    sim = p.simulate(u, brake)
    zeta, fuel, cost = _mapaccum(p, u, brake)
    assert np.array_equal(sim.zeta, zeta) and np.array_equal(sim.fuel_g, fuel) and np.array_equal(sim.cost, cost)
    sim.zeta[0] = -1.0  # the namespace owns its arrays
    assert p.simulate(u, brake).zeta[0] == p.zeta_initial


def test_simulate_keeps_the_mapaccum_where_the_increments_read_the_soe():
    p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("route1").head(120), mode="free")
    assert not p.structure.increments_free_of_soe
    u = np.zeros(p.n_steps)
    sim = p.simulate(u, p.brake_W(u))
    zeta, fuel, _ = _mapaccum(p, u, p.brake_W(u))
    assert np.array_equal(sim.zeta, zeta) and np.array_equal(sim.fuel_g, fuel)


def test_compiled_simulate_is_the_mapaccum_to_the_bit():
    """From ``SIMULATE_CHUNK`` steps on, the RK4 re-evaluation of a model whose increments read the
    SOE runs compiled, chunk after chunk (the last one padded with steps of h = 0): the same floats
    as the virtual machine's mapaccum (the truck's shift's first 2,500 steps, the storage charging
    at a varying power)."""
    from hevoc import problem as hp

    p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("shift").head(2500), mode="free")
    assert p.n_steps >= hp.SIMULATE_CHUNK and p.n_steps % hp.SIMULATE_CHUNK
    if p.model_functions.compiled_simulate() is None:
        pytest.skip("no compiled code on this machine")
    u = np.clip(p.P_bus_W + 1e4 * np.sin(np.arange(p.n_steps) / 7.0), p.P_lo_W, np.minimum(p.P_hi_W, 0.0))
    brake = p.brake_W(u)
    sim = p.simulate(u, brake)
    zeta, fuel, cost = _mapaccum(p, u, brake)
    assert np.all(np.isfinite(zeta)) and np.ptp(zeta) > 0.01
    assert np.array_equal(sim.zeta, zeta) and np.array_equal(sim.fuel_g, fuel) and np.array_equal(sim.cost, cost)


def test_finite_cost_probe_at_one_soe_still_names_the_step():
    """The rates of a constant-V_oc EcoCAR do not read the SOE: one probe SOE stands for three; a
    cost that is NaN at every power of some steps is still reported."""
    import casadi as ca

    bad = hevoc.CustomCost(lambda s: s.fuel_rate_gps + ca.sqrt(-1.0 - s.speed_mps ** 2), final_soe="fixed")
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs", formulation=bad)
    assert not p.structure.rates_depend_on_soe
    with pytest.raises(hevoc.errors.CustomCostError, match="not finite at 600 step"):
        p.check_finite_cost()


def test_finite_cost_probe_tries_the_other_soes_on_the_failing_steps():
    """With rates that read the SOE (the truck's ultracapacitor), a cost NaN at ``zeta_min`` is
    probed again at ``zeta_initial`` and ``zeta_max`` on the steps the first probe failed: finite
    there, the problem is accepted; NaN at all three SOEs, the first failing step is named."""
    import casadi as ca

    cyc = hevoc.cycles.load("route1").head(60)

    def problem(shift):  # log(zeta - shift): NaN below the shift, at every step
        cost = hevoc.CustomCost(lambda s: s.fuel_rate_gps + ca.log(s.zeta - shift), final_soe="free")
        return hevoc.load_problem("refuse_truck", cycle=cyc, mode="free", formulation=cost)

    p = problem(0.3)  # NaN at zeta_min = 0.25, finite at 0.7 and 1.0
    assert p.structure.rates_depend_on_soe and p.zeta_min < 0.3 < p.zeta_initial
    p.check_finite_cost()  # the second probe rescues every step
    problem(0.8).check_finite_cost()  # only zeta_max = 1.0 is finite: the third probe
    with pytest.raises(hevoc.errors.CustomCostError, match="not finite at 60 step"):
        problem(1.5).check_finite_cost()


def test_pmp_tables_in_blocks_are_the_whole_tables():
    """The tabulation and the grid search in blocks of steps (rollout._BLOCK_ELEMENTS) give the
    whole-array evaluation's floats."""
    from hevoc.rollout import ArcModel

    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    m = ArcModel(p, 201)
    d, c = m.arcs(np.full(m.U.shape, p.zeta_initial), m.U, np.arange(p.n_steps)[:, None])
    assert np.array_equal(m.d, d) and np.array_equal(m.c, c)
    lam = np.array([-2400.0, -2385.6, -2300.0])
    H = lam[:, None, None] * m.d[None] + m.c[None]
    ks = np.broadcast_to(np.arange(p.n_steps), (3, p.n_steps))
    u = m.minimise(ks, np.full(ks.shape, p.zeta_initial), np.broadcast_to(lam[:, None], ks.shape))
    # every control the Newton steps refine lies within a candidate spacing of the grid's best
    best = np.take_along_axis(np.broadcast_to(m.U, H.shape), np.argmin(H, axis=-1)[..., None], -1)[..., 0]
    assert np.all(np.abs(u - best) <= m.spacing[None] * (1 + 1e-12))


@pytest.fixture(scope="module")
def truck_table():
    p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("route1").head(300), mode="free")
    g = Grid(p.zeta_min, p.zeta_max, 601)
    ev = arc_evaluator(p, g, 201)
    assert isinstance(ev, TabulatedArcs) and ev.check_bounds
    return p, g, ev


def test_the_prepared_landings_invert_the_tables_rows(truck_table):
    """table_extras_prepare's landing on each SOE bound is the power whose table increment from the
    state ends on the bound (linear in the power between the row's points), within the storage's
    limits at both ends; a state without one has none of the row's increments reaching the bound."""
    p, g, ev = truck_table
    P = ev.P0 + ev.dP * np.arange(ev.D.shape[1])
    found = 0
    for i in range(0, g.n, 3):
        z = g.lo + i * g.step
        for side, target in enumerate((g.lo + (g.n - 1) * g.step, g.lo)):
            u = ev.land[i, side]
            row = ev.D[i]
            if np.isnan(u):
                if row[0] >= target - z >= row[-1]:  # the row reaches the bound: its power leaves a limit
                    lo = max(ev.lo_t[i], ev.lo_t[-1 if side == 0 else 0])
                    hi = min(ev.hi_t[i], ev.hi_t[-1 if side == 0 else 0])
                    u_row = np.interp(target - z, row[::-1], P[::-1])  # the row decreases with the power
                    assert u_row < lo - 1e-6 + 1e-3 or u_row > hi + 1e-6 - 1e-3
                continue
            found += 1
            assert np.interp(u, P, row) == pytest.approx(target - z, abs=1e-12)
        for q, u in enumerate((ev.lo_t[i], ev.hi_t[i], ev.hi_t[i] - 1e-3 * (ev.hi_t[i] - ev.lo_t[i]))):
            assert ev.lim_u[i, q] == u
            # the row's segment of u, extended linearly beyond the table's ends (as a step reads it)
            x = (u - ev.P0) / ev.dP
            j = min(max(int(np.floor(x)), 0), ev.D.shape[1] - 2)
            assert ev.lim_dm[i, q] == pytest.approx(ev.D[i, j] + (x - j) * (ev.D[i, j + 1] - ev.D[i, j]), abs=1e-15)
    assert found > 20


def test_the_walks_steps_are_the_full_searchs_on_the_truck(truck_table):
    """One backward step by the walk and by the full search over every candidate, from the same
    cost-to-go (the truck's terminal one and one step back), the states in one block and cut into
    blocks (hevoc.dp.walk: each block warm-started at its first state, in parallel where numba has the
    threads): the same values to the bit."""
    p, g, ev = truck_table
    N = p.n_steps
    V = np.empty((N + 1, g.n))
    soft = np.zeros((N + 1, g.n), dtype=bool)
    from hevoc.dp.terminal import terminal_cost_to_go

    k_end = terminal_cost_to_go(p, g, ev, 201, V, soft)
    ev.begin_chunk(0, control_candidates(p, 201, 0, k_end))
    out_w, out_f = np.empty(g.n), np.empty(g.n)
    for k in range(k_end - 1, k_end - 40, -1):
        U, c = np.ascontiguousarray(ev.U[k]), np.ascontiguousarray(ev.c[k])
        Vn = V[k + 1]
        assert K.convex_minorant(Vn, 1e-12, ev.Vc)
        W.backward_table_walk(Vn, ev.Vc, g.lo, g.step, U, c, ev.D, ev.DT, ev.P0, ev.dP, ev.lo_t, ev.hi_t, ev.lo_s,
                              ev.hi_s, ev.check_bounds, ev.land, ev.lim_u, ev.lim_dm, ev.row_ok, ev.runs[k], 1e-9,
                              out_w)
        W.backward_table(Vn, g.lo, g.step, U, c, ev.D, ev.DT, ev.P0, ev.dP, ev.lo_t, ev.hi_t, ev.lo_s, ev.hi_s,
                         ev.check_bounds, ev.land, ev.lim_u, ev.lim_dm, out_f)
        assert np.array_equal(out_w, out_f)
        for blocks in (2, 3):
            out_b = np.empty(g.n)
            W.backward_table_walk(Vn, ev.Vc, g.lo, g.step, U, c, ev.D, ev.DT, ev.P0, ev.dP, ev.lo_t, ev.hi_t,
                                  ev.lo_s, ev.hi_s, ev.check_bounds, ev.land, ev.lim_u, ev.lim_dm, ev.row_ok,
                                  ev.runs[k], 1e-9, out_b, blocks)
            assert np.array_equal(out_b, out_f)
            W.backward_table(Vn, g.lo, g.step, U, c, ev.D, ev.DT, ev.P0, ev.dP, ev.lo_t, ev.hi_t, ev.lo_s, ev.hi_s,
                             ev.check_bounds, ev.land, ev.lim_u, ev.lim_dm, out_b, blocks)
            assert np.array_equal(out_b, out_f)
        V[k] = out_w
        soft[k] = g.soften(V[k])


def test_the_tabulated_chunk_in_one_call_is_the_step_by_step_loop_to_the_bit(truck_table):
    """TabulatedArcs.backward_chunk (walk.backward_table_chunk: runs, certificate, walk or full search
    and the penalty of Grid.soften in one numba call) against the loop it replaces, backward_step and
    Grid.soften step by step from Python: the same cost-to-go, penalty mask and counts on 200 steps of
    the truck's Route 1 (in two chunks, of 120 and 80 steps), free final SOE with and without the
    walk, and charge-sustaining (the walk on 136 of its 199 backward steps: near the end its
    cost-to-go rises on both sides of the target and is searched in full; 264 of 299 on 300 steps,
    for 1.2 s more CPU); the penalty's port (kernels.soften) against Grid.soften on rows with
    infeasible nodes."""
    from hevoc.dp.arcs import ArcEvaluator
    from hevoc.dp.terminal import terminal_cost_to_go

    g = truck_table[1]
    for mode, walk in (("free", True), ("free", False), ("cs", True)):
        p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("route1").head(200), mode=mode)
        runs = []
        with hevoc.settings.override(dp_monotone=walk, threads=1):  # the user's threads: the same walk blocks
            built = arc_evaluator(p, g, 201)
            for chunk in (True, False):
                # both runs from the same fresh evaluator: a copy of its tables and counters (the
                # problem and grid shared), for one build of the tables instead of two
                ev = copy.deepcopy(built, {id(p): p, id(g): g})
                V = np.empty((p.n_steps + 1, g.n))
                soft = np.zeros(V.shape, dtype=bool)
                k_end = terminal_cost_to_go(p, g, ev, 201, V, soft)
                for k0, k1 in ((k_end - 120, k_end), (0, k_end - 120)):
                    ev.begin_chunk(k0, control_candidates(p, 201, k0, k1))
                    (ev.backward_chunk if chunk else lambda *a: ArcEvaluator.backward_chunk(ev, *a))(V, soft, k0, k1)
                runs.append((V, soft, ev.diagnostics(), ev.arc_count))
        (Vc, sc, dc, nc), (Vs, ss, ds, ns) = runs
        assert np.array_equal(Vc, Vs) and np.array_equal(sc, ss) and dc == ds and nc == ns
        assert (dc["walk_steps"] > 0.5 * dc["backward_steps"]) == walk
    # the penalty (Grid.soften) of the chunk's kernel on cost-to-go rows with infeasible nodes: at the
    # ends, inside, on one side, all but one, none
    rng = np.random.default_rng(3)
    for bad in ([0, 1, 2, 598, 599, 600], [300, 301, 302, 450], list(range(0, 200)), list(range(1, 601)), []):
        Vk = np.cumsum(rng.uniform(-1.0, 0.2, g.n)) + 50.0
        Vk[bad] = K.BIG
        mine, ref = Vk.copy(), Vk.copy()
        mask = np.empty(g.n, dtype=bool)
        K.soften(mine, g.nodes, mask)
        assert np.array_equal(mask, g.soften(ref)) and np.array_equal(mine, ref)


def test_the_arcs_four_at_a_time_are_the_scalar_arcs_to_the_bit(truck_table):
    """hevoc.numeric.compiled_map (the tabulated path's increment table, the compiled forward pass's
    candidates) gives the floats of hevoc.numeric.compiled_scalar: the truck's arcs at random
    states, powers (beyond the pack's: NaN), bus powers and steps, a count that is not a multiple of
    the lanes, and the table's entries."""
    from hevoc.numeric import LANES, compiled_map, compiled_scalar

    p, g, ev = truck_table
    f = p.functions()["arc_increment"]
    scalar, fmap = compiled_scalar(f), compiled_map(f, outputs=(0, 1), cache=True)
    rng = np.random.default_rng(5)
    n = 4 * LANES * 25 + 3
    X = np.vstack([rng.uniform(0.2, 1.0, n), rng.uniform(-4e5, 4e5, n), rng.uniform(-3e5, 3e5, n),
                   rng.uniform(0.0, 1e4, n), rng.uniform(0.5, 2.0, n)])
    exo = np.ascontiguousarray(p.exogenous()[:, 7])
    O = np.empty((2, n))
    fmap(X, exo, O, n)
    ref = np.array([scalar(*X[:, q], exo)[:2] for q in range(n)]).T
    assert np.isnan(ref[0]).any() and np.isfinite(ref[0]).sum() > n / 2
    assert np.array_equal(O, ref, equal_nan=True)
    zero = np.zeros(p.exogenous().shape[0])
    P = np.linspace(float(p.P_lo_W.min()), float(p.P_hi_W.max()), ev.D.shape[1])  # the table's powers
    for i, j in zip(rng.integers(0, g.n, 200), rng.integers(0, ev.D.shape[1], 200)):
        d = scalar(g.nodes[i], P[j], 0.0, 0.0, float(p.h_s[0]), zero)[0]
        assert ev.D[i, j] == d or (np.isnan(d) and np.isnan(ev.D[i, j]))


def test_dp_costs_alone_are_the_arcs_costs(truck_table):
    p, _, _ = truck_table
    U = control_candidates(p, 201, 0, p.n_steps)
    steps = np.arange(p.n_steps)[:, None]
    Z = np.full(U.shape, p.zeta_initial)
    assert np.array_equal(arc_costs(p, Z, U, steps), arcs(p, Z, U, steps)[1], equal_nan=True)


def test_rk4_adjoint_costate_by_numpy_is_casadis_map_to_the_bit(monkeypatch):
    """The co-state of the rk4 transcription from its derivatives by the numpy translation equals
    the one from CasADi's map of the same derivative Function (the path it took before, and the
    fallback for an operation the translation does not know), on the truck's Approach (SOE-dependent
    rates, charging and discharging steps)."""
    from hevoc.collocation import multipliers

    p = hevoc.load_problem("refuse_truck", cycle="approach", mode="free")
    rng = np.random.default_rng(3)
    u = np.clip(rng.normal(0.0, 5e4, p.n_steps), p.P_lo_W, p.P_hi_W)
    zeta = np.linspace(0.3, 0.95, p.n_steps + 1)
    lam = rng.normal(-100.0, 5.0, p.n_steps)
    fast = multipliers.rk4_adjoint_costate(p, 4, zeta, u, p.P_brake_fixed_W, lam)

    def untranslatable(f):
        raise NotImplementedError("test: no numpy translation")

    monkeypatch.setattr(multipliers, "numpy_function", untranslatable)
    mapped = multipliers.rk4_adjoint_costate(p, 4, zeta, u, p.P_brake_fixed_W, lam)
    assert np.array_equal(fast, mapped)
    assert fast.shape == (p.n_steps + 1,) and np.all(np.isfinite(fast))
    assert np.max(np.abs(fast[:-1] - lam)) > 1e-6  # the SOE-dependent rates move the co-state


def test_the_forward_pass_is_the_one_before_it_to_the_bit():
    """The tabulated path's compiled forward pass (kernels.make_general_forward: the increments of
    the first, last and chosen candidates from the four-lane map, the landing bisection without an
    arc where the midpoint rounds to an end) against the pass as it was before
    (tests/integration/_forward_before.py) on the truck's first 240 steps of the approach (the pack
    nearly full, then emptied) from the walk's cost-to-go: the same controls and states to the bit,
    the last step's landing on the empty pack among them."""
    from _forward_before import make_forward_before

    from hevoc.dp.arcs import REFINE_POINTS
    from hevoc.dp.terminal import terminal_cost_to_go
    from hevoc.numeric import compiled_map, compiled_scalar

    p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("approach").head(240), mode="free")
    g = Grid(p.zeta_min, p.zeta_max, 601)
    ev = arc_evaluator(p, g, 201)
    N = p.n_steps
    V = np.empty((N + 1, g.n))
    soft = np.zeros(V.shape, dtype=bool)
    k_end = terminal_cost_to_go(p, g, ev, 201, V, soft)
    ev.begin_chunk(0, control_candidates(p, 201, 0, k_end))
    ev.backward_chunk(V, soft, 0, k_end)
    f = p.functions()
    fns = (compiled_scalar(f["arc_increment"]), compiled_map(f["arc_increment"], outputs=(0, 1), cache=True),
           compiled_scalar(f["power_bounds"]), compiled_scalar(f["brake"]), True, True)
    U = np.ascontiguousarray(control_candidates(p, 201, 0, N))
    exo = np.ascontiguousarray(p.exogenous().T)
    runs = []
    for make in (K.make_general_forward, make_forward_before):
        us, zs = np.empty(N), np.empty(N)
        fail = make(*fns)(V, 0, g.lo, g.step, p.zeta_initial, U, p.P_req_W, p.P_regen_W, p.t_s[:N], p.h_s, exo,
                          REFINE_POINTS, g.lo, g.hi, us, zs)
        assert fail == -1
        runs.append((us, zs))
    (u_new, z_new), (u_old, z_old) = runs
    assert np.array_equal(u_new, u_old) and np.array_equal(z_new, z_old)
    on_bound = np.isclose(z_new, g.hi, rtol=0, atol=1e-9) | np.isclose(z_new, g.lo, rtol=0, atol=1e-9)
    assert on_bound[-1] and z_new.max() > 0.99  # landed on an SOE bound (a bisection's answer)
