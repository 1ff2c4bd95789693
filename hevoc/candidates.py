"""Candidate storage powers of the one-state grid methods (DP, PMP, the ECMS family).

Each step's candidates span its admissible interval (4.59): ``m`` points from the lower bound
to the highest power without extra friction braking (where good controls lie), then
``BRAKE_POINTS - 1`` more up to the bound that lets the friction brakes take the rest of the
regenerative power (used when the storage is full). Every candidate is admissible and the
resolution adapts to the step.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BRAKE_POINTS", "control_candidates", "candidate_spacing"]

#: points of the braking stretch of the candidate grid, both ends included
BRAKE_POINTS = 6


def _top(problem) -> np.ndarray:
    return np.maximum(problem.P_lo_W, problem.P_hi_nobrake_W)


def control_candidates(problem, m: int, k0: int = 0, k1: int | None = None) -> np.ndarray:
    """Candidate controls of steps ``k0 .. k1 - 1``, W, shape ``(k1 - k0, m + BRAKE_POINTS - 1)``.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> U = control_candidates(p, 11, 0, 3)
    >>> U.shape, bool((U[:, 0] == p.P_lo_W[:3]).all()), bool((U[:, -1] == p.P_hi_W[:3]).all())
    ((3, 16), True, True)
    """
    k1 = problem.n_steps if k1 is None else k1
    s = np.linspace(0.0, 1.0, m)
    lo = problem.P_lo_W[k0:k1, None]
    top = _top(problem)[k0:k1, None]
    hi = problem.P_hi_W[k0:k1, None]
    main = lo + (top - lo) * s[None, :]
    extra = top + (hi - top) * np.linspace(0.0, 1.0, BRAKE_POINTS)[None, 1:]
    return np.hstack([main, extra])


def candidate_spacing(problem, m: int) -> np.ndarray:
    """The widest gap between neighbouring candidates of each step, W (n_steps)."""
    lo, hi, top = problem.P_lo_W, problem.P_hi_W, _top(problem)
    return np.maximum((top - lo) / (m - 1), (hi - top) / (BRAKE_POINTS - 1))
