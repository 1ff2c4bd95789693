"""EcoCAR charge-sustaining: the reference optimum, the constant co-state, the analytic control law."""

import numpy as np
import pytest

from conftest import UDDS_CS_FUEL_G, UDDS_CS_LAMBDA_G, solved


@pytest.mark.parametrize("transcription, degree", [("trapezoidal", 1), ("radau", 3)])
def test_udds_cs_reference_optimum(transcription, degree):
    sol = solved("udds", "cs", transcription, degree)
    assert sol.status == "Solve_Succeeded"
    # the issue asks 0.2 % and 0.5 %; the reference prints 0.01 g and 0.1 g, and the NLP is exact
    # here (piecewise-constant control, rates independent of zeta), so hold it to the printed digits
    assert sol.fuel_g == pytest.approx(UDDS_CS_FUEL_G, abs=0.01)
    assert sol.lambda0_g == pytest.approx(UDDS_CS_LAMBDA_G, abs=0.1)
    assert sol.zeta_final == pytest.approx(0.35, abs=1e-9)
    # continuous-model re-evaluation agrees with the transcription (exact here: f independent of zeta)
    assert sol.soe_model_error < 1e-9


@pytest.mark.parametrize("transcription, degree", [("trapezoidal", 1), ("radau", 3)])
def test_udds_cs_costate_is_constant(transcription, degree):
    """With a constant V_oc, eps does not depend on zeta: lambda' = -dH/dzeta = 0."""
    lam = solved("udds", "cs", transcription, degree).table["lambda_g"].to_numpy()
    assert np.ptp(lam) / abs(lam.mean()) < 1e-6
    assert np.all(lam < 0)  # H = L + lambda f with f = -eps P / E: a negative co-state


def test_interior_controls_follow_the_pmp_law(udds_cs):
    """Analytic check of the co-state's sign and scale: minimising H = m0 + m1 (P_bus - P) - lambda V I(P) / E
    over P gives sqrt(V^2 - 4 R P*) = -lambda V / (m1 E) wherever the control bounds are inactive."""
    p_model = udds_cs
    tab = p_model.table.iloc[:-1]
    lam = p_model.lambda0_g
    V, R, E, m1 = 363.0, 1.1, 24.8e6, 1.0e-4
    p_star = (V**2 - (lam * V / (m1 * E)) ** 2) / (4 * R)
    import hevoc

    prob = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    P = tab["P_ress_W"].to_numpy()
    hi = prob.P_hi_nobrake_W  # beyond it the genset would run below its minimum (brakes take the rest)
    interior = (P > prob.P_lo_W + 1.0) & (P < hi - 1.0)
    assert interior.sum() > 300
    np.testing.assert_allclose(P[interior], p_star, rtol=1e-5)
    # and at bound-limited steps the unconstrained minimiser lies outside the bounds
    assert np.all((p_star >= hi - 1.0)[P >= hi - 1.0])
    # no friction braking beyond what the storage cannot take
    assert np.all(tab["P_brake_W"].to_numpy() <= prob.P_brake_fixed_W + 1e-3)


@pytest.mark.parametrize("cycle", ["hwfet", "us06"])
def test_other_cycles_charge_sustaining(cycle):
    sol = solved(cycle, "cs")
    assert sol.success and sol.zeta_final == pytest.approx(0.35, abs=1e-9)
    tab = sol.table
    assert tab["zeta"].min() >= 0.32 - 1e-9 and tab["zeta"].max() <= 0.38 + 1e-9
    # the genset stays within its limits and the fuel follows the affine map (4.60)
    gen = tab["P_gen_W"].to_numpy()[:-1]
    assert gen.min() >= -1e-3 and gen.max() <= 95e3 + 1e-3
    np.testing.assert_allclose(tab["fuel_rate_gps"].to_numpy()[:-1], 0.15 + 1e-4 * gen, rtol=1e-9)


def test_trapezoidal_and_radau_agree_to_solver_tolerance_when_f_is_state_independent():
    a = solved("udds", "cs", "trapezoidal", 1)
    b = solved("udds", "cs", "radau", 3)
    assert b.fuel_g == pytest.approx(a.fuel_g, rel=1e-8)
    assert b.lambda0_g == pytest.approx(a.lambda0_g, rel=1e-6)
