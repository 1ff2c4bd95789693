"""Design studies end to end on UDDS's first 200 s (a case solves in a fraction of a second): rows
equal to the direct solves, failed cases recorded, a study interrupted or killed at half way and
resumed equal to one run without a stop, workers that die retried, a Dask cluster equal to the
local pool, the command line."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

import hevoc
from hevoc.cli import main
from hevoc.study import read_store, read_trajectory, run_sweep, volatile_columns
from hevoc.study.runners import DaskRunner, ProcessRunner, SerialRunner
from _dying_case import dies_once as _dies_once

ROOT = pathlib.Path(__file__).resolve().parents[2]
ENERGIES = [10e6, 15e6, 20e6]
GENSETS = [5e3, 20e3, 95e3]  # 5 kW with the pack's ~30 kW cannot climb UDDS's hill at 190 s: infeasible


@pytest.fixture(scope="module")
def short_udds():
    c = hevoc.cycles.load("udds")
    return hevoc.cycles.Cycle("udds_200s", c.time_s[:201], c.speed_mps[:201])


@pytest.fixture(scope="module")
def short_udds_csv(tmp_path_factory, short_udds):
    path = tmp_path_factory.mktemp("cycles") / "udds_200s.csv"
    pd.DataFrame({"time_s": short_udds.time_s, "speed_mps": short_udds.speed_mps}).to_csv(path, index=False)
    return path


def _study(cycle, energies=ENERGIES, **kw):
    return run_sweep("ecocar_phev", {"battery.energy_J": energies, "genset.power_max_W": GENSETS}, [cycle], **kw)


def _first(table, n):
    """The first ``n`` rows of a study's table (the factorial's order), indexed from 0."""
    return table.iloc[:n].reset_index(drop=True)


def _stable(table):
    return table.drop(columns=volatile_columns(table))


@pytest.fixture(scope="module")
def reference(short_udds_csv):
    """The study run once, without a stop, in this process."""
    return _study(str(short_udds_csv), workers=1)


def test_rows_are_the_direct_solves_and_failures_are_recorded(reference, short_udds_csv):
    table = reference.table
    assert reference.cases == 9 and reference.ran == 9 and reference.failed == 3 and not reference.lost
    assert table[["battery.energy_J", "genset.power_max_W"]].values.tolist() == [
        [e, g] for e in ENERGIES for g in GENSETS]  # the factorial's order
    failed = table[~table["success"]]
    assert (failed["genset.power_max_W"] == 5e3).all() and len(failed) == 3
    assert (failed["status"] == "InfeasibleProblemError").all()
    assert failed["error"].str.contains("cannot deliver the power request").all() and failed["fuel_g"].isna().all()
    solved = table[table["success"]]
    assert (solved["status"] == "Solve_Succeeded").all() and solved["error"].isna().all()
    for row in solved.to_dict("records"):
        p = hevoc.load_problem("ecocar_phev", cycle=str(short_udds_csv), mode="cs",
                               params={"battery.energy_J": row["battery.energy_J"],
                                       "genset.power_max_W": row["genset.power_max_W"]})
        sol = hevoc.solve(p)
        # the same NLP solved by the same Ipopt: the same numbers
        assert row["fuel_g"] == pytest.approx(sol.fuel_g, rel=1e-12)
        assert row["lambda0_g"] == pytest.approx(sol.lambda0_g, rel=1e-9)
        assert row["iterations"] == sol.iterations and row["n_steps"] == 200
    assert (solved["zeta_final"] - 0.35).abs().max() < 1e-8
    assert (solved["cycle"] == "udds_200s").all() and (table["hevoc_version"] == hevoc.__version__).all()
    assert (table["wall_s"] > 0).all() and (table["cpu_s"] > 0).all() and table["host"].nunique() == 1


def test_a_solver_that_stops_is_a_failed_row_with_its_last_iterate(short_udds):
    # one iteration: from the PMP start (the barrier parameter by the probing oracle) these cases
    # converge in two
    r = run_sweep("ecocar_phev", {"genset.power_max_W": [20e3, 95e3]}, [short_udds], workers=1,
                  options={"collocation": {"max_iter": 1}})
    assert r.failed == 2 and (r.table["status"] == "Maximum_Iterations_Exceeded").all()
    assert r.table["error"].str.contains("did not converge").all() and r.table["iterations"].eq(1).all()


class _Interrupted(SerialRunner):
    """This process's runner, Ctrl-C after ``after`` cases."""

    def __init__(self, after):
        self.after = after

    def run(self, fn, cases):
        for i, item in enumerate(super().run(fn, cases)):
            if i == self.after:
                raise KeyboardInterrupt
            yield item


