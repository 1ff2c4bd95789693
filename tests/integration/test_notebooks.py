"""The notebooks: each runs top to bottom (small sweeps: HEVOC_QUICK=1) with clean outputs; the
committed ones are current (their cells are the sources of tools/make_notebooks.py, executed in the
full mode, with outputs and no errors); notebooks/README.md's commands and claims hold."""

import importlib.util
import pathlib
import re
import subprocess
import sys
import tomllib

import nbformat
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("make_notebooks", ROOT / "tools" / "make_notebooks.py")
make_notebooks = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_notebooks)
NOTEBOOKS = make_notebooks.NOTEBOOKS
README = (ROOT / "notebooks" / "README.md").read_text(encoding="utf-8")


#: notebooks whose quick run is a slow study (HEVOC_RUN_SLOW=1, CI): their kernel compiles a model's
#: numba kernels afresh (the truck's ultracapacitor; the two-state thermal DP and PMP), ~1-2 min each
#: on a shared machine; their committed outputs are checked every run (below)
SLOW_RUNS = {"05_refuse_truck", "06_custom_model"}


@pytest.fixture(scope="module")
def quick_kernel():
    """One kernel of this Python (ipykernel's ``python3``, whatever is registered) in the quick mode for
    the notebooks of this file, one after another, each after ``make_notebooks.RESET`` (its names gone,
    the modules kept loaded: ~3 s of start-up and imports saved per notebook). That a notebook also runs
    in a fresh kernel is what ``--execute`` shows: the committed outputs (checked below) come from one."""
    with make_notebooks.kernel("python3", quick=True) as client:
        yield client


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_RUNS else n for n in NOTEBOOKS])
def test_notebook_runs_with_clean_outputs(name, quick_kernel):
    nb = make_notebooks.build(name, NOTEBOOKS[name])
    make_notebooks.run(quick_kernel, nb)
    assert make_notebooks.output_problems(nb) == []  # no error, nothing on stderr (bars off), no memory address
    assert any(c.get("outputs") for c in nb.cells if c.cell_type == "code")


def test_a_shared_kernel_keeps_nothing_of_the_notebook_before(quick_kernel):
    """What one notebook leaves (its names, an open figure, a pandas option) the next does not see."""
    first = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "import numpy as np, pandas as pd, matplotlib.pyplot as plt\nleftover = np.ones(3)\n"
        "pd.set_option('display.precision', 2)\nplt.figure();")])
    second = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "import pandas as pd, matplotlib.pyplot as plt\n"
        "print(sorted({'leftover', 'np'} & set(dir())), plt.get_fignums(), pd.get_option('display.precision'))")])
    make_notebooks.run(quick_kernel, first)
    make_notebooks.run(quick_kernel, second)
    assert second.cells[0].outputs[0]["text"] == "[] [] 6\n"


@pytest.mark.parametrize("name", list(NOTEBOOKS))
def test_committed_notebook_is_current_and_executed(name):
    cells = NOTEBOOKS[name]
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    expected = [("markdown" if kind == "md" else "code", src) for kind, src in cells]
    assert [(c.cell_type, c.source) for c in nb.cells] == expected, \
        f"{name}: the sources changed; run .venv/bin/python tools/make_notebooks.py --execute {name}"
    assert nb.metadata["hevoc"]["sources_sha256"] == make_notebooks.sources_sha256(cells)
    assert nb.metadata["hevoc"]["executed"] == "full"
    assert nb.metadata["kernelspec"]["name"] == "hevoc"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(isinstance(c.execution_count, int) for c in code)
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    assert any(c.outputs for c in code)  # a reader sees results
    assert make_notebooks.committed_problems(name, cells) == []


def test_no_committed_notebook_without_sources():
    assert sorted(p.stem for p in (ROOT / "notebooks").glob("*.ipynb")) == sorted(NOTEBOOKS)
    assert make_notebooks.main(["--check"]) == 0


def test_readme_commands_and_claims(tmp_path):
    for name in NOTEBOOKS:  # every notebook is described
        assert f"`{name}`" in README, name
    for flag in re.findall(r"make_notebooks\.py (--\w+)", README):  # the tool's options it names exist
        assert flag in ("--execute", "--check"), flag
    kernel = re.search(r"ipykernel install --user --name (\w+)", README).group(1)
    assert kernel == make_notebooks.KERNELSPEC["name"]
    # the registration command works (into a scratch prefix rather than the user's home)
    subprocess.run([sys.executable, "-m", "ipykernel", "install", "--prefix", str(tmp_path), "--name", kernel],
                   check=True, capture_output=True)
    assert (tmp_path / "share" / "jupyter" / "kernels" / kernel / "kernel.json").exists()
    # the extra it installs: JupyterLab and nbconvert, pinned, installed by scripts/setup.sh --notebooks
    assert "pip install -e '.[notebooks]'" in README or "setup.sh --notebooks" in README
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["notebooks"]
    assert {re.split(r"[<>=!~\[]", r)[0] for r in extra} >= {"jupyterlab", "nbconvert"}
    pins = (ROOT / "requirements" / "notebooks.txt").read_text()
    assert re.search(r"^jupyterlab==[\d.]+$", pins, re.M) and re.search(r"^nbconvert==[\d.]+$", pins, re.M)
    assert "--notebooks" in (ROOT / "scripts" / "setup.sh").read_text()
