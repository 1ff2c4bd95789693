"""The KKT system of a solved NLP, and the derivatives of its optimum with respect to parameters.

At a solution ``w*`` of ``min f(w)  s.t.  lbg <= g(w) <= ubg,  lbx <= w <= ubx`` with CasADi's
multipliers (Lagrangian ``L = f + lam_g' g + lam_x' w``; a multiplier is positive where its
upper bound is active, negative where its lower bound is), let the NLP data depend on
parameters ``theta``. With the active set held fixed (rows of nonzero multiplier, equality
rows, fixed variables), the implicit function theorem on the KKT conditions gives

    [ H    A' ] [ dw   ]     [ -dL_w/dtheta               ]
    [ A    0  ] [ dlam ]  =  [ db_A/dtheta - dc_A/dtheta  ]

with ``H`` the Hessian of the Lagrangian, ``A`` the Jacobian of the active constraints
``c_A`` (rows of ``g`` and the active variables themselves) and ``b_A`` their active bounds.
The optimal value needs no linear solve (envelope theorem):

    dJ*/dtheta = df/dtheta + lam_g' (dg/dtheta - db_g/dtheta) - lam_x' db_x/dtheta,

the bounds' derivatives taken on the side each multiplier says is active.

Examples
--------
>>> import casadi as ca, numpy as np
>>> w = ca.MX.sym("w", 2)
>>> nlp = {"x": w, "f": (w[0] - 1.5) ** 2 + (w[1] - 2) ** 2, "g": w[0] + w[1]}
>>> S = ca.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
>>> r = S(x0=0, lbg=-np.inf, ubg=2.0, lbx=-10, ubx=10)
>>> point = KKTPoint(nlp, r["x"], r["lam_x"], r["lam_g"], (np.full(2, -10.0), np.full(2, 10.0),
...                  np.array([-np.inf]), np.array([2.0])))
>>> # theta moves the row's upper bound one for one: dJ/dtheta = -lam_g, w moves along (1, 1) / 2
>>> d = point.derivatives(df=np.zeros(1), dgrad=np.zeros((2, 1)), dg=np.zeros((1, 1)),
...                       dlbx=np.zeros((2, 1)), dubx=np.zeros((2, 1)), dlbg=np.zeros((1, 1)),
...                       dubg=np.ones((1, 1)))
>>> np.round(d.dJ, 6).tolist(), np.round(d.dw.ravel(), 6).tolist()
([-1.5], [0.5, 0.5])
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import SensitivityError

__all__ = ["KKTPoint", "ParametricDerivatives"]


def _active(lam, value, lower, upper) -> np.ndarray:
    """Bounds (or rows) taken as active: those whose multiplier exceeds their distance to the bound
    on the multiplier's side. An interior-point solution holds ``|lam| * distance ~ mu`` (Ipopt's
    final barrier parameter, ~1e-11 at tol = 1e-10) on every bound: an inactive one has a distance
    of order one and a multiplier of order mu, an active one the reverse (measured on the EcoCAR
    NLPs: multipliers 1e-3 to 1 at distances below 1e-7, against 1e-11 to 1e-8 at distances above
    1e-3). A threshold on the multiplier alone fails where one multiplier dwarfs the others (the
    fixed initial SOE's carries the whole co-state)."""
    with np.errstate(invalid="ignore"):
        distance = np.where(lam > 0, upper - value, value - lower)
    return np.abs(lam) > np.abs(distance)

#: the stationarity residual (infinity norm of dL/dw, relative to the largest gradient entry) above
#: which the point is not taken for a KKT point
STATIONARITY_TOL = 1e-5


#: the regularisation of a rank-deficient KKT matrix, relative to its largest entry: ``+delta`` on the
#: Hessian block, ``-delta`` on the multipliers' (a variable that enters nothing, e.g. a brake that
#: must be zero, or active rows that repeat each other make the plain system singular; the primal
#: derivative is still unique, and the regularised system's residual on the plain one is checked)
REGULARISATION = 1e-12

#: CasADi's sparse linear solver of the KKT system (a symmetric indefinite LDL')
LINEAR_SOLVER = "ldl"

#: iterative refinements of the regularised solve
REFINEMENTS = 5

#: the relative residual of the regularised solve on the plain KKT system above which the
#: derivatives are refused
RESIDUAL_TOL = 1e-6


def _solve_kkt(K, rhs, nx, m) -> np.ndarray:
    """``K^-1 rhs`` by a sparse LDL' factorisation of ``K`` regularised (:data:`REGULARISATION`: a
    singular ``K`` is solvable, a regular one's solution is the same after the refinements), and
    the result checked on the plain system. (CasADi's ``ldl``: 0.04 s on the 12,266-row KKT matrix
    of two UDDS cycles, where ``csparse``'s LU took minutes.)"""
    delta = REGULARISATION * max(1.0, float(np.max(np.abs(np.asarray(K.nonzeros())))))
    reg = ca.diag(ca.DM(np.concatenate([np.full(nx, delta), np.full(m, -delta)])))
    Kr = K + reg
    lin = ca.Linsol("kkt", LINEAR_SOLVER, Kr.sparsity())
    lin.sfact(Kr)
    lin.nfact(Kr)
    sol = np.zeros(rhs.shape)
    for _ in range(REFINEMENTS):  # iterative refinement: the regularised system's error on the plain one
        res = rhs - np.asarray(ca.mtimes(K, ca.DM(sol)))
        sol = sol + np.asarray(lin.solve(Kr, ca.DM(res))).reshape(rhs.shape)
    res = np.asarray(ca.mtimes(K, ca.DM(sol))) - rhs
    size = np.max(np.abs(rhs), axis=0) + 1e-300
    if not (np.all(np.isfinite(sol)) and np.all(np.max(np.abs(res), axis=0) <= RESIDUAL_TOL * size)):
        raise SensitivityError("the KKT system of the solution is singular and inconsistent (an active set "
                               "that is not independent, or a reduced Hessian that is not positive definite): "
                               f"relative residual {float(np.max(np.max(np.abs(res), axis=0) / size)):.3g}")
    return sol


@dataclasses.dataclass(frozen=True)
class ParametricDerivatives:
    """Derivatives of an NLP's optimum with respect to ``n`` parameters.

    Attributes
    ----------
    dJ : ndarray (n,)
        Of the optimal objective (envelope theorem).
    dw : ndarray (nx, n)
        Of the optimal point (KKT system with the active set fixed).
    dJ_primal : ndarray (n,)
        ``df/dtheta + grad f' dw``: the objective's derivative along ``dw``, a check of ``dJ``.
    gap : ndarray (n,)
        ``|dJ - dJ_primal|`` relative to the sum of the magnitudes of the envelope's three terms
        (a derivative that is zero by cancellation is measured against what cancelled).
    """

    dJ: np.ndarray
    dw: np.ndarray
    dJ_primal: np.ndarray
    gap: np.ndarray


class KKTPoint:
    """The KKT system of ``nlp`` (dict ``x, f, g`` of MX or SX) at a solution ``(w, lam_x, lam_g)``
    with its bounds ``(lbx, ubx, lbg, ubg)``: the active set, the Hessian of the Lagrangian and the
    constraint Jacobian there, and :meth:`derivatives`."""

    def __init__(self, nlp, w, lam_x, lam_g, bounds) -> None:
        self.w = np.asarray(w, dtype=float).ravel()
        self.lam_x = np.asarray(lam_x, dtype=float).ravel()
        self.lam_g = np.asarray(lam_g, dtype=float).ravel()
        self.lbx, self.ubx, self.lbg, self.ubg = (np.asarray(b, dtype=float).ravel() for b in bounds)
        x, f, g = nlp["x"], nlp["f"], nlp["g"]
        lam = type(x).sym("lam", g.numel())
        lag = f + ca.dot(lam, g)
        fun = ca.Function("kkt", [x, lam], [ca.hessian(lag, x)[0], ca.jacobian(g, x), ca.gradient(f, x),
                                             ca.gradient(lag, x)])
        H, Jg, gf, gl = fun(self.w, self.lam_g)
        self.H, self.Jg, self.grad_f = H, Jg, np.asarray(gf).ravel()
        residual = np.asarray(gl).ravel() + self.lam_x
        self.stationarity = float(np.max(np.abs(residual)) / max(1.0, float(np.max(np.abs(self.grad_f)))))
        if not self.stationarity < STATIONARITY_TOL:
            raise SensitivityError(f"the point is not a KKT point of the NLP: relative stationarity residual "
                              f"{self.stationarity:.3g} (above {STATIONARITY_TOL:g})")
        g_w = np.asarray(ca.Function("rows", [x], [g])(self.w)).ravel()
        self.fixed = self.lbx == self.ubx
        self.active_x = self.fixed | _active(self.lam_x, self.w, self.lbx, self.ubx)
        self.equality = self.lbg == self.ubg
        self.active_g = self.equality | _active(self.lam_g, g_w, self.lbg, self.ubg)

    @staticmethod
    def _side(lam, dlb, dub, fixed):
        """The derivative of each active bound: the upper one where ``lam > 0``, else the lower
        (equal where the bound is an equality)."""
        return np.where((lam > 0)[:, None] & ~fixed[:, None], dub, dlb)

    def derivatives(self, df, dgrad, dg, dlbx, dubx, dlbg, dubg) -> ParametricDerivatives:
        """The optimum's derivatives from the NLP data's: ``df`` (n,) of the objective at ``w``,
        ``dgrad`` (nx, n) of the Lagrangian's gradient at ``(w, lam_g)``, ``dg`` (ng, n) of the rows
        at ``w``, and of the four bound vectors (nx or ng, n)."""
        df = np.atleast_1d(np.asarray(df, dtype=float))
        n = df.size
        bx = self._side(self.lam_x, dlbx, dubx, self.fixed)
        bg = self._side(self.lam_g, dlbg, dubg, self.equality)
        lam_g = np.where(self.active_g, self.lam_g, 0.0)
        lam_x = np.where(self.active_x, self.lam_x, 0.0)
        terms = (df, lam_g @ (dg - bg), -(lam_x @ bx))
        dJ = sum(terms)
        size = sum(np.abs(t) for t in terms)
        ax = np.flatnonzero(self.active_x)
        ag = np.flatnonzero(self.active_g)
        nx = self.w.size
        A = ca.vertcat(self.Jg[ag.tolist(), :], ca.DM.triplet(list(range(ax.size)), ax.tolist(),
                                                              ca.DM.ones(ax.size), ax.size, nx))
        m = ag.size + ax.size
        K = ca.blockcat([[self.H, A.T], [A, ca.DM(m, m)]])
        rhs = np.vstack([-np.asarray(dgrad, dtype=float).reshape(nx, n),
                         (bg - dg)[ag].reshape(ag.size, n), bx[ax].reshape(ax.size, n)])
        sol = _solve_kkt(K, rhs, nx, m)
        dw = sol[:nx]
        primal = df + self.grad_f @ dw
        gap = np.abs(dJ - primal) / np.maximum(size, 1e-300)
        return ParametricDerivatives(dJ=dJ, dw=dw, dJ_primal=primal, gap=gap)
