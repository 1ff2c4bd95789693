"""The battery circuit: current, charge-effectiveness and power limits against the circuit equations."""

import casadi as ca
import numpy as np
import pytest

from hevoc import Battery, ParameterError


def ecocar_battery(**kw):
    args = dict(cells_series=110, strings_parallel=1, cell_voltage_V=3.3, cell_capacity_Ah=19.6,
                cell_resistance_ohm=0.01, current_max_A=150.0, current_min_A=-120.0, energy_J=24.8e6)
    args.update(kw)
    return Battery(**args)


def test_pack_figures():
    b = ecocar_battery()
    assert b.voc_nominal_V == pytest.approx(363.0)
    assert b.resistance_ohm == pytest.approx(1.1)
    assert b.energy_capacity_J == 24.8e6
    two = ecocar_battery(strings_parallel=2, energy_J=None)
    assert two.resistance_ohm == pytest.approx(0.55)
    assert two.energy_capacity_J == pytest.approx(110 * 3.3 * 39.2 * 3600)


def test_current_and_effectiveness_satisfy_the_circuit():
    b = ecocar_battery()
    V, R = 363.0, 1.1
    P = np.linspace(-59e3, 29.7e3, 41)
    I = np.array([float(b.current_A(0.5, p)) for p in P])
    eps = np.array([float(b.effectiveness(0.5, p)) for p in P])
    # terminal power balance P = V I - R I^2 on the stable branch (|I| < V / 2R)
    np.testing.assert_allclose(V * I - R * I**2, P, rtol=1e-12, atol=1e-8)
    assert np.all(np.abs(I) < V / (2 * R))
    # eps = 1 + R I^2 / P (4.57) = V I / P
    nz = P != 0
    np.testing.assert_allclose(eps[nz], 1 + R * I[nz] ** 2 / P[nz], rtol=1e-12)
    assert np.all(eps[P > 0] > 1) and np.all(eps[P < 0] < 1)
    assert float(b.effectiveness(0.5, 0.0)) == 1.0
    # at the discharge limit eps reaches ~1.8 (DESIGN.md 4)
    assert float(b.effectiveness(0.5, 29.7e3)) == pytest.approx(54450 / 29700, rel=1e-9)


def test_soe_rate_is_internal_power_over_energy():
    b = ecocar_battery()
    P = 10e3
    I = float(b.current_A(0.35, P))
    assert float(b.soe_rate(0.35, P)) == pytest.approx(-363.0 * I / 24.8e6, rel=1e-14)


def test_power_bounds_from_current_limits():
    b = ecocar_battery()
    lo, hi = (float(x) for x in b.power_bounds_W(0.4))
    assert hi == pytest.approx(363 * 150 - 1.1 * 150**2)
    assert lo == pytest.approx(-363 * 120 - 1.1 * 120**2)
    # a current limit beyond the maximum-power point is capped at V^2 / 4R
    big = ecocar_battery(current_max_A=400.0)
    assert float(big.power_bounds_W(0.4)[1]) == pytest.approx(363**2 / (4 * 1.1))


def test_voc_table_makes_eps_depend_on_soe():
    b = ecocar_battery(voc_table_soe=(0.0, 1.0), voc_table_cell_V=(3.0, 3.6))
    assert b.voc_depends_on_soe
    assert float(b.voc_V(0.5)) == pytest.approx(110 * 3.3)
    z = ca.SX.sym("z")
    assert ca.depends_on(b.effectiveness(z, 10e3), z)
    assert float(b.effectiveness(0.2, 10e3)) > float(b.effectiveness(0.8, 10e3))
    assert not ca.depends_on(ecocar_battery().effectiveness(z, 10e3), z)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(current_max_A=-150.0), "current_max_A.*must be > 0"),
        (dict(current_min_A=120.0), "current_min_A.*must be < 0"),
        (dict(energy_J=0.0), "energy_J must be > 0"),
        (dict(cell_capacity_Ah=-1.0), "cell_capacity_Ah must be > 0"),
        (dict(cells_series=0), "cells_series must be an integer >= 1"),
        (dict(cell_resistance_ohm=-0.01), "cell_resistance_ohm must be >= 0"),
        (dict(voc_table_soe=(0.0, 0.5, 0.4), voc_table_cell_V=(3.0, 3.1, 3.2)), "increase strictly"),
        (dict(voc_table_soe=(0.0, 1.0)), "give both"),
    ],
)
def test_bad_battery_parameters_are_rejected(kw, match):
    with pytest.raises(ParameterError, match=match):
        ecocar_battery(**kw)


def test_voc_table_is_linear_interpolation():
    z = (0.0, 0.2, 0.5, 1.0)
    v = (3.0, 3.25, 3.3, 3.45)
    b = ecocar_battery(voc_table_soe=z, voc_table_cell_V=v)
    xs = np.linspace(0, 1, 37)
    got = np.array([float(b.voc_V(x)) for x in xs]) / 110
    np.testing.assert_allclose(got, np.interp(xs, z, v), rtol=1e-13)
