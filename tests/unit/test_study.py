"""Design studies without solving: values of --set, the cases and their keys, the store's table."""

import os
import pathlib
import shutil

import numpy as np
import pandas as pd
import pytest

import hevoc
from hevoc.errors import CycleError, ParameterError, UnknownKeyError
from hevoc.study import parse_values, volatile_columns
from hevoc.study.cases import build_cases
from hevoc.study.store import Store, table_of

PROBLEM = pathlib.Path(__file__).resolve().parents[2] / "problems" / "ecocar_phev.toml"


def test_values_of_a_range_a_list_and_one_value():
    assert parse_values("10e6:40e6:7") == [10e6, 15e6, 20e6, 25e6, 30e6, 35e6, 40e6]
    assert parse_values("0.1:0.5:5") == [0.1, 0.2, 0.3, 0.4, 0.5]  # not 0.30000000000000004
    assert parse_values("100:120:3") == [100, 110, 120] and all(isinstance(v, int) for v in parse_values("1:3:3"))
    assert parse_values("100:101:3") == [100.0, 100.5, 101.0]
    assert parse_values("80e3, 95e3") == [80e3, 95e3] and parse_values("E85") == ["E85"]
    for bad in ("1:2", "1:2:1", "1:2:2.5", "a:b:3", "1:2:3:4", "1,,2", "", "1:inf:3"):
        with pytest.raises(ParameterError, match="START:STOP:COUNT|empty item|no value|finite"):
            parse_values(bad)


def test_the_factorial_in_order_each_case_checked():
    cases = build_cases("ecocar_phev", {"battery.energy_J": [10e6, 20e6, 30e6], "genset.power_max_W": [80e3, 95e3]},
                        cycles=["udds", "us06"])
    assert len(cases) == 12 and len({c.key for c in cases}) == 12
    first = [(c.params["battery.energy_J"], c.params["genset.power_max_W"], c.cycle) for c in cases[:4]]
    assert first == [(10e6, 80e3, "udds"), (10e6, 80e3, "us06"), (10e6, 95e3, "udds"), (10e6, 95e3, "us06")]
    assert {(c.mode, c.method) for c in cases} == {("cs", "collocation")}
    # a repeated value is one case
    assert len(build_cases("ecocar_phev", {"battery.energy_J": [10e6, 10e6]})) == 1
    # a composite is one cycle of the study
    (composite,) = build_cases("ecocar_phev", cycles=[["udds", "hwfet"]])
    assert composite.cycle == ("udds", "hwfet") and composite.cycle_name == "udds+hwfet"
    assert build_cases("ecocar_phev", cycles=["udds+hwfet"])[0].key == composite.key


def test_bad_names_and_values_are_refused_before_anything_runs():
    with pytest.raises(UnknownKeyError, match="did you mean 'battery.energy_J'"):
        build_cases("ecocar_phev", {"battery.energy_j": [1e7]})
    with pytest.raises(ParameterError, match="battery.energy_J = -5: out of range"):
        build_cases("ecocar_phev", {"battery.energy_J": [1e7, -5]})
    with pytest.raises(CycleError, match="did you mean 'udds'"):
        build_cases("ecocar_phev", cycles=["udsd"])
    with pytest.raises(ParameterError, match="unknown mode 'xx'; valid: cs, cd, free"):
        build_cases("ecocar_phev", modes=["xx"])
    with pytest.raises(ParameterError, match="did you mean 'collocation'"):
        build_cases("ecocar_phev", methods=["colocation"])
    with pytest.raises(UnknownKeyError, match="did you mean 'grid_soe'"):
        build_cases("ecocar_phev", methods=["dp"], options={"dp": {"grid_so": 301}})
    with pytest.raises(ParameterError, match="study's methods"):
        build_cases("ecocar_phev", options={"dp": {"grid_soe": 301}})
    with pytest.raises(ParameterError, match="is empty"):
        build_cases("ecocar_phev", {"battery.energy_J": []})
    with pytest.raises(ParameterError, match="cannot key a CustomCost"):
        p = hevoc.load_problem("ecocar_phev", formulation=hevoc.CustomCost(lambda s: s.fuel_rate_gps))
        build_cases(p)
    with pytest.raises(ParameterError, match="not both"):
        build_cases("ecocar_phev", {"battery.energy_J": [1e7]}, cases=[{"cycle": "us06"}])


