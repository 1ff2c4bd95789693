"""Every value of a problem file is checked at the boundary: its type (a boolean is not a number, a
string is not a number, a unit in a string is named), its physical range, the file's encoding and
kind; each mistake is one line naming the file, the table, the key, the value and what is valid.
Property-based (Hypothesis): any file with values of the wrong type or range in random keys gives
a HevocError with a one-line message, or a valid problem; never another exception."""

import dataclasses
import math
import pathlib
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hevoc
from hevoc import config
from hevoc.components import AffineGenset, Battery, ShaftGenset, Traction, Ultracapacitor, Vehicle
from hevoc.components.thermal import PackThermal
from hevoc.errors import HevocError, ParameterError
from hevoc.formulations import Prices

PROBLEMS = pathlib.Path(config.PACKAGE_PROBLEMS)
FILES = ("ecocar_phev", "refuse_truck", "ecocar_thermal")
SHORT = {"ecocar_phev": hevoc.cycles.load("us06").head(30), "ecocar_thermal": hevoc.cycles.load("us06").head(30),
         "refuse_truck": hevoc.cycles.load("route1").head(30)}
MODE = {"ecocar_phev": "cs", "ecocar_thermal": "cs", "refuse_truck": "free"}


def _fields(*classes):
    return {f.name for cls in classes for f in dataclasses.fields(cls)}


def test_every_key_has_a_type_and_a_range():
    spec = config._SPEC
    assert set(spec["battery"]) == _fields(Battery)
    assert set(spec["ultracapacitor"]) == _fields(Ultracapacitor)
    assert set(spec["genset"]) == _fields(AffineGenset, ShaftGenset)
    assert set(spec["vehicle"]) == _fields(Vehicle) and set(spec["traction"]) == _fields(Traction)
    assert set(spec["prices"]) == _fields(Prices) and set(spec["thermal"]) == _fields(PackThermal)
    assert set(spec["fuel"]) == set(config._FUEL_KEYS) and set(spec["problem"]) == set(config._PROBLEM_KEYS)
    assert set(spec["modes"]) == set(config._MODE_KEYS + config._THERMAL_MODE_KEYS)
    assert set(spec[""]) == {"name", "description"}


def _keys(text):
    """``(table, key, line index)`` of every ``key = value`` line of a problem file."""
    table, out = "", []
    for i, line in enumerate(text.splitlines()):
        m = re.match(r"^\[([\w.]+)\]", line)
        if m:
            table = m.group(1)
            continue
        m = re.match(r"^(\w+)\s*=", line)
        if m:
            out.append((table, m.group(1), i))
    return out


def _variant(text, changes):
    """``text`` with the value of each ``(line index, key) -> new TOML value`` replaced."""
    lines = text.splitlines()
    for (i, key), value in changes.items():
        lines[i] = f"{key} = {value}"
    return "\n".join(lines) + "\n"


def _spec(table, key):
    return config._SPEC["modes" if table.startswith("modes.") else table][key]


def _out_of_range(spec):
    """TOML text of a value just outside ``spec``'s range (None if it has none)."""
    if getattr(spec, "integer", False):
        return "0"
    if getattr(spec, "lo", None) is not None:
        return repr(spec.lo - 0.5 if not spec.lo_open else spec.lo - (1.0 if spec.lo == 0 else 0.0))
    if getattr(spec, "hi", None) is not None:
        return repr(spec.hi + 0.5 if not spec.hi_open else spec.hi)
    return None