def test_interrupted_at_half_way_then_resumed_is_the_same_table(tmp_path, reference, short_udds_csv):
    store = tmp_path / "study.parquet"
    with pytest.raises(KeyboardInterrupt):
        _study(str(short_udds_csv), store=store, chunk_size=2, runner=_Interrupted(after=5))
    assert len(read_store(store)) == 5  # what finished before the interrupt was kept, in three chunks
    again = _study(str(short_udds_csv), store=store, chunk_size=2, workers=1)
    assert (again.ran, again.skipped) == (4, 5)
    pd.testing.assert_frame_equal(_stable(again.table), _stable(reference.table))
    whole = read_store(store)
    assert whole["key"].is_monotonic_increasing
    pd.testing.assert_frame_equal(_stable(whole), _stable(reference.table.sort_values("key").reset_index(drop=True)))
    assert _study(str(short_udds_csv), store=store, workers=1).ran == 0


def test_killed_at_half_way_then_resumed_is_the_same_table(tmp_path, reference, short_udds_csv):
    store = tmp_path / "killed.parquet"
    cmd = [sys.executable, "-m", "hevoc", "sweep", "ecocar_phev", "--set", "battery.energy_J=10e6:20e6:3",
           "--set", "genset.power_max_W=5e3,20e3,95e3", "--cycle", str(short_udds_csv), "--workers", "1",
           "--chunk-size", "1", "--out", str(store), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(list(store.glob("part-*.parquet"))) < 3 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL  # killed, not finished
    done = len(read_store(store))
    assert 3 <= done < 9
    again = _study(str(short_udds_csv), store=store, workers=1)
    assert again.ran == 9 - done
    pd.testing.assert_frame_equal(_stable(again.table), _stable(reference.table))


def _threads_of(table):
    """The worker threads _dies_once recorded, and the table without them."""
    threads = set(table["test.numba_threads"]) | set(table["test.kernel_threads"])
    return threads, table.drop(columns=["test.numba_threads", "test.kernel_threads"])


class _DyingPool(ProcessRunner):
    def run(self, fn, cases):
        return super().run(_dies_once, cases)


def test_the_local_pool_retries_a_worker_that_dies(tmp_path, monkeypatch, reference, short_udds_csv):
    monkeypatch.setenv("HEVOC_TEST_DIE_ONCE", str(tmp_path / "marker"))
    pool = _DyingPool(retries=1)  # the default: one process per usable core
    assert pool.workers == hevoc._threads.usable_threads()
    r = _study(str(short_udds_csv), store=tmp_path / "s", runner=pool)
    assert (tmp_path / "marker").exists() and not r.lost and r.ran == 9
    threads, table = _threads_of(r.table)
    assert threads == {1}  # one numba thread per worker process: two workers do not oversubscribe two cores
    pd.testing.assert_frame_equal(_stable(table), _stable(reference.table))
    # without retries, the cases the broken pool did not finish are lost: not stored, run by the next run
    (tmp_path / "marker").unlink()
    with pytest.warns(RuntimeWarning, match="could not be run"):
        lost = _study(str(short_udds_csv), ENERGIES[:1], store=tmp_path / "lost",
                      runner=_DyingPool(workers=1, retries=0))
    assert lost.lost and lost.ran + len(lost.lost) == 3 and len(read_store(tmp_path / "lost")) == lost.ran
    again = _study(str(short_udds_csv), ENERGIES[:1], store=tmp_path / "lost", workers=1)
    assert again.ran == len(lost.lost)
    mine = again.table.drop(columns=["test.numba_threads", "test.kernel_threads"], errors="ignore")
    pd.testing.assert_frame_equal(_stable(mine), _stable(_first(reference.table, 3)))


def test_dask_local_cluster_gives_the_same_table(tmp_path, monkeypatch, reference, short_udds_csv):
    """The same table as this process's and the local pool's (the test above)."""
    distributed = pytest.importorskip("distributed")
    local = reference
    monkeypatch.setenv("HEVOC_TEST_DIE_ONCE", str(tmp_path / "marker"))
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    with cluster, distributed.Client(cluster) as client:
        on_dask = _study(str(short_udds_csv), store=tmp_path / "dask.parquet", client=client)
        # a worker that dies: the scheduler reruns its task on a fresh worker
        died = _study(str(short_udds_csv), ENERGIES[:1], store=tmp_path / "died.parquet",
                      runner=_DyingDask(client=client, retries=1))
    assert on_dask.runner.startswith("Dask") and on_dask.ran == 9 and not on_dask.lost
    pd.testing.assert_frame_equal(_stable(on_dask.table), _stable(local.table))
    assert (tmp_path / "marker").exists() and not died.lost and died.ran == 3
    threads, table = _threads_of(died.table)
    assert threads == {1}  # one numba thread per worker process
    pd.testing.assert_frame_equal(_stable(table), _stable(_first(local.table, 3)))


class _DyingDask(DaskRunner):
    def run(self, fn, cases):
        return super().run(_dies_once, cases)


def test_trajectories(tmp_path, short_udds):
    store = tmp_path / "t.parquet"
    table = hevoc.sweep("ecocar_phev", {"genset.power_max_W": [5e3, 95e3]}, [short_udds], store=store, workers=1,
                        trajectories=True)
    ok = table[table["success"]].iloc[0]
    assert ok["trajectory"] == f"trajectories/{ok['key']}.parquet" and table["trajectory"].count() == 1
    direct = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=short_udds, params={"genset.power_max_W": 95e3}))
    pd.testing.assert_frame_equal(read_trajectory(store, ok["key"]), direct.table, check_exact=False, rtol=1e-10)
    with pytest.raises(hevoc.ParameterError, match="give store="):
        hevoc.sweep("ecocar_phev", cycles=[short_udds], trajectories=True, workers=1)


