"""Ipopt's options of a collocation solve, shared by the one-state and the general-model
collocation (:mod:`hevoc.ocp.collocation` adds its own on top of :data:`IPOPT_DEFAULTS`).

Examples
--------
>>> opts = ipopt_settings(IPOPT_DEFAULTS, 1e-8, 50, verbose=True, extra={"mu_init": 1e-3})
>>> opts["tol"], opts["max_iter"], opts["print_level"], opts["mu_init"], opts["linear_solver"]
(1e-08, 50, 5, 0.001, 'mumps')
"""

from __future__ import annotations

__all__ = ["IPOPT_DEFAULTS", "ipopt_settings"]

#: Ipopt options of every collocation solve (the general model adds its own, hevoc.ocp.collocation)
IPOPT_DEFAULTS = {
    "tol": 1e-10,
    "acceptable_tol": 1e-7,
    "max_iter": 1000,
    "mu_strategy": "adaptive",
    "linear_solver": "mumps",
    # MUMPS's fill-reducing ordering: AMD (0) on these banded KKT systems, instead of the automatic
    # choice (7): the solve on UDDS x 22 (30,118 steps, 2 iterations) 700 -> 370 ms CPU, the truck's
    # first 7,800 shift steps (55 iterations) 6.1 -> 4.9 s; UDDS alone unchanged (20 ms)
    "mumps_pivot_order": 0,
    # and without its MC64 permutation and scaling, which these well-scaled systems (the defects in
    # kJ, the powers in kW) do not need: the truck's first 7,800 shift steps 3.75 -> 3.08 s CPU and
    # UDDS x 22's solve 0.71 -> 0.58 s, the same iterations and optima
    "mumps_permuting_scaling": 0,
    "mumps_scaling": 0,
    "print_level": 0,
    "sb": "yes",
    # no relaxation of the bounds (Ipopt's default relaxes them by 1e-8): a state that rides a bound
    # relaxed, then projected back, leaves its increments inconsistent with the nodes by that much,
    # which the truck's charging dynamics amplify ~2e4-fold over its 31,200-step shift (the
    # re-evaluated SOE 2e-4 above zeta_max; see hevoc.collocation.rk4.RK4_SUBSTEPS)
    "bound_relax_factor": 0.0,
    # and the returned point projected into the variable bounds (a no-op without the relaxation)
    "honor_original_bounds": "yes",
}


def ipopt_settings(base: dict, tol: float, max_iter: int, verbose: bool, extra: dict | None) -> dict:
    """Ipopt's options of a collocation solve: ``base`` with the tolerance, the iteration limit,
    the log level (``verbose``) and the user's own options on top."""
    opts = dict(base, tol=tol, max_iter=max_iter)
    if verbose:
        opts["print_level"] = 5
    if extra:
        opts.update(extra)
    return opts
