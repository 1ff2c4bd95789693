"""The command line's outputs and exits: output paths refused before any solving (one line, exit 2),
files written atomically, Ctrl-C (one line, exit 130), a closed standard output (exit 141)."""

import os
import signal
import subprocess
import sys

import pytest

import hevoc.cli as cli
from hevoc.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PROBLEM = os.path.join(ROOT, "problems", "ecocar_phev.toml")


@pytest.fixture
def no_solving(monkeypatch):
    """Fail the test if anything is solved or even loaded: the refusals come first."""
    def refuse(*a, **k):
        raise AssertionError("solved before the output was checked")

    monkeypatch.setattr(cli, "solve", refuse)
    monkeypatch.setattr(cli, "load_problem", refuse)


def _one_line_error(capsys, *fragments):
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("hevoc: error: "), err
    for f in fragments:
        assert f in err, err
    return err


@pytest.fixture
def cycle_csv(tmp_path):
    path = tmp_path / "short.csv"
    path.write_text("time_s,speed_mps\n0,0\n1,1\n2,2\n3,1\n4,0\n")
    return path


@pytest.mark.parametrize("case", ["missing_parent", "parent_is_a_file", "a_folder", "the_toml", "the_cycle",
                                  "unwritable_parent"])
def test_bad_out_is_refused_before_solving(case, tmp_path, cycle_csv, capsys, no_solving, monkeypatch):
    (tmp_path / "afile").write_text("x")
    out, fragment = {
        "missing_parent": (tmp_path / "no" / "x.csv", "does not exist"),
        "parent_is_a_file": (tmp_path / "afile" / "x.csv", "does not exist"),
        "a_folder": (tmp_path, "is a folder; give a file name"),
        "the_toml": (PROBLEM, "is one of the inputs"),
        "the_cycle": (cycle_csv, "is one of the inputs"),
        "unwritable_parent": (tmp_path / "x.csv", "is not writable"),
    }[case]
    if case == "unwritable_parent":
        monkeypatch.setattr(os, "access", lambda p, mode: False)  # the tests may run as root
    before = cycle_csv.read_text()
    rc = main(["solve", PROBLEM, "--cycle", str(cycle_csv), "--mode", "cs", "--out", str(out)])
    assert rc == 2
    _one_line_error(capsys, "--out", fragment)
    assert cycle_csv.read_text() == before


@pytest.mark.parametrize("plot, fragment", [("fig.pgn", "unknown file extension '.pgn'"), ("fig", "unknown file extension"),
                                            ("no/fig.png", "does not exist"), ("same", "name the same file")])
def test_bad_plot_is_refused_before_solving(plot, fragment, tmp_path, capsys, no_solving):
    out = tmp_path / "t.csv"
    plot = out if plot == "same" else tmp_path / plot
    rc = main(["solve", PROBLEM, "--cycle", "udds", "--mode", "cs", "--out", str(out), "--plot", str(plot)])
    assert rc == 2
    _one_line_error(capsys, fragment)


@pytest.mark.parametrize("case", ["a_file", "foreign_folder", "holds_the_cycle", "working_folder", "missing_parent"])
def test_bad_compare_out_is_refused_before_solving(case, tmp_path, cycle_csv, capsys, no_solving, monkeypatch):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    out, fragment = {"a_file": (cycle_csv, "is a file"),
                     "foreign_folder": (foreign, "holds 'thesis.tex', which hevoc did not write"),
                     "holds_the_cycle": (tmp_path, "holds"),
                     "working_folder": (tmp_path / "mine", "the working folder"),
                     "missing_parent": (tmp_path / "a" / "b", "does not exist")}[case]
    if case == "working_folder":
        monkeypatch.chdir(foreign)
    rc = main(["compare", PROBLEM, "--cycle", str(cycle_csv), "--mode", "cs", "--methods", "dp", "--out", str(out)])
    assert rc == 2
    _one_line_error(capsys, "--out", fragment)
    assert (foreign / "thesis.tex").read_text() == "precious"


def test_a_bad_problem_file_is_one_line_and_exit_2(tmp_path, capsys):
    folder = tmp_path / "x.toml"
    folder.mkdir()
    binary = tmp_path / "latin1.toml"
    binary.write_bytes(open(PROBLEM, "rb").read().replace(b"E85", b"\xc9thanol 85"))
    typed = tmp_path / "typed.toml"
    typed.write_text(open(PROBLEM).read().replace("mass_kg = 1900.0", 'mass_kg = "1900 kg"'))
    for path, fragment in ((folder, "is a folder"), (binary, "not UTF-8 text"), (tmp_path / "none.toml", "not found"),
                           (typed, '[vehicle] mass_kg = "1900 kg": a string, not a number')):
        rc = main(["solve", str(path), "--cycle", "udds", "--mode", "cs"])
        assert rc == 2
        _one_line_error(capsys, fragment)


@pytest.fixture
def interactive_sigint():
    """SIGINT as a terminal gives it (Python's KeyboardInterrupt handler), whatever the test run
    inherited: a run started in the background by a non-interactive shell ignores SIGINT, and the
    CLI then rightly leaves it ignored."""
    saved = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, saved)


def test_ctrl_c_is_one_line_and_exit_130(capsys, monkeypatch, interactive_sigint):
    def interrupted(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)
        raise AssertionError("the interrupt should have been raised")

    monkeypatch.setattr(cli, "solve", interrupted)
    handler = signal.getsignal(signal.SIGINT)
    rc = main(["solve", PROBLEM, "--cycle", "us06", "--mode", "cs"])
    assert rc == 130 and capsys.readouterr().err == "hevoc: interrupted\n"
    assert signal.getsignal(signal.SIGINT) is handler  # restored


def test_ctrl_c_during_ipopt_is_not_a_solver_failure(capsys, monkeypatch, interactive_sigint):
    """CasADi turns Ctrl-C during Ipopt into a failed solve (NonIpopt_Exception_Thrown) with a
    warning: the command line still says "interrupted", in one line, and exits 130."""
    from hevoc.errors import SolverError

    def ipopt_interrupted(*a, **k):
        try:  # CasADi's check of the signals during Ipopt runs the Python handler
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        except KeyboardInterrupt:
            pass  # CasADi catches it, prints a warning, and Ipopt returns a failure
        print('CasADi - WARNING("KeyboardInterruptException")', file=sys.stderr)
        raise SolverError("Ipopt did not converge: status NonIpopt_Exception_Thrown")

    monkeypatch.setattr(cli, "solve", ipopt_interrupted)
    rc = main(["solve", PROBLEM, "--cycle", "us06", "--mode", "cs"])
    assert rc == 130 and capsys.readouterr().err == "hevoc: interrupted\n"


def _cli(*args, **kw):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path), MPLBACKEND="Agg")
    return subprocess.Popen([sys.executable, "-m", "hevoc", *args], env=env, stdin=subprocess.DEVNULL, **kw)


def test_a_closed_stdout_is_no_traceback():
    """``hevoc cycles --json | head -c 10``, with the reader gone before the output is written."""
    proc = _cli("cycles", "--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader went away
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141
    assert err == "", err


def test_json_into_head_is_no_traceback():
    head = subprocess.Popen(["head", "-c", "10"], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    proc = _cli("cycles", "--json", stdout=head.stdin, stderr=subprocess.PIPE)
    head.stdin.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) in (0, 141) and head.stdout.read() == b'[{"name": '
    assert "Traceback" not in err and err == "", err
