"""The synthetic refuse-truck cycles: shipped as generated, with the character of the seed's."""

import importlib.util
import pathlib

import numpy as np
import pandas as pd
import pytest

import hevoc
from hevoc import cycles
from hevoc.components import Traction, Vehicle
from hevoc.components.vehicle import power_request
from hevoc.errors import CycleError, ParameterError

ROOT = pathlib.Path(__file__).resolve().parents[2]
MPH = 0.44704


def tool():
    spec = importlib.util.spec_from_file_location("make_truck_cycles", ROOT / "tools" / "make_truck_cycles.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_shipped_cycles_are_what_the_generator_produces():
    mod = tool()
    for name in ("route1", "approach"):
        frame = mod.route(name, mod.ROUTES[name]) if name in mod.ROUTES else mod.highway(name, mod.HIGHWAY[name])
        shipped = pd.read_csv(ROOT / "hevoc" / "data" / "cycles" / f"refuse_{name}.csv")
        for col in shipped.columns:
            np.testing.assert_allclose(shipped[col], frame[col], rtol=1e-5, atol=1e-9, err_msg=col)


@pytest.mark.parametrize("name, top_mph, spacing", [("route1", 15, (25, 50)), ("route2", 20, (55, 110)),
                                                      ("route3", 25, (120, 260))])
def test_routes_are_stop_and_go_with_pto_at_stops(name, top_mph, spacing):
    c = cycles.load(name)
    v = c.speed_mps
    assert v.max() <= top_mph * MPH + 1e-9
    stops = np.flatnonzero(np.diff((v > 0.05).astype(int)) == 1).size
    assert spacing[0] <= c.distance_m / stops <= spacing[1]
    # the PTO runs only with the truck at rest, at tens of kW, and the payload grows
    assert np.all(v[c.P_pto_W > 0] == 0)
    assert 20e3 <= c.P_pto_W.max() <= 60e3
    assert np.all(np.diff(c.mass_kg) >= 0) and c.mass_kg[-1] > c.mass_kg[0] + 2000


def test_highway_cycles_and_the_shift():
    a, r = cycles.load("approach"), cycles.load("return")
    assert 55 * MPH <= a.speed_mps.max() <= 62 * MPH and a.mass_kg.max() < r.mass_kg.min()  # empty, then loaded
    assert a.duration_s == pytest.approx(1200) and not np.any(a.P_pto_W)
    s = cycles.load("shift")
    assert s.n_steps == 31200 and s.duration_s == pytest.approx(31200)
    assert s.speed_mps[0] == 0 and s.speed_mps[-1] == 0


def test_every_refuse_cycle_is_drivable_by_the_truck():
    data = hevoc.config.read_problem_file("refuse_truck")
    veh, tr = Vehicle(**data["vehicle"]), Traction(**data["traction"])
    for name in ("approach", "route1", "route2", "route3", "return", "shift"):
        power_request(cycles.load(name), veh, tr)  # raises if the motors cannot follow


def test_cycle_mass_replaces_the_vehicle_mass():
    c = cycles.load("return").head(120)
    veh = Vehicle(15000.0, 6.0, 0.008)
    heavy = Vehicle(22000.0, 6.0, 0.008)
    tr = Traction(0.9, 250e3)
    bare = cycles.Cycle("bare", c.time_s, c.speed_mps)
    np.testing.assert_allclose(power_request(c, veh, tr).P_req_W, power_request(bare, heavy, tr).P_req_W, rtol=1e-12)


def test_loads_survive_csv_concatenation_and_head(tmp_path):
    c = cycles.load("route2").head(200)
    path = tmp_path / "r.csv"
    c.to_frame().to_csv(path, index=False)
    back = cycles.load(path)
    np.testing.assert_array_equal(back.P_pto_W, c.P_pto_W)
    both = cycles.concatenate([c, c])
    assert both.n_steps == 400 and both.P_acc_W.size == 401
    np.testing.assert_array_equal(both.P_pto_W[201:], c.P_pto_W[1:])
    with pytest.raises(CycleError, match="mass_kg"):
        cycles.concatenate([cycles.load("udds"), c])
    with pytest.raises(CycleError, match="head needs"):
        c.head(0)


def test_bad_load_column_is_named(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time_s,speed_mps,P_pto_W\n0,0,0\n1,1,-5\n")
    with pytest.raises(CycleError, match=r"P_pto_W is -5.0 at row 1"):
        cycles.load(path)


def test_refuse_truck_problem_file():
    p = hevoc.load_problem("refuse_truck", cycle=cycles.load("route1").head(50), mode="free")
    assert type(p.model.ress).__name__ == "Ultracapacitor" and type(p.model.genset).__name__ == "ShaftGenset"
    assert p.soe_dependent_bounds and p.zeta_min == 0.25
    # the correction (4.64) prices a unit of SOE at E m1 g10 / eps_bar
    assert p.soe_correction_g(p.zeta_initial - 1.0) == pytest.approx(
        0.5 * 15.75 * 500**2 * 5.7e-5 * 1.0318 / 1.1, rel=1e-12)


def test_shaft_loads_need_a_genset_with_a_shaft():
    with pytest.raises(ParameterError, match="no shaft"):
        hevoc.load_problem("ecocar_phev", cycle=cycles.load("route1").head(50), mode="cs")


def test_problem_file_needs_exactly_one_storage(tmp_path):
    text = (ROOT / "problems" / "refuse_truck.toml").read_text()
    extra = "[battery]\ncells_series = 1\n"
    (tmp_path / "two.toml").write_text(text + "\n" + extra)
    with pytest.raises(ParameterError, match="exactly one storage"):
        hevoc.load_problem(tmp_path / "two.toml", cycle="route1", mode="free")
    (tmp_path / "typo.toml").write_text(text.replace("g00_W", "g0_W"))
    with pytest.raises(ParameterError, match="g00_W"):
        hevoc.load_problem(tmp_path / "typo.toml", cycle="route1", mode="free")
