"""numba's disk cache heals (hevoc._numba_cache): a truncated or altered index or data file, or
one numba wrote in its own format, is removed and the function recompiled, with the same numbers.

The in-process cases use a small kernel module written into a temporary folder (numba caches it
in that folder's ``__pycache__``), imported afresh for each "run"; the end-to-end case runs one
of hevoc's kernels (hevoc.ocp.dp.kernels) in fresh processes with ``NUMBA_CACHE_DIR``."""

import importlib.util
import itertools
import logging
import os
import pickle
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from hevoc import _numba_cache

KERNEL = textwrap.dedent("""
    import math
    from hevoc._numba_cache import njit

    @njit(cache=True)
    def kernel(n, x):
        total = 0.0
        for i in range(n):
            total += math.sin(x * i) / (1.0 + i)
        return total
""")
_count = itertools.count()


def _run(folder):
    """Import the kernel module of ``folder`` as a new module and call it: (value, cache hits)."""
    spec = importlib.util.spec_from_file_location(f"_hevoc_test_kernel_{next(_count)}", folder / "kern.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    value = mod.kernel(1000, 0.37)
    return value, sum(mod.kernel.stats.cache_hits.values()), mod.kernel


def _files(folder):
    cache = folder / "__pycache__"
    return (sorted(cache.glob("kern.kernel-*.hevoc.nbi")), sorted(cache.glob("kern.kernel-*.hevoc.*.nbc")))


@pytest.fixture
def kernel_folder(tmp_path):
    (tmp_path / "kern.py").write_text(KERNEL)
    value, hits, disp = _run(tmp_path)
    assert hits == 0 and type(disp._cache).__name__ == "HealingCache"
    index, data = _files(tmp_path)
    assert len(index) == 1 and len(data) == 1
    value2, hits2, _ = _run(tmp_path)
    assert hits2 == 1 and value2 == value  # loaded from the cache
    return tmp_path, value


def _truncate(path, size=None):
    with open(path, "r+b") as fh:
        fh.truncate(path.stat().st_size // 2 if size is None else size)


def _flip(path, at):
    data = bytearray(path.read_bytes())
    data[at] ^= 0x5A
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["truncated_data", "flipped_data", "truncated_index", "flipped_index",
                                    "empty_index", "numba_format_data", "foreign_pickle_data"])
def test_a_damaged_cache_file_is_removed_and_recompiled(kernel_folder, damage, caplog):
    folder, value = kernel_folder
    (index,), (data,) = _files(folder)
    if damage == "truncated_data":
        _truncate(data)
    elif damage == "flipped_data":
        _flip(data, data.stat().st_size // 2)
    elif damage == "truncated_index":
        _truncate(index)
    elif damage == "flipped_index":
        _flip(index, index.stat().st_size - 5)
    elif damage == "empty_index":
        _truncate(index, 0)
    elif damage == "numba_format_data":  # a plain numba pickle, no header (e.g. from another tool)
        data.write_bytes(pickle.dumps(("not", "a", "library")))
    else:  # a valid header over a pickle that is not a compiled library: the rebuild fails
        data.write_bytes(_numba_cache._seal(pickle.dumps(("not", "a", "library"))))
    with caplog.at_level(logging.WARNING, logger="hevoc.cache"):
        again, hits, _ = _run(folder)
    assert again == value and hits == 0  # recompiled, the same number
    assert any("could not be loaded" in r.getMessage() and "recompiling" in r.getMessage() for r in caplog.records)
    third, hits, _ = _run(folder)
    assert third == value and hits == 1  # and saved afresh: the next run loads it


def test_a_killed_writers_temporary_file_is_cleaned(kernel_folder):
    folder, value = kernel_folder
    (index,), (data,) = _files(folder)
    stale = data.with_name(f".{data.name}.k1ll3d.tmp")  # what _atomic.write_file leaves when killed
    stale.write_bytes(b"half")
    recent = data.with_name(f".{data.name}.wr1t1ng.tmp")  # another process writing now
    recent.write_bytes(b"half")
    old = time.time() - 7200
    os.utime(stale, (old, old))
    _truncate(data)  # so that the next run saves
    assert _run(folder)[0] == value
    assert not stale.exists() and recent.exists()


def test_a_cache_that_cannot_be_written_is_not_an_error(kernel_folder, monkeypatch, caplog):
    folder, value = kernel_folder
    (index,), (data,) = _files(folder)
    _truncate(data)

    def refuse(*a, **k):
        raise PermissionError("read-only cache")

    monkeypatch.setattr(_numba_cache._CheckedCacheFile, "_save_data", refuse)
    with caplog.at_level(logging.WARNING, logger="hevoc.cache"):
        again, hits, _ = _run(folder)
    assert again == value and any("not saved" in r.getMessage() for r in caplog.records)


def test_two_writers_of_one_function_keep_their_own_data_files(tmp_path, monkeypatch):
    """Two processes compiling two signatures of one function at once (test workers on a cold
    cache), neither seeing the other's index entry: each overload's library goes to a file of its
    own, written before an index names it, so whichever index survives points to its own library
    (numba's numbering gave both file 1: an index could name the other's library)."""
    File = _numba_cache._CheckedCacheFile
    a, b = (File(str(tmp_path), "kern.kernel-5.py311", "stamp") for _ in range(2))
    save_index = File._save_index

    def checked_save_index(self, overloads):
        for name in overloads.values():  # a reader that finds the entry finds the library
            assert (tmp_path / name).exists(), name
        save_index(self, overloads)

    monkeypatch.setattr(File, "_save_index", checked_save_index)
    monkeypatch.setattr(File, "_load_index", lambda self: {})  # both read the index before either wrote
    a.save(("float64",), {"library": "a"})
    b.save(("int64",), {"library": "b"})
    monkeypatch.undo()
    assert len(list(tmp_path.glob("kern.kernel-5.py311.hevoc.*.nbc"))) == 2
    fresh = File(str(tmp_path), "kern.kernel-5.py311", "stamp")
    assert fresh.load(("int64",)) == {"library": "b"}  # the index that survived names its own library
    assert fresh.load(("float64",)) is None  # the lost entry: compiled and saved again by the next process
    fresh.save(("float64",), {"library": "a"})
    assert fresh.load(("float64",)) == {"library": "a"} and fresh.load(("int64",)) == {"library": "b"}


def test_njit_passes_through_without_cache():
    def f(x):
        return x + 1

    plain = _numba_cache.njit(f)
    assert plain(1) == 2 and type(plain._cache).__name__ == "NullCache"
    with_sig = _numba_cache.njit("float64(float64)", cache=True)(lambda x: 2 * x)
    assert with_sig(2.0) == 4.0 and type(with_sig._cache).__name__ == "HealingCache"


def test_a_truncated_kernel_cache_does_not_break_the_next_dp_run(tmp_path):
    """End to end, in fresh processes with NUMBA_CACHE_DIR: a kernel of the general DP is cached,
    its data file truncated; the next run works, says so in one line, and gives the same numbers
    (before: an UnpicklingError on every run)."""
    script = textwrap.dedent("""
        import numpy as np
        from hevoc.ocp.dp import kernels as k
        a = np.linspace(0.0, 1.0, 11)
        print(k._locate(a, 10.0, 0.37), k._locate(a, 0.0, 0.73), sum(k._locate.stats.cache_hits.values()))
    """)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), PYTHONPATH=os.pathsep.join(sys.path))

    def run():
        r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
        assert r.returncode == 0, r.stderr
        return r.stdout.rsplit(" ", 1), r.stderr

    (first, hits), _ = run()
    assert hits.strip() == "0"
    (data,) = tmp_path.rglob("kernels._locate-*.hevoc.*.nbc")
    _truncate(data, 40)
    (second, hits), err = run()
    assert second == first and hits.strip() == "0"
    assert "numba cache of _locate could not be loaded" in err and len(err.strip().splitlines()) == 1


