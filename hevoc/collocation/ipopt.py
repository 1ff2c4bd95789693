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
    "print_level": 0,
    "sb": "yes",
    # Ipopt relaxes bounds by 1e-8 while iterating; project the returned point back into the
    # variable bounds (the re-simulated SOE can still differ from the bounds by that order)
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
