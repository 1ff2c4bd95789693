"""The pieces of the one-state NLP every transcription and the NLP kernels share: the power unit,
sparse constant matrices, the genset rows of the braking steps and the rows of SOE-dependent
storage limits.

Examples
--------
>>> import casadi as ca
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> U, B = ca.MX.sym("u", p.n_steps), ca.MX.sym("b", p.brake_steps.size)
>>> genset_rows(p, U, B).shape == (p.brake_steps.size, 1)
True
>>> limit_rows(p, ca.SX.sym("P"), [ca.SX.sym("x")]).shape   # a constant V_oc: no limit rows
(0, 1)
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["KW", "sparse", "genset_rows", "genset_variables_hold", "limits_bind_at_step_ends", "limit_rows",
           "step_limit_rows"]

#: the NLP's power unit (W per unit): storage, brake and genset powers are variables in kW
KW = 1000.0


def sparse(rows, cols, values, shape) -> ca.DM:
    """A sparse DM from triplets (never a dense intermediate: sizes grow with the horizon);
    duplicate entries are summed, as interpolation weights need."""
    rows = np.asarray(rows, dtype=np.int64).ravel()
    cols = np.asarray(cols, dtype=np.int64).ravel()
    values = np.broadcast_to(np.asarray(values, dtype=float), rows.shape).ravel()
    if rows.size == 0:
        return ca.DM(int(shape[0]), int(shape[1]))
    return ca.DM.triplet(rows.tolist(), cols.tolist(), ca.DM(values.tolist()),
                         int(shape[0]), int(shape[1]))


def genset_rows(problem, U_kW, B_kW):
    """The genset power of the braking steps in kW, ``P_bus + b - u`` (rows bounded by the
    genset's limits), from the MX storage powers ``U_kW`` (all steps) and brake powers ``B_kW``."""
    kb = problem.brake_steps
    return ca.DM(problem.P_bus_W[kb] / KW) + B_kW - U_kW[kb.tolist()]


def genset_variables_hold(problem) -> bool:
    """Whether an NLP may take the genset power ``g`` of each braking step as its variable instead
    of the storage power (``u = P_bus + b - g``, the brake ``b`` kept): the genset's and the brake's
    limits are then variable bounds, and the genset rows go. The step's own storage bounds
    ``[P_lo, P_hi]`` are not variable bounds then, only the ones ``b`` and ``g`` imply,
    ``[P_bus - P_gen_max, P_bus + b_max - P_gen_min]``; what they leave out is the storage's own
    limit over the SOE window, which the SOE-dependent limits (the path rows) hold at each SOE
    wherever they can bind. So: storage limits that depend on the SOE, a braking step at all, and
    at every braking step the implied upper bound within the storage's highest discharge limit (the
    model stays where it is defined)."""
    kb = problem.brake_steps
    if not kb.size or not problem.soe_dependent_bounds:
        return False
    _, _, top_W = problem.model.power_bounds_range_W(problem.zeta_min, problem.zeta_max)
    gmin = problem.model.genset.power_min_W
    return bool(np.all(problem.P_bus_W[kb] + problem.brake_max_W[kb] - gmin <= top_W))


def limits_bind_at_step_ends(problem) -> bool:
    """Whether the storage limits depend on the SOE and only a step's start binds a charge and only
    its end a discharge (the charge limit falls and the discharge limit rises with the SOE)."""
    return bool(problem.soe_dependent_bounds and problem.structure.limits_bind_at_step_ends)


def limit_rows(problem, P, states):
    """``(P - P_min(x), P_max(x) - P)`` in kW at each of ``states`` (SX), for storage limits that
    depend on the SOE; no rows otherwise."""
    if not problem.soe_dependent_bounds:
        return ca.SX(0, 1)
    pb = problem.functions()["power_bounds"]
    rows = []
    for x in states:
        lo, hi = pb(x)
        rows += [(P - lo) / KW, (hi - P) / KW]
    return ca.vertcat(*rows)


def step_limit_rows(problem, P, xl, xr):
    """The storage-limit rows of one step of constant power ``P`` from SOE ``xl`` to ``xr``.

    The limits at both ends of a step bound the whole step (they are monotone in the SOE, and the
    SOE is monotone over a step of constant power); when the charge limit falls and the discharge
    limit rises with the SOE, only the start binds a charge and only the end a discharge: two rows
    instead of four.
    """
    if limits_bind_at_step_ends(problem):
        pb = problem.functions()["power_bounds"]
        lo, _ = pb(xl)
        _, hi = pb(xr)
        return ca.vertcat((P - lo) / KW, (hi - P) / KW)
    return limit_rows(problem, P, [xl, xr])