def test_a_loaded_problem_gives_the_defaults():
    p = hevoc.load_problem("ecocar_phev", cycle="hwfet", mode="free", params={"vehicle.mass_kg": 2000.0})
    (case,) = build_cases(p, {"battery.energy_J": [2e7]})
    assert (case.cycle, case.mode) == ("hwfet", "free")
    assert case.params == {"vehicle.mass_kg": 2000.0, "battery.energy_J": 2e7}
    # the same case by name: the same key
    (same,) = build_cases("ecocar_phev", {"vehicle.mass_kg": [2000.0], "battery.energy_J": [2e7]}, ["hwfet"], ["free"])
    assert same.key == case.key


def test_explicit_cases():
    cases = build_cases("ecocar_phev", cases=[{"battery.energy_J": 2e7, "cycle": "us06"},
                                              {"params": {"battery.energy_J": 3e7}, "method": "dp",
                                               "options": {"grid_soe": 101}}])
    assert [(c.cycle, c.method, dict(c.options)) for c in cases] == [("us06", "collocation", {}),
                                                                     ("udds", "dp", {"grid_soe": 101})]


def test_keys_follow_the_inputs_not_the_path(tmp_path, monkeypatch):
    (base,) = build_cases(PROBLEM)
    moved = tmp_path / "ecocar_phev.toml"
    shutil.copy(PROBLEM, moved)
    assert build_cases(moved)[0].key == base.key  # same content and file name elsewhere: same case
    changed = tmp_path / "other" / "ecocar_phev.toml"
    changed.parent.mkdir()
    changed.write_text(PROBLEM.read_text().replace("mass_kg = 1900.0", "mass_kg = 1950.0"))
    assert build_cases(changed)[0].key != base.key
    assert build_cases(PROBLEM, {"battery.energy_J": [24.8e6]})[0].key != base.key  # a parameter given is an input
    assert build_cases(PROBLEM, methods=["collocation"], options={"collocation": {"tol": 1e-9}})[0].key != base.key
    cyc = hevoc.cycles.load("us06")
    slice_ = hevoc.cycles.Cycle("us06", cyc.time_s[:100], cyc.speed_mps[:100])
    assert build_cases(PROBLEM, cycles=[slice_])[0].key != build_cases(PROBLEM, cycles=["us06"])[0].key
    monkeypatch.setattr(hevoc, "__version__", "99.0")
    assert build_cases(PROBLEM)[0].key != base.key  # a new version runs everything again


def test_a_worker_elsewhere_builds_the_problem_from_the_text(tmp_path, monkeypatch):
    (case,) = build_cases(PROBLEM)
    assert case.problem.local_path() == str(PROBLEM.resolve())
    gone = type(case.problem)(case.problem.filename, case.problem.text, case.problem.sha256, str(tmp_path / "x.toml"))
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    copy = pathlib.Path(gone.local_path())
    assert copy.name == "ecocar_phev.toml" and copy.read_text() == PROBLEM.read_text()


def _rows():
    rng = np.random.default_rng(3)
    rows = []
    for i in range(9):
        row = {"key": f"{rng.integers(1 << 30):09x}", "battery.energy_J": 1e7 * (i + 1), "cycle": "udds",
               "success": i % 4 != 0, "status": "ok" if i % 4 else "InfeasibleProblemError",
               "iterations": i if i % 4 else None, "fuel_g": float(i) if i % 4 else None,
               "diagnostics.mixed": [1, 2.5, "text"][i % 3], "diagnostics.only_some": 3 if i == 5 else None}
        if i % 4:
            row["lambda0_g"] = -2000.0 - i
        rows.append(row)
    return rows


