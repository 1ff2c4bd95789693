"""A fixed final state across a jump of the shooting: the Hamiltonian's ties broken step by step.

With discrete controls (a gear, the engine on or off) the final state is a discontinuous function
of the initial co-state: at some ``lambda0`` a step's minimiser switches between two controls of
(nearly) equal Hamiltonian, the state moves by a finite amount and the final state jumps over its
target. Bisection finds the jump (``[lam_a, lam_b]`` a few ulps wide); at that co-state every step
whose Hamiltonian is nearly tied between its minimiser and a control that moves the state towards
the target is a switch that costs little. :func:`break_ties` takes the rollout of the bracket's end
nearer the target and

1. prices every step's alternatives (the shared candidates at its state) by the Hamiltonian they
   give up per unit of the primary state they gain towards the target,
   ``r = (H_alt - H_best) / |dx_alt - dx_best|`` (``H = cost + lam^T dx`` with the rollout's
   co-states: the minimum principle's own exchange rate);
2. switches the steps in the order of ``r`` (the nearest ties first) while the predicted final
   state stays short of the target;
3. lands on the target with the continuous control of the next steps in that order: along the
   segment from the step's control to its alternative of the same discrete combination (a root of
   the final state in the segment's position, the whole horizon re-simulated by the model's step),
   a full segment where one is not enough.

The result satisfies the fixed final condition to the shooting's tolerance, and the extra cost over
the rollout is what the ties price it (first order in the gap it closes). It is a construction at
the co-state of the jump, not a root: the Solution's ``terminal_ties`` diagnostic counts the
switched steps.
"""

from __future__ import annotations

import numpy as np

from ...errors import SolverError
from ...numeric import illinois
from ..candidates import step_candidates

__all__ = ["break_ties"]

#: least gain of the primary state (relative to its tolerance) for an alternative to count
_MIN_GAIN = 1e-3
#: landing segments tried at most
_MAX_LANDINGS = 50


def _arcs(ocp, pf, X, Ug, D):
    """``(dx (nx, P, C), cost (P, C), feasible (P, C), u (nu, P, C))`` of the controls at each step's state."""
    n = ocp.n_steps
    dx, cost, _, feas, u = pf.numpy("arc")(X[:, :n, None], Ug, D, ocp.W[:, :, None], ocp.h_s[None, :, None])
    shape = np.broadcast_shapes(np.shape(cost[0]), Ug.shape[1:])
    return (np.broadcast_to(dx, (ocp.functions.nx,) + shape), np.broadcast_to(cost[0], shape),
            np.broadcast_to(feas[0] > 0.5, shape), np.broadcast_to(u, (ocp.functions.nu,) + shape))


def break_ties(ocp, pf, st, X, U, D, Lam, *, control_points, tol_x, candidates=None):
    """The trajectory ``(X, U, D, switched)`` that lands the primary state exactly on its fixed
    final value from the rollout ``X, U, D, Lam`` of a co-state at the jump (see the module
    docstring); ``switched``: the steps whose control was changed. ``candidates``: the rollout
    strategy's own candidates at each step's state where it has them (``X -> (Ug, D, dx, cost,
    feasible, u)``, :meth:`hevoc.ocp.pmp.tabulated.TabulatedRollout.candidates_along`: the ones its
    rollouts chose among, evaluated once per distinct candidate), else the shared candidates of
    :func:`~hevoc.ocp.candidates.step_candidates` with the model's arcs by numpy.

    Raises
    ------
    SolverError
        ``status="no_root"``: the candidates cannot close the gap, or the landed trajectory leaves
        a constraint.
    """
    fn = ocp.functions
    p, n = st.primary, ocp.n_steps
    target = float(ocp.x_final_lo[p])
    gi = list(fn.gridded)
    steps = np.arange(n)
    if candidates is not None:
        _ug, cand_D, dx, cost, ok, u_full = candidates(X)
    else:
        cand = step_candidates(ocp, steps, X[:, :n], points=control_points)
        cand_D = cand.D
        dx, cost, feas, u_full = _arcs(ocp, pf, X, cand.U[gi], cand.D)
        ok = cand.feasible & feas & np.isfinite(cost) & np.all(np.isfinite(dx), axis=0)
    cur_dx, cur_cost, _, _ = _arcs(ocp, pf, X, U[gi][:, :, None], D[:, :, None])
    lam = Lam[:, :n, None]
    H = cost + np.sum(lam * dx, axis=0)
    H_cur = cur_cost + np.sum(lam * cur_dx, axis=0)
    sgn = np.sign(target - X[p, -1])
    gain = sgn * (dx[p] - cur_dx[p])
    valid = ok & (gain > _MIN_GAIN * tol_x)
    with np.errstate(all="ignore"):
        ratio = np.where(valid, (H - H_cur) / gain, np.inf)
    j = np.argmin(ratio, axis=1)
    r = ratio[steps, j]
    order = np.argsort(r, kind="stable")
    order = order[np.isfinite(r[order])]
    need = sgn * (target - X[p, -1])
    csum = np.cumsum(gain[order, j[order]])
    q = int(np.searchsorted(csum, need))  # switch order[:q] fully, land with the next ones
    U, D = U.copy(), D.copy()
    switched = list(order[:q])
    for k in switched:
        U[:, k], D[:, k] = u_full[:, k, j[k]], cand_D[:, k, j[k]]

    def final(Uc, Dc):
        return float(ocp.simulate(Uc, Dc).x[p, -1])

    xN = final(U, D)
    for s in order[q:q + _MAX_LANDINGS]:
        if abs(xN - target) <= tol_x:
            break
        direction = np.sign(target - xN)
        same = ok[s] & np.all(cand_D[:, s, :] == D[:, s:s + 1], axis=0)
        move = direction * (dx[p, s] - cur_dx[p, s])
        move = np.where(same, move, -np.inf)
        c = int(np.argmax(move))
        if not move[c] > 0:
            continue
        u0, u1 = U[:, s].copy(), u_full[:, s, c]

        def resid(t, s=s, u0=u0, u1=u1):
            Ut = U.copy()
            Ut[:, s] = u0 + t * (u1 - u0)
            return final(Ut, D) - target

        r1 = resid(1.0)
        if np.sign(r1) == np.sign(xN - target) and r1 != 0.0:  # not enough: the whole segment, then the next
            U[:, s] = u1
            xN = r1 + target
            switched.append(s)
            continue
        t, _, res = illinois(resid, 0.0, 1.0, xN - target, r1, tol_x, 1e-15, 100)
        U[:, s] = u0 + t * (u1 - u0)
        xN = res + target
        switched.append(s)
    if not abs(xN - target) <= 1e3 * tol_x:
        raise SolverError(f"PMP: the ties of the Hamiltonian at the jump of lambda0 cannot land "
                          f"{ocp.state_names[p]} on {target:g} (missed by {abs(xN - target):.3g})", status="no_root")
    Xn = ocp.simulate(U, D).x
    _, _, feas_n, _ = _arcs(ocp, pf, Xn, U[gi][:, :, None], D[:, :, None])
    inside = np.all((Xn >= ocp.x_lo - tol_x) & (Xn <= ocp.x_hi + tol_x))
    if not (np.all(feas_n) and inside):
        raise SolverError("PMP: the trajectory landed by breaking the Hamiltonian's ties leaves a constraint",
                          status="no_root")
    return Xn, U, D, sorted(int(k) for k in switched)