@pytest.mark.parametrize("name", FILES)
def test_every_key_refuses_a_boolean_a_string_with_its_unit_and_a_value_out_of_range(name, tmp_path):
    text = (PROBLEMS / f"{name}.toml").read_text()
    path = tmp_path / f"{name}.toml"
    checked = 0
    for table, key, i in _keys(text):
        spec = _spec(table, key)
        if isinstance(spec, config._Text):
            bad = {"true": "a boolean, not a string", "12": "a number, not a string"}
        elif isinstance(spec, config._List):
            bad = {"3.3": "a number, not a list", "[1.0]": "1 value(s)", '["a", 1.0]': "a string, not a number"}
        else:
            unit = config.unit_of(key)
            bad = {"true": "a boolean, not a number", "false": "a boolean, not a number",
                   '"12"': f"write the number without quotes: {key} = 12", "nan": "not finite", "[1.0, 2.0]": "a list",
                   f'"7 {unit or "furlong"}"': "write the number alone"}
            if _out_of_range(spec) is not None:
                bad[_out_of_range(spec)] = "out of range" if not getattr(spec, "integer", False) else "out of range"
        for value, fragment in bad.items():
            path.write_text(_variant(text, {(i, key): value}))
            with pytest.raises(ParameterError) as err:
                hevoc.load_problem(path, cycle=SHORT[name], mode=MODE[name])
            msg = str(err.value)
            where = "(top level)" if table == "" else f"[{table}]"
            assert "\n" not in msg and msg.startswith(f"{path} {where} {key} = "), msg
            assert fragment in msg and "valid:" in msg or "write the number" in msg, msg
            checked += 1
    assert checked > 60


@pytest.mark.parametrize("old, new, match", [
    ("lhv_Jpkg = 29.2e6", "lhv_Jpkg = -29.2e6", r"\[fuel\] lhv_Jpkg = -29200000.0: out of range; valid: a number > 0, in J/kg"),
    ("density_kgpL = 0.78", "density_kgpL = 0", r"\[fuel\] density_kgpL = 0: out of range; valid: a number > 0, in kg/L"),
    ("mass_kg = 1900.0", "mass_kg = true", r"\[vehicle\] mass_kg = true: a boolean, not a number; valid: a number > 0, in kg"),
    ("mass_kg = 1900.0", 'mass_kg = "1500 kg"', r'mass_kg = "1500 kg": a string, not a number; write the number alone, '
                                                r"the unit is in the key's name: mass_kg = 1500"),
    ("mass_kg = 1900.0", 'mass_kg = "1.5 t"', r"write the number alone, in kg \(the unit in the key's name\)"),
    ("energy_J = 24.8e6", 'energy_J = "24.8 MJ"', r"write the number alone, in J"),
    ("efficiency = 0.88", "efficiency = 1.2", r"efficiency = 1.2: out of range; valid: a number in \(0, 1\]"),
    ("cells_series = 110", "cells_series = 110.5", r"cells_series = 110.5: not a whole number; valid: an integer >= 1"),
    ("power_min_W = 0.0", "power_min_W = 96.0e3", r"\[genset\]: genset.power_max_W \(95000.0\) must exceed "
                                                   r"genset.power_min_W \(96000.0\)"),
    ("[modes.cs]", "[modes]\ncs = 5\n[modes.x]", r"'modes.cs' must be a table \(\[modes.cs\]\), got a number"),
    ("zeta_min = 0.32", "zeta_min = 1979-05-27", r"zeta_min = 1979-05-27: a date or time, not a number"),
    ("current_min_A = -120.0", "current_min_A = -1.3e154", r"current_min_A = -1.3e\+154: an implausible magnitude "
                                                          r"\(a unit mistake\?\); valid: .* of magnitude 1e-15 to 1e\+15"),
])
def test_messages_name_file_table_key_value_and_what_is_valid(tmp_path, old, new, match):
    text = (PROBLEMS / "ecocar_phev.toml").read_text()
    assert old in text
    path = tmp_path / "p.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ParameterError, match=match) as err:
        hevoc.load_problem(path, cycle=SHORT["ecocar_phev"], mode="cs")
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_an_integral_float_counts_as_an_integer(tmp_path):
    text = (PROBLEMS / "ecocar_phev.toml").read_text().replace("cells_series = 110", "cells_series = 110.0")
    (tmp_path / "p.toml").write_text(text)
    p = hevoc.load_problem(tmp_path / "p.toml", cycle=SHORT["ecocar_phev"], mode="cs")
    assert p.model.ress.cells_series == 110 and isinstance(p.model.ress.cells_series, int)


