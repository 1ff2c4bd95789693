"""Warm start, solver failure, mesh refinement, and a zeta-dependent V_oc."""

import numpy as np
import pytest

import hevoc
from conftest import voc_problem


def test_warm_start_from_own_solution_converges_at_once(udds_cs):
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    again = hevoc.solve(p, warm_start=udds_cs)
    assert again.iterations <= max(3, udds_cs.iterations // 3)
    assert again.fuel_g == pytest.approx(udds_cs.fuel_g, rel=1e-9)


def test_warm_start_across_a_parameter_change(udds_cs):
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs", zeta_min=0.34)
    cold = hevoc.solve(p)
    warm = hevoc.solve(p, warm_start=udds_cs)
    assert warm.fuel_g == pytest.approx(cold.fuel_g, rel=1e-8)
    with pytest.raises(hevoc.ParameterError, match="warm_start comes from a problem of 1369 steps"):
        hevoc.solve(hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs"), warm_start=udds_cs)


def test_ipopt_failure_raises_with_status_and_last_iterate():
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    with pytest.raises(hevoc.SolverError, match="Maximum_Iterations_Exceeded after 3 iterations") as info:
        hevoc.solve(p, max_iter=3)
    err = info.value
    assert err.status == "Maximum_Iterations_Exceeded" and err.iterations == 3
    assert isinstance(err.last_iterate, hevoc.Solution) and not err.last_iterate.success


def test_coarse_mesh_keeps_the_state_bounds_and_the_optimum():
    """US06 charge-sustaining touches zeta_min: a coarse mesh must still hold the bound at every
    cycle node (on the states the step increments accumulate to) and, with a constant V_oc where
    the rates do not depend on zeta, reproduce the optimum to solver tolerance."""
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    fine = hevoc.solve(p)
    assert fine.table["zeta"].min() == pytest.approx(0.32, abs=1e-7)  # the bound is active
    for m in (4, 20):
        coarse = hevoc.solve(p, steps_per_interval=m)
        assert coarse.nlp_variables < fine.nlp_variables
        assert coarse.fuel_g == pytest.approx(fine.fuel_g, rel=1e-9)
        assert coarse.soe_bound_violation < 1e-7  # Ipopt's constraint tolerance, not 1e-3
        assert coarse.soe_model_error < 1e-8


def test_transcriptions_agree_with_soe_dependent_voc():
    """A sloped V_oc makes eps (and the storage limits) depend on zeta: the co-state varies in time.
    The slope is gentle, so the discretisation error of every transcription stays below the
    solver's resolution (measured: 3e-11 relative in cost, 7e-9 g in lambda). On UDDS's first 400 s
    (the whole cycle gave 3e-11 and 2e-8 g, for 5.6 times the CPU: 4.0 against 0.7 s); lambda
    spreads over 1.6 g there (4.6 g on the whole cycle)."""
    p = voc_problem(cycle=hevoc.cycles.load("udds").head(400))
    assert p.soe_dependent_bounds
    t1 = hevoc.solve(p, transcription="trapezoidal")
    r3 = hevoc.solve(p, transcription="radau", degree=3)
    assert t1.cost_g == pytest.approx(r3.cost_g, rel=1e-9)
    lam1, lam3 = t1.table["lambda_g"].to_numpy(), r3.table["lambda_g"].to_numpy()
    assert np.ptp(lam3) > 1.0  # lambda varies in time
    np.testing.assert_allclose(lam1, lam3, atol=1e-5)
    # re-evaluated on the continuous model, the controls keep the SOE where the NLP put it
    assert r3.soe_model_error < 1e-8 and t1.soe_model_error < 1e-8


def test_soe_dependent_running_cost_agrees_across_transcriptions():
    """A running cost that depends on zeta (a penalty on leaving 0.35) exercises the quadrature:
    Radau and the refined trapezoidal rule agree within the trapezoidal discretisation error. On
    US06's first 200 s (the co-state crosses zero there too): the orders are
    the whole cycle's (measured: the cost's error divided by 21 and 15 per halving, 17 and 19 on the
    whole cycle; lambda's by 3.64 and 3.88, 3.74 and 3.93 on the whole cycle), for 1.6 instead of
    7.0 s of CPU."""
    cost = hevoc.CustomCost(lambda s: s.fuel_rate_gps + 5e4 * (s.zeta - 0.35) ** 2, final_soe="fixed")
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("us06").head(200), mode="cs", formulation=cost)
    r3 = hevoc.solve(p, transcription="radau", degree=3)
    r2 = hevoc.solve(p, transcription="radau", degree=2)
    t1 = hevoc.solve(p, transcription="trapezoidal")
    t2 = hevoc.solve(p, transcription="trapezoidal", intervals_per_step=2)
    t4 = hevoc.solve(p, transcription="trapezoidal", intervals_per_step=4)
    assert r2.cost_g == pytest.approx(r3.cost_g, rel=1e-6)
    e1, e2, e4 = (abs(t.cost_g - r3.cost_g) for t in (t1, t2, t4))
    assert e2 < e1 / 4 and e4 < e2 / 4 and e1 < 1e-5 * r3.cost_g
    # the co-state (which crosses zero here) converges at second order: each halving of the mesh
    # divides its error by about four
    lam = r3.table["lambda_g"].to_numpy()
    d1, d2, d4 = (np.max(np.abs(t.table["lambda_g"].to_numpy() - lam)) for t in (t1, t2, t4))
    assert 3.0 < d1 / d2 < 5.0 and 3.0 < d2 / d4 < 5.0


def _truck_approach():
    return hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("approach").head(240), mode="free")


