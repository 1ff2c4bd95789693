"""Radau IIA collocation coefficients on [0, 1], shared by the one-state and the general-model
collocation (:mod:`hevoc.ocp.collocation`)."""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["radau_coefficients"]


def radau_coefficients(degree: int):
    """Radau IIA points, derivative matrix and quadrature weights on [0, 1].

    Returns
    -------
    tau : (d + 1,) array, ``tau[0] = 0`` then the Radau points (``tau[d] = 1``)
    C : (d + 1, d + 1) array, ``C[r, j]`` = derivative of the r-th Lagrange basis at ``tau[j]``
    w : (d,) array, quadrature weights of the Radau points (sum 1)
    extrap : (d,) array, weights giving the value at ``tau = 0`` of the degree ``d - 1``
        polynomial through values at the Radau points

    Examples
    --------
    >>> tau, C, w, e = radau_coefficients(1)
    >>> tau.tolist(), w.tolist()
    ([0.0, 1.0], [1.0])
    >>> tau, C, w, e = radau_coefficients(2)   # Radau IIA: b = (3/4, 1/4)
    >>> [round(float(x), 12) for x in w]
    [0.75, 0.25]
    """
    d = int(degree)
    tau = np.array([0.0] + list(ca.collocation_points(d, "radau")))
    C = np.zeros((d + 1, d + 1))
    w = np.zeros(d)
    for r in range(d + 1):
        basis = np.poly1d([1.0])
        for s in range(d + 1):
            if s != r:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        C[r, :] = np.polyder(basis)(tau)
    # quadrature weights: integrals of the Lagrange basis through the d Radau points alone
    # (the integrand is evaluated there only); they sum to 1 and integrate degree 2d - 2 exactly
    pts = tau[1:]
    for j in range(d):
        basis = np.poly1d([1.0])
        for s in range(d):
            if s != j:
                basis *= np.poly1d([1.0, -pts[s]]) / (pts[j] - pts[s])
        w[j] = np.polyint(basis)(1.0)
    extrap = np.zeros(d)
    for j in range(d):
        basis = np.poly1d([1.0])
        for s in range(d):
            if s != j:
                basis *= np.poly1d([1.0, -pts[s]]) / (pts[j] - pts[s])
        extrap[j] = basis(0.0)
    return tau, C, w, extrap
