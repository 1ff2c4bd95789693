"""The interface of PMP's arc algorithms and the result they return.

An arc algorithm builds the state-constrained trajectory of the one-state problem from the
shared arc model: arcs on which the co-state follows ``lambda' = -dH/dzeta``, joined where the
trajectory touches an SOE bound (the co-state jumps there). :class:`ArcAlgorithm` is what
:func:`hevoc.pmp.solve_pmp` asks of one; the two are :class:`hevoc.pmp.tangency.TangencyArcs`
and :class:`hevoc.pmp.contact.ContactArcs`.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

__all__ = ["ArcResult", "ArcAlgorithm"]


@dataclasses.dataclass
class ArcResult:
    """The trajectory an arc algorithm built.

    Attributes
    ----------
    zeta : ndarray (N+1,)
        SOE per node.
    u : ndarray (N,)
        Storage power per step, W.
    lam : ndarray (N+1,)
        Co-state per node in cost units per unit SOE; at a node where an arc starts, the new
        arc's (the right limit).
    touches : list of int
        The nodes where a new arc starts (the co-state's jumps).
    evaluations : int
        Rollouts computed (one per co-state tried).
    status : str
        ``"converged"``, or what is wrong with the trajectory: ``"leaves_soe_bounds"``,
        ``"terminal_condition_not_met"``.

    Examples
    --------
    >>> import numpy as np
    >>> r = ArcResult(np.full(3, 0.35), np.zeros(2), np.full(3, -2400.0), [], 11, "converged")
    >>> len(r.touches) + 1, r.status  # arcs
    (1, 'converged')
    """

    zeta: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    touches: list
    evaluations: int
    status: str = "converged"


class ArcAlgorithm(Protocol):
    """What an arc algorithm provides.

    Attributes
    ----------
    diagnostics : dict
        Figures the Solution reports besides the arcs (e.g. the name of the construction).

    Examples
    --------
    >>> from hevoc.pmp.contact import ContactArcs
    >>> from hevoc.pmp.tangency import TangencyArcs
    >>> all(callable(a(1e-10).solve) for a in (TangencyArcs, ContactArcs))
    True
    """

    diagnostics: dict

    def solve(self, problem, model, lambda_estimate: float, terminal) -> ArcResult:
        """The trajectory of ``problem`` on ``model`` (:class:`hevoc.rollout.ArcModel`) from the
        co-state estimate ``lambda_estimate`` (cost units) that meets ``terminal``
        (:class:`hevoc.pmp.shooting.TerminalCondition`); raises :class:`hevoc.SolverError` where
        the algorithm cannot build one."""
        ...
