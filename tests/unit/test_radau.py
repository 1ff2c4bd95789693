"""Radau IIA coefficients: quadrature and differentiation exact to their polynomial degree."""

import numpy as np
import pytest

from hevoc.collocation import radau_coefficients


@pytest.mark.parametrize("d", [1, 2, 3, 4, 5])
def test_quadrature_and_derivative_matrix(d):
    tau, C, w, extrap = radau_coefficients(d)
    assert tau[0] == 0 and tau[-1] == pytest.approx(1.0)
    assert w.sum() == pytest.approx(1.0, abs=1e-13)
    for k in range(2 * d - 1):  # Radau with d points integrates degree 2d - 2 exactly
        assert np.dot(w, tau[1:] ** k) == pytest.approx(1.0 / (k + 1), abs=1e-12)
    for k in range(d + 1):  # the derivative matrix differentiates degree <= d exactly
        values = tau**k
        deriv = k * tau[1:] ** (k - 1) if k else np.zeros(d)
        np.testing.assert_allclose(values @ C[:, 1:], deriv, atol=1e-10)
    for k in range(d):  # extrapolation to tau = 0 from the Radau points, degree d - 1
        assert np.dot(extrap, tau[1:] ** k) == pytest.approx(1.0 if k == 0 else 0.0, abs=1e-10)
