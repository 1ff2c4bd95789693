"""The radau transcription: Radau IIA collocation of degree ``d`` (1 to 5, order ``2d - 1``) in
each mesh interval, ``sum_r C_{r,j} x_r - h f(x_j, u) = 0`` at the ``d`` Radau points
(``tau_d = 1``), the cost by the Radau quadrature; the SOE bounds hold at every collocation point.

Examples
--------
>>> import hevoc
>>> from hevoc.collocation.mesh import StepMesh
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> tr = Radau(p, StepMesh(p, 1), degree=3)
>>> tr.ns == 1 + 3 * p.n_steps, tr.n_defects == 3 * p.n_steps
(True, True)
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .base import Transcription
from .multipliers import radau_costate
from .quadrature import radau_coefficients
from .rows import limit_rows

__all__ = ["Radau"]


class Radau(Transcription):
    """Radau IIA of degree ``degree`` on a :class:`~hevoc.collocation.mesh.StepMesh`: the state
    at the start and at the ``d`` Radau points of each interval (the last is the next interval's
    start); the interval Function is ``(x0, z[d], u_kW, bus, t, h, exo) -> (defect[d], cost,
    path)``."""

    name = "radau"

    def __init__(self, problem, mesh, degree: int) -> None:
        self.d = int(degree)
        self.tau, self.C, self.w, self.extrap = radau_coefficients(self.d)
        super().__init__(problem, mesh)

    def n_states(self) -> int:
        return 1 + self.d * self.S

    def interval_equations(self, u, bus, t, h, exo, P) -> ca.Function:
        ode = self.p.functions()["ode"]
        d, tau, C, w = self.d, self.tau, self.C, self.w
        x0 = ca.SX.sym("x0")
        z = ca.SX.sym("z", d)
        xs = ca.vertcat(x0, z)
        defect, cost = [], 0
        for j in range(1, d + 1):
            fj, cj, _ = ode(z[j - 1], P, bus, t + tau[j] * h, exo)
            defect.append(ca.dot(ca.DM(C[:, j]), xs) - h * fj)
            cost = cost + h * w[j - 1] * cj
        path = limit_rows(self.p, P, [x0] + [z[j] for j in range(d)])
        return ca.Function("radau", [x0, z, u, bus, t, h, exo], [ca.vertcat(*defect), cost, path])

    def collocation_rows(self, X, U, B, F, Fc, data):
        d = self.d
        Z = ca.reshape(X[1:], d, self.S)
        start = ca.horzcat(X[0], Z[d - 1, :-1]) if self.S > 1 else X[0]
        dmat, _, path = F(start, Z, *data)
        cost = Fc(start, Z, *data)
        return ca.reshape(dmat, d * self.S, 1), cost, path

    def guess_states(self, zeta_nodes) -> np.ndarray:
        p, mesh = self.p, self.mesh
        rep = np.repeat(np.arange(self.S), self.d)
        t_pts = mesh.sub_t[rep] + np.tile(self.tau[1:], self.S) * mesh.sub_h[rep]
        return np.concatenate([[p.zeta_initial], np.interp(t_pts, p.t_s, zeta_nodes)])

    def defect_weights(self) -> np.ndarray:
        return np.tile(self.w, self.S)

    def _first_points(self):
        return np.arange(self.p.n_steps) * self.mesh.n

    def node_soe(self, w) -> np.ndarray:
        d = self.d
        x = w[:self.ns]
        Z = x[1:].reshape(self.S, d)
        starts = np.concatenate([[x[0]], Z[:-1, d - 1]])
        return np.concatenate([starts[self._first_points()], [Z[-1, d - 1]]])

    def node_costate(self, zeta_rows, u, brake, lam) -> np.ndarray:
        return radau_costate(lam, self.w, self.extrap, self._first_points())
