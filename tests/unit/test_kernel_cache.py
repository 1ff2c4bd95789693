"""The C-kernel cache heals (hevoc._ccompile): a truncated or altered library, a missing or damaged
record of its size and hash, a compile killed half-way: the next run rebuilds and gives the same
numbers. (A library is never corrupted after this process loaded it: that would crash the test
process itself; each case compiles into a fresh cache and damages it before the first load.)"""

import os
import subprocess
import sys
import textwrap
import time

import casadi as ca
import pytest

import hevoc
import hevoc._ccompile as cc

pytestmark = pytest.mark.skipif(cc._compiler() is None, reason="no C compiler on the PATH")


def _function(name):
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.vertcat(x[0] ** 3 - ca.sin(x[1]), ca.sqrt(x[0]) * x[1])])


def _prebuilt(tmp_path, name):
    """A cache in ``tmp_path`` holding the library of a new Function (built, not loaded)."""
    f = _function(name)
    with hevoc.settings.override(cache_dir=str(tmp_path), compile_kernels=True):
        code, key = cc._source([f], cc._compiler())
        lib = cc.library_path(key, "t")
        assert cc._build(code, cc._compiler(), lib) is None
    return f, lib


def _load(tmp_path, f):
    with hevoc.settings.override(cache_dir=str(tmp_path), compile_kernels=True):
        (g,), how = cc.compile_functions([f], "t")
    return g, how


def _same_numbers(f, g):
    for x in ([2.0, 0.5], [0.3, -1.7]):
        assert [float(v) for v in ca.vertsplit(g(x))] == pytest.approx([float(v) for v in ca.vertsplit(f(x))], rel=1e-14)


def _flip(path, at):
    data = bytearray(path.read_bytes())
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["truncated", "flipped", "no_record", "bad_record", "binary_record"])
def test_a_damaged_library_is_rebuilt(tmp_path, damage):
    f, lib = _prebuilt(tmp_path, f"hevoc_test_heal_{damage}")
    record = cc._sidecar(lib)
    good = record.read_text()
    if damage == "truncated":
        with open(lib, "r+b") as fh:
            fh.truncate(lib.stat().st_size // 3)
    elif damage == "flipped":
        _flip(lib, lib.stat().st_size // 2)
    elif damage == "no_record":
        record.unlink()  # a library of an older hevoc, or one whose record is still being written
    elif damage == "bad_record":
        record.write_text("12 deadbeef\n")
    else:
        record.write_bytes(b"\xff\xfe\x00garbage")
    assert not cc._verified(lib)
    g, how = _load(tmp_path, f)
    assert how == "compiled"
    _same_numbers(f, g)
    assert cc._verified(lib) and record.read_text().split()[0] == str(lib.stat().st_size)
    if damage in ("truncated", "flipped"):
        assert record.read_text() == good  # the same library again
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([lib.name, record.name])


def test_a_killed_compile_leaves_nothing_for_good(tmp_path):
    """A build folder older than an hour whose lock nobody holds (a killed compile) is removed at the
    next build; one in use (locked), or recent, is kept; so are tempfile folders of other tools."""
    import fcntl

    stale = tmp_path / ".build-killed"
    stale.mkdir()
    (stale / "k.c").write_text("int x;")
    busy = tmp_path / ".build-busy"
    busy.mkdir()
    recent = tmp_path / ".build-recent"
    recent.mkdir()
    legacy = tmp_path / "tmpab12cd"  # the build folder of an older hevoc (tempfile's name)
    legacy.mkdir()
    (legacy / "k.c").write_text("int x;")
    other = tmp_path / "tmpzz"  # not ours: kept
    other.mkdir()
    (other / "notes.txt").write_text("x")
    old = time.time() - 2 * cc.STALE_BUILD_S
    for p in (stale, busy, legacy, other):
        os.utime(p, (old, old))
    with open(busy / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _, lib = _prebuilt(tmp_path, "hevoc_test_stale")
        with hevoc.settings.override(cache_dir=str(tmp_path)):
            removed = cc._clean_stale_builds(tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert ".build-killed" not in names and "tmpab12cd" not in names
    assert {".build-busy", ".build-recent", "tmpzz", lib.name} <= set(names)
    assert removed == [] or all(p.name in (".build-killed", "tmpab12cd") for p in removed)


def test_a_truncated_cache_does_not_break_the_next_run(tmp_path):
    """End to end, in fresh processes: compile, truncate the library in the cache, run again: the
    next run works and prints the same numbers (before: a bus error on every run)."""
    script = textwrap.dedent("""
        import casadi as ca
        from hevoc._ccompile import compile_functions
        x = ca.SX.sym("x")
        f = ca.Function("hevoc_test_e2e_truncated", [x], [ca.exp(x) / (1 + x**2)])
        (g,), how = compile_functions([f], "e2e")
        print(how, repr(float(g(0.7))))
    """)
    env = dict(os.environ, HEVOC_CACHE_DIR=str(tmp_path), PYTHONPATH=os.pathsep.join(sys.path))
    env.pop("HEVOC_COMPILE", None)

    def run():
        r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
        assert r.returncode == 0, r.stderr
        return r.stdout

    first = run()
    assert first.startswith("compiled")
    (lib,) = tmp_path.glob("e2e_*.so")
    with open(lib, "r+b") as fh:
        fh.truncate(100)
    assert run() == first
    assert lib.stat().st_size > 100
