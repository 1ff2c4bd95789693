"""The ECMS family on the general model: the one-state i-ECMS through the general path, and the
thermal model driven by PMP's co-states."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import hevoc
from hevoc.errors import ParameterError, UnknownKeyError
from hevoc.ocp import from_problem
from hevoc.ocp.ecms import solve_ecms, solve_iecms


@functools.lru_cache(maxsize=None)
def udds():
    return hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")


def test_one_state_iecms_through_the_general_path():
    """With the same constant co-state the general controller reproduces the one-state i-ECMS: the
    SOE-corrected fuel to 1e-5 (the refinements differ: the general one brackets to ~0.2 W, the
    one-state one to 1e-2 W; 0.2 W over a cycle is ~1e-5 of the fuel)."""
    p = udds()
    ref = hevoc.solve(p, method="iecms", lambda0_g=-2385.6)
    sol = solve_ecms(from_problem(p), costate_g={"zeta": -2385.6})
    assert sol.success
    assert sol.fuel_corrected_g == pytest.approx(ref.fuel_corrected_g, rel=1e-5)
    assert abs(sol.delta_zeta) < 1e-4
    np.testing.assert_allclose(sol.table["lambda_g"], -2385.6)


def test_thermal_iecms_from_pmp_stays_in_bounds_and_near_the_optimum():
    """On US06's first 150 s (measured 0.030 % above the optimum; 0.003 % on 300 s, for 1.4 times the
    CPU, 4.2 against 2.9 s)."""
    ocp = hevoc.load_problem("ecocar_thermal", cycle=hevoc.cycles.load("us06").head(150), mode="cs")
    opt = hevoc.solve(ocp)
    sol = solve_iecms(ocp)
    assert sol.success and max(sol.bound_violation.values()) == 0.0
    assert set(sol.diagnostics["costate_g"]) == {"zeta", "T_K"}
    # a causal controller with constant co-states: within 2 % of the optimum (SOE-corrected)
    assert sol.fuel_corrected_g / opt.fuel_corrected_g - 1 < 0.02


def test_ecms_needs_a_costate_and_names_bad_states():
    ocp = from_problem(udds())
    with pytest.raises(ParameterError, match="needs the equivalence co-state"):
        solve_ecms(ocp, costate_g={})
    with pytest.raises(UnknownKeyError, match="did you mean 'zeta'"):
        solve_ecms(ocp, costate_g={"zeat": -2000.0})
    with pytest.raises(ParameterError, match="control_points"):
        solve_ecms(ocp, costate_g={"zeta": -2000.0}, control_points=1)
