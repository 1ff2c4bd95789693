"""One entry point for every method: ``hevoc.solve(problem, method=..., **options)``."""

from __future__ import annotations

from ._checks import check_choice
from .collocation import solve_collocation
from .dp import solve_dp
from .ecms import solve_aecms, solve_ecms, solve_iecms
from .pmp import solve_pmp
from .mpc import solve_mpc
from .rules import solve_rule
from .sdp import solve_sdp

__all__ = ["solve", "METHODS", "OCP_METHODS", "ocp_methods"]

#: method name -> solver function
METHODS = {
    "collocation": solve_collocation,
    "dp": solve_dp,
    "pmp": solve_pmp,
    "ecms": solve_ecms,
    "iecms": solve_iecms,
    "aecms": solve_aecms,
    "rule": solve_rule,
    "mpc": solve_mpc,
    "sdp": solve_sdp,
}


def ocp_methods() -> dict:
    """Methods on a general :class:`hevoc.ocp.OCP` (imported when first asked for)."""
    from .ocp.collocation import solve_collocation as ocp_collocation
    from .ocp.dp import solve_dp as ocp_dp
    from .ocp.ecms import solve_ecms as ocp_ecms
    from .ocp.ecms import solve_iecms as ocp_iecms
    from .ocp.pmp import solve_pmp as ocp_pmp

    return {"collocation": ocp_collocation, "dp": ocp_dp, "pmp": ocp_pmp, "ecms": ocp_ecms, "iecms": ocp_iecms}


def _check_ocp_dp_memory(ocp, grid) -> None:
    """The general DP's tables ((N + 1) x the product of the state grids: the cost-to-go, its
    penalty mask) against the memory available (:func:`hevoc._memory.check_fits`), from the grid
    option alone (a state it does not name counts with the fewest points a grid has, 3): a grid
    that cannot fit is refused before the method allocates it."""
    import numpy as np

    from ._memory import check_fits

    if not isinstance(grid, dict):
        return  # the method names what is wrong with it
    points = 1.0
    for key in ocp.state_names:
        spec = grid.get(key, 3)
        try:
            n = float(spec) if np.ndim(spec) == 0 else float(np.size(spec))
        except (TypeError, ValueError):
            return
        if not n >= 1:
            return
        points *= n
    nodes = ocp.n_steps + 1
    parts = {"cost-to-go": 8.0 * nodes * points, "its penalty masks": 2.0 * nodes * points}
    sizes = ", ".join(f"{k}={grid[k] if np.ndim(grid[k]) == 0 else np.size(grid[k])}" for k in grid)
    check_fits(sum(parts.values()), f"dynamic programming on {ocp.name} ({ocp.n_steps} steps, grid {sizes})",
               "the grid points of the states (grid={state: points}) or the cycle's length", parts)


#: method names available on a general OCP
OCP_METHODS = ("collocation", "dp", "pmp", "ecms", "iecms")


def solve(problem, method: str = "collocation", options=None, **kwargs):
    """Solve ``problem`` with ``method``; returns a :class:`hevoc.Solution`.

    The method's options are given as keywords (those of the method's function, e.g.
    :func:`hevoc.solve_collocation`) or as its options object (:mod:`hevoc.options`, e.g.
    ``options=hevoc.options.DPOptions(grid_soe=301)``); an unknown name is rejected with the
    nearest valid one. The Solution records them (``solution.options``).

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
    from .ocp import OCP

    if isinstance(problem, OCP):
        methods = ocp_methods()
        if method in METHODS and method not in methods:
            raise ParameterError(
                f"method '{method}' is defined for the one-state series hybrid only (its adaptation acts on one "
                f"SOE); on the general model '{problem.model.name}' use one of {', '.join(methods)}")
        check_choice(method, list(methods), "method")
        fn = methods[method]
        if method == "collocation" and getattr(problem, "parallel_args", None) is not None and \
                "schedule" not in kwargs and (options is None or options.schedule is None):
            # the P2 hybrid: collocation on the DP schedule, on the smooth twin (hevoc.ocp.parallel)
            from .ocp.parallel import schedule_collocation

            def fn(p, **kw):
                if kw.get("schedule", "") is None:
                    kw.pop("schedule")
                return schedule_collocation(p, **kw)
            fn.options_class = methods[method].options_class
        if method == "dp":
            _check_ocp_dp_memory(problem, options.grid if options is not None else kwargs.get("grid"))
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
