"""Parameters by dotted name: load_problem(params=...), Problem.with_params, --set, hevoc params."""

import json
import pathlib

import pytest

import hevoc
from hevoc.cli import main
from hevoc.errors import ParameterError, UnknownKeyError
from hevoc.params import parse_assignment

ECOCAR = pathlib.Path(hevoc.config.PACKAGE_PROBLEMS) / "ecocar_phev.toml"


def test_params_change_the_model_and_keep_the_name():
    base = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    big = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs",
                             params={"battery.energy_J": 30e6, "genset.power_max_W": 50e3})
    assert big.model.ress.energy_J == 30e6 and big.model.genset.power_max_W == 50e3
    assert base.model.ress.energy_J == 24.8e6  # the file is unchanged
    assert big.name == base.name == "ecocar_phev:udds:cs"
    assert big.provenance.params == {"battery.energy_J": 30e6, "genset.power_max_W": 50e3}
    assert big.provenance.source == str(ECOCAR.resolve()) or pathlib.Path(big.provenance.source).name == ECOCAR.name


def test_with_params_merges_and_rebuilds_the_same_problem():
    p = hevoc.load_problem("ecocar_phev", cycle=["udds", "hwfet"], mode="cd", zeta_min=0.35,
                           params={"battery.energy_J": 30e6})
    q = p.with_params({"vehicle.mass_kg": 2100.0})
    assert (q.model.vehicle.mass_kg, q.model.ress.energy_J) == (2100.0, 30e6)
    assert (q.name, q.n_steps, q.mode, q.zeta_min) == (p.name, p.n_steps, p.mode, 0.35)
    assert p.model.vehicle.mass_kg == 1900.0
    r = q.with_params({"vehicle.mass_kg": 1900.0, "battery.energy_J": 24.8e6})
    # back to the file's values: the same per-step data as a problem loaded plainly
    plain = hevoc.load_problem("ecocar_phev", cycle=["udds", "hwfet"], mode="cd", zeta_min=0.35)
    assert (r.P_bus_W == plain.P_bus_W).all() and r.model == plain.model


def test_costate_scales_with_the_pack_energy():
    """With a constant V_oc and the SOE bounds not active, the fuel optimum does not depend on the
    pack's energy E, and lambda = dJ/dzeta scales with it (zeta = stored energy / E): a known
    answer to the collocation tolerance."""
    problem = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    base = hevoc.solve(problem)
    big = hevoc.solve(problem.with_params({"battery.energy_J": 30e6}))
    assert big.fuel_g == pytest.approx(base.fuel_g, rel=1e-8)
    assert big.lambda0_g / base.lambda0_g == pytest.approx(30e6 / 24.8e6, rel=1e-7)


def test_unknown_names_get_the_nearest_valid_one():
    with pytest.raises(UnknownKeyError, match=r"unknown parameter 'battery.enrgy_J'.*did you mean 'battery.energy_J'"):
        hevoc.load_problem("ecocar_phev", params={"battery.enrgy_J": 30e6})
    # a table the file does not have (the EcoCAR stores in a battery)
    with pytest.raises(UnknownKeyError, match="unknown parameter 'ultracapacitor.capacitance_F'"):
        hevoc.load_problem("ecocar_phev", params={"ultracapacitor.capacitance_F": 10.0})
    with pytest.raises(UnknownKeyError, match="unknown parameter 'mass_kg'.*did you mean 'vehicle.mass_kg'"):
        hevoc.load_problem("ecocar_phev", params={"mass_kg": 2000.0})
    with pytest.raises(ParameterError, match="mapping of dotted names"):
        hevoc.load_problem("ecocar_phev", params=[("vehicle.mass_kg", 2000.0)])


@pytest.mark.parametrize("value, message", [
    (True, "vehicle.mass_kg = true: a boolean, not a number"),
    ("1500 kg", "write the number alone, the unit is in the key's name"),
    (-5.0, "vehicle.mass_kg = -5.0: out of range; valid: a number > 0, in kg"),
    (float("nan"), "not finite"),
])
def test_values_are_checked_as_the_files_own(value, message):
    with pytest.raises(ParameterError, match=message.replace("(", r"\(").replace(")", r"\)")):
        hevoc.load_problem("ecocar_phev", params={"vehicle.mass_kg": value})


def test_relations_between_values_are_checked_too():
    with pytest.raises(ParameterError, match="power_max_W"):
        hevoc.load_problem("ecocar_phev", params={"genset.power_max_W": 1e3, "genset.power_min_W": 2e3})


