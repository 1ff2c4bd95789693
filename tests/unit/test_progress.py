"""Progress bars: drawn where someone watches (or when asked), silent in captured output and with --quiet."""

import pytest

import hevoc
from hevoc.cli import main
from hevoc.progress import progress, progress_enabled


def test_silent_when_captured_and_on_when_asked(capsys, monkeypatch):
    monkeypatch.delenv("HEVOC_PROGRESS", raising=False)
    assert not progress_enabled()  # pytest captures stderr: nobody watches
    with progress(5, "silent") as bar:
        bar.update(5)
    assert bar.n == 5 and capsys.readouterr().err == ""
    monkeypatch.setenv("HEVOC_PROGRESS", "1")
    assert progress_enabled()
    with hevoc.settings.override(progress=False):
        assert not progress_enabled()  # the setting wins over the environment
    bar = progress(4, "drawn", leave=True)
    bar.delay = 0  # the half-second delay is for short operations; draw now
    bar.update(4)
    bar.close()
    assert "drawn" in capsys.readouterr().err


def test_dp_draws_its_recursions_only_when_asked(capsys, monkeypatch):
    problem = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    monkeypatch.setenv("HEVOC_PROGRESS", "1")
    monkeypatch.setattr("hevoc.progress._DELAY_S", 0.0)
    hevoc.solve(problem, method="dp", grid_soe=41, grid_control=21)
    assert "DP backward" in capsys.readouterr().err
    hevoc.solve(problem, method="dp", grid_soe=41, grid_control=21, quiet=True)
    assert capsys.readouterr().err == ""


def test_cli_quiet_silences_bars(capsys, monkeypatch):
    monkeypatch.setenv("HEVOC_PROGRESS", "1")
    monkeypatch.setattr("hevoc.progress._DELAY_S", 0.0)
    assert main(["solve", "ecocar_phev", "--cycle", "us06", "--mode", "cs", "--method", "dp", "--grid-soe", "41",
                 "--grid-control", "21", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out == ""
    assert main(["solve", "ecocar_phev", "--cycle", "us06", "--mode", "cs", "--method", "dp", "--grid-soe", "41",
                 "--grid-control", "21", "--json"]) == 0
    captured = capsys.readouterr()
    assert "DP backward" in captured.err and captured.out.startswith("{")  # stdout stays one JSON object


def test_general_dp_draws_both_passes_only_when_asked(capsys, monkeypatch):
    from hevoc.ocp import from_problem

    ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(60), mode="cs"))
    monkeypatch.setenv("HEVOC_PROGRESS", "1")
    monkeypatch.setattr("hevoc.progress._DELAY_S", 0.0)
    small = dict(grid={"zeta": 41}, control_points=21, refine=1, backend="numpy")  # the bars, not the optimum
    hevoc.solve(ocp, method="dp", **small)
    err = capsys.readouterr().err
    assert "DP backward" in err and "DP forward" in err and "/60 " in err  # a bar over the 60 steps, each pass
    hevoc.solve(ocp, method="dp", quiet=True, **small)
    assert capsys.readouterr().err == ""
