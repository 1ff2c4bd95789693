"""Battery sizing in one NLP (hevoc.size) against a loop of ordinary solves over the same scale.

The loop rebuilds each cycle's problem with the scaled cell voltage, cell resistance and energy
(``with_params``: the ordinary model, not the sizing NLP's change of variables) and solves it by
collocation; its weighted cost plus the amortised pack cost is minimised over a grid of scales.
"""

from __future__ import annotations

import numpy as np
import pytest

import hevoc
from hevoc.sizing import BatteryCost, GensetCost, scaled_battery_params

CYCLES = [hevoc.cycles.load("udds").head(300), hevoc.cycles.load("hwfet").head(300)]
WEIGHTS = [0.6, 0.4]
GRID = np.round(np.arange(0.2, 0.61, 0.05), 10)


@pytest.fixture(scope="module")
def problem():
    return hevoc.load_problem("ecocar_phev", cycle=CYCLES[0], mode="cs")


def test_fixed_scale_reproduces_the_ordinary_model(problem):
    # the sizing NLP's per-pack power and shifted bus against the rebuilt pack, cycle by cycle
    r = hevoc.size(problem, cycles=CYCLES, bounds=(0.5, 0.5))
    assert r.scale == pytest.approx(0.5, abs=1e-12)
    for fuel, sol in zip(r.fuel_g, r.solutions):
        assert fuel == pytest.approx(sol.fuel_g, rel=1e-8)


def test_sizing_optimum_within_one_grid_step_of_the_loop(problem):
    r = hevoc.size(problem, cycles=CYCLES, weights=WEIGHTS, bounds=(0.2, 3.0))
    assert r.at_bound is None and r.status == "Solve_Succeeded"
    cost = BatteryCost()
    problems = [hevoc.load_problem("ecocar_phev", cycle=c, mode="cs") for c in CYCLES]
    per_km = [cost.grams_per_km(p) * p.cycle.distance_m / 1e3 for p in problems]
    totals = []
    for s in GRID:
        sols = [hevoc.solve(p.with_params(scaled_battery_params(p, s))) for p in problems]
        totals.append(sum(w * (sol.cost_g + s * c) for w, sol, c in zip(WEIGHTS, sols, per_km)))
    best = int(np.argmin(totals))
    assert 0 < best < GRID.size - 1, "the loop's best must be inside the grid for the check to mean anything"
    step = GRID[1] - GRID[0]
    assert abs(r.scale - GRID[best]) <= step, (r.scale, GRID[best])
    # the NLP's optimum is at least as good as the grid's best (it is the same objective)
    assert r.cost_g <= totals[best] + 1e-6 * totals[best]
    assert r.component_cost_g == pytest.approx(sum(w * r.scale * c for w, c in zip(WEIGHTS, per_km)), rel=1e-12)


def test_bad_input_refused(problem):
    with pytest.raises(hevoc.ParameterError, match="weights must be 2 positive"):
        hevoc.size(problem, cycles=CYCLES, weights=[1.0])
    with pytest.raises(hevoc.ParameterError, match="sizes one of"):
        hevoc.size(problem, size="motor")
    with pytest.raises(hevoc.ParameterError, match="must be a hevoc.sizing.GensetCost"):
        hevoc.size(problem, size="genset", cost=BatteryCost())
    with pytest.raises(hevoc.ParameterError, match="0 < lower <= upper"):
        hevoc.size(problem, bounds=(2.0, 1.0))
    with pytest.raises(hevoc.InfeasibleProblemError, match="no battery scale"):
        hevoc.size(problem, cycles=["us06"], bounds=(0.2, 0.5))


def test_optimum_at_the_least_feasible_pack(problem):
    # US06's peak (about 120 kW) needs 0.85 of the pack beside the 95 kW genset; at the default
    # price its optimum is inside (0.94), at 1000 $/kWh the pack's cost outweighs its fuel saving
    # down to the least feasible scale, which is then the answer, and said to be
    us06 = hevoc.cycles.load("us06")
    r = hevoc.size(problem, cycles=[us06], bounds=(0.2, 3.0), cost=BatteryCost(price_usd_per_kWh=1000.0))
    assert r.at_bound == "feasibility" and r.scale == pytest.approx(0.85013, abs=1e-4)


def test_genset_rating_within_one_grid_step_of_the_loop(problem):
    # UDDS's first 300 s: the genset must give at least the request beyond the pack's 29.7 kW
    # (0.18 of 95 kW); above that a larger rating spares the pack's losses at the peaks, with
    # diminishing returns, against 50 $/kW amortised
    r = hevoc.size(problem, size="genset", bounds=(0.05, 2.0))
    assert r.at_bound is None and set(r.params) == {"genset.power_max_W"}
    grid = np.round(np.arange(0.2, 0.451, 0.025), 10)
    per_km = GensetCost().grams_per_km(problem) * problem.cycle.distance_m / 1e3
    totals = [hevoc.solve(problem.with_params({"genset.power_max_W": 95e3 * s})).cost_g + s * per_km for s in grid]
    best = int(np.argmin(totals))
    assert 0 < best < grid.size - 1
    assert abs(r.scale - grid[best]) <= grid[1] - grid[0], (r.scale, grid[best])
    assert r.cost_g <= totals[best] * (1 + 1e-6)
    assert r.solutions[0].fuel_g == pytest.approx(r.fuel_g[0], rel=1e-8)
