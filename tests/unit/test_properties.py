"""Property-based tests (Hypothesis): whatever cycle CSV or problem file a user gives, hevoc answers
with a HevocError of one line or a valid Solution, never another exception.

The inputs are generated: cycle CSVs with good and bad headers (missing, misspelt, with units, a
BOM, extra columns), line endings (LF, CRLF, CR), encodings, rows (none, one, a few), values (NaN,
empty, words, infinities, huge and tiny numbers, negative speeds, time going back or standing
still); problem files with one value changed (a bool, a string with a unit, a list, zero, a
negative, NaN, infinity, a huge value), a key dropped or misspelt, a table renamed. Every valid
input is solved (ECMS on a coarse candidate grid: milliseconds) and its Solution checked. The runs
are deterministic (``derandomize``, no example database) and short (a few dozen examples of at
most 25 steps).
"""

from __future__ import annotations

import math
import pathlib
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hevoc

ROOT = pathlib.Path(__file__).resolve().parents[2]
PROBLEM = ROOT / "problems" / "ecocar_phev.toml"

FAST = settings(max_examples=40, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def check_outcome(run):
    """``run()`` returns a Solution or raises a HevocError with a one-line message; anything else
    (another exception, a success with non-finite figures, a table of the wrong size) fails."""
    try:
        sol = run()
    except hevoc.HevocError as exc:
        text = str(exc)
        assert text and "\n" not in text, repr(text)
        assert "Traceback" not in text
        return None
    assert isinstance(sol, hevoc.Solution)
    n = sol.n_steps
    assert len(sol.table) == n + 1
    if sol.success:
        for key in ("fuel_g", "cost_g", "zeta_final"):
            assert math.isfinite(sol.scalars[key]), (key, sol.scalars[key])
        assert sol.soe_bound_violation <= 1e-5 * (sol.zeta_max - sol.zeta_min)
    else:
        assert sol.status  # says why
    sol.to_json()  # strict JSON in every case
    return sol


# -- cycle CSVs ----------------------------------------------------------------------------------
GOOD_HEADER = ["time_s", "speed_mps"]
HEADERS = st.sampled_from([
    GOOD_HEADER, GOOD_HEADER, GOOD_HEADER, GOOD_HEADER,
    ["time_s", "speed_mps", "grade_rad"],
    ["time_s", "speed_mps", "grade_rad"],
    ["time_s", "speed_mps", "P_pto_W"],
    ["time_s", "speed_mps", "mass_kg"],
    ["time", "speed_mps"],
    ["time_s", "speed (m/s)"],
    ["Time_s", "Speed_mps"],
    [" time_s ", " speed_mps"],
    ["time_s"],
    ["time_s", "speed_mps", "colour"],
    ["time_s", "time_s"],
    [],
])
NUMBERS = st.one_of(
    st.floats(min_value=0.0, max_value=40.0, allow_nan=False),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e300, -1e300, 1e-300, 5e15, float("nan"), float("inf")]),
)
CELLS = st.one_of(
    NUMBERS.map(repr),
    st.sampled_from(["", "nan", "NaN", "inf", "-inf", "abc", "1,5", "1e999", " 3 ", "0x10", "true", "None", "12 km/h"]),
)


@st.composite
def cycle_csv(draw):
    header = draw(HEADERS)
    n_rows = draw(st.sampled_from([0, 1, 2, 3, 5, 8, 12, 25]))
    clean = draw(st.integers(0, 3)) > 0  # three in four mostly valid
    t0 = draw(st.sampled_from([0.0, 10.0, -5.0, 1e9]))
    rows = []
    for i in range(n_rows):
        if clean:  # a mostly valid trace: time rising by 1 s (sometimes not), speeds in range
            t = t0 + i * draw(st.sampled_from([1.0, 1.0, 1.0, 1.0, 0.5, 2.0, 1e-6, 1e6, 0.0, -1.0]))
            row = [repr(t), repr(draw(st.floats(min_value=0.0, max_value=35.0)))]
            row += [repr(draw(st.floats(min_value=0.0, max_value=0.05)))] * (len(header) - 2)
            if draw(st.integers(0, 40)) == 0:  # now and then one bad cell
                row[draw(st.integers(0, max(0, len(row) - 1)))] = draw(CELLS)
        else:
            row = [draw(CELLS) for _ in range(max(1, len(header)))]
        rows.append(row[: max(1, len(header))] if header else row)
    newline = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    text = newline.join([",".join(header)] + [",".join(r) for r in rows]) + draw(st.sampled_from(["", newline]))
    bom = draw(st.booleans())
    encoding = draw(st.sampled_from(["utf-8"] * 8 + ["utf-16", "latin-1"]))
    if encoding == "latin-1":
        text = text.replace("_s", "_s\u00e9", 1)  # a character latin-1 writes as one byte, not UTF-8
    data = text.encode(encoding, errors="replace")
    if bom and encoding == "utf-8":
        data = b"\xef\xbb\xbf" + data
    if draw(st.integers(0, 30)) == 0:
        data = draw(st.binary(max_size=200))
    return data


def _solve_cycle(path, cap):
    cyc = hevoc.cycles.load(str(path))
    p = hevoc.load_problem(PROBLEM, cycle=cyc, mode="free", cap_power=cap)
    return hevoc.solve(p, method="ecms", grid_control=11)


@FAST
@given(data=cycle_csv(), cap=st.booleans())
def test_any_cycle_csv_gives_a_one_line_error_or_a_valid_solution(tmp_path_factory, data, cap):
    path = tmp_path_factory.mktemp("csv") / "cycle.csv"
    path.write_bytes(data)
    check_outcome(lambda: _solve_cycle(path, cap))


