"""The P2's fast paths (issue 16): the state-free split of the model's step (hevoc/ocp/tables.py)
against the whole CasADi model, DP's split backend against the numpy one, PMP's tabulated
rollout against a plain scan of the same candidates.

Tolerances: the split cuts the model's own graph, so every output is the same arithmetic: equal
to round-off (1e-12 relative). DP's split backend and the numpy backend take the same decisions
on the same values: the same trajectory and fuel to 1e-12.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from hevoc.components import p2_data
from hevoc.ocp import solve_dp
from hevoc.ocp.dp.arcs import Arcs
from hevoc.ocp.parallel import parallel_ocp
from hevoc.ocp.tables import StateSplit, distinct_rows, repeated_rows

#: the data's UDDS speeds (the stage signals' own ``speed_mps``; read, not computed at import: the
#: stage signals of the whole cycle took 1.2 s of every test worker's collection)
V_UDDS = np.asarray(p2_data.cycle().speed_mps, dtype=float)
#: UDDS stages 180-219: standstill, the launch and a climb through the gears
K0, K1 = 180, 220


@pytest.fixture(scope="module")
def short():
    ocp = parallel_ocp(speed_mps=V_UDDS[K0:K1], mode="window", window=(0.598, 0.601))
    return ocp, Arcs(ocp, (21,), 8, "numpy", 1)


def test_split_is_the_model_per_candidate(short):
    """Every output of the fused arc (SOC increment, fuel, controls, bounds, every path value) of
    all 210 candidates at three SOCs on five steps: through Q, S, H as by CasADi on the whole
    model."""
    ocp, arcs = short
    sp = StateSplit(arcs.F, 1)
    assert sp.dep == [0, 12, 13]  # the SOC increment, the charge-current and discharge-power margins
    assert sp.H.n_instructions() < arcs.F.n_instructions() / 10
    F = arcs.F
    worst = 0.0
    for k in (0, 9, 21, 30, 39):
        for zeta in (0.45, 0.6, 0.69):
            Z = np.empty((arcs.C, arcs.nin))
            Z[:, 0] = zeta
            Z[:, 1] = arcs.S[:, 0]
            Z[:, 2:4] = arcs.D
            Z[:, 4:-1] = ocp.W[:, k]
            Z[:, -1] = ocp.h_s[k]
            full = np.vstack([np.array(o).ravel() for o in F.map(arcs.C)(Z.T)]).T  # CasADi, the whole model
            q = sp.q_values(Z[:, 1:])
            s = sp.s_values(Z[0, :1])
            for c in range(arcs.C):
                out = np.empty(sp.nout)
                out[sp.free] = q[c, sp.nqe:]
                out[sp.dep] = sp.h_values(Z[c, :1], s, q[c], Z[c, 1:])[:len(sp.dep)]
                np.testing.assert_allclose(out, full[c], rtol=1e-12, atol=1e-12)
                fin = np.isfinite(full[c]) & (full[c] != 0)
                worst = max(worst, float(np.max(np.abs(out[fin] / full[c][fin] - 1), initial=0.0)))
    assert worst < 1e-12


def test_distinct_rows_groups_only_equal_rows():
    M = np.array([[1.0, 2.0], [1.0, 2.0], [2.0, 1.0], [np.nan, 0.0], [np.nan, 0.0], [1.0, 2.0]])
    first, inv = distinct_rows(M)
    assert first.tolist() == [0, 2, 3, 4]  # a NaN equals nothing
    assert inv.tolist() == [0, 0, 1, 2, 3, 0]


def test_split_backend_arcs_equal_numpy_ones(short):
    """The split backend's arcs (every candidate, the distinct ones, refined blocks, rows) equal the
    numpy backend's at 31 SOCs on every third step of the stretch."""
    pytest.importorskip("numba")
    ocp, a_np = short
    a_sp = Arcs(ocp, (21,), 8, "split", 1)
    assert a_sp.backend.startswith("split")
    X = np.linspace(0.4, 0.7, 31)[:, None]
    seg = a_sp.segment(np.arange(0, 210, 7)[:, None]).reshape(30, -1)
    distinct = []
    for k in range(0, ocp.n_steps, 3):
        DX1, C1 = a_np.grid(k, X)
        DX2, C2 = a_sp.grid(k, X)
        np.testing.assert_array_equal(C1, C2)
        np.testing.assert_array_equal(DX1, DX2)
        DXu, Cu, cols, umap = a_sp.grid_distinct(k, X)
        distinct.append(cols.size)
        ok = umap >= 0
        np.testing.assert_array_equal(C2[:, ok], Cu[:, umap[ok]])
        assert np.all(C2[:, ~ok] >= 1e29)
        B1, B2 = a_np.block(k, X[:30], seg), a_sp.block(k, X[:30], seg)
        np.testing.assert_array_equal(B1[1], B2[1])
        np.testing.assert_array_equal(B1[0], B2[0])
        R1 = a_np.rows(k, X[:20], a_np.S[5:25], a_np.D[5:25])
        R2 = a_sp.rows(k, X[:20], a_np.S[5:25], a_np.D[5:25])
        for r1, r2 in zip(R1, R2):
            np.testing.assert_array_equal(r1, r2)
    # equal arcs merged: per gear the 21 engine-off positions are one arc, and so is the engine-on split 1
    # (the published model drops the engine's inertia there): at most 5 x (20 + 1) of the 210 remain
    assert max(distinct) <= 105


