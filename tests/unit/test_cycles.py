"""Drive cycles: built-in traces, CSV loading and its errors, composites."""

import numpy as np
import pytest

from hevoc import CycleError, cycles


@pytest.mark.parametrize(
    "name, steps, km",
    [("udds", 1369, 11.99), ("hwfet", 765, 16.51), ("us06", 600, 12.89)],  # EPA: 7.45, 10.26, 8.01 mi
)
def test_builtin_cycles(name, steps, km):
    c = cycles.load(name)
    assert c.n_steps == steps
    assert c.uniform_step_s() == 1.0
    assert c.distance_m / 1000 == pytest.approx(km, abs=0.01)
    assert c.speed_mps[0] == 0 and c.speed_mps[-1] == 0


def test_composite_shares_the_joints():
    c = cycles.concatenate([cycles.load(n) for n in ("udds", "hwfet", "us06")] * 2)
    assert c.n_steps == 5468 and c.duration_s == 5468
    assert c.name == "udds+hwfet+us06+udds+hwfet+us06"
    np.testing.assert_array_equal(np.diff(c.time_s), 1.0)


def test_joint_with_mismatched_speed_is_rejected():
    a = cycles.Cycle("a", [0, 1], [0, 3])
    b = cycles.Cycle("b", [0, 1], [0, 0])
    with pytest.raises(CycleError, match="speeds at a joint must agree"):
        cycles.concatenate([a, b])


def test_unknown_cycle_name_lists_the_known_ones():
    with pytest.raises(CycleError, match=r"unknown cycle 'udd'.*did you mean 'udds'.*approach, hwfet.*us06"):
        cycles.load("udd")


def write(tmp_path, text, name="c.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_user_csv_with_grade(tmp_path):
    c = cycles.load(write(tmp_path, "time_s,speed_mps,grade_rad\n0,0,0\n1,1.5,0.01\n2,0,0\n"))
    assert c.n_steps == 2 and c.name == "c"
    assert c.grade_rad[1] == 0.01


@pytest.mark.parametrize(
    "text, match",
    [
        ("time_s,speed_mps\n0,0\n1,nan\n2,0\n", r"speed_mps is not a finite number at row 1"),
        ("time_s,speed_mps\n0,0\n1,-2\n2,0\n", r"negative speed -2.0 m/s at row 1"),
        ("time_s,speed_mps\n0,0\n2,1\n1,0\n", r"time not increasing at row 2"),
        ("time_s,speed_mps\n0,0\n1,1\n1,0\n", r"time not increasing at row 2"),
        ("time_s,speed\n0,0\n1,1\n", r"missing column 'speed_mps' \(did you mean 'speed'\?\)"),
        ("time_s,speed_mps,grade\n0,0,0\n1,1,0\n", r"unknown column 'grade' \(did you mean 'grade_rad'\?\)"),
        ("time_s,speed_mps\n0,0\n1,fast\n", r"column speed_mps row 1 is not a number \('fast'\)"),
        ("time_s,speed_mps\n0,0\n", r"needs at least 2 samples"),
    ],
)
def test_bad_csv_is_rejected_naming_the_row(tmp_path, text, match):
    with pytest.raises(CycleError, match=match):
        cycles.load(write(tmp_path, text))


def test_non_uniform_step_is_reported_where_required():
    c = cycles.Cycle("u", [0, 1, 2, 3.5], [0, 1, 1, 0])
    with pytest.raises(CycleError, match=r"non-uniform step at row 3: 1.5 s"):
        c.uniform_step_s()


def test_missing_file():
    with pytest.raises(CycleError, match="does not exist"):
        cycles.load("/nonexistent/cycle.csv")


@pytest.mark.parametrize("name", sorted(cycles._BUILTIN))
def test_plain_reader_gives_pandas_floats_on_every_builtin_cycle(name):
    # from_csv reads a plain CSV without pandas; the values must be pandas' to the bit
    path = cycles._DATA / cycles._BUILTIN[name]
    plain, ref = cycles._plain_csv(path), cycles._pandas_csv(path)
    assert plain is not None and list(plain) == list(ref)
    for k in ref:
        assert plain[k].dtype == ref[k].dtype and np.array_equal(plain[k], ref[k]), k


@pytest.mark.parametrize(
    "text, plain",
    [
        ("time_s,speed_mps\r\n0,0\r\n1,1.25e1\r\n2,0.1\r\n", True),  # CRLF, exponents
        ("time_s,speed_mps,grade_rad\n0,0,0\n\n1,3,-0.01\n2,0,0\n", True),  # a blank line
        ("time_s,speed_mps\n0,0\n1, 2\n2,0\n", False),  # a blank in a cell
        ('time_s,speed_mps\n0,0\n1,"2"\n2,0\n', False),  # quotes
        ("time_s,speed_mps\n0,0\n1,1_0\n2,0\n", False),  # a digit separator (float() takes it)
        ("time_s,speed_mps\n0,0\n1,\n2,0\n", False),  # an empty cell
    ],
)
def test_plain_reader_takes_plain_files_only_and_agrees_with_pandas(tmp_path, text, plain):
    path = write(tmp_path, text)
    got = cycles._plain_csv(path)
    assert (got is not None) == plain
    if plain:
        ref = cycles._pandas_csv(path)
        assert list(got) == list(ref) and all(np.array_equal(got[k], ref[k]) for k in ref)
