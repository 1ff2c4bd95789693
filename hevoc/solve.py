"""One entry point for every method: ``hevoc.solve(problem, method=..., **options)``."""

from __future__ import annotations

from collections.abc import Mapping
from importlib import import_module

from ._checks import check_choice

__all__ = ["solve", "METHODS", "OCP_METHODS", "ocp_methods"]


class _LazyMethods(Mapping):
    """``{method name: solver function}``, each imported when first looked up: ``import hevoc``
    does not load what a method needs until it runs (numba and the compiled kernels of DP and the
    rollouts, the MPC's NLP, the SDP's tables)."""

    def __init__(self, where: dict):
        self._where = where
        self._loaded: dict = {}

    def __getitem__(self, name: str):
        if name not in self._loaded:
            module, attr = self._where[name]
            self._loaded[name] = getattr(import_module(module, __package__), attr)
        return self._loaded[name]

    def __iter__(self):
        return iter(self._where)

    def __len__(self) -> int:
        return len(self._where)

    def __repr__(self) -> str:
        return f"METHODS({', '.join(self._where)})"


#: method name -> solver function (imported on first use)
METHODS = _LazyMethods({
    "collocation": (".collocation", "solve_collocation"),
    "dp": (".dp", "solve_dp"),
    "pmp": (".pmp", "solve_pmp"),
    "ecms": (".ecms", "solve_ecms"),
    "iecms": (".ecms", "solve_iecms"),
    "aecms": (".ecms", "solve_aecms"),
    "rule": (".rules", "solve_rule"),
    "mpc": (".mpc", "solve_mpc"),
    "sdp": (".sdp", "solve_sdp"),
})


def ocp_methods() -> dict:
    """Methods on a general :class:`hevoc.ocp.OCP` (imported when first asked for)."""
    from .ocp.collocation import solve_collocation as ocp_collocation
    from .ocp.dp import solve_dp as ocp_dp
    from .ocp.ecms import solve_ecms as ocp_ecms
    from .ocp.ecms import solve_iecms as ocp_iecms
    from .ocp.pmp import solve_pmp as ocp_pmp

    return {"collocation": ocp_collocation, "dp": ocp_dp, "pmp": ocp_pmp, "ecms": ocp_ecms, "iecms": ocp_iecms}


#: method names available on a general OCP
OCP_METHODS = ("collocation", "dp", "pmp", "ecms", "iecms")


def solve(problem, method: str = "collocation", options=None, **kwargs):
    """Solve ``problem`` with ``method``; returns a :class:`hevoc.Solution`.

    The method's options are given as keywords (those of the method's function, e.g.
    :func:`hevoc.solve_collocation`) or as its options object (:mod:`hevoc.options`, e.g.
    ``options=hevoc.options.DPOptions(grid_soe=301)``); an unknown name is rejected with the
    nearest valid one. The Solution records them (``solution.options``). A general model's problem
    file may set a method's options of its own (``problem.method_defaults``: the P2's ``[dp]``
    table, its grids and the split's refinement): the keywords are taken on top of them, as by the
    command line and :func:`hevoc.compare`; an ``options`` object is taken whole.

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    >>> hevoc.solve(p, transcripton="radau")
    Traceback (most recent call last):
    ...
    hevoc.errors.UnknownKeyError: unknown key 'transcripton' in options of method 'collocation' (did you mean 'transcription'?); valid keys: ...
    >>> hevoc.solve(p, method="dp", options=hevoc.options.DPOptions(grid_soe=201)).options.grid_soe
    201
    """
    from .errors import ParameterError
    from ._checks import is_ocp

    if is_ocp(problem):
        methods = ocp_methods()
        if method in METHODS and method not in methods:
            raise ParameterError(
                f"method '{method}' is defined for the one-state series hybrid only (its adaptation acts on one "
                f"SOE); on the general model '{problem.model.name}' use one of {', '.join(methods)}")
        check_choice(method, list(methods), "method")
        fn = methods[method]
        # a problem may bring its own version of a method (the P2's collocation on a DP schedule)
        fn = getattr(problem, "method_solvers", {}).get(method, fn)
        if options is None:
            # the problem file's own settings of the method (the P2's [dp] table: its grids and the
            # split's refinement) where the call is silent, as the CLI and compare apply them
            kwargs = dict(getattr(problem, "method_defaults", {}).get(method, {}), **kwargs)
    else:
        check_choice(method, list(METHODS), "method")
        fn = METHODS[method]
    if options is not None:
        cls = fn.options_class
        if kwargs:
            raise ParameterError(f"give the options of method '{method}' as options= or as keywords, not both")
        if not isinstance(options, cls):
            raise ParameterError(f"options of method '{method}' must be a {cls.__name__}, got {type(options).__name__}")
        kwargs = options.kwargs()
    return fn(problem, **kwargs)
