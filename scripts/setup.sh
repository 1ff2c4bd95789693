#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment .venv and install hevoc with pinned dependencies.
# Usage: bash scripts/setup.sh [--bench] [--notebooks]
#   --bench      also installs the benchmark extras (GEKKO: requirements/bench.txt)
#   --notebooks  also installs JupyterLab, nbconvert and ipywidgets (requirements/notebooks.txt; not needed
#                by the tests, which execute the notebooks with the ipykernel of the lock file)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null; then
    echo "hevoc needs Python >= 3.11; '$PY' is $("$PY" --version 2>&1). Set PYTHON=/path/to/python3.11" >&2
    exit 1
fi
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check "pip==26.3"
.venv/bin/python -m pip install -q --disable-pip-version-check -r requirements/lock.txt
# (setuptools prints an informational "editable installation" warning; silence only that install)
PYTHONWARNINGS=ignore .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
for arg in "$@"; do
    case "$arg" in
        --bench) .venv/bin/python -m pip install -q --disable-pip-version-check -r requirements/bench.txt ;;
        --notebooks) .venv/bin/python -m pip install -q --disable-pip-version-check -r requirements/notebooks.txt ;;
        *) echo "setup.sh: unknown option '$arg' (valid: --bench, --notebooks)" >&2; exit 2 ;;
    esac
done
