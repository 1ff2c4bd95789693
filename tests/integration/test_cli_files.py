"""The command line's files after real solves: ``compare --out DIR`` swapped in whole with a
manifest (no file of an earlier run left, an interrupted run leaves the previous result),
``solve --out/--plot`` written atomically, a real Ctrl-C from outside (one line, exit 130)."""

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

import hevoc
import hevoc.cli as cli
from hevoc.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PROBLEM = os.path.join(ROOT, "problems", "ecocar_phev.toml")


@pytest.fixture(scope="module")
def short_cycles(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cycles")
    paths = []
    for name, n in (("us06", 60), ("udds", 40)):
        path = folder / f"{name}_{n}.csv"
        hevoc.cycles.load(name).head(n).to_frame().to_csv(path, index=False)
        paths.append(path)
    return paths


def test_compare_out_is_swapped_in_whole_with_a_manifest(tmp_path, short_cycles, capsys):
    a, b = short_cycles
    out = tmp_path / "cmp"
    out.mkdir()  # the folder of an earlier run with more methods, on another cycle
    for name in ("comparison.csv", "solution_pmp.csv", "ecms_sweep.csv", "costate_report.md"):
        (out / name).write_text("of an earlier run\n")
    assert main(["compare", PROBLEM, "--cycle", str(b), "--mode", "cs", "--methods", "dp", "--out", str(out),
                 "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["files"]["manifest"] == str(out / "manifest.json")
    assert all(os.path.dirname(p) == str(out) for p in first["files"].values())  # the final folder, not the stage
    assert set(os.listdir(out)) == {"comparison.csv", "comparison.md", "comparison.png", "manifest.json",
                                    "solution_dp.csv"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["written_by"] == "hevoc" and manifest["hevoc_version"] == hevoc.__version__
    assert manifest["inputs"]["cycles"][0]["path"] == str(b) and len(manifest["inputs"]["cycles"][0]["sha256"]) == 64
    assert manifest["inputs"]["problem"]["path"] == PROBLEM
    assert manifest["options"] == {"mode": "cs", "methods": ["dp"], "cap_power": False, "ecms_factors": None}
    assert {f["name"] for f in manifest["files"]} == set(os.listdir(out)) - {"manifest.json"}
    assert len(pd.read_csv(out / "solution_dp.csv")) == 41  # the 40-step cycle's nodes
    assert sorted(os.listdir(tmp_path)) == ["cmp"]


def test_an_interrupted_compare_keeps_the_previous_result(tmp_path, short_cycles, capsys, monkeypatch):
    a, b = short_cycles
    out = tmp_path / "cmp"
    assert main(["compare", PROBLEM, "--cycle", str(a), "--mode", "cs", "--methods", "dp", "--out", str(out),
                 "--quiet"]) == 0
    before = {name: (out / name).read_bytes() for name in os.listdir(out)}
    import importlib

    compare_module = importlib.import_module("hevoc.compare")  # (hevoc.compare is also the function)

    def interrupted(fig, path, dpi, plt):  # Ctrl-C while the figure is written
        plt.close(fig)
        raise KeyboardInterrupt

    monkeypatch.setattr(compare_module, "_save_figure", interrupted)
    assert main(["compare", PROBLEM, "--cycle", str(b), "--mode", "cs", "--methods", "dp", "--out", str(out),
                 "--quiet"]) == 130
    assert capsys.readouterr().err == "hevoc: interrupted\n"
    assert {name: (out / name).read_bytes() for name in os.listdir(out)} == before
    assert sorted(os.listdir(tmp_path)) == ["cmp"]


def test_solve_out_and_plot_are_written_whole(tmp_path, short_cycles, monkeypatch):
    a, _ = short_cycles
    out, svg = tmp_path / "t.csv", tmp_path / "f.svg"
    out.write_text("an earlier table\n")
    assert main(["solve", PROBLEM, "--cycle", str(a), "--mode", "cs", "--out", str(out), "--plot", str(svg),
                 "--quiet"]) == 0
    assert len(pd.read_csv(out)) == 61 and svg.read_text().lstrip().startswith("<?xml")
    first = out.read_bytes()

    def fails(*a, **k):  # the figure cannot be written (a full disk, say): the table is untouched
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli._atomic.os, "fsync", fails)
    with pytest.raises(OSError):
        sol = hevoc.solve(hevoc.load_problem(PROBLEM, cycle=str(a), mode="cs"))
        sol.to_csv(out)
    assert out.read_bytes() == first and sorted(os.listdir(tmp_path)) == ["f.svg", "t.csv"]


def _terminal_sigint():
    """In the child before it runs Python: SIGINT's default disposition, as in a terminal (a test run
    started in the background by a non-interactive shell passes SIGINT on ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_from_outside_is_one_line_and_exit_130():
    """A real SIGINT to ``python -m hevoc`` during a long solve: one line on stderr, exit 130, no
    traceback. The solve (eight cycles, Radau) takes well over ten seconds; the signal is sent
    during the solve (retried later on a slow machine; the import is the next test's case)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path), MPLBACKEND="Agg")
    cycles = ["udds", "hwfet", "us06", "udds"] * 2
    for delay in (2.5, 6.0, 12.0, 25.0):
        proc = subprocess.Popen([sys.executable, "-m", "hevoc", "solve", PROBLEM, *sum((["--cycle", c] for c in cycles), []),
                                 "--mode", "cd", "--transcription", "radau", "--quiet"],
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, preexec_fn=_terminal_sigint)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        # the modules had loaded: no traceback of the package's own import (runpy importing hevoc before
        # hevoc.__main__ runs; on a loaded machine that takes more than twelve seconds)
        if "importlib._bootstrap" not in err and "<frozen runpy>" not in err:
            break
    assert proc.returncode == 130, err
    assert err == "hevoc: interrupted\n" and out == ""


@pytest.mark.skipif(not pathlib.Path("/proc/self/maps").exists(), reason="needs /proc to see the import's progress")
def test_ctrl_c_while_the_package_imports_is_one_line_and_exit_130():
    """SIGINT as soon as CasADi's library is mapped: hevoc's own modules are still importing (or
    the command has just started): one line, exit 130, no traceback of the import."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path), MPLBACKEND="Agg")
    proc = subprocess.Popen([sys.executable, "-m", "hevoc", "solve", PROBLEM, "--cycle", "udds", "--mode", "cs", "--quiet"],
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_terminal_sigint)
    maps = pathlib.Path(f"/proc/{proc.pid}/maps")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if "casadi" in maps.read_text():
                break
        except OSError:
            pass
        time.sleep(0.002)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err == "hevoc: interrupted\n" and out == ""


@pytest.fixture
def full_disk(tmp_path):
    """A 64 kB file system (tmpfs) holding an old table and a filler, with one page left: where the
    machine allows mounting one (root with the capability); else the test is skipped (the patched
    write of tests/unit/test_atomic.py covers the same path)."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("no mount command")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k,mode=0700", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small file system here: {r.stderr.strip()[:100]}")
    try:
        (mnt / "t.csv").write_text("an earlier table\n")
        (mnt / "filler").write_bytes(b"x" * (14 * 4096))
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_disk_leaves_the_previous_table(full_disk, short_cycles, capsys):
    a, _ = short_cycles
    out = full_disk / "t.csv"
    rc = main(["solve", PROBLEM, "--cycle", str(a), "--mode", "cs", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("hevoc: error: --out") and "No space left on device" in err, err
    assert len(err.strip().splitlines()) == 1
    assert out.read_text() == "an earlier table\n"
    assert sorted(os.listdir(full_disk)) == ["filler", "t.csv"]  # no temporary file left
