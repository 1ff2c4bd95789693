"""hevoc.compare and the command line on a model with two states: every method against DP, the
co-state report of each state."""

from __future__ import annotations

import json

import numpy as np
import pytest

import hevoc
from hevoc.cli import main


@pytest.fixture(scope="module")
def short_thermal():
    return hevoc.load_problem("ecocar_thermal", cycle=hevoc.cycles.load("us06").head(60), mode="cs")


def test_compare_two_state_model(short_thermal, tmp_path):
    """The first 60 s of US06 (120 s before, 200 s before that): DP, collocation and PMP within 0.1 %
    (measured 0.011 %; 0.056 % on 120 s), collocation and PMP to solver tolerance (measured 1.4e-5
    relative in the co-states of both states), the co-state equation of both states, and the saved
    table and figure. 60 s warm the pack by 0.30 K and lambda_T is -0.16 g/K at t0 (0.82 K and
    -0.45 g/K on 120 s): the same checks and tolerances, for 2.8 s less CPU (8.7 -> 5.9 s)."""
    c = hevoc.compare(short_thermal)
    t = c.table.set_index("method")
    assert list(t.index) == ["dp", "collocation", "pmp"]
    # the agreement target: fuel within 0.1 % (collocation and PMP agree to solver tolerance)
    assert abs(t.loc["collocation", "relative_to_dp"] - 1) < 1e-3
    assert abs(t.loc["pmp", "relative_to_dp"] - t.loc["collocation", "relative_to_dp"]) < 1e-6
    assert t["success"].all()
    checks = c.costate.checks.set_index("check")
    for state in ("zeta", "T_K"):
        assert checks.loc[f"pmp agrees with collocation [{state}]", "passed"]
        assert checks.loc[f"lambda' = -dH/dx [{state}]", "passed"]
    paths = c.save(tmp_path)
    assert paths["figure"].exists() and (tmp_path / "costate_checks.csv").exists()
    saved = __import__("pandas").read_csv(paths["table"]).set_index("method")
    np.testing.assert_allclose(saved["lambda0_T_K"], t["lambda0_T_K"], rtol=1e-5)


def test_compare_cli_json(capsys, tmp_path):
    """The command line's compare on a two-state model: its JSON names both states, every method and
    the co-state checks (on US06's first 60 s, as the test above: the agreement itself is that test's;
    the CLI on 120 s took twice the CPU, 5.4 against 2.9 s)."""
    cyc = tmp_path / "us06_head.csv"
    hevoc.cycles.load("us06").head(60).to_frame().to_csv(cyc, index=False)
    rc = main(["compare", "problems/ecocar_thermal.toml", "--cycle", str(cyc), "--mode", "cs", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["states"] == ["zeta", "T_K"]
    assert set(data["methods"]) == {"dp", "collocation", "pmp"}
    assert data["costate_checks"]
