#!/usr/bin/env bash
# The main job: set up .venv, solve EcoCAR on UDDS charge-sustaining by direct collocation with Ipopt,
# print the summary, write the table (CSV) and the figure (PNG) under results/main/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p results/main
.venv/bin/hevoc solve problems/ecocar_phev.toml --cycle udds --mode cs \
    --out results/main/ecocar_udds_cs.csv --plot results/main/ecocar_udds_cs.png
