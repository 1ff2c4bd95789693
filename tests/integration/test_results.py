"""The committed results/ tables are what tools/make_results.py produces (one case, re-run here)."""

import importlib.util
import pathlib

import numpy as np
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[2]


def load_tool():
    spec = importlib.util.spec_from_file_location("make_results", ROOT / "tools" / "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_comparison_matches_a_fresh_run(tmp_path):
    tool = load_tool()
    committed = pd.read_csv(ROOT / "results" / "ecocar" / "us06_cs" / "comparison.csv")
    tool.run_case("us06", "cs", tmp_path)
    fresh = pd.read_csv(tmp_path / "comparison.csv")
    assert list(fresh["method"]) == list(committed["method"])
    for col in ("fuel_g", "fuel_corrected_g", "cost_g", "lambda0_g"):
        # printed to 1e-6; the methods are deterministic, so only solver round-off may differ
        np.testing.assert_allclose(fresh[col], committed[col], rtol=1e-6, atol=1e-4, err_msg=col)
    np.testing.assert_allclose(fresh["relative_to_dp"], committed["relative_to_dp"], atol=1e-6)
    assert (tmp_path / "comparison.png").exists() and (tmp_path / "costate_report.md").exists()


FILES = ("comparison.csv", "comparison.md", "comparison.png", "costate_report.md", "ecms_sweep.csv")


def test_every_case_is_committed():
    tool = load_tool()
    cases = [("ecocar", c) for c in tool.CASES] + [("refuse_truck", c) for c in tool.TRUCK_CASES]
    for study, (cycle, mode) in cases:
        folder = ROOT / "results" / study / f"{cycle}_{mode}"
        for name in FILES:
            assert (folder / name).exists(), folder / name
    for study in ("ecocar", "refuse_truck"):
        assert (ROOT / "results" / study / "summary.md").exists()
