"""One entry point for every method: ``hevoc.solve(problem, method=..., **options)``."""

from __future__ import annotations

import inspect

from ._checks import check_choice, reject_unknown
from .collocation import solve_collocation
from .dp import solve_dp
from .ecms import solve_aecms, solve_ecms, solve_iecms
from .pmp import solve_pmp

__all__ = ["solve", "METHODS"]

#: method name -> solver function
METHODS = {
    "collocation": solve_collocation,
    "dp": solve_dp,
    "pmp": solve_pmp,
    "ecms": solve_ecms,
    "iecms": solve_iecms,
    "aecms": solve_aecms,
}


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
    check_choice(method, list(METHODS), "method")
    fn = METHODS[method]
    valid = [n for n, p in inspect.signature(fn).parameters.items() if p.kind == p.KEYWORD_ONLY]
    reject_unknown(options, valid, f"options of method '{method}'")
    return fn(problem, **options)
