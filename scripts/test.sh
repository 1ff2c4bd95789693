#!/usr/bin/env bash
# The test suite: set up .venv (pinned dependencies), then run every unit, integration and doc test.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
MPLBACKEND=Agg .venv/bin/python -m pytest "$@"