def test_encoding_folder_and_missing_file_are_one_line(tmp_path):
    raw = (PROBLEMS / "ecocar_phev.toml").read_bytes().replace(b"E85", b"\xc9thanol")
    (tmp_path / "latin1.toml").write_bytes(raw)
    with pytest.raises(ParameterError, match=r"latin1.toml: not UTF-8 text \(byte 0xc9 at line \d+\); a TOML file "
                                             "must be saved as UTF-8"):
        hevoc.load_problem(tmp_path / "latin1.toml")
    (tmp_path / "x.toml").mkdir()
    with pytest.raises(ParameterError, match="is a folder"):
        hevoc.load_problem(tmp_path / "x.toml")
    with pytest.raises(ParameterError, match="not found"):
        hevoc.load_problem(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("[battery\ncells = 1")
    with pytest.raises(ParameterError, match="not valid TOML") as err:
        hevoc.load_problem(tmp_path / "bad.toml")
    assert "\n" not in str(err.value)


def test_overrides_and_the_python_api_are_typed_too():
    with pytest.raises(ParameterError, match=r"zeta_min = true: a boolean, not a number"):
        hevoc.load_problem("ecocar_phev", cycle=SHORT["ecocar_phev"], mode="cs", zeta_min=True)
    with pytest.raises(ParameterError, match=r'zeta_initial = "0.3": a string, not a number'):
        hevoc.load_problem("ecocar_phev", cycle=SHORT["ecocar_phev"], mode="cs", zeta_initial="0.3")
    with pytest.raises(ParameterError, match="vehicle.mass_kg must be a number, got True"):
        Vehicle(True, 1.0, 0.01)
    with pytest.raises(ParameterError, match="vehicle.mass_kg must be a number, got '1500'"):
        Vehicle("1500", 1.0, 0.01)
    p = hevoc.load_problem("ecocar_phev", cycle=SHORT["ecocar_phev"], mode="cs")
    with pytest.raises(ParameterError, match="fuel.lhv_Jpkg must be > 0"):
        dataclasses.replace(p.model, fuel_lhv_Jpkg=0.0)


# -- property-based: random wrong values in random keys -----------------------------------------
_TEXTS = {name: (PROBLEMS / f"{name}.toml").read_text() for name in FILES}
_KEYS = {name: _keys(text) for name, text in _TEXTS.items()}

toml_values = st.one_of(
    st.sampled_from(["true", "false", '""', '"abc"', '"1500 kg"', '"12"', "[]", "[1.0]", "[0.0, 1.0]",
                     '[1.0, "a"]', "{a = 1}", "nan", "inf", "-inf", "1979-05-27", "07:32:00", "0", "-0.0", "1",
                     "1e308", "-1e308", "1e-308", "5e-324"]),
    st.integers(min_value=-10**6, max_value=10**12).map(str),
    st.floats(allow_nan=False, allow_infinity=False, width=64).map(repr),
    st.floats(min_value=-2.0, max_value=2.0).map(repr),
)


@st.composite
def variations(draw):
    name = draw(st.sampled_from(FILES))
    keys = _KEYS[name]
    picked = draw(st.lists(st.sampled_from(keys), min_size=1, max_size=3, unique=True))
    return name, {(i, key): draw(toml_values) for _table, key, i in picked}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("variations")


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=variations())
def test_any_variation_is_a_one_line_hevoc_error_or_a_valid_problem(case, scratch):
    name, changes = case
    path = scratch / f"{name}.toml"
    path.write_text(_variant(_TEXTS[name], changes))
    try:
        problem = hevoc.load_problem(path, cycle=SHORT[name], mode=MODE[name])
    except HevocError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and len(msg) < 1000, msg
        return
    # a valid problem: the model's figures are finite and within their ranges
    model = problem.model if hasattr(problem, "model") and hasattr(problem.model, "ress") else None
    if model is not None:
        assert math.isfinite(model.energy_J) and model.energy_J > 0
        assert model.fuel_lhv_Jpkg > 0 and model.fuel_density_kgpL > 0
        assert 0 < model.traction.efficiency <= 1 and model.vehicle.mass_kg > 0
