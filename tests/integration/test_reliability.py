"""Issue 13, the rest: --cap-power in every method and in compare."""

import json
import pathlib

import numpy as np
import pytest

import hevoc
from hevoc.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[2]

#: measured on the EcoCAR with a 40 kW genset on US06: 19 steps ask for more than storage (29.7 kW at
#: 150 A) and genset can give together; what they could not have is 264.6 kJ
CAPPED_STEPS = 19
UNMET_J = 264601.62


def _strict(text):
    def refuse(name):
        raise AssertionError(f"bare {name} in JSON output")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def genset40(tmp_path_factory):
    """The EcoCAR with a 40 kW genset (problems/ecocar_phev.toml, one value changed)."""
    text = (ROOT / "problems" / "ecocar_phev.toml").read_text()
    assert "power_max_W = 95.0e3" in text
    path = tmp_path_factory.mktemp("genset40") / "ecocar_40kW.toml"
    path.write_text(text.replace("power_max_W = 95.0e3", "power_max_W = 40.0e3", 1))
    return path


def test_capped_request_is_refused_without_cap_power(genset40):
    with pytest.raises(hevoc.InfeasibleProblemError, match="cap_power=True"):
        hevoc.load_problem(genset40, cycle="us06", mode="cs")


def test_collocation_solves_a_capped_problem_and_reports_the_unmet_energy(genset40):
    p = hevoc.load_problem(genset40, cycle="us06", mode="cs", cap_power=True)
    # the capped steps have one control (full storage and genset): its bounds are equal, never crossed
    assert np.all(p.P_lo_W <= p.P_hi_W)
    col = hevoc.solve(p)  # was CasADi's "Ill-posed problem detected: LBX[690] <= UBX[690]"
    pmp = hevoc.solve(p, method="pmp")
    assert col.success and col.status == "Solve_Succeeded"
    assert col.fuel_g == pytest.approx(pmp.fuel_g, rel=1e-6)
    for sol in (col, pmp):
        assert sol.unmet_energy_J == pytest.approx(UNMET_J, rel=1e-6)
        assert sol.capped_steps == CAPPED_STEPS
        t = sol.table
        unmet = t["P_unmet_W"].to_numpy()[:-1]
        assert np.count_nonzero(unmet) == CAPPED_STEPS
        assert float(np.sum(unmet * p.h_s)) == pytest.approx(sol.unmet_energy_J, rel=1e-12)
        capped = unmet > 0
        # at a capped step the storage gives its most and the genset its most
        np.testing.assert_allclose(t["P_ress_W"].to_numpy()[:-1][capped], p.P_hi_W[capped], rtol=1e-6)
        np.testing.assert_allclose(t["P_gen_W"].to_numpy()[:-1][capped], 40e3, rtol=1e-6)


def test_compare_with_cap_power_reports_the_unmet_energy(genset40, capsys):
    p = hevoc.load_problem(genset40, cycle="us06", mode="cs", cap_power=True)
    c = hevoc.compare(p, ["dp", "collocation"], costate=False)
    assert list(c.table["unmet_energy_J"]) == pytest.approx([UNMET_J] * 2, rel=1e-6)
    assert f"UNMET request: {UNMET_J / 3.6e6:.4f} kWh at {CAPPED_STEPS} capped step(s)" in c.to_markdown()
    rc = main(["compare", str(genset40), "--cycle", "us06", "--mode", "cs", "--cap-power", "--methods",
               "collocation", "--json"])
    assert rc == 0
    data = _strict(capsys.readouterr().out)
    assert data["methods"]["collocation"]["unmet_energy_J"] == pytest.approx(UNMET_J, rel=1e-6)
