"""The trapezoidal transcription: per mesh interval
``x_{j+1} - x_j - sum_s h_s/2 (f(x_s, u_s) + f(x_{s+1}, u_s))`` and the same rule for the
running cost, on the cycle steps or a finer mesh (:class:`Trapezoidal`) or on a mesh coarser than
the steps (:class:`CoarseTrapezoidal`).

Examples
--------
>>> import hevoc
>>> from hevoc.collocation.mesh import StepMesh
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> tr = Trapezoidal(p, StepMesh(p, 1))
>>> tr.interval_function().name(), tr.ns == p.n_steps + 1, tr.n_defects == p.n_steps
('trapezoid', True, True)
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .nodal import NodalTranscription
from .rows import sparse, step_limit_rows

__all__ = ["Trapezoidal", "CoarseTrapezoidal"]


class Trapezoidal(NodalTranscription):
    """The trapezoidal rule on a :class:`~hevoc.collocation.mesh.StepMesh`; exact for a
    piecewise-constant control when the rates do not depend on the SOE. The defect multiplier is
    the co-state at the interval's midpoint."""

    name = "trapezoidal"

    def interval_equations(self, u, bus, t, h, exo, P) -> ca.Function:
        ode = self.p.functions()["ode"]
        xl, xr = ca.SX.sym("xl"), ca.SX.sym("xr")
        fl, cl, _ = ode(xl, P, bus, t, exo)
        fr, cr, _ = ode(xr, P, bus, t + h, exo)
        return ca.Function(
            "trapezoid",
            [xl, xr, u, bus, t, h, exo],
            [h / 2 * (fl + fr), h / 2 * (cl + cr), step_limit_rows(self.p, P, xl, xr)],
        )

    def multiplier_times(self, j) -> np.ndarray:
        return 0.5 * (self.mesh.interval_t0[j] + self.mesh.interval_t1[j])


class CoarseTrapezoidal(Trapezoidal):
    """The trapezoidal rule on a :class:`~hevoc.collocation.mesh.CoarseMesh` (``m`` cycle steps
    per interval): the rates inside an interval are evaluated at the linear interpolation of its
    end nodes, the increments of its steps summed; the SOE bounds are imposed at every cycle node
    on the states the step increments accumulate to (the straight line between mesh nodes would
    satisfy the bounds whatever the steps do). Always CasADi's derivatives (no kernels)."""

    def build(self, objective_scale: float, twin=None):
        return self.graph_nlp(objective_scale)  # no presolve twin (it has none)

    def node_states(self, X):
        xhat = ca.mtimes(self.mesh.A, X)
        return xhat[:-1].T, xhat[1:].T

    def collocation_rows(self, X, U, B, F, Fc, data):
        mesh = self.mesh
        xl, xr = self.node_states(X)
        incr, _, path = F(xl, xr, *data)
        cost = Fc(xl, xr, *data)
        # states at the cycle nodes inside a coarse interval: the interval's start node plus the
        # step increments so far
        self.coarse_nodes = ca.mtimes(mesh.start_pick, X) + ca.mtimes(mesh.cumulate, incr.T)
        self.coarse_fn = ca.Function("coarse_nodes", [ca.vertcat(X, U, B)], [self.coarse_nodes])
        Sm = sparse(mesh.interval_of_sub, np.arange(self.S), 1.0, (mesh.M - 1, self.S))
        incr = ca.mtimes(incr, Sm.T)
        return (X[1:].T - X[:-1].T - incr).T, cost, path

    def extra_rows(self, X, U, B) -> list:
        return [self.coarse_nodes[self.mesh.inner_nodes.tolist()]]

    def extra_row_bounds(self):
        n = self.mesh.inner_nodes.size
        return np.full(n, self.p.zeta_min), np.full(n, self.p.zeta_max)

    def node_soe(self, w) -> np.ndarray:
        return np.asarray(self.coarse_fn(w)).ravel()
