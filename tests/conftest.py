"""Shared fixtures: the small problems with known answers that every method must reproduce."""

from __future__ import annotations

import functools

import pytest

import hevoc
from hevoc.config import build_model, read_problem_file

#: DESIGN.md section 4: reference figures of an independent implementation
#: (piecewise-constant control per 1 s step, exact one-step SOE update, constant V_oc, Ipopt)
UDDS_CS_FUEL_G = 845.41
UDDS_CS_LAMBDA_G = -2385.6
COMPOSITE = ["udds", "hwfet", "us06"] * 2
COMPOSITE_FUEL_G = 4969.12
COMPOSITE_COST_G = 5452.76
COMPOSITE_ZETA_FINAL = 0.3115
COMPOSITE_LAMBDA0_G = -2209.5
COMPOSITE_LAMBDA_TF_G = -821.80


@functools.lru_cache(maxsize=None)
def solved(cycle, mode, transcription="trapezoidal", degree=3):
    """Collocation solution of the EcoCAR on a cycle (tuple for a composite), cached per session."""
    cyc = list(cycle) if isinstance(cycle, tuple) else cycle
    problem = hevoc.load_problem("ecocar_phev", cycle=cyc, mode=mode)
    return hevoc.solve(problem, transcription=transcription, degree=degree)


@pytest.fixture(scope="session")
def udds_cs():
    return solved("udds", "cs")


@pytest.fixture(scope="session")
def composite_cd():
    return solved(tuple(COMPOSITE), "cd")


def voc_problem(mode="cs", cycle="udds"):
    """EcoCAR with a sloped V_oc(zeta) (3.1 V to 3.5 V per cell): eps depends on zeta."""
    data = read_problem_file("ecocar_phev")
    data["battery"] = dict(data["battery"], voc_table_soe=[0.0, 1.0], voc_table_cell_V=[3.1, 3.5])
    model = build_model(data)
    cycle = hevoc.cycles.load(cycle) if isinstance(cycle, str) else cycle
    return hevoc.Problem(model, cycle, hevoc.ChargeSustaining(),
                         zeta_min=0.32, zeta_max=0.38, zeta_initial=0.35)