def test_command_line(tmp_path, capsys, short_udds_csv):
    out = tmp_path / "cli.parquet"
    args = ["sweep", "ecocar_phev", "--set", "genset.power_max_W=20e3,95e3", "--cycle", str(short_udds_csv),
            "--workers", "1", "--out", str(out)]
    assert main(args + ["--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["cases"], data["ran"], data["failed"], data["store"]) == (2, 2, 0, str(out))
    assert main(args + ["--set", "battery.energy_J=10e6:20e6:2"]) == 0
    text = capsys.readouterr().out
    assert "4 cases (4 solved now" in text and "0 failed" in text
    assert main(args + ["--set", "battery.energy_J=10e6:20e6:2", "--quiet"]) == 0  # all in the store
    assert capsys.readouterr().out == ""
    assert len(read_store(out)) == 6
    assert main(["sweep", "ecocar_phev", "--set", "genset.power_max_W", "--out", str(out)]) == 2
    assert "write NAME=VALUES" in capsys.readouterr().err
    assert main(["sweep", "ecocar_phev", "--set", "genset.power_max_W=5e3", "--cycle", str(short_udds_csv),
                 "--workers", "1", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "1 of 1 cases failed" in err
    assert main(["sweep", "ecocar_phev", "--set", "genset.power_max=5e3", "--out", str(out)]) == 2
    assert "did you mean 'genset.power_max_W'" in capsys.readouterr().err
    # method options as flags, each given to the methods of the study that take it
    both = tmp_path / "both.parquet"
    assert main(["sweep", "ecocar_phev", "--cycle", str(short_udds_csv), "--method", "dp", "--method", "collocation",
                 "--grid-soe", "101", "--transcription", "radau", "--workers", "1", "--out", str(both), "--quiet"]) == 0
    table = read_store(both).set_index("method")
    assert table.loc["dp", "options.grid_soe"] == 101 and table.loc["collocation", "options.transcription"] == "radau"
    # the NLP's optimum bounds any policy from below (both re-evaluated on the continuous model); DP on
    # 101 SOE points is within 0.1 % of it (measured 0.014 %: 142.408 g against 142.388 g)
    dp, nlp = table.loc["dp", "fuel_g"], table.loc["collocation", "fuel_g"]
    assert nlp - 1e-6 <= dp <= 1.001 * nlp
    assert main(["sweep", "ecocar_phev", "--grid-soe", "101", "--out", str(both)]) == 2
    assert "--grid-soe is an option of method dp" in capsys.readouterr().err


def test_sensitivities_per_case_match_the_sweeps_slope(short_udds):
    """Each collocation row holds the optimum's derivatives (the KKT system at its solution); the
    sweep's own central difference over the mass agrees (the cost is smooth in the mass: its
    curvature over 10 kg is ~1e-5 of the slope, the solves converged to Ipopt's 1e-10), and a method
    without them (DP) gets no values; a name that is no parameter is refused before anything runs."""
    masses = [1890.0, 1900.0, 1910.0]
    table = hevoc.sweep("ecocar_phev", params={"vehicle.mass_kg": masses}, cycles=[short_udds], modes=["cd"],
                        methods=["collocation", "dp"], sensitivities=["vehicle.mass_kg", "genset.m1_gpJ"], workers=1)
    col = table[table["method"] == "collocation"].set_index("vehicle.mass_kg")
    assert col["success"].all() and col["sensitivity_error"].isna().all()
    slope = (col.loc[1910.0, "cost_g"] - col.loc[1890.0, "cost_g"]) / 20.0
    assert col.loc[1900.0, "dcost_g/dvehicle.mass_kg"] == pytest.approx(slope, rel=1e-3)
    assert (col["dcost_g/dgenset.m1_gpJ"] > 0).all()  # a dearer kWh of fuel costs more
    dp = table[table["method"] == "dp"]
    assert dp["success"].all() and dp["dcost_g/dvehicle.mass_kg"].isna().all()
    # the sensitivities are part of the key: the same study without them is other cases
    plain = hevoc.sweep("ecocar_phev", params={"vehicle.mass_kg": masses}, cycles=[short_udds], modes=["cd"], workers=1)
    assert set(plain["key"]).isdisjoint(set(col["key"]))
    with pytest.raises(hevoc.UnknownKeyError, match=r"'vehicle.mas_kg' in sensitivities \(did you mean 'vehicle.mass_kg'"):
        hevoc.sweep("ecocar_phev", params={"vehicle.mass_kg": masses}, sensitivities=["vehicle.mas_kg"], workers=1)
