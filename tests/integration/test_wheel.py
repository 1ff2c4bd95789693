"""The installed package carries its problems: build a wheel, install it into a fresh virtual
environment (only hevoc itself; its dependencies come from the test environment), and solve a
shipped problem from a folder that is not the repository."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import sysconfig
import textwrap

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_wheel_ships_the_problems_and_solves_from_another_folder(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "--disable-pip-version-check", "-w", str(wheels), str(ROOT)], check=True, timeout=300)
    (wheel,) = wheels.glob("hevoc-*.whl")
    env_dir = tmp_path / "fresh"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True, timeout=120)
    fresh_python = env_dir / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(fresh_python), "install", "-q", "--no-deps",
                    "--no-index", "--disable-pip-version-check", str(wheel)], check=True, timeout=300)
    # the dependencies (casadi, numpy, ...) of the test environment, appended after the fresh
    # environment's own site-packages: hevoc resolves to the installed wheel, not the checkout
    purelib = subprocess.run([str(fresh_python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    (pathlib.Path(purelib) / "test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp_path / "elsewhere"
    work.mkdir()
    script = textwrap.dedent("""
        import json, hevoc
        from hevoc.config import problem_path
        p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
        sol = hevoc.solve(p)
        thermal = hevoc.load_problem("ecocar_thermal", cycle="us06", mode="cs")
        print(json.dumps({"file": hevoc.__file__, "problem": str(problem_path("ecocar_phev")),
                          "fuel_g": sol.fuel_g, "states": thermal.state_names,
                          "truck": str(problem_path("refuse_truck"))}))
    """)
    out = subprocess.run([str(fresh_python), "-c", script], cwd=work, check=True, capture_output=True, text=True,
                         timeout=300)
    data = json.loads(out.stdout.strip().splitlines()[-1])
    assert pathlib.Path(data["file"]).is_relative_to(env_dir)
    assert pathlib.Path(data["problem"]).is_relative_to(env_dir)
    assert pathlib.Path(data["truck"]).is_relative_to(env_dir)
    assert data["states"] == ["zeta", "T_K"]
    assert abs(data["fuel_g"] - 1198.6978) < 1e-3  # US06 charge-sustaining (results/ecocar/us06_cs)
