"""The terminal residuals (:class:`Terminal`) and the whole-horizon solution (:class:`Trajectory`)."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ...numeric import array_function

__all__ = ["Terminal", "Trajectory"]

#: share of a state's final window that a co-state residual of the co-state's scale weighs
_WINDOW_SHARE = 1e-3


class Terminal:
    """The terminal residuals, each increasing in its state's co-state (the complementarity form of
    :mod:`hevoc.ocp.pmp`, *Shooting*)."""

    def __init__(self, ocp, tol, lam_scale) -> None:
        self.ocp = ocp
        span = ocp.x_final_hi - ocp.x_final_lo
        wide = np.where(np.isfinite(span) & (span > 0), span, np.maximum(1.0, np.abs(ocp.x0)))
        #: tolerance of each state's residual (state units)
        self.tol_x = tol * wide
        #: co-state units -> state units: a co-state residual of ``lam_scale`` weighs 1e-3 of the
        #: final window, so the complementarity form saturates (meets the window's edges) only for
        #: co-states a thousand times off; the tolerance on the co-state is then 1e3 tol lam_scale
        self.s = _WINDOW_SHARE * wide / np.maximum(np.abs(lam_scale), 1e-300)
        xf = ca.SX.sym("xf", ocp.functions.nx)
        self._phi_x = array_function(ca.Function("phi_x", [xf], [ocp.terminal(xf)[1]]))

    def __call__(self, i, xN, lamN):
        """Residual of state ``i`` for final states ``xN`` ``(nx, B)`` and co-states ``lamN``."""
        phi_x = np.broadcast_to(self._phi_x(xN)[0], np.shape(lamN))[i]
        a = self.s[i] * (lamN[i] - phi_x)
        lo, hi = self.ocp.x_final_lo[i] - xN[i], self.ocp.x_final_hi[i] - xN[i]
        return np.median(np.stack(np.broadcast_arrays(a, lo, hi)), axis=0)

    def costate_zero(self, i, xN, lamN, dlamN):
        """Where the residual of state ``i`` is zero on a plateau of rollouts (final states ``xN``
        ``(nx, B)`` fixed, final co-states ``lamN + t dlamN``, ``t`` the change of the shot co-state):
        ``t`` with ``lamN_i + t dlamN_i = phi_x``, where the final state lies inside its window (the
        residual is then its co-state part), NaN elsewhere (a fixed final state, or outside)."""
        phi_x = np.broadcast_to(self._phi_x(xN)[0], np.shape(lamN))[i]
        inside = (self.ocp.x_final_lo[i] < xN[i]) & (xN[i] < self.ocp.x_final_hi[i])
        with np.errstate(all="ignore"):
            t = (phi_x - lamN[i]) / dlamN[i]
        return np.where(inside & np.isfinite(t), t, np.nan)


@dataclasses.dataclass
class Trajectory:
    """A whole-horizon solution: ``X`` ``(nx, N + 1)``, ``U``, ``D``, ``Lam``, the touching steps
    (the primary co-state's jumps) and the rollouts it took."""

    X: np.ndarray
    U: np.ndarray
    D: np.ndarray
    Lam: np.ndarray
    touches: list
    evals: int
    #: per arc, the primary co-state of its terminal root and of its tangency root (warm starts)
    hints: list = dataclasses.field(default_factory=list)
    #: the terminal residual where the final root was taken at a jump of the residual inside the
    #: final window (:func:`hevoc.roots.find_root`'s ``accept``), else None
    terminal_jump: float | None = None
    #: where a fixed final state was landed on across a jump by breaking the Hamiltonian's ties
    #: (:func:`hevoc.ocp.pmp.ties.break_ties`): the co-state bracket, the switched steps, the gap
    #: closed; else None
    ties: dict | None = None
