"""One entry point for every method: ``hevoc.solve(problem, method=..., **options)``."""

from __future__ import annotations

import inspect

from ._checks import check_choice, reject_unknown
from .collocation import solve_collocation
from .dp import solve_dp
from .ecms import solve_aecms, solve_ecms, solve_iecms
from .pmp import solve_pmp

__all__ = ["solve", "METHODS", "OCP_METHODS"]

#: method name -> solver function
METHODS = {
    "collocation": solve_collocation,
    "dp": solve_dp,
    "pmp": solve_pmp,
    "ecms": solve_ecms,
    "iecms": solve_iecms,
    "aecms": solve_aecms,
}


def _ocp_methods() -> dict:
    """Methods on a general :class:`hevoc.ocp.OCP` (imported when first asked for)."""
    from .ocp.collocation import solve_collocation as ocp_collocation
    from .ocp.ecms import solve_ecms as ocp_ecms
    from .ocp.ecms import solve_iecms as ocp_iecms
    from .ocp.pmp import solve_pmp as ocp_pmp

    methods = {"collocation": ocp_collocation, "pmp": ocp_pmp, "ecms": ocp_ecms, "iecms": ocp_iecms}
    try:
        from .ocp.dp import solve_dp as ocp_dp

        methods["dp"] = ocp_dp
    except ImportError:  # pragma: no cover - the module ships with the package
        pass
    return methods


#: method names available on a general OCP
OCP_METHODS = ("collocation", "dp", "pmp", "ecms", "iecms")


def solve(problem, method: str = "collocation", **options):
    """Solve ``problem`` with ``method``; returns a :class:`hevoc.Solution`.

    Options are those of the method's function (e.g. :func:`hevoc.solve_collocation`);
    an unknown option is rejected with the nearest valid name.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    >>> hevoc.solve(p, transcripton="radau")
    Traceback (most recent call last):
    ...
    hevoc.errors.UnknownKeyError: unknown key 'transcripton' in options of method 'collocation' (did you mean 'transcription'?); valid keys: ...
    """
    from .ocp import OCP

    if isinstance(problem, OCP):
        methods = _ocp_methods()
        if method in METHODS and method not in methods:
            from .errors import ParameterError

            raise ParameterError(
                f"method '{method}' is defined for the one-state series hybrid only (its adaptation acts on one "
                f"SOE); on the general model '{problem.model.name}' use one of {', '.join(methods)}")
        check_choice(method, list(methods), "method")
        fn = methods[method]
    else:
        check_choice(method, list(METHODS), "method")
        fn = METHODS[method]
    valid = [n for n, p in inspect.signature(fn).parameters.items() if p.kind == p.KEYWORD_ONLY]
    reject_unknown(options, valid, f"options of method '{method}'")
    return fn(problem, **options)
