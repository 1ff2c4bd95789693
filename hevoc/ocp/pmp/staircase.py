"""Shooting on a staircase: the root of a terminal residual that is piecewise constant in the co-state.

Over a finite candidate set (the tabulated rollout: the grid's exact minimum, discrete controls
enumerated) every step's control is a piecewise-constant function of the initial co-state, so the
final state is too: a staircase. Bisection or regula falsi on it ends at a jump, after some forty
to eighty rollouts that narrow the bracket to rounding (the jump's two sides are whole plateaus,
one rollout each would do). A rollout that reports its *plateau* (:class:`~hevoc.ocp.pmp.rollouts.Plateaus`:
the interval of the co-state over which every step keeps its control, from each step's Hamiltonian
gaps to its other candidates, the co-states affine in it along the fixed trajectory) tells the
shooting where the next different rollout is: :func:`staircase_root` steps by Illinois regula
falsi between the facing edges of the two plateaus that bracket the root, each trial landing on a
new plateau, until the plateaus touch (the jump, found exactly) or a plateau holds the root (the
residual's co-state part ``s (lam_N - phi_x)`` moves on a plateau: its zero there is computed, not
searched).

The first bracket comes as :func:`hevoc.roots.find_root`'s (the shared root finder of both PMPs):
a narrow round of :data:`hevoc.roots.NEAR_OFFSETS` around the estimate (three rollouts), then a
round around the secant's root through it, then the wide rounds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...errors import SolverError
from ...roots import NEAR_OFFSETS, OFFSETS

__all__ = ["StairResult", "staircase_root"]

#: two plateaus closer than this (relative to the co-state) touch: the jump is found
_TOUCH_REL = 1e-12
#: a trial co-state is kept this far (relative) inside the unexplored gap between two plateaus
_MARGIN_REL = 1e-13
#: the round after a narrow one that kept its sign: around the secant's root, relative to its
#: distance from the estimate
_SECANT_OFFSETS = np.array([-0.5, 0.0, 0.5])


@dataclasses.dataclass
class StairResult:
    """What :func:`staircase_root` found: ``root`` (a co-state whose residual meets ``tol``) or,
    where the residual jumps across zero, ``below``/``above``: a co-state on each side of the jump,
    each on its plateau's edge towards it (to :data:`_MARGIN_REL`), with their residuals;
    ``evaluations`` the co-states evaluated."""

    root: float | None
    below: float | None
    above: float | None
    r_below: float | None
    r_above: float | None
    evaluations: int


class _Found(Exception):
    def __init__(self, value):
        self.value = value


def staircase_root(fun, guess, scale, tol, what, *, budget=60, rounds=12) -> StairResult:
    """Root or jump of a non-decreasing, piecewise-constant-in-steps residual of a co-state.

    Parameters
    ----------
    fun : callable
        ``values -> (r, lo, hi, zero)``, arrays like ``values``: the residual at each co-state, the
        plateau ``[lo, hi]`` it lies on, and the co-state on that plateau where the residual is zero
        (NaN where it has none there).
    guess, scale : float
        The bracketing starts with ``guess + max(|guess|, |scale|) NEAR_OFFSETS``; if the residual keeps its sign
        there, three co-states around the root of the secant through that round, then
        ``guess + scale OFFSETS``, widened fourfold per round (``rounds`` rounds).
    tol : float
        Tolerance on the residual.
    what : str
        What the root is, for the error messages.
    budget : int
        Regula falsi trials between the bracketing plateaus.

    Returns
    -------
    StairResult

    Raises
    ------
    SolverError
        ``"no_bracket"``, ``"no_admissible_control"`` (a non-finite residual), or ``"no_root"``: the
        trials ran out before the plateaus touched.

    Examples
    --------
    A staircase of unit steps, rising by 1 at every integer, zero nowhere:

    >>> import numpy as np
    >>> def stairs(c):
    ...     c = np.asarray(c, dtype=float)
    ...     return np.floor(c) - 2.5, np.floor(c), np.floor(c) + 1.0, np.full(c.shape, np.nan)
    >>> res = staircase_root(stairs, 0.3, 1.0, 1e-12, "a step")
    >>> round(res.below, 9), round(res.above, 9), res.r_below, res.r_above
    (3.0, 3.0, -0.5, 0.5)

    The same stairs with the plateau [7, 8) holding a zero at 7.25 (a final state inside its
    window, the co-state part of the residual moving on the plateau):

    >>> def window(c):
    ...     r, lo, hi, zero = stairs(c)
    ...     on = lo == 7.0
    ...     return np.where(on, c - 7.25, r - 4.0), lo, hi, np.where(on, 7.25, np.nan)
    >>> res = staircase_root(window, 0.3, 1.0, 1e-12, "a step")
    >>> res.root, res.below
    (7.25, None)
    """
    evals = 0
    pts: list = []  # (c, r, lo, hi)

    def ev(cands):
        nonlocal evals
        cands = np.atleast_1d(np.asarray(cands, dtype=float))
        r, lo, hi, zero = (np.asarray(v, dtype=float) for v in fun(cands))
        evals += cands.size
        if np.any(~np.isfinite(r)):
            raise SolverError(f"PMP: {what}: a rollout has no admissible control (residual not finite)",
                              status="no_admissible_control", iterations=evals)
        for c, rc, a, b, z in zip(cands, r, lo, hi, zero):
            if rc == 0.0 or abs(rc) <= tol:
                raise _Found(float(c))
            if np.isfinite(z):
                raise _Found(float(z))
            pts.append((float(c), float(rc), float(min(a, c)), float(max(b, c))))

    def bracket():
        neg = [p for p in pts if p[1] < 0]
        pos = [p for p in pts if p[1] > 0]
        if neg and pos:
            return max(neg, key=lambda p: p[0]), min(pos, key=lambda p: p[0])
        return None

    try:
        ev(guess + max(abs(guess), abs(scale)) * NEAR_OFFSETS)
        br = bracket()
        if br is None:  # the secant through the narrow round, three co-states around its root
            (c0, r0, *_), (c1, r1, *_) = pts[0], pts[-1]
            if r1 != r0:
                c = c0 - r0 * (c1 - c0) / (r1 - r0)
                if np.isfinite(c) and c != guess:
                    ev(c + abs(c - guess) * _SECANT_OFFSETS)
                    br = bracket()
        width = scale
        for _ in range(rounds if br is None else 0):
            ev(guess + width * OFFSETS)
            br = bracket()
            if br is not None:
                break
            width *= 4.0
        if br is None:
            raise SolverError(f"PMP: could not bracket {what} around {guess:g}", status="no_bracket",
                              iterations=evals)
        a, b = br
        ra, rb, side = a[1], b[1], 0
        for _ in range(budget):
            lo, hi = a[3], b[2]  # the facing edges of the two plateaus (an unbounded one: its point)
            lo, hi = (lo if np.isfinite(lo) else a[0]), (hi if np.isfinite(hi) else b[0])
            ref = max(abs(lo), abs(hi), 1e-300)
            if hi - lo <= _TOUCH_REL * ref:
                return _edges(a, b, evals)
            m = _MARGIN_REL * ref
            c = (lo * rb - hi * ra) / (rb - ra)
            c = min(max(c, lo + m), hi - m) if hi - lo > 2 * m else 0.5 * (lo + hi)
            before = len(pts)
            ev([c])
            p = pts[before]
            if p[1] < 0:
                a, ra = p, p[1]
                if side == -1:
                    rb /= 2
                side = -1
            else:
                b, rb = p, p[1]
                if side == 1:
                    ra /= 2
                side = 1
    except _Found as found:
        return StairResult(found.value, None, None, None, None, evals)
    raise SolverError(f"PMP: {what}: the plateaus around the jump did not meet in {budget} trials",
                      status="no_root", iterations=evals)


def _edges(a, b, evals) -> StairResult:
    """The co-states on the facing edges of the plateaus ``a`` (below the jump) and ``b`` (above)."""
    ref = max(abs(a[3]), abs(b[2]), 1e-300)
    m = _MARGIN_REL * ref
    lo_c, hi_c = max(a[0], a[3] - m), min(b[0], b[2] + m)
    return StairResult(None, lo_c, hi_c, a[1], b[1], evals)
