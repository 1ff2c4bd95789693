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


GRID_METHODS = textwrap.dedent("""
    import json, logging, sys
    logging.basicConfig(level=logging.WARNING, stream=sys.stdout, format="LOG %(message)s")
    import numpy as np
    from hevoc.ocp import Model, OCP, solve_dp, solve_pmp
    from hevoc.ocp.dp import split_backend
    from hevoc.ocp.pmp import kernels, tabulated
    out = {}
    for scale in map(float, sys.argv[1:]):
        m = Model("cache_probe", step="euler")
        z = m.state("zeta", unit="-", lower=0.0, upper=1.0)
        u = m.control("u", unit="-", lower=0.0, upper=1.0)
        m.dynamics(zeta=0.001 * (u - 0.5) * (1 + 0.1 * z))
        m.cost("fuel_rate_gps", scale * (1.2 - u) ** 2 * (1 + z), fuel=True)
        ocp = OCP(m, time_s=np.arange(6.0), initial={"zeta": 0.5})
        out[scale] = [solve_pmp(ocp, control_points=11, rollout="compiled").fuel_g,
                      solve_pmp(ocp, control_points=11, rollout="tabulated", refine_iterations=0).fuel_g,
                      solve_dp(ocp, grid={"zeta": 21}, control_points=11, backend="split", refine=1).fuel_g]
    kern = list(kernels._KERNELS.values()) + [d for k in tabulated._KERNELS.values() for d in k.values()]
    kern += [d for k in split_backend._KERNELS.values() for d in k.values() if d.stats.cache_misses or d.stats.cache_hits]
    gen = [f for f in kern[0].py_func.__closure__ and [c.cell_contents for c in kern[0].py_func.__closure__]
           if hasattr(f, "_cache") and type(f._cache).__name__ == "HealingCache"]
    print(json.dumps({"fuel": out, "hits": [sum(d.stats.cache_hits.values()) for d in kern],
                      "files": [d._cache._cache_file.files() for d in kern + gen]}))
""")


@pytest.mark.slow  # four processes, two of them compiling PMP's rollout (~25 s of CPU)
def test_grid_methods_kernels_heal_and_keep_to_their_model(tmp_path):
    """PMP's compiled and tabulated rollouts and the split DP's loops of a small model are kept on
    disk (their generated functions in HEVOC_CACHE_DIR, the kernels by what they capture): two models
    compiled by separate processes, the first one's files then damaged, both run in a third process:
    the damaged ones rebuilt with one log line each, the other loaded, each model its own numbers."""
    import json
    import os

    env = dict(os.environ, HEVOC_CACHE_DIR=str(tmp_path / "hevoc"))

    def go(*scales):
        r = subprocess.run([sys.executable, "-c", GRID_METHODS, *map(str, scales)], capture_output=True, text=True,
                           env=env, check=True)
        *log, last = r.stdout.splitlines()
        return json.loads(last), [ln for ln in log if ln.startswith("LOG")]

    one, _ = go(1.0)
    two, _ = go(3.0)
    n_kernels = len(one["hits"])
    assert n_kernels >= 4  # the compiled and tabulated rollouts, the split DP's loops that ran
    fuel_one, fuel_two = one["fuel"]["1.0"], two["fuel"]["3.0"]
    assert fuel_one == pytest.approx([0.3002100105] * 3, rel=1e-9)  # (1.2 - 1)^2 (1 + zeta) over 5 steps
    assert fuel_two == pytest.approx([3 * f for f in fuel_one], rel=1e-12)
    # every library of the first model's kernels (and of its generated functions, where compiled:
    # a kernel loaded from the cache does not load them), each function's cut in half
    damaged = [[f for f in files if f.endswith(".nbc")] for files in one["files"]]
    damaged = [libs for libs in damaged if libs]
    assert len(damaged) >= n_kernels
    for path in sum(damaged, []):
        with open(path, "r+b") as fh:
            fh.truncate(os.path.getsize(path) // 2)
    both, log = go(1.0, 3.0)
    assert both["fuel"] == {"1.0": fuel_one, "3.0": fuel_two}
    assert len(log) == len(damaged) and all("could not be loaded" in ln for ln in log)  # one line per function
    again, log = go(1.0)
    assert again["fuel"]["1.0"] == fuel_one and again["hits"] == [1] * n_kernels and log == []  # saved afresh