def test_dp_split_backend_equals_numpy_backend(short):
    """The whole DP on the stretch: the same trajectory, fuel and cost-to-go with the split backend
    (one-state backward step on the distinct candidates, one-state sweeps) as with numpy."""
    pytest.importorskip("numba")
    ocp, _ = short
    a = solve_dp(ocp, grid={"zeta": 61}, control_points=21, refine=1, backend="numpy")
    b = solve_dp(ocp, grid={"zeta": 61}, control_points=21, refine=1, backend="split")
    assert b.diagnostics["backend"].startswith("split")
    assert b.fuel_g == pytest.approx(a.fuel_g, rel=1e-12)
    assert b.diagnostics["cost_to_go"] == pytest.approx(a.diagnostics["cost_to_go"], rel=1e-12)
    for col in ("zeta", "split", "gear", "engine_on"):
        np.testing.assert_allclose(b.table[col].to_numpy(), a.table[col].to_numpy(), rtol=0, atol=1e-12)


def test_repeated_rows_are_copied_to_the_bit(short):
    """PMP's state-free table with the rows equal to the row before copied (the engine-off lines:
    the bounds pin the split to 1, so the 21 positions have equal parameters) is the table of every
    row evaluated, bit for bit (NaNs included); a row that differs from the one before by a sign of
    zero only is evaluated. The columns the feasibility tests read, by Q cut to them, and the
    rows evaluated only where those tests pass (what the tabulated rollout does): the same bits."""
    pytest.importorskip("numba")
    from hevoc.ocp.pmp.kernels import pmp_functions
    from hevoc.ocp.pmp.rollouts import make_rollout
    from hevoc.ocp.pmp.structure import analyse
    from hevoc.options import OcpPMPOptions

    ocp, _ = short
    st = analyse(ocp)
    roll = make_rollout(ocp, pmp_functions(ocp.functions, st.sinks), st,
                        OcpPMPOptions(control_points=21, refine_iterations=0, rollout="tabulated"))
    PM = np.ascontiguousarray(roll.PM.reshape(-1, roll.split.np_))
    rep = repeated_rows(PM)
    # per step and gear, 20 of the 21 engine-off positions repeat the first (engine_on is the
    # discrete value after the gear: the combination (gear, 0) comes first)
    lines = rep.reshape(PM.shape[0] // 21, 21)
    off = np.tile(np.arange(roll.PM.shape[1] // 21) % 2 == 0, roll.PM.shape[0])
    assert np.all(lines[off, 1:]) and not np.any(lines[:, 0])
    assert not np.any(lines[~off, 1:-1])
    full, copied = roll.split.q_table(PM), roll.split.q_table(PM, repeat=rep)
    assert np.array_equal(full.view(np.int64), copied.view(np.int64))
    # the part of Q the bounds' and paths' tests read, by Q cut to it; the rest only where they pass
    cols = roll._check_columns()
    assert 0 < len(cols) < full.shape[1]
    cut = roll.split.q_table(PM, repeat=rep, columns=cols)
    assert np.array_equal(cut.view(np.int64), full[:, cols].view(np.int64))
    ok = roll._umap.reshape(-1) >= 0
    assert 0.5 < ok.mean() < 1.0
    part = roll.split.q_table(PM, repeat=rep, rows=ok)
    assert np.array_equal(part[ok].view(np.int64), full[ok].view(np.int64)) and np.isnan(part[~ok]).all()
    with pytest.raises(ValueError, match="columns"):
        roll.split.q_table(PM[:3], columns=[full.shape[1]])
    assert repeated_rows(np.array([[0.0, 1.0], [-0.0, 1.0], [-0.0, 1.0]])).tolist() == [False, False, True]
    with pytest.raises(ValueError, match="repeat"):
        roll.split.q_table(PM[:3], repeat=rep[:2])


def test_dp_grid_sweeps_compiled_are_the_python_ones(short, monkeypatch):
    """The split DP's reachable and feasible sweeps of the SOC, every step in one compiled call,
    give the grid the Python sweeps give (nodes, feasible edges and arc count, to the bit)."""
    pytest.importorskip("numba")
    from hevoc.ocp.dp.grid import Grid

    ocp, _ = short
    arcs = Arcs(ocp, (21,), 1, "split", 1)
    assert arcs.sweeps
    fast = Grid(ocp, arcs, {"zeta": 61})
    n_fast, arcs.evaluations = arcs.evaluations, 0
    monkeypatch.setattr(Arcs, "sweeps", property(lambda self: False))
    slow = Grid(ocp, arcs, {"zeta": 61})
    assert arcs.evaluations == n_fast > 0
    assert np.array_equal(fast.A[0], slow.A[0])
    for a, b in zip(fast.feasible_edges, slow.feasible_edges):
        assert np.array_equal(a, b, equal_nan=True)


def test_pmp_tabulated_rollout_is_the_grid_minimum(short):
    """One tabulated rollout at a fixed co-state: at every step its choice minimises the step
    Hamiltonian cost + lambda dx over the feasible candidates, as the numpy arcs give them at the
    rollout's own SOC, and its SOC follows the model's step."""
    pytest.importorskip("numba")
    from hevoc.ocp.pmp.kernels import pmp_functions
    from hevoc.ocp.pmp.rollouts import make_rollout
    from hevoc.ocp.pmp.structure import analyse
    from hevoc.options import OcpPMPOptions

    ocp, arcs = short
    st = analyse(ocp)
    pf = pmp_functions(ocp.functions, st.sinks)
    roll = make_rollout(ocp, pf, st, OcpPMPOptions(control_points=21, refine_iterations=0, rollout="tabulated"))
    batch = roll(0, ocp.x0, np.array([[-2000.0]]))
    assert batch.fail[0] == ocp.n_steps
    z, lam = batch.X[0, 0], batch.Lam[0, 0]
    for k in range(ocp.n_steps):
        DX, COST = arcs.grid(k, z[k:k + 1, None])
        H = np.where(COST[0] < 1e29, COST[0] + lam[k] * DX[0, :, 0], np.inf)
        step = z[k + 1] - z[k]
        chosen = (np.abs(DX[0, :, 0] - step) <= 1e-15) & np.all(arcs.D == batch.D[0, :, k], axis=1)
        assert chosen.any()
        assert H[chosen].min() <= H.min() + 1e-12 * abs(H.min())  # the grid's minimum, to rounding


def test_dynaprog_recursion_is_the_reference_one():
    """DynaProg's own recursion as one setting (hevoc.ocp.dp.dynaprog) on the data's SOC grid, against
    tools/p2_reference.py's plain-numpy restatement of it on a 40-s stretch: the same trajectory and
    fuel (the same arithmetic on the same model, to rounding)."""
    pytest.importorskip("numba")
    import pathlib
    import sys

    from hevoc.ocp.dp.dynaprog import solve_dynaprog

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "tools"))
    import p2_reference as R

    d = p2_data.load()
    grid = np.array(d["optimal_control_problem"]["soc_grid"]["values"])
    v = V_UDDS[200:240]
    ref = R.dynaprog(R.P2(d), v, np.append(np.diff(v), 0.0), grid, 0.6, (0.598, 0.601))
    sol = solve_dynaprog(parallel_ocp(speed_mps=v, mode="window", window=(0.598, 0.601)), grid, backend="split")
    assert sol.fuel_g == pytest.approx(ref["fuel_g"], rel=1e-12)
    assert sol.diagnostics["cost_to_go"] == pytest.approx(ref["V0"], rel=1e-12)
    np.testing.assert_array_equal(sol.table["gear"].to_numpy()[:-1].astype(int), ref["gear"])
    np.testing.assert_allclose(sol.table["split"].to_numpy()[:-1], ref["split"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sol.table["zeta"].to_numpy(), ref["soc"], rtol=0, atol=1e-13)


class _NoPlateaus:
    """A rollout strategy's rollouts without their plateaus: the shooting bisects as before."""

    plateaus = False

    def __init__(self, roll) -> None:
        self.roll = roll

    def __call__(self, k0, x0, lam0):
        return self.roll(k0, x0, lam0)


def test_pmp_tabulated_plateau_is_where_the_rollout_stays(short):
    """The plateau a tabulated rollout reports: co-states just inside each end (1e-12 of the
    plateau's width on from the end) give the same controls, just outside (1e-9 relative) other
    ones, and its final co-state moves along it at the reported rate (to rounding of the
    trapezoidal rule's affine map, 1e-9 relative over 40 steps)."""
    pytest.importorskip("numba")
    from hevoc.ocp.pmp.kernels import pmp_functions
    from hevoc.ocp.pmp.rollouts import make_rollout
    from hevoc.ocp.pmp.structure import analyse
    from hevoc.options import OcpPMPOptions

    ocp, _ = short
    st = analyse(ocp)
    pf = pmp_functions(ocp.functions, st.sinks)
    roll = make_rollout(ocp, pf, st, OcpPMPOptions(control_points=21, refine_iterations=0, rollout="tabulated"))
    for lam0 in (-2400.0, -2000.0, -1500.0):
        b = roll(0, ocp.x0, np.array([[lam0]]))
        lo, hi, dlam = b.plateaus.lo[0], b.plateaus.hi[0], b.plateaus.dlam[0, 0]
        assert lo <= lam0 <= hi and np.isfinite(lo) and np.isfinite(hi)
        e_in, e_out = 1e-12 * (hi - lo), 1e-9 * abs(lam0)
        t = roll(0, ocp.x0, np.array([[lo + e_in], [hi - e_in], [lo - e_out], [hi + e_out]]))
        for j in (0, 1):
            np.testing.assert_array_equal(t.U[j], b.U[0])
            np.testing.assert_array_equal(t.D[j], b.D[0])
        for j in (2, 3):
            assert not (np.array_equal(t.U[j], b.U[0]) and np.array_equal(t.D[j], b.D[0]))
        rate = (t.Lam[1, 0, -1] - t.Lam[0, 0, -1]) / (hi - lo - 2 * e_in)
        assert rate == pytest.approx(dlam, rel=1e-9)


@pytest.mark.parametrize("mode", ["window", "cs"])
def test_pmp_staircase_shooting_lands_where_bisection_does(short, mode):
    """Shooting on the plateaus of the tabulated rollouts against bisecting the same rollouts
    (their plateaus hidden): the same controls (the jump's side inside the window; for a fixed
    final state the same ties broken at the jump), lambda0 within the bisection's tolerance of the
    jump (1e-9 relative), in fewer rollouts."""
    pytest.importorskip("numba")
    from hevoc.ocp.pmp.kernels import pmp_functions
    from hevoc.ocp.pmp.rollouts import make_rollout
    from hevoc.ocp.pmp.shooting import ArcShooting
    from hevoc.ocp.pmp.estimates import initial_costates
    from hevoc.ocp.pmp.structure import analyse
    from hevoc.ocp.pmp.terminal import Terminal
    from hevoc.options import OcpPMPOptions

    ocp = parallel_ocp(speed_mps=V_UDDS[K0:K1], mode=mode, window=(0.598, 0.601))
    st = analyse(ocp)
    pf = pmp_functions(ocp.functions, st.sinks)
    opts = OcpPMPOptions(control_points=21, refine_iterations=0, rollout="tabulated")
    roll = make_rollout(ocp, pf, st, opts)
    lam0 = initial_costates(ocp, pf, st, opts, roll)
    term = Terminal(ocp, opts.tol, np.abs(lam0))
    stairs = ArcShooting(ocp, roll, st, term, opts, pf=pf).solve(lam0, abs(lam0[0]))
    bisect = ArcShooting(ocp, _NoPlateaus(roll), st, term, opts, pf=pf).solve(lam0, abs(lam0[0]))
    np.testing.assert_array_equal(stairs.D, bisect.D)
    np.testing.assert_allclose(stairs.U, bisect.U, rtol=0, atol=1e-9)
    assert stairs.Lam[0, 0] == pytest.approx(bisect.Lam[0, 0], rel=1e-9)
    assert stairs.evals < bisect.evals
