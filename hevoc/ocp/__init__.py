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
from .solution import build_ocp_solution, costate_column
from .collocation import solve_collocation
from .dp import solve_dp
from .ecms import solve_ecms, solve_iecms
from .pmp import solve_pmp

__all__ = ["Model", "OCP", "series_hybrid_model", "from_problem", "series_signals", "storage_power_limits_W", "build_ocp_solution",
           "costate_column", "solve_collocation", "solve_dp", "solve_pmp", "solve_ecms", "solve_iecms"]
