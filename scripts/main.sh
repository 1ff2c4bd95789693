#!/usr/bin/env bash
# The main job: set up .venv, solve EcoCAR on UDDS charge-sustaining by direct collocation with Ipopt,
# print the summary, write the table (CSV) and the figure (PNG) under results/main/.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "main: setting up .venv with the pinned dependencies (scripts/setup.sh; a minute or two the first time) ..." >&2
bash scripts/setup.sh
mkdir -p results/main
echo "main: solving EcoCAR on UDDS, charge-sustaining, by trapezoidal collocation with Ipopt ..." >&2
.venv/bin/hevoc solve problems/ecocar_phev.toml --cycle udds --mode cs \
    --out results/main/ecocar_udds_cs.csv --plot results/main/ecocar_udds_cs.png
