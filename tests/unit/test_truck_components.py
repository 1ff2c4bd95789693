"""The refuse truck's components: ultracapacitor, genset with shaft loads, engine models."""

import casadi as ca
import numpy as np
import pytest

from hevoc.components import (
    FuelMapEngine,
    ShaftGenset,
    Ultracapacitor,
    WillansEngine,
    affine_fit,
)
from hevoc.errors import ParameterError

UC = dict(capacitance_F=15.75, voltage_max_V=500.0, voltage_min_V=250.0, resistance_ohm=0.072,
          current_max_A=400.0, current_min_A=-400.0)


def f(x):
    return float(ca.DM(x))


def test_ultracapacitor_energy_voltage_and_circuit():
    uc = Ultracapacitor(**UC)
    assert uc.energy_capacity_J == pytest.approx(0.5 * 15.75 * 500.0**2, rel=1e-15)
    for z in (0.25, 0.5, 1.0):
        V = 500.0 * np.sqrt(z)
        assert f(uc.voc_V(z)) == pytest.approx(V, rel=1e-15)
        for P in (-150e3, -1e3, 2e3, 150e3):
            I = f(uc.current_A(z, P))
            # the current delivers P at the terminals: V I - R I^2 = P
            assert V * I - 0.072 * I**2 == pytest.approx(P, rel=1e-12)
            # eps = 1 + R I^2 / P (4.57) and d zeta/dt = -V I / E (4.61)
            assert f(uc.effectiveness(z, P)) == pytest.approx(1 + 0.072 * I**2 / P, rel=1e-12)
            assert f(uc.soe_rate(z, P)) == pytest.approx(-V * I / uc.energy_capacity_J, rel=1e-12)
    assert f(uc.effectiveness(0.5, 0.0)) == 1.0


def test_ultracapacitor_deps_dzeta_is_negative_when_discharging():
    """d eps/d zeta < 0 for P > 0 (a fuller pack loses less), the source of lambda's variation."""
    uc = Ultracapacitor(**UC)
    z, P = ca.SX.sym("z"), ca.SX.sym("P")
    d = ca.Function("d", [z, P], [ca.gradient(uc.effectiveness(z, P), z)])
    assert f(d(0.5, 1e5)) < 0 < f(d(0.5, -1e5))


def test_ultracapacitor_power_limits():
    uc = Ultracapacitor(**UC)
    lo, hi = uc.power_bounds_W(1.0)
    assert f(hi) == pytest.approx(500 * 400 - 0.072 * 400**2)
    assert f(lo) == pytest.approx(-500 * 400 - 0.072 * 400**2)
    # with a large resistance the maximum-power point V / 2R binds: P_max = V^2 / 4R
    weak = Ultracapacitor(**dict(UC, resistance_ohm=1.0))
    assert f(weak.power_bounds_W(0.25)[1]) == pytest.approx(250.0**2 / 4.0)
    # a terminal voltage ceiling of 510 V limits charging a full pack to (500 - 510) / R
    capped = Ultracapacitor(**dict(UC, terminal_voltage_max_V=510.0))
    i = (500.0 - 510.0) / 0.072
    assert f(capped.power_bounds_W(1.0)[0]) == pytest.approx(500 * i - 0.072 * i**2)


@pytest.mark.parametrize("key, value, match", [
    ("voltage_min_V", 600.0, "voltage_min_V"),
    ("current_min_A", 10.0, "current_min_A"),
    ("resistance_ohm", -1.0, "resistance_ohm"),
    ("terminal_voltage_max_V", 450.0, "terminal_voltage_max_V"),
])
def test_ultracapacitor_rejects_bad_values(key, value, match):
    with pytest.raises(ParameterError, match=match):
        Ultracapacitor(**dict(UC, **{key: value}))


def test_ultracapacitor_soe_window():
    uc = Ultracapacitor(**UC)
    uc.check_soe_range(0.25, 1.0)
    with pytest.raises(ParameterError, match=r"zeta in \[0.25, 1\]"):
        uc.check_soe_range(0.2, 1.0)


