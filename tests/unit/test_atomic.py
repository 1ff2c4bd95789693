"""Atomic writing (hevoc._atomic): a file or a folder is the old one or the new one, never a mix;
a kill, a full disk or an error while writing leaves the old one."""

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from hevoc import _atomic
from hevoc.errors import ParameterError


def test_write_file_replaces_whole_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("old")
    os.chmod(path, 0o640)
    _atomic.write_text(path, "new content")
    assert path.read_text() == "new content"
    assert os.stat(path).st_mode & 0o777 == 0o640  # the old file's permissions are kept
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_an_error_while_writing_keeps_the_old_file(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with _atomic.write_file(path, "w") as fh:
            fh.write("half of the new")
            raise RuntimeError("boom")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_a_full_disk_keeps_the_old_file(tmp_path, monkeypatch):
    """A disk that fills up (a patched fsync raising ENOSPC: the machine has no small file system
    to fill) while the new table is written: the old table stays, no temporary file is left."""
    path = tmp_path / "t.csv"
    path.write_text("old")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        _atomic.write_text(path, "x" * 100_000)
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_a_killed_writer_leaves_the_old_file(tmp_path):
    """A process killed (SIGKILL) in the middle of writing: the destination is the old file."""
    path = tmp_path / "t.csv"
    path.write_text("old\n")
    script = textwrap.dedent(f"""
        import sys, time
        from hevoc import _atomic
        with _atomic.write_file({str(path)!r}, "w") as fh:
            fh.write("partial\\n")
            fh.flush()
            print("writing", flush=True)
            time.sleep(30)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    assert proc.stdout.readline().strip() == "writing"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert path.read_text() == "old\n"
    stale = [p for p in tmp_path.iterdir() if p.name != "t.csv"]
    assert len(stale) == 1 and stale[0].name.startswith(".t.csv.") and stale[0].name.endswith(".tmp")
    old = time.time() - 7200
    os.utime(stale[0], (old, old))
    assert _atomic.clean_stale(tmp_path, ".*.tmp") == stale  # cleaned once stale


def test_replace_folder_swaps_whole_with_a_manifest(tmp_path):
    out = tmp_path / "cmp"
    with _atomic.replace_folder(out, {"run": 1}) as stage:
        (stage / "comparison.csv").write_text("a")
        (stage / "solution_pmp.csv").write_text("b")
    with _atomic.replace_folder(out, {"run": 2}) as stage:
        assert stage != out and stage.parent == out.parent
        (stage / "comparison.csv").write_text("c")
        with _atomic.replace_folder(stage, {"nested": True}) as inner:  # a writer called inside: same folder
            assert inner == stage
            (inner / "comparison.md").write_text("d")
    assert sorted(p.name for p in out.iterdir()) == ["comparison.csv", "comparison.md", "manifest.json"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["written_by"] == "hevoc" and manifest["run"] == 2 and manifest["nested"] is True
    assert {f["name"] for f in manifest["files"]} == {"comparison.csv", "comparison.md"}
    assert all(len(f["sha256"]) == 64 for f in manifest["files"]) and "time" in manifest and "hevoc_version" in manifest
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp"]  # no staging folder left


def test_an_interrupted_folder_keeps_the_previous_result(tmp_path):
    out = tmp_path / "cmp"
    with _atomic.replace_folder(out) as stage:
        (stage / "comparison.csv").write_text("first")
    for exc in (RuntimeError("failed figure"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with _atomic.replace_folder(out) as stage:
                (stage / "comparison.csv").write_text("second, half written")
                raise exc
        assert (out / "comparison.csv").read_text() == "first"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp"]


def test_swap_without_renameat2(tmp_path, monkeypatch):
    monkeypatch.setattr(_atomic, "_exchange", lambda a, b: False)
    out = tmp_path / "cmp"
    for text in ("first", "second"):
        with _atomic.replace_folder(out) as stage:
            (stage / "comparison.csv").write_text(text)
    assert (out / "comparison.csv").read_text() == "second" and sorted(p.name for p in tmp_path.iterdir()) == ["cmp"]


def test_a_folder_of_other_files_is_never_replaced(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(ParameterError, match="holds 'thesis.tex', which hevoc did not write"):
        with _atomic.replace_folder(out):
            pass
    assert (out / "thesis.tex").read_text() == "precious"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ParameterError, match="is a file; give a folder"):
        _atomic.check_replaceable_folder(tmp_path / "file", "--out")
    with pytest.raises(ParameterError, match="does not exist"):
        _atomic.check_replaceable_folder(tmp_path / "no" / "where", "--out")
    with pytest.raises(ParameterError, match="holds an input"):
        _atomic.check_replaceable_folder(tmp_path, "--out", inputs=[tmp_path / "file"])


def test_check_writable_file(tmp_path, monkeypatch):
    src = tmp_path / "cycle.csv"
    src.write_text("time_s,speed_mps\n")
    with pytest.raises(ParameterError, match="is one of the inputs"):
        _atomic.check_writable_file(tmp_path / "." / "cycle.csv", "--out", inputs=[src])
    with pytest.raises(ParameterError, match="is a folder; give a file name"):
        _atomic.check_writable_file(tmp_path, "--out")
    with pytest.raises(ParameterError, match="the folder .* does not exist"):
        _atomic.check_writable_file(tmp_path / "missing" / "x.csv", "--out")
    with pytest.raises(ParameterError, match="the folder .* does not exist"):
        _atomic.check_writable_file(src / "x.csv", "--out")  # a file where the folder should be
    with pytest.raises(ParameterError, match=r"unknown file extension '.pgn'; valid: .png, .svg"):
        _atomic.check_writable_file(tmp_path / "f.pgn", "--plot", suffixes=[".png", ".svg"])
    monkeypatch.setattr(os, "access", lambda path, mode: False)  # (root may write anywhere: patched)
    with pytest.raises(ParameterError, match="is not writable"):
        _atomic.check_writable_file(tmp_path / "x.csv", "--out")
    assert _atomic.check_writable_file.__doc__
