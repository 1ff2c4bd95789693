"""The co-state from the NLP's multipliers, and multipliers from a co-state guess.

The derivation is in :mod:`hevoc.collocation` (package notes). With ``lam`` the scaled
defect multipliers ``-nu D J_scale`` in cost units:

- :func:`half_step_costate` (trapezoidal, and rk4 on a subdivided mesh): ``lam_j`` is the
  co-state of interval ``j`` at a time ``t_j`` inside it (its midpoint, or its end node), the
  node values follow by ``lambda(t) = lam_j - (t - t_j) dH/dzeta``;
- :func:`rk4_adjoint_costate` (rk4, one interval per step): the exact discrete adjoint of the
  one-step defect, ``lambda_k = C_x + lambda_{k+1} (1 + F_x)``;
- :func:`radau_costate`: ``lambda_i = lam_i / w_i`` at the Radau points, extrapolated to the
  interval's start;
- :func:`costate_guess`: the multipliers of a constant co-state (PMP at the guess's interior
  steps) for Ipopt's start.

Examples
--------
>>> import numpy as np
>>> from hevoc.collocation.quadrature import radau_coefficients
>>> _, _, w, extrap = radau_coefficients(2)
>>> lam = np.tile(-2.0 * w, 3)          # three intervals at a constant co-state of -2
>>> np.round(radau_costate(lam, w, extrap, np.arange(3)), 12).tolist()
[-2.0, -2.0, -2.0, -2.0]
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..numeric import median, numpy_function
from ..problem import row
from .rows import KW

__all__ = ["half_step_costate", "rk4_adjoint_costate", "radau_costate", "costate_guess"]


def half_step_costate(problem, zeta_rows, u, brake, lam_j, t_j):
    """The co-state (cost units) at the cycle nodes from the co-states ``lam_j`` of the nodes'
    intervals at times ``t_j``, by the half-step correction with ``dH/dzeta`` at the node."""
    p = problem
    N = p.n_steps
    u_row = np.concatenate([u, [u[-1]]])
    bus = p.P_req_W + brake
    bus_row = np.concatenate([bus, [bus[-1]]])
    exo = p.exogenous()
    exo_row = np.hstack([exo, exo[:, -1:]])
    (hx,) = p.evaluate("hamiltonian_x", zeta_rows, u_row, bus_row, p.t_s, exo_row, lam_j)
    return lam_j - (p.t_s - t_j) * hx


def rk4_adjoint_costate(problem, substeps, zeta_rows, u, brake, lam):
    """The co-state (cost units) at the cycle nodes of the one-step RK4 defect (``substeps`` RK4
    substeps per step): the exact discrete adjoint ``lambda_k = C_x + lambda_{k+1} (1 + F_x)``
    from the step multipliers ``lam`` (the co-state at each step's end node).

    ``F_x, C_x`` by the numpy translation of the step's derivative Function over every step
    (:func:`hevoc.numeric.numpy_function`; CasADi's map for an operation it does not know): the
    truck's 31,200-step shift 0.33 s -> ~0.04 s through CasADi's mapped virtual machine before."""
    p = problem
    N = p.n_steps
    bus = p.P_req_W + brake
    Fx, Cx = _adjoint_derivatives(p, substeps)(zeta_rows[:-1], u, bus, p.t_s[:-1], p.h_s, p.exogenous())
    return np.concatenate([Cx + lam[:N] * (1.0 + Fx), [lam[N - 1]]])


def _adjoint_derivatives(problem, substeps):
    """``(zeta, P, P_bus, t, h, exo) -> (F_x, C_x)`` on arrays over the steps (``exo`` as
    ``(rows, steps)``): the derivatives in the SOE of the RK4 step's SOE increment and cost."""
    inc = problem.rk4_increment(substeps)
    zs_, ps_ = ca.SX.sym("z"), ca.SX.sym("p")
    args = [zs_, ps_] + [ca.SX.sym(f"a{i}", inc.size_in(i)) for i in range(2, inc.n_in())]
    d_, c_, _ = inc(*args)
    jac = ca.Function("rk4_adjoint", args, [ca.gradient(d_, zs_), ca.gradient(c_, zs_)])
    try:
        evaluate = numpy_function(jac)
    except NotImplementedError:
        evaluate = None

    def derivatives(*values):
        n = np.size(values[0])
        if evaluate is not None:
            return tuple(np.broadcast_to(np.asarray(o, dtype=float), (n,)) for o in evaluate(*values))
        out = jac.map(n)(*[v if np.ndim(v) > 1 else row(v) for v in values])
        return tuple(np.asarray(o).ravel() for o in out)

    return derivatives


def radau_costate(lam, weights, extrap, first):
    """The co-state at the cycle nodes of a Radau transcription from the scaled multipliers
    ``lam`` (interval by interval, ``d`` points each) and the quadrature ``weights``: each node's
    value extrapolated (``extrap``) from the points of the interval ``first`` starting there, the
    last node's the last point's."""
    d = len(weights)
    lam_pts = lam.reshape(-1, d) / weights  # [interval, point]
    return np.concatenate([lam_pts[first] @ extrap, [lam_pts[-1, d - 1]]])


def costate_guess(tr, u_steps, zeta_nodes, objective_scale, n_g):
    """Multipliers ``(lam_x, lam_g)`` of the NLP of transcription ``tr`` consistent with a
    constant co-state guess (PMP at the guess's interior steps), or ``(None, None)`` when the
    guess has no interior step."""
    p = tr.p
    N = p.n_steps
    zk = zeta_nodes[:-1]
    ex = p.exogenous()
    bus = p.P_bus_W
    t = p.t_s[:-1]
    Lp, _ = p.evaluate("hamiltonian_u", zk, u_steps, bus, t, ex, np.zeros(N))
    (fp,) = p.evaluate("soe_rate_du", zk, u_steps)
    interior = (u_steps > p.P_lo_W + 1.0) & (u_steps < p.P_hi_W - 1.0) & (np.abs(fp) > 0)
    if not interior.any():
        return None, None
    lam = median(-Lp[interior] / fp[interior])
    Hp, _ = p.evaluate("hamiltonian_u", zk, u_steps, bus, t, ex, np.full(N, lam))
    lam_g = np.zeros(n_g)
    scale = tr.D * objective_scale
    lam_g[: tr.n_defects] = -lam * tr.defect_weights() / scale
    lam_x = np.zeros(tr.ns + N + tr.nb)
    weight = KW * p.h_s / objective_scale
    lam_x[tr.ns:tr.ns + N] = -weight * Hp
    if tr.nb:
        # brake steps: where the guess runs the genset at its minimum, that constraint carries
        # the multiplier, and the brake (at zero) the remainder of its cost gradient
        kb = p.brake_steps
        gmin = p.model.genset.power_min_W
        at_min = u_steps[kb] >= p.P_bus_W[kb] - gmin - 1e-6 * np.maximum(1.0, np.abs(p.P_bus_W[kb]))
        Lbus = p.evaluate("running_cost_bus", zk, u_steps, bus, t, ex)[0][kb]
        mu = np.where(at_min, weight[kb] * Hp[kb], 0.0)
        lam_g[tr.n_defects:tr.n_defects + tr.nb] = mu
        lam_x[tr.ns + kb] = np.where(at_min, 0.0, lam_x[tr.ns + kb])
        lam_x[tr.ns + N:] = -(weight[kb] * Lbus + mu)
    return lam_x, lam_g