def test_a_problem_built_by_hand_has_no_parameters_by_name():
    p = hevoc.load_problem("ecocar_phev")
    hand = hevoc.Problem(p.model, p.cycle, p.formulation, zeta_min=0.32, zeta_max=0.38, zeta_initial=0.35)
    with pytest.raises(ParameterError, match="not loaded from a problem file"):
        hand.with_params({"vehicle.mass_kg": 2000.0})


def test_thermal_and_parallel_problems_take_params():
    ocp = hevoc.load_problem("ecocar_thermal", cycle="us06", mode="cs", params={"thermal.conductance_WpK": 40.0})
    assert ocp.with_params({"modes.cs.temperature_max_K": 320.0}).provenance.params == {
        "thermal.conductance_WpK": 40.0, "modes.cs.temperature_max_K": 320.0}
    p2 = hevoc.load_problem("p2_parallel", cycle="udds_p2", mode="window", params={"problem.zeta_initial": 0.55})
    assert p2.x0[0] == 0.55
    with pytest.raises(UnknownKeyError, match="unknown parameter 'vehicle.mass_kg'"):
        hevoc.load_problem("p2_parallel", cycle="udds_p2", params={"vehicle.mass_kg": 1000.0})
    with pytest.raises(ParameterError, match="cap_power is not available for the parallel hybrid"):
        hevoc.load_problem("p2_parallel", cycle="udds_p2", cap_power=True)


def test_the_listing_names_value_unit_and_source(tmp_path):
    table = hevoc.parameters("ecocar_phev").set_index("key")
    assert table.loc["battery.cells_series", "value"] == 110 and isinstance(table.loc["battery.cells_series", "value"], int)
    assert table.loc["vehicle.mass_kg"].tolist() == [1900.0, "kg", "assumed (DESIGN.md 4)"]
    assert table.loc["problem.soe_correction_eps", "source"].endswith("(UDDS: 2385.6 g).")  # a comment over lines
    assert "name" not in table.index and "modes.cs.zeta_min" in table.index
    # a component default the file leaves out, and a changed value
    text = ECOCAR.read_text().replace("accessory_power_W = 1000.0", "# accessory power: the default")
    path = tmp_path / "no_acc.toml"
    path.write_text(text)
    table = hevoc.parameters(path, {"vehicle.mass_kg": 2000.0}).set_index("key")
    assert table.loc["traction.accessory_power_W"].tolist() == [0.0, "W", "default of hevoc.components.vehicle.Traction"]
    assert table.loc["vehicle.mass_kg"].tolist() == [2000.0, "kg", "params (file: assumed (DESIGN.md 4))"]


@pytest.mark.parametrize("text, expected", [
    ("battery.energy_J=30e6", ("battery.energy_J", 30e6)),
    ("  vehicle.mass_kg = 2000 ", ("vehicle.mass_kg", 2000)),
    ("battery.voc_table_soe=[0.0, 1.0]", ("battery.voc_table_soe", [0.0, 1.0])),
    ("fuel.name=E85", ("fuel.name", "E85")),
    ('fuel.name="E 85"', ("fuel.name", "E 85")),
    ("vehicle.mass_kg=true", ("vehicle.mass_kg", True)),
])
def test_parse_assignment(text, expected):
    assert parse_assignment(text) == expected


@pytest.mark.parametrize("text", ["battery.energy_J", "=3", "battery.energy_J="])
def test_parse_assignment_rejects(text):
    with pytest.raises(ParameterError, match="--set"):
        parse_assignment(text)


def test_cli_set_and_params(capsys):
    rc = main(["solve", "ecocar_phev", "--cycle", "udds", "--mode", "cs", "--json",
               "--set", "battery.energy_J=30e6"])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert data["lambda0_g"] == pytest.approx(-2385.5975 * 30 / 24.8, rel=1e-6)
    rc = main(["solve", "ecocar_phev", "--cycle", "udds", "--mode", "cs", "--set", "battery.energy_J=30e6",
               "--set", "battery.energy_J=31e6"])
    assert rc == 2 and "given twice" in capsys.readouterr().err
    rc = main(["solve", "ecocar_phev", "--cycle", "udds", "--mode", "cs", "--set", "vehicle.mas_kg=2000"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "did you mean 'vehicle.mass_kg'" in err
    rc = main(["params", "ecocar_phev", "--set", "vehicle.mass_kg=2000", "--json"])
    rows = {r["key"]: r for r in json.loads(capsys.readouterr().out)}
    assert rc == 0 and rows["vehicle.mass_kg"]["value"] == 2000 and rows["battery.energy_J"]["unit"] == "J"
    assert main(["params", "refuse_truck"]) == 0
    out = capsys.readouterr().out
    assert "ultracapacitor.capacitance_F" in out and "seed Table 4.4" in out


def test_cli_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.strip() == f"hevoc {hevoc.__version__}"
