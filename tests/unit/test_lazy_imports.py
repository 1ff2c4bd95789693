"""``import hevoc`` does not load numba or the methods' packages; they load on first use, and the
method packages stay reachable as ``hevoc.<name>`` without an import of their own."""

import subprocess
import sys


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()


def test_import_hevoc_leaves_numba_and_the_methods_unloaded():
    out = _run("import sys, hevoc; print(sorted(m for m in ('numba', 'hevoc.dp', 'hevoc.mpc', 'hevoc.sdp', "
               "'hevoc.pmp', 'hevoc.rules') if m in sys.modules))")
    assert out == "[]"


def test_method_packages_load_on_first_use():
    out = _run("import sys, hevoc; f = hevoc.METHODS['dp']; print(f.__module__, 'numba' in sys.modules, "
               "hevoc.sdp.__name__, hevoc.mpc.__name__, hevoc.ocp.__name__, len(hevoc.METHODS), "
               "list(hevoc.METHODS) == ['collocation', 'dp', 'pmp', 'ecms', 'iecms', 'aecms', 'rule', 'mpc', 'sdp'])")
    assert out == "hevoc.dp.solve True hevoc.sdp hevoc.mpc hevoc.ocp 9 True"


def test_unknown_attribute_is_an_attribute_error():
    out = _run("import hevoc\ntry:\n    hevoc.nothing_here\nexcept AttributeError as e:\n    print(e)")
    assert out == "module 'hevoc' has no attribute 'nothing_here'"
