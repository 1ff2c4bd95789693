"""The uncontrolled end of a horizon: trailing steps whose every feasible candidate moves the state
the same way (a car at rest at the end of a cycle: no torque to split, the accessories drain the
pack whatever the controls say).

No arc of such a step can land on a final value, so a DP that lands on the terminal condition at
its last step (:func:`~hevoc.ocp.dp.terminal.final_step`) has nothing to land with there, and on a
grid the feasible band shrinks by a node at every such step (an end state between a feasible node
and an infeasible one reads a penalised value) until no node is left. The remedy is to land at
the last step that moves the state: the trailing steps are a fixed map ``x_N = F(x_m)`` of the
state after the last controlled step ``m - 1``, so the terminal condition is ``F(x_m)`` in the
final window (``F`` increasing: its inverse maps the window to one of ``x_m``), and the trailing
cost plus ``phi(F(x_m))`` is the terminal cost of the shortened problem (:func:`split_tail`).
After the solve, :func:`extend` runs the tail forward from the solution's last state.

Only a one-state problem is shortened (the inverse of a 2-D map of a window is no box).

Examples
--------
>>> from hevoc.ocp.parallel import parallel_ocp
>>> ocp = parallel_ocp(speed_mps=[0.0, 3.0, 5.0, 0.0, 0.0], mode="cs")
>>> uncontrolled_tail(ocp)  # steps 3 and 4 at rest (step 2 brakes from 5 m/s to rest: it moves the SOC)
2
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ...errors import SolverError
from ..candidates import step_candidates
from ..problem import OCP

__all__ = ["uncontrolled_tail", "split_tail", "extend", "Tail"]

#: relative spread of the candidates' increments (of the state's span) below which a step has no
#: authority over the state
_SAME = 1e-12
#: Newton iterations of the inverse of the tail map
_NEWTON = 30


def _step_choice(ocp, k, x):
    """The first feasible candidate of step ``k`` at state ``x``, and whether every feasible
    candidate moves the state alike: ``(u, d, uncontrolled)``; ``(None, None, False)`` if none is
    feasible."""
    fn = ocp.functions
    c = step_candidates(ocp, k, np.asarray(x, dtype=float)[:, None], points=3)
    ok = c.feasible[0]
    if not ok.any():
        return None, None, False
    dx, _, _ = fn.numpy("rk4_increment")(np.asarray(x, dtype=float)[:, None, None], c.U, c.D,
                                         ocp.W[:, k:k + 1, None], np.array([[[ocp.h_s[k]]]]))
    dx = np.broadcast_to(dx, (fn.nx,) + c.feasible.shape)[:, 0][:, ok]
    span = np.max(ocp.x_hi, axis=1) - np.min(ocp.x_lo, axis=1)
    span = np.where(np.isfinite(span) & (span > 0), span, 1.0)
    same = bool(np.all(np.ptp(dx, axis=1) <= _SAME * span))
    j = int(np.flatnonzero(ok)[0])
    return c.U[:, 0, j], c.D[:, 0, j], same


def uncontrolled_tail(ocp) -> int:
    """The number of trailing steps without authority over the state (0 for a problem with more
    than one state, or when the last step moves it), probed at the initial state and at the middle
    of the final window."""
    if ocp.functions.nx != 1:
        return 0
    lo, hi = ocp.x_final_lo, ocp.x_final_hi
    probes = [ocp.x0] + ([0.5 * (lo + hi)] if np.all(np.isfinite(lo + hi)) else [])
    n = 0
    for k in range(ocp.n_steps - 1, 0, -1):
        if not all(_step_choice(ocp, k, x)[2] for x in probes):
            break
        n += 1
    return n


@dataclasses.dataclass
class Tail:
    """The trailing steps ``m..N-1`` (``m = N - n``) of a problem, their held controls (the first
    feasible candidate: every feasible one moves the state alike) and the shortened problem."""

    m: int
    U: np.ndarray
    D: np.ndarray
    short: OCP


def _tail_map(ocp, m, U, D):
    """SX ``x_m -> (x_N, cost of the steps m..N-1)`` with the controls held."""
    fn = ocp.functions
    x = ca.SX.sym("x", fn.nx)
    y, cost = x, ca.SX(0.0)
    for j, k in enumerate(range(m, ocp.n_steps)):
        y, c, _ = fn.rk4(y, U[:, j], D[:, j], ocp.W[:, k], ocp.h_s[k])
        cost = cost + c
    return x, y, cost


def _invert(F, target, guess, tol):
    """``x`` with ``F(x) = target`` (a scalar increasing map; Newton on its CasADi Jacobian)."""
    x = float(guess)
    for _ in range(_NEWTON):
        y, dy = (float(v) for v in F(x))
        if not (np.isfinite(y) and dy > 0):
            raise SolverError(f"the uncontrolled end of the horizon is not an increasing map of the state (value "
                              f"{y!r}, slope {dy!r} at {x!r})", status="tail_not_invertible")
        step = (target - y) / dy
        x += step
        if abs(step) <= tol:
            return x
    raise SolverError(f"the uncontrolled end of the horizon could not be inverted at {target!r}",
                      status="tail_not_invertible")


def split_tail(ocp, n: int) -> Tail:
    """The problem without its ``n`` uncontrolled trailing steps: the terminal condition mapped back
    through the tail (a window to a window, a fixed value to a value) and the tail's cost plus the
    terminal cost at ``F(x_m)`` as its terminal cost."""
    fn = ocp.functions
    N = ocp.n_steps
    m = N - n
    name = ocp.state_names[0]
    # the held controls, chosen along the tail from the middle of the final window
    xs = 0.5 * (ocp.x_final_lo + ocp.x_final_hi) if np.all(np.isfinite(ocp.x_final_lo + ocp.x_final_hi)) else ocp.x0
    U, D = np.zeros((fn.nu, n)), np.zeros((fn.nd, n))
    x = np.asarray(xs, dtype=float)
    for j, k in enumerate(range(m, N)):
        u, d, _ = _step_choice(ocp, k, x)
        if u is None:
            raise SolverError(f"no feasible control at step {k} of the uncontrolled end of the horizon",
                              status="infeasible_tail")
        U[:, j], D[:, j] = u, d
        x = x + np.asarray(fn.numpy("rk4_increment")(x[:, None], u[:, None], d[:, None], ocp.W[:, k:k + 1],
                                                      np.array([[ocp.h_s[k]]]))[0])[:, 0]
    xs_, y, cost = _tail_map(ocp, m, U, D)
    F = ca.Function("tail", [xs_], [y, ca.jacobian(y, xs_)])
    span = float(np.max(ocp.x_hi) - np.min(ocp.x_lo))
    tol = 1e-14 * (span if np.isfinite(span) and span > 0 else 1.0)
    drift = float(F(ocp.x0)[0]) - float(ocp.x0[0])
    kind = ocp.final_kind[name]
    if kind == "free":
        final = {name: "free"}
    elif ocp.x_final_lo[0] == ocp.x_final_hi[0]:
        final = {name: _invert(F, float(ocp.x_final_lo[0]), ocp.x_final_lo[0] - drift, tol)}
    else:
        lo, hi = ocp.x_final_lo[0], ocp.x_final_hi[0]
        a = _invert(F, float(lo), lo - drift, tol) if np.isfinite(lo) else -np.inf
        b = _invert(F, float(hi), hi - drift, tol) if np.isfinite(hi) else np.inf
        final = {name: (max(a, ocp.x_lo[0, m]), min(b, ocp.x_hi[0, m]))}
    phi = ca.Function("phi_tail", [xs_], [cost + ocp.terminal(y)[0]])
    bounds = {name: (ocp.x_lo[0, :m + 1], ocp.x_hi[0, :m + 1])}
    short = OCP(ocp.model, time_s=ocp.t_s[:m + 1], signals=dict(zip(ocp.model.signal_names, ocp.W[:, :m])),
                initial={name: float(ocp.x0[0])}, final=final, bounds=bounds,
                terminal_cost=lambda xf: phi(getattr(xf, name)), mode=ocp.mode, name=ocp.name,
                soe_correction_gpu=ocp.soe_correction_gpu, grams_per_unit=ocp.grams_per_unit)
    return Tail(m, U, D, short)


def extend(ocp, tail: Tail, X, U, D, Lam):
    """The short problem's trajectory ``(X, U, D, Lam)`` continued over the tail: the held
    controls, the states by the model's step, the co-state carried back exactly through each held
    step (``lam_k = lam_{k+1} dx_{k+1}/dx_k``, one state) from its value at ``x_m``."""
    fn = ocp.functions
    N, m = ocp.n_steps, tail.m
    Xf = np.concatenate([X, np.zeros((fn.nx, N - m))], axis=1)
    Lf = np.concatenate([Lam, np.full((fn.nx, N - m), np.nan)], axis=1)
    xs = ca.SX.sym("x", fn.nx)
    for j, k in enumerate(range(m, N)):
        step = ca.Function("s", [xs], [ca.jacobian(fn.rk4(xs, tail.U[:, j], tail.D[:, j], ocp.W[:, k],
                                                            ocp.h_s[k])[0], xs)])
        Xf[:, k + 1] = np.asarray(fn.numpy("rk4")(Xf[:, k:k + 1], tail.U[:, j:j + 1], tail.D[:, j:j + 1],
                                                    ocp.W[:, k:k + 1], np.array([[ocp.h_s[k]]]))[0])[:, 0]
        if np.isfinite(Lf[0, k]):
            Lf[0, k + 1] = Lf[0, k] / float(step(Xf[:, k]))
    return Xf, np.concatenate([U, tail.U], axis=1), np.concatenate([D, tail.D], axis=1), Lf
