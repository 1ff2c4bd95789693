"""Ipopt's starting point of a collocation solve: the NLP point of an earlier solve of the same
NLP (primal values and multipliers), the primal values of any earlier solution, the
constant-power guess (:func:`hevoc.guess.constant_power_guess`) with the multipliers of the
constant co-state it implies (``start="pmp"``), or no storage power (``start="zero"``).

Examples
--------
>>> import hevoc
>>> from hevoc.collocation.transcriptions import make_transcription
>>> from hevoc.guess import constant_power_guess
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> tr = make_transcription(p, "trapezoidal")
>>> args, ipopt = starting_point(tr, None, "pmp", constant_power_guess(p), 0.1, tr.n_defects + tr.nb)
>>> sorted(args), ipopt["mu_init"]
(['lam_g0', 'lam_x0', 'x0'], 1e-06)
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from ..solution import Solution
from .multipliers import costate_guess

__all__ = ["START", "PMP_START_OPTIONS", "WARM_START_OPTIONS", "check_warm_start", "starting_point"]

#: the starting points without a warm start
START = ("pmp", "primal", "zero")
#: Ipopt's options when it starts from the multipliers of the guess's constant co-state. The start
#: is near the optimum, so the barrier parameter follows the start's own complementarity (Mehrotra's
#: probing oracle) instead of the quality-function search, which pushed it up to ~4e-6 and away from
#: the optimum: UDDS cs 5 -> 2 iterations, UDDS x 22 (30,118 steps) 7 -> 2 (bench/bench_collocation.py)
PMP_START_OPTIONS = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-8,
    "warm_start_mult_bound_push": 1e-8,
    "mu_init": 1e-6,
    "mu_oracle": "probing",
}
#: Ipopt's options when it starts from the NLP point of an earlier solve of the same NLP
WARM_START_OPTIONS = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-6,
    "mu_oracle": "probing",
}


def check_warm_start(problem, warm_start) -> None:
    """Reject a ``warm_start`` that is not a Solution of a problem of as many steps."""
    if warm_start is None:
        return
    if not isinstance(warm_start, Solution):
        raise ParameterError(f"warm_start must be a hevoc Solution, got {type(warm_start).__name__}")
    if warm_start.n_steps != problem.n_steps:
        raise ParameterError(
            f"warm_start comes from a problem of {warm_start.n_steps} steps; this one has "
            f"{problem.n_steps}"
        )


def starting_point(tr, warm_start, start, guess, objective_scale, n_g):
    """``(args, ipopt)``: the starting point's arguments of the solver call (``x0`` and perhaps
    ``lam_x0, lam_g0``) and the Ipopt options it needs, for transcription ``tr`` (built) with
    ``n_g`` rows; ``guess`` is the constant-power guess ``(P per step, SOE per node)``."""
    p = tr.p
    nlp_warm = warm_start.warm_start if warm_start is not None else None
    if nlp_warm is not None and nlp_warm.signature == tr.signature:
        return dict(x0=nlp_warm.x, lam_x0=nlp_warm.lam_x, lam_g0=nlp_warm.lam_g), WARM_START_OPTIONS
    if warm_start is not None:
        tab = warm_start.table
        brake = tab["P_brake_W"].to_numpy()[:-1]
        return {"x0": tr.guess_from(tab["P_ress_W"].to_numpy()[:-1], tab["zeta"].to_numpy(), brake)}, {}
    if start == "zero":
        u0 = np.clip(0.0, p.P_lo_W, p.P_hi_W)
        return {"x0": tr.guess_from(u0, np.full(p.n_steps + 1, p.zeta_initial))}, {}
    u_guess, z_guess = guess
    args = {"x0": tr.guess_from(u_guess, z_guess)}
    if start == "pmp" and p.formulation.final_soe == "fixed":
        # the guess meets the final condition: start Ipopt from multipliers consistent with it
        lam_x0, lam_g0 = costate_guess(tr, u_guess, z_guess, objective_scale, n_g)
        if lam_g0 is not None:
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
            return args, PMP_START_OPTIONS
    return args, {}
