"""General optimal control: the researcher's own model (several states and controls, discrete
decisions) through every method.

- :class:`Model`: the model interface (states, controls, signals, dynamics, costs, path
  constraints, outputs) as CasADi expressions written once;
- :class:`OCP`: a problem on a model (time grid, signals, initial state, bounds, terminal
  conditions and cost);
- :func:`series_hybrid_model`, :func:`from_problem`: the series hybrid on this interface.
"""

from .model import Model
from .problem import OCP
from .series import from_problem, series_hybrid_model, series_signals, storage_power_limits_W

#: names loaded on first use (module __getattr__): a test ``isinstance(problem, OCP)`` (the CLI,
#: ``hevoc.solve``) loads neither numba (DP, PMP) nor pandas (the Solution's table)
_LAZY = {"build_ocp_solution": ".solution", "costate_column": ".solution", "solve_collocation": ".collocation",
         "solve_dp": ".dp", "solve_ecms": ".ecms", "solve_iecms": ".ecms", "solve_pmp": ".pmp"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Model", "OCP", "series_hybrid_model", "from_problem", "series_signals", "storage_power_limits_W", "build_ocp_solution",
           "costate_column", "solve_collocation", "solve_dp", "solve_pmp", "solve_ecms", "solve_iecms"]