def test_rk4_runs_mehrotra_and_meets_the_globalized_optimum():
    """The rk4 transcription runs Mehrotra's predictor-corrector (not globalized); Ipopt's defaults
    (the user's mehrotra_algorithm=no on top) reach the same optimum, to Ipopt's tolerance."""
    p = _truck_approach()
    fast = hevoc.solve(p)
    plain = hevoc.solve(p, ipopt_options={"mehrotra_algorithm": "no"})
    assert fast.diagnostics["ipopt_strategy"] == ("mehrotra_algorithm=yes, min_refinement_steps=0, "
                                                  "fast_step_computation=yes, bound_mult_init_method=mu-based, "
                                                  "mumps_mem_percent=100")
    assert fast.fuel_corrected_g == pytest.approx(plain.fuel_corrected_g, rel=1e-9)
    assert np.max(np.abs(fast.table["zeta"] - plain.table["zeta"])) < 1e-6


def test_a_failed_transcription_strategy_falls_back_to_the_defaults(monkeypatch):
    """Where the transcription's own Ipopt options fail (here: a CPU budget it cannot meet), the same
    start is solved again with Ipopt's globalized defaults, and the Solution says so."""
    from hevoc.collocation import rk4

    p = _truck_approach()
    ref = hevoc.solve(p, ipopt_options={"mehrotra_algorithm": "no"})
    monkeypatch.setattr(rk4.RK4, "ipopt_options", {"mehrotra_algorithm": "yes", "max_cpu_time": 1e-9})
    monkeypatch.setattr(rk4, "PRESOLVE_SUBSTEPS", None)  # no presolve: the solve itself fails
    sol = hevoc.solve(p)
    assert sol.success
    assert sol.diagnostics["ipopt_strategy"].startswith("defaults after mehrotra_algorithm=yes, max_cpu_time=1e-09: "
                                                        "Maximum_CpuTime_Exceeded")
    assert sol.fuel_corrected_g == pytest.approx(ref.fuel_corrected_g, rel=1e-9)


def test_rk4_presolve_starts_the_solve_at_its_optimum(monkeypatch):
    """The rk4 transcription first solves its 1-substep twin (the same NLP, cheaper kernels) and
    starts the 4-substep NLP from that primal-dual point: the same optimum as without the presolve
    (to Ipopt's tolerance), reached from it in a few iterations, and the re-evaluation still
    without model error (the arcs are the 4-substep ones)."""
    from hevoc.collocation import rk4

    p = _truck_approach()
    assert hevoc.solve(p).diagnostics["presolve"] == "none"  # 240 steps: below PRESOLVE_FROM_INTERVALS
    monkeypatch.setattr(rk4, "PRESOLVE_FROM_INTERVALS", 0)
    sol = hevoc.solve(p)
    pre = sol.diagnostics["presolve"]
    assert pre.startswith("rk4 with 1 substep: Solve_Succeeded in ") and pre.endswith("its point started this solve")
    pre_iterations = int(pre.split(" in ")[1].split()[0])
    assert 1 <= sol.iterations - pre_iterations <= 3
    # one objective gradient per presolve iterate, the start's and one more at the end (solve.PRESOLVE_IPOPT:
    # no multiplier of the fixed initial SOE, whose recovery for CasADi's callback cost one more per
    # iteration: 2 per iteration before), while the solve keeps that multiplier (the warm start and
    # the sensitivities read it)
    assert int(pre.split("(")[1].split()[0]) <= pre_iterations + 2
    assert sol.warm_start.lam_x[0] != 0.0
    monkeypatch.setattr(rk4, "PRESOLVE_SUBSTEPS", None)
    plain = hevoc.solve(p)
    assert plain.diagnostics["presolve"] == "none"
    assert sol.fuel_corrected_g == pytest.approx(plain.fuel_corrected_g, rel=1e-9)
    assert np.max(np.abs(sol.table["zeta"] - plain.table["zeta"])) < 1e-6
    assert sol.soe_model_error < 1e-11