@pytest.mark.parametrize("sizes", [(9,), (1,) * 9, (2, 3, 4), (4, 1, 4)])
def test_the_table_does_not_depend_on_the_chunks(tmp_path, sizes):
    rows = _rows()
    store = Store(tmp_path / "study.parquet")
    start = 0
    for n in sizes:
        store.write_chunk(rows[start:start + n], params=["battery.energy_J"])
        start += n
    table = store.read()
    pd.testing.assert_frame_equal(table, table_of(rows, ["battery.energy_J"]))
    assert list(table.columns[:6]) == ["key", "battery.energy_J", "cycle", "success", "status", "fuel_g"]
    assert table["key"].is_monotonic_increasing and len(store.parts()) == len(sizes)
    assert table["iterations"].dtype == float and table["success"].dtype == bool
    text = {1: "1", 2.5: "2.5", "text": "text"}  # a mixed column is text, whatever the chunks held
    assert dict(zip(table["key"], table["diagnostics.mixed"])) == {r["key"]: text[r["diagnostics.mixed"]] for r in rows}
    assert table["diagnostics.only_some"].dtype == float and table["diagnostics.only_some"].count() == 1


def test_a_key_written_again_keeps_its_latest_row(tmp_path):
    store = Store(tmp_path / "s")
    store.write_chunk([{"key": "a", "success": False, "status": "failed"}])
    store.write_chunk([{"key": "a", "success": True, "status": "Solve_Succeeded", "fuel_g": 1.0}])
    assert store.finished() == {"a": True}
    assert store.read()[["key", "status"]].values.tolist() == [["a", "Solve_Succeeded"]]


def test_a_store_is_never_half_read(tmp_path):
    store = Store(tmp_path / "s")
    store.write_chunk([{"key": "a", "success": True}])
    (tmp_path / "s" / ".part-00000000000000000000-1-000001.parquet.abc.tmp").write_bytes(b"PAR1 half a file")
    assert store.read()["key"].tolist() == ["a"]  # a killed writer's temporary file is not a chunk
    assert Store(tmp_path / "s").finished() == {"a": True}


def test_a_store_path_that_is_not_a_store_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ParameterError, match="is not a study store: it holds notes.txt"):
        Store(tmp_path)
    with pytest.raises(ParameterError, match="is a file"):
        Store(tmp_path / "notes.txt")
    with pytest.raises(ParameterError, match="does not exist"):
        Store(tmp_path / "missing" / "study.parquet")


def test_volatile_columns():
    table = pd.DataFrame(columns=["key", "battery.energy_J", "fuel_g", "wall_s", "cpu_s", "host", "solve_s",
                                  "diagnostics.backward_s", "diagnostics.peak_rss_MB", "diagnostics.grid_soe",
                                  "diagnostics.threads", "n_steps"])
    assert volatile_columns(table) == ["wall_s", "cpu_s", "host", "solve_s", "diagnostics.backward_s",
                                       "diagnostics.peak_rss_MB", "diagnostics.threads"]


def test_workers_follow_the_usable_cores(monkeypatch):
    from hevoc.study.runners import ProcessRunner, SerialRunner, make_runner

    with hevoc.settings.override(threads=3):
        assert make_runner().workers == 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert isinstance(make_runner(), ProcessRunner) and make_runner().workers == 2
    assert isinstance(make_runner(workers=1), SerialRunner)
    with pytest.raises(ParameterError, match="not both"):
        make_runner(scheduler="tcp://127.0.0.1:1", workers=2)


def test_a_chunk_that_cannot_be_written_is_one_line(tmp_path, monkeypatch):
    store = Store(tmp_path / "s")
    store.write_chunk([{"key": "a", "success": True}])

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("pyarrow.parquet.write_table", full)
    with pytest.raises(hevoc.OutputError, match="could not be written .No space left on device.; the chunks written"):
        store.write_chunk([{"key": "b", "success": True}])
    assert store.read()["key"].tolist() == ["a"] and sorted(p.name for p in (tmp_path / "s").iterdir()) == [
        store.parts()[0].name]  # no temporary file left either


def test_a_damaged_chunk_is_named(tmp_path):
    store = Store(tmp_path / "s")
    part = store.write_chunk([{"key": "a", "success": True}])
    part.write_bytes(part.read_bytes()[:40])  # cut by a copy, not by hevoc
    with pytest.raises(ParameterError, match=f"the chunk {part.name} cannot be read .*move it out of the store"):
        store.finished()
