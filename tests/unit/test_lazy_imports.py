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
    # the one-state DP's separable path runs on C loops (hevoc.dp.loops): loading it loads no numba
    assert out == "hevoc.dp.solve False hevoc.sdp hevoc.mpc hevoc.ocp 9 True"


def test_unknown_attribute_is_an_attribute_error():
    out = _run("import hevoc\ntry:\n    hevoc.nothing_here\nexcept AttributeError as e:\n    print(e)")
    assert out == "module 'hevoc' has no attribute 'nothing_here'"


def test_import_hevoc_and_a_json_solve_leave_pandas_unloaded():
    out = _run("import sys, hevoc; print('pandas' in sys.modules)")
    assert out == "False"
    # the CLI's collocation solve with --json reads no table: neither pandas nor numba is loaded
    out = _run("import sys, io, contextlib, json\nfrom hevoc.cli import main\nbuf = io.StringIO()\n"
               "with contextlib.redirect_stdout(buf):\n    code = main(['solve', 'ecocar_phev', '--cycle', 'us06', "
               "'--mode', 'cs', '--json'])\nd = json.loads(buf.getvalue())\n"
               "print(code, d['status'], 'pandas' in sys.modules, 'numba' in sys.modules, 'hevoc.ocp.dp' in sys.modules)")
    assert out == "0 Solve_Succeeded False False False"


def test_hevoc_ocp_loads_its_methods_on_first_use():
    out = _run("import sys, hevoc.ocp as o; a = 'hevoc.ocp.dp' in sys.modules; f = o.solve_dp; "
               "from hevoc.ocp import solve_pmp, build_ocp_solution\n"
               "print(a, f.__module__, solve_pmp.__module__, build_ocp_solution.__module__)")
    assert out == "False hevoc.ocp.dp.solve hevoc.ocp.pmp.solve hevoc.ocp.solution"