def test_rk4_lazy_discharge_rows_reach_the_optimum_with_every_row(monkeypatch):
    """On long meshes the rk4 NLP holds no discharge row (``P <= P_max(zeta)``) until a solution
    violates one; the rows added, the NLP is solved again from the previous point. With the truck's
    current limit at 80 A, Route 3's first 300 s ride the discharge limit: forced to start without
    discharge rows, the solve adds the violated ones and ends at the optimum of the NLP with every
    row, within the limits."""
    from hevoc.collocation import nodal

    p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("route3").head(300), mode="cs",
                           params={"ultracapacitor.current_max_A": 80.0})
    assert p.n_steps < nodal.LAZY_DISCHARGE_FROM_INTERVALS
    every = hevoc.solve(p)
    assert "discharge rows at 0 " not in every.diagnostics["path_rows"]  # a short mesh holds them
    monkeypatch.setattr(nodal, "LAZY_DISCHARGE_FROM_INTERVALS", 0)
    lazy = hevoc.solve(p)
    summary = lazy.diagnostics["path_rows"]
    assert " 0 added" not in summary and "1 NLP solve)" not in summary, summary
    assert lazy.fuel_corrected_g == pytest.approx(every.fuel_corrected_g, rel=1e-9)
    z = lazy.table["zeta"].to_numpy()
    _, hi_W = p.evaluate("power_bounds", z[1:])
    assert np.min(np.asarray(hi_W).ravel() - lazy.table["P_ress_W"].to_numpy()[:-1]) > -1e-5  # W
    assert lazy.soe_model_error < 1e-11


def test_rk4_lazy_charge_rows_reach_the_optimum_with_every_row(monkeypatch):
    """The rk4 NLP holds the charge rows (``P >= P_min(zeta)``) only where regeneration alone can
    reach the limit, and adds those a solution violates: the same optimum as the NLP with every
    row. Forced to start without any charge row, the Approach's hard braking (at the current limit)
    violates some; they are added and the NLP solved again, to the same optimum."""
    from hevoc.collocation import nodal, rk4

    p = _truck_approach()
    lazy = hevoc.solve(p)
    held = int(lazy.diagnostics["path_rows"].split()[3])
    assert 0 < held < p.n_steps and "0 added" in lazy.diagnostics["path_rows"]
    monkeypatch.setattr(rk4.RK4, "lazy_path_rows", False)
    every = hevoc.solve(p)
    assert every.diagnostics["path_rows"] == "all"
    assert every.diagnostics["nlp_constraints"] > lazy.diagnostics["nlp_constraints"]
    assert lazy.fuel_corrected_g == pytest.approx(every.fuel_corrected_g, rel=1e-9)
    monkeypatch.setattr(rk4.RK4, "lazy_path_rows", True)
    start = nodal.NodalTranscription.start_path_rows

    def without_charge_rows(self):
        start(self)
        self.row_mask[0] = False

    monkeypatch.setattr(nodal.NodalTranscription, "start_path_rows", without_charge_rows)
    added = hevoc.solve(p)
    summary = added.diagnostics["path_rows"]
    assert " 0 added" not in summary and "1 NLP solve)" not in summary, summary
    assert added.fuel_corrected_g == pytest.approx(every.fuel_corrected_g, rel=1e-9)
    z = added.table["zeta"].to_numpy()
    lo_W, _ = p.evaluate("power_bounds", z[:-1])
    assert np.min(added.table["P_ress_W"].to_numpy()[:-1] - np.asarray(lo_W).ravel()) > -1e-5  # W
