"""The comparison and the co-state report, from Python and from the command line."""

import json

import numpy as np
import pytest

import hevoc
from hevoc.cli import main
from hevoc.compare import compare
from hevoc.costate import costate_report


@pytest.mark.parametrize("cycle, mode", [("us06", "cs"), ("hwfet", "free")])
def test_costate_report_checks_pass(cycle, mode):
    rep = costate_report(hevoc.load_problem("ecocar_phev", cycle=cycle, mode=mode))
    assert rep.passed, rep.to_markdown()
    checks = rep.checks.set_index("check")
    assert checks.loc["jump at an active SOE bound (sign and location)", "applicable"]
    assert set(rep.table.columns) >= {"lambda_collocation_g", "lambda_pmp_g", "lambda_dp_g", "s_iecms"}


@pytest.mark.slow  # PMP and DP on the 5468-step composite (~20 s); the US06 and HWFET reports above run every time
def test_costate_report_plugin_composite(composite_cd):
    from conftest import COMPOSITE

    p = hevoc.load_problem("ecocar_phev", cycle=COMPOSITE, mode="cd")
    rep = costate_report(p, collocation=composite_cd)
    assert rep.passed, rep.to_markdown()
    assert rep.checks.set_index("check").loc["lambda(tf) = dphi/dzeta (4.78)", "applicable"]


def test_compare_table_normalised_to_dp():
    c = compare(hevoc.load_problem("ecocar_phev", cycle="hwfet", mode="cs"))
    t = c.table.set_index("method")
    assert list(t.index) == ["dp", "collocation", "pmp", "ecms", "iecms", "aecms"]
    assert t.loc["dp", "relative_to_dp"] == 1.0
    assert abs(t.loc["pmp", "relative_to_dp"] - 1) < 5e-4
    assert c.costate is not None and c.costate.passed
    assert c.sweep is not None and len(c.sweep) > 100
    assert np.isfinite(t["wall_s"]).all()


def test_compare_cli_json_and_files(capsys, tmp_path):
    rc = main(["compare", "problems/ecocar_phev.toml", "--cycle", "us06", "--mode", "cd",
               "--methods", "collocation,pmp,iecms", "--json", "--out", str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["methods"]) == {"dp", "collocation", "pmp", "iecms"}
    assert out["figure"] == "cost_g"
    for name in ("comparison.csv", "comparison.md", "comparison.png", "costate_report.md", "costate.png"):
        assert (tmp_path / name).exists(), name
    assert all(c["passed"] or not c["applicable"] for c in out["costate_checks"])


def test_compare_cli_rejects_unknown_method(capsys):
    rc = main(["compare", "problems/ecocar_phev.toml", "--cycle", "us06", "--mode", "cs", "--methods", "dp,pmq"])
    assert rc == 2 and "did you mean 'pmp'" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["pmp", "ecms", "iecms", "aecms"])
def test_solve_cli_methods_share_the_json_keys(method, capsys):
    from hevoc.cli import JSON_KEYS

    assert main(["solve", "problems/ecocar_phev.toml", "--cycle", "hwfet", "--mode", "cs", "--method", method, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert all(k in data for k in JSON_KEYS) and data["method"] == method


def test_compare_passes_options_to_each_method():
    """``options={method: {...}}`` reaches that method's solve (a coarser DP grid moves DP's cost by
    its grid gap, never below the collocation optimum less Ipopt's tolerance); given ECMS factors
    replace the sweep; a method of the options that is not compared is refused by name."""
    p = hevoc.load_problem("ecocar_phev", cycle="hwfet", mode="cs")
    fine = compare(p, ["dp", "collocation"], costate=False)
    coarse = compare(p, ["dp", "collocation", "ecms"], costate=False,
                     options={"dp": {"grid_soe": 61, "grid_control": 21}, "ecms": {"s_dis": 2.5, "s_chg": 2.5}})
    f, c = fine.table.set_index("method"), coarse.table.set_index("method")
    assert c.loc["collocation", "fuel_corrected_g"] == pytest.approx(f.loc["collocation", "fuel_corrected_g"], rel=1e-9)
    assert c.loc["dp", "fuel_corrected_g"] != f.loc["dp", "fuel_corrected_g"]
    assert c.loc["dp", "fuel_corrected_g"] > c.loc["collocation", "fuel_corrected_g"] * (1 - 1e-6)
    assert coarse.sweep is None
    assert (coarse.solutions["ecms"].options.s_dis, coarse.solutions["ecms"].options.s_chg) == (2.5, 2.5)
    assert coarse.solutions["dp"].options.grid_soe == 61
    with pytest.raises(hevoc.HevocError, match="pmp"):
        compare(p, ["dp", "collocation"], costate=False, options={"pmp": {}})
