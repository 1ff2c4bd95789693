"""The root finder of co-state shooting: batched bracketing, then Illinois regula falsi.

Both PMPs (:mod:`hevoc.pmp`, one state; :mod:`hevoc.ocp.pmp`, a co-state per state) shoot on a
co-state whose residual (a terminal condition, a tangency) is monotone in it. A rollout of a batch
of co-states costs little more than one, so the bracket is searched a batch at a time: ``fun`` is
called on ``guess + scale * offsets``, the bracket widened fourfold until the residual changes sign;
then :func:`hevoc.numeric.illinois` on the bracket nearest ``guess``, one co-state per call. A
residual that still exceeds ``1e3 tol`` at the end jumps across zero (a control constraint or a
discrete control switching with the co-state): an error, unless ``accept`` takes one of the
co-states tried.

The two callers differ in details, each a parameter here: the x-tolerance of Illinois
(``xtol_rel * max(xtol_floor, |a|, |b|)``: ``1e-13 * max(1, |a|, |b|)`` for the one-state PMP,
``1e-14 * max(|a|, |b|)`` for the general one), whether a non-finite residual stops the search
(``require_finite``: the general PMP's rollouts mark a step without an admissible control so), the
bracketing offsets (a warm start uses three), ``accept`` and the advice of the error message.
"""

from __future__ import annotations

import numpy as np

from .errors import SolverError
from .numeric import illinois

__all__ = ["OFFSETS", "NEAR_OFFSETS", "find_root"]

#: relative offsets of a bracketing round (one batch of ``fun`` per round)
OFFSETS = np.array([-2.0, -1.0, -0.5, -0.2, -0.05, 0.0, 0.05, 0.2, 0.5, 1.0, 2.0])
#: the first bracketing round of a shooting from a good estimate, relative to its magnitude: three
#: co-states next to it (the one-state PMP's stationarity estimate is within 1e-9 of the root on UDDS
#: and HWFET charge-sustaining, 0.5 % on US06); the wide rounds of :data:`OFFSETS` follow if the
#: residual keeps its sign there
NEAR_OFFSETS = np.array([-1e-3, 0.0, 1e-3])


def find_root(fun, guess, scale, tol, what, *, budget=80, offsets=OFFSETS, xtol_rel=1e-14, xtol_floor=0.0,
              require_finite=False, accept=None, advice="", rounds=12):
    """Root of a monotone scalar function: batched bracketing around ``guess``, then Illinois.

    Parameters
    ----------
    fun : callable
        Maps an array of co-states to the array of their residuals.
    guess : float
        Where the bracketing starts.
    scale : float
        The first round's candidates are ``guess + scale * offsets`` (``scale`` > 0), widened
        fourfold per round until the residual changes sign (``rounds`` rounds at most).
    tol : float
        Tolerance on the residual (> 0); a residual above ``1e3 tol`` when Illinois stops is a jump.
    what : str
        What the root is, for the error messages.
    budget : int
        Illinois iterations.
    offsets : ndarray
        Relative offsets of a bracketing round, increasing.
    xtol_rel, xtol_floor : float
        Illinois stops when the bracket ``[a, b]`` is narrower than
        ``xtol_rel * max(xtol_floor, |a|, |b|)``.
    require_finite : bool
        A non-finite residual in a bracketing round raises (``"no_admissible_control"``).
    accept : callable, optional
        ``co-states -> bool array``: their rollouts meet the terminal conditions without a root
        (e.g. they end inside a final window). If the residual jumps and ``accept`` takes one of
        the co-states Illinois tried, the one of smallest residual is returned and ``accept.jump``
        set to its residual.
    advice : str
        Appended to the message of a residual that jumps (what to do about it).
    rounds : int
        Bracketing rounds before ``"no_bracket"`` (12: a bracket up to ``4**11`` times the first).

    Returns
    -------
    root : float
    evaluations : int
        Co-states evaluated.

    Raises
    ------
    SolverError
        ``"no_bracket"``: no sign change found; ``"no_root"``: the residual jumps across zero;
        ``"no_admissible_control"``: a non-finite residual (with ``require_finite``).

    Examples
    --------
    >>> root, n = find_root(lambda x: x**3 - 8.0, 1.0, 1.0, 1e-12, "a cube root")
    >>> round(root, 12), n > 0
    (2.0, True)
    >>> find_root(lambda x: np.sign(x - 0.3), 0.0, 1.0, 1e-12, "a step")
    Traceback (most recent call last):
    ...
    hevoc.errors.SolverError: PMP: a step has no root in [0.2, 0.5]: the residual jumps there (|residual| 1 > 1e-09)
    >>> on = lambda cs: np.abs(cs - 0.3) < 1e-6  # e.g. rollouts that end inside a final window
    >>> root, n = find_root(lambda x: np.sign(x - 0.3), 0.0, 1.0, 1e-12, "a step", accept=on)
    >>> abs(root - 0.3) < 1e-6, on.jump  # the tried co-state of smallest residual the window takes
    (True, 1.0)
    >>> find_root(lambda x: np.where(x > 1.5, np.nan, x - 1.0), 1.0, 1.0, 1e-12, "x", require_finite=True)
    Traceback (most recent call last):
    ...
    hevoc.errors.SolverError: PMP: x: a rollout has no admissible control (residual not finite)
    """
    evals = 0
    for _ in range(rounds):
        cands = guess + scale * offsets
        r = fun(cands)
        evals += cands.size
        if require_finite and np.any(~np.isfinite(r)):
            raise SolverError(f"PMP: {what}: a rollout has no admissible control (residual not finite)",
                              status="no_admissible_control", iterations=evals)
        exact = np.flatnonzero(r == 0)
        if exact.size:
            return float(cands[exact[0]]), evals
        change = np.flatnonzero(np.sign(r[:-1]) != np.sign(r[1:]))
        if change.size:
            i = change[np.argmin(np.abs(cands[change] - guess))]
            a, b, fa, fb = cands[i], cands[i + 1], r[i], r[i + 1]
            break
        scale *= 4.0
    else:
        raise SolverError(f"PMP: could not bracket {what} around {guess:g}", status="no_bracket", iterations=evals)
    tried = [(a, fa), (b, fb)]

    def one(c):
        rc = fun(np.array([c]))[0]
        tried.append((c, rc))
        return rc

    root, n, res = illinois(one, a, b, fa, fb, tol, xtol_rel * max(xtol_floor, abs(a), abs(b)), budget)
    if not abs(res) <= 1e3 * tol and accept is not None:
        cs, rs = np.array([c for c, _ in tried]), np.array([rc for _, rc in tried])
        ok = np.asarray(accept(cs), dtype=bool)
        if ok.any():
            j = np.flatnonzero(ok)[np.argmin(np.abs(rs[ok]))]
            accept.jump = float(abs(rs[j]))
            return float(cs[j]), evals + n + cs.size
    if not abs(res) <= 1e3 * tol:
        raise SolverError(f"PMP: {what} has no root in [{a:.10g}, {b:.10g}]: the residual jumps there "
                          f"(|residual| {abs(res):.3g} > {1e3 * tol:g}){advice}", status="no_root",
                          iterations=evals + n)
    return root, evals + n