def test_shaft_genset_fuel_is_seed_4_45():
    g = ShaftGenset(0.43, 5.7e-5, 3537.0, 1.0318, 0.0, 200e3, 250e3)
    P_gen, P_mech = 80e3, 25e3
    assert g.fuel_rate_gps(P_gen, P_mech) == pytest.approx(0.43 + 5.7e-5 * (25e3 + 3537 + 1.0318 * 80e3), rel=1e-15)
    assert g.marginal_gpJ == pytest.approx(5.7e-5 * 1.0318)
    assert float(g.electric_max_W(0.0)) == 200e3
    assert float(g.electric_max_W(100e3)) == pytest.approx((250e3 - 100e3 - 3537) / 1.0318)
    with pytest.raises(ParameterError, match="g10"):
        ShaftGenset(0.43, 5.7e-5, 3537.0, 0.9, 0.0, 200e3, 250e3)


def willans(**kw):
    base = dict(e00=9e3, e01=-40.0, e02=0.25, e10=2.6, e11=-4e-3, e12=1.2e-5, speed_min_radps=80.0,
                speed_max_radps=230.0, power_max_W=250e3, fuel_lhv_Jpkg=42.8e6)
    base.update(kw)
    return WillansEngine(**base)


def test_willans_optimal_speed_is_seed_4_42():
    eng = willans()
    P = np.linspace(10e3, 250e3, 7)
    w = eng.optimal_speed_radps(P)
    ws = np.linspace(80.0, 230.0, 150001)
    brute = ws[np.argmin(eng.fuel_rate_gps(ws[:, None], P[None, :]), axis=0)]
    np.testing.assert_allclose(w, brute, atol=2e-3)


def test_affine_fit_is_exact_for_a_speed_independent_slope():
    """With e11 = e12 = 0 the optimal speed is constant and the fuel along the line affine:
    the fit returns m0 = a(w*) / Q, m1 = e10 / Q with zero residual."""
    eng = willans(e11=0.0, e12=0.0)
    w = 40.0 / (2 * 0.25)  # -e01 / (2 e02) = 80: inside the range
    fit = affine_fit(eng, 0.0)
    assert fit.m0_gps == pytest.approx((9e3 - 40.0 * w + 0.25 * w**2) / 42.8e3, rel=1e-12)
    assert fit.m1_gpJ == pytest.approx(2.6 / 42.8e3, rel=1e-12)
    assert fit.residual_max_gps < 1e-12


def test_fuel_map_engine_reproduces_the_willans_line():
    eng = willans()
    ws = np.linspace(80.0, 230.0, 61)
    Ps = np.linspace(0.0, 250e3, 51)
    table = eng.fuel_rate_gps(ws[:, None], Ps[None, :])
    fmap = FuelMapEngine(tuple(ws), tuple(Ps), table)
    # the interpolant is exact at the breakpoints and the fit along its line close to the model's
    np.testing.assert_allclose(fmap.fuel_rate_gps(ws[10], Ps[20]), table[10, 20], rtol=1e-12)
    a, b = affine_fit(eng, 10e3), affine_fit(fmap, 10e3)
    assert b.m1_gpJ == pytest.approx(a.m1_gpJ, rel=5e-3)
    assert b.m0_gps == pytest.approx(a.m0_gps, rel=2e-2)
    assert 0 < a.residual_rms_gps < 0.1 * a.m0_gps  # nearly affine, not exactly (the seed's Fig. 4.9)
    genset, fit = ShaftGenset.from_engine(eng, 3537.0, 1.0318, 0.0, 200e3)
    assert genset.m1_gpJ == fit.m1_gpJ and genset.engine_power_max_W == 250e3


def test_fuel_map_engine_rejects_a_bad_table():
    with pytest.raises(ParameterError, match="shape"):
        FuelMapEngine((1.0, 2.0), (0.0, 1.0, 2.0), np.zeros((2, 2)))
