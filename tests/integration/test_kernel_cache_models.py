"""Two models' DP kernels compiled by separate processes and loaded from the disk cache into a
third run their own models: numba names a kernel's symbols by its function's name and a counter of
the compiling process, so two factories' kernels (the same name, the same count) shadowed each other
when loaded together (the V_oc(zeta) EcoCAR's DP after the truck's: 1273.73 g instead of 1200.43 g);
hevoc names each kernel and generated function by what it computes (_numba_cache.distinct_name)."""

import subprocess
import sys
import textwrap

import pytest

RUN = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    import hevoc
    from hevoc import cycles
    out = []
    for what in sys.argv[1:]:
        if what == "truck":
            p = hevoc.load_problem("refuse_truck", cycle=cycles.load("approach").head(240), mode="free")
            s = hevoc.solve(p, method="dp", grid_soe=101, grid_control=31)
        else:
            from conftest import voc_problem
            p = voc_problem(cycle="us06")
            s = hevoc.solve(p, method="dp", grid_soe=201, grid_control=61)
        out.append(f"{{what}}={{s.cost_g!r}}:{{s.diagnostics['arc_path']}}")
    print(" ".join(out))
""")


@pytest.mark.slow  # three processes each compiling or loading the tabulated path's kernels (~40 s of CPU)
def test_kernels_of_two_models_compiled_apart_run_their_own_models(tmp_path):
    from pathlib import Path

    env = {"NUMBA_CACHE_DIR": str(tmp_path / "numba"), "HEVOC_CACHE_DIR": str(tmp_path / "hevoc")}
    import os

    env = dict(os.environ, **env)
    code = RUN.format(tests=str(Path(__file__).resolve().parents[1]))

    def go(*what):
        out = subprocess.run([sys.executable, "-c", code, *what], capture_output=True, text=True, env=env,
                             check=True).stdout.split()
        return dict(item.split("=") for item in out)

    voc, truck = go("voc")["voc"], go("truck")["truck"]  # each compiled by its own process
    both = go("truck", "voc")  # both loaded from the cache into one process
    assert voc.endswith(":tabulated") and truck.endswith(":tabulated")
    assert both == {"truck": truck, "voc": voc}