FACTORY = textwrap.dedent("""
    from hevoc._numba_cache import njit

    def make(f, scale):
        @njit(cache=True)
        def total(n):
            s = 0.0
            for i in range(n):
                s += f(i * 0.5)[0] * scale
            return s
        return total
""")


def _closure_run(folder, *runs):
    """A fresh process makes, for each ``(expr, scale)`` of ``runs`` in turn, the factory's closure
    over a scalar function compiled from the CasADi expression ``expr`` of ``x``
    (hevoc.numeric.compiled_scalar) and runs it: ``[(value, cache hits), ...]`` and what the
    hevoc.cache logger said in that process."""
    code = textwrap.dedent(f"""
        import logging, sys
        sys.path.insert(0, {str(folder)!r})
        logging.basicConfig(level=logging.WARNING, stream=sys.stdout, format="LOG %(message)s")
        import casadi as ca
        from hevoc.numeric import compiled_scalar
        import fact
        x = ca.SX.sym("x")
        for expr, scale in {[(e, float(k)) for e, k in runs]!r}:
            kern = fact.make(compiled_scalar(ca.Function("g", [x], [eval(expr)])), scale)
            print("RUN", repr(kern(50)), sum(kern.stats.cache_hits.values()))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    results = [(float(v), int(h)) for _, v, h in (ln.split() for ln in out if ln.startswith("RUN "))]
    assert len(results) == len(runs), out
    return results, [ln for ln in out if ln.startswith("LOG")]


def test_a_factorys_closure_is_found_again_by_what_it_captures(tmp_path):
    """In fresh processes, as a researcher's second run (three processes: each starts numba and
    CasADi, ~1.5 s of CPU): the first compiles one model's closure; the second compiles another
    captured function's first (so each of the two compiled its first closure: both get the same
    count in numba's symbol names), then loads the first model's (the same model: loaded, not
    compiled) and compiles another captured constant's (its own entry); the third loads the two
    first from the disk cache, and each must run its own model, not the first one loaded (this
    was test_two_models_kernels_compiled_apart_run_their_own_code_in_one_process, with three
    processes of its own)."""
    (tmp_path / "fact.py").write_text(FACTORY)
    cube = "x**3 - ca.sin(x)"
    [(v1, hits1)], log1 = _closure_run(tmp_path, (cube, 2.0))
    [(v3, hits3), (v2, hits2), (v4, hits4)], log2 = _closure_run(tmp_path, ("x**2", 2.0), (cube, 2.0), (cube, 3.0))
    ref = [sum(f(i * 0.5) for i in range(50)) for f in (lambda x: 2.0 * (x**3 - np.sin(x)), lambda x: 2.0 * x**2,
                                                        lambda x: 3.0 * (x**3 - np.sin(x)))]
    assert (hits1, hits3, hits2, hits4) == (0, 0, 1, 0) and log1 == log2 == []
    assert v1 == v2 and v1 == pytest.approx(ref[0], rel=1e-12)
    assert v3 == pytest.approx(ref[1], rel=1e-12) and v4 == pytest.approx(ref[2], rel=1e-12)
    # both compiled apart as their process's first closure, loaded in one process: each its own code
    assert _closure_run(tmp_path, (cube, 2.0), ("x**2", 2.0))[0] == [(v1, 1), (v3, 1)]


def test_a_closure_loads_in_the_process_that_made_it_after_a_collection(tmp_path, caplog):
    # numba keeps the environments of compiled functions weakly: once collected, a kernel loaded
    # from the cache rebuilds its own from its module (which must be importable, as hevoc's are)
    import gc

    import casadi as ca

    from hevoc.numeric import compiled_scalar

    (tmp_path / "fact.py").write_text(FACTORY)
    values = []
    for run in range(2):
        name = "_hevoc_test_factory"  # the same module, imported afresh (a kernel module in a new process)
        spec = importlib.util.spec_from_file_location(name, tmp_path / "fact.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod  # as an imported module is (numba rebuilds a kernel's environment from it)
        spec.loader.exec_module(mod)
        x = ca.SX.sym("x")
        kern = mod.make(compiled_scalar(ca.Function("g", [x], [x**2 + 3.0 * x + float(run == 5)])), 1.5)
        values.append((kern(40), sum(kern.stats.cache_hits.values())))
        del kern, mod, sys.modules[name]
        gc.collect()
    assert values[0][0] == values[1][0] and [h for _, h in values] == [0, 1]
    assert not [r for r in caplog.records if r.name == "hevoc.cache"]


def test_fingerprint_is_by_value():
    import numpy as np

    fp = _numba_cache.fingerprint
    assert fp((1, 2.5, "a", np.arange(3.0))) == fp((1, 2.5, "a", np.arange(3.0)))
    assert fp((1, 2.5)) != fp((1, 2.25)) and fp(np.arange(3.0)) != fp(np.arange(3))
    assert fp((True,)) != fp((1,))