def test_a_row_with_an_extra_field_is_one_line(tmp_path):
    """Found by the test above: pandas' message ended in a newline."""
    path = tmp_path / "c.csv"
    path.write_bytes(b"time_s,speed_mps\n0.0,0.0\n1.0,1,5")  # a decimal comma
    with pytest.raises(hevoc.CycleError) as info:
        hevoc.cycles.load(str(path))
    assert str(info.value) == (f"cycle file '{path}' is not a readable CSV: Error tokenizing data. C error: Expected 2 "
                               "fields in line 3, saw 3; expected a header line time_s,speed_mps[,grade_rad,P_pto_W,"
                               "P_acc_W,mass_kg] and one number per column on every row")
    path.write_bytes("time_s,speed_mps\n0,0\n1,2\n# caf\u00e9\n".encode("latin-1"))
    with pytest.raises(hevoc.CycleError, match=r"is not UTF-8 text \(byte 30, line 4: invalid continuation byte\); "
                                               r"save it"):
        hevoc.cycles.load(str(path))


def test_a_bom_and_crlf_cycle_is_read_as_the_plain_one(tmp_path):
    """A CSV saved by a spreadsheet (a UTF-8 byte-order mark, Windows line ends) is the same trace."""
    plain = tmp_path / "plain.csv"
    plain.write_text("time_s,speed_mps\n0,0\n1,2.5\n2,4\n3,0\n")
    excel = tmp_path / "excel.csv"
    excel.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes().replace(b"\n", b"\r\n"))
    a, b = hevoc.cycles.load(str(plain)), hevoc.cycles.load(str(excel))
    np.testing.assert_array_equal(a.time_s, b.time_s)
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)


# -- problem files -------------------------------------------------------------------------------
BASE = tomllib.loads(PROBLEM.read_text())


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def _toml(data: dict) -> str:
    """A TOML document of ``data`` (top-level scalars, tables, the nested ``modes`` tables)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]

    def table(name, body):
        lines.append(f"[{name}]")
        for k, v in body.items():
            if isinstance(v, dict) and all(isinstance(x, dict) for x in v.values()) and v:
                continue
            if isinstance(v, dict) and name == "modes":
                continue
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in body.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for k, v in data.items():
        if isinstance(v, dict):
            table(k, v)
    return "\n".join(lines) + "\n"


def test_the_toml_writer_round_trips_the_shipped_problem():
    assert tomllib.loads(_toml(BASE)) == BASE


LEAVES = [(t, k) for t, body in BASE.items() if isinstance(body, dict) and t != "modes" for k in body] + \
         [("modes." + m, k) for m, body in BASE["modes"].items() for k in body]
WRONG = st.one_of(
    st.sampled_from([True, False, "1500 kg", "", "abc", [1.0, 2.0], [], {"a": 1}, 0, 0.0, -1.0, -1e-9, 1e300,
                     1e-300, float("nan"), float("inf"), float("-inf"), 10**20, 3]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**6, max_value=10**6),
)
#: a value scaled: most stay valid and reach the solver with an unusual powertrain
FACTORS = st.sampled_from([0.5, 0.9, 1.1, 2.0, 10.0, 0.1, 1e-3, 1e3, -1.0])


@st.composite
def problem_file(draw):
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    data["modes"] = {m: dict(b) for m, b in BASE["modes"].items()}
    for _ in range(draw(st.integers(min_value=1, max_value=2))):
        table, key = draw(st.sampled_from(LEAVES))
        parts = table.split(".")
        body = data[parts[0]] if len(parts) == 1 else data["modes"][parts[1]]
        action = draw(st.sampled_from(["scale"] * 6 + ["replace"] * 3 + ["drop", "misspell", "unknown"]))
        if action == "scale" and isinstance(body.get(key), (int, float)) and not isinstance(body.get(key), bool):
            v = body[key] * draw(FACTORS)
            body[key] = int(v) if isinstance(body[key], int) and float(v).is_integer() else float(v)
        elif action in ("replace", "scale"):
            body[key] = draw(WRONG)
        elif action == "drop":
            body.pop(key, None)
        elif action == "misspell":
            if key in body:
                body[key[:-1] + "x"] = body.pop(key)
        else:
            body["extra_key_W"] = 1.0
    if draw(st.integers(0, 30)) == 0:
        data["batery"] = data.pop("battery")
    return _toml(data)


CYCLE = hevoc.cycles.load("us06").head(25)


@FAST
@given(text=problem_file(), mode=st.sampled_from(["cs", "cd", "free"]))
def test_any_problem_file_gives_a_one_line_error_or_a_valid_solution(tmp_path_factory, text, mode):
    path = tmp_path_factory.mktemp("toml") / "problem.toml"
    path.write_text(text)

    def run():
        p = hevoc.load_problem(path, cycle=CYCLE, mode=mode)
        return hevoc.solve(p, method="ecms", grid_control=11)

    check_outcome(run)


@pytest.mark.parametrize("value, message", [
    ("true", "[vehicle] mass_kg = true: a boolean, not a number; valid: a number > 0, in kg"),
    ('"1900 kg"', '[vehicle] mass_kg = "1900 kg": a string, not a number; write the number alone, the unit is in '
                  "the key's name: mass_kg = 1900"),
    ("-1900.0", "[vehicle] mass_kg = -1900.0: out of range; valid: a number > 0, in kg"),
])
def test_a_typed_mistake_in_a_problem_file_names_the_key(tmp_path, value, message):
    """Three of the generated kinds, with their whole message."""
    path = tmp_path / "p.toml"
    path.write_text(PROBLEM.read_text().replace("mass_kg = 1900.0", f"mass_kg = {value}", 1))
    with pytest.raises(hevoc.ParameterError) as info:
        hevoc.load_problem(path, cycle=CYCLE, mode="cs")
    assert str(info.value) == f"{path} {message}"
