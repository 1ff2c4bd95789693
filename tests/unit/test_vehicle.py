"""The power request against a hand calculation, the motor limit and the brakes."""

import numpy as np
import pytest

from hevoc import InfeasibleProblemError, ParameterError, Traction, Vehicle
from hevoc.components.vehicle import power_request
from hevoc.cycles import Cycle

VEH = Vehicle(mass_kg=1900.0, drag_area_m2=1.0, rolling_coefficient=0.009, air_density_kgpm3=1.2)
TRA = Traction(efficiency=0.88, power_max_W=150e3, accessory_power_W=1000.0)


def test_power_request_matches_hand_calculation():
    cyc = Cycle("hand", time_s=[0, 1, 2, 3, 5], speed_mps=[0, 2, 4, 0, 0])
    rl = power_request(cyc, VEH, TRA)
    g = 9.81
    # step 0: a = 2, vbar = 1
    F0 = 1900 * 2 + 0.5 * 1.2 * 1.0 * 1**2 + 0.009 * 1900 * g
    # step 1: a = 2, vbar = 3
    F1 = 1900 * 2 + 0.5 * 1.2 * 1.0 * 3**2 + 0.009 * 1900 * g
    # step 2: a = -4, vbar = 2 (braking: P_em = P_wheel * eta)
    F2 = 1900 * -4 + 0.5 * 1.2 * 1.0 * 2**2 + 0.009 * 1900 * g
    expected_wheel = [F0 * 1, F1 * 3, F2 * 2, 0.0]
    np.testing.assert_allclose(rl.P_wheel_W, expected_wheel, rtol=1e-12)
    expected_req = [F0 / 0.88 + 1000, F1 * 3 / 0.88 + 1000, F2 * 2 * 0.88 + 1000, 1000.0]
    np.testing.assert_allclose(rl.P_req_W, expected_req, rtol=1e-12)
    # step 3 is standing still over 2 s: no rolling resistance, only the accessories
    assert rl.P_req_W[3] == 1000.0


def test_grade_uses_the_mean_of_the_step():
    cyc = Cycle("hill", time_s=[0, 1], speed_mps=[5, 5], grade_rad=[0.02, 0.04])
    rl = power_request(cyc, VEH, TRA)
    F = 0.5 * 1.2 * 25 + 0.009 * 1900 * 9.81 + 1900 * 9.81 * np.sin(0.03)
    assert rl.P_wheel_W[0] == pytest.approx(F * 5, rel=1e-12)


def test_motor_limit_is_an_infeasible_step_unless_capped():
    cyc = Cycle("drag race", time_s=[0, 1, 2], speed_mps=[0, 10, 25])
    with pytest.raises(InfeasibleProblemError, match=r"1 step\(s\) \(first at step 1, t = 1 s; worst at step 1: 573.8 kW requested"):
        power_request(cyc, VEH, TRA)
    rl = power_request(cyc, VEH, TRA, cap=True)
    assert np.all(rl.P_em_W <= 150e3)
    assert rl.unmet_W[1] > 0


def test_regeneration_beyond_the_motor_limit_goes_to_the_brakes():
    cyc = Cycle("stop", time_s=[0, 1], speed_mps=[30, 0])
    rl = power_request(cyc, VEH, TRA)
    assert rl.P_em_W[0] == -150e3
    assert rl.P_em_brake_W[0] > 0


@pytest.mark.parametrize(
    "factory, match",
    [
        (lambda: Vehicle(mass_kg=0, drag_area_m2=1, rolling_coefficient=0.01), "mass_kg must be > 0"),
        (lambda: Vehicle(mass_kg=-5, drag_area_m2=1, rolling_coefficient=0.01), "mass_kg must be > 0"),
        (lambda: Traction(efficiency=1.2, power_max_W=1e5), r"efficiency must lie in \(0, 1\]"),
        (lambda: Traction(efficiency=0.9, power_max_W=-1), "power_max_W must be > 0"),
    ],
)
def test_bad_vehicle_parameters(factory, match):
    with pytest.raises(ParameterError, match=match):
        factory()
