"""hevoc: optimal energy management of hybrid electric vehicles.

Describe a powertrain and a drive cycle, state a continuous-time, state-constrained
optimal control problem, and solve it by direct collocation with Ipopt; every method
returns the same :class:`Solution`.

Examples
--------
>>> import hevoc
>>> problem = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> sol = hevoc.solve(problem)
>>> sol.status
'Solve_Succeeded'
"""

from . import _interrupt

_interrupt.guard_import()  # the command line: Ctrl-C while loading is one line and exit 130

from . import _threads  # noqa: E402

_threads.passive_openmp()  # before numba's OpenMP threads start (hevoc/_threads.py)

from . import cycles, formulations, options  # noqa: E402
from .settings import settings
from .collocation import solve_collocation
from .components import AffineGenset, Battery, Traction, Vehicle
from .config import load_problem
from .params import parameters
from .errors import (
    CustomCostError,
    CycleError,
    HevocError,
    InfeasibleProblemError,
    InsufficientMemoryError,
    OutputError,
    ParameterError,
    SensitivityError,
    SolverError,
    UnknownKeyError,
    UnknownSymbolError,
)
from .formulations import ChargeSustaining, CustomCost, PlugIn, PlugInDollars, Prices, SoeCorrected
from .powertrain import SeriesHybrid
from .problem import Problem
from .solution import Solution
from .solve import METHODS, solve
from .compare import compare
from .study import sweep
from .costate import costate_report
from .ecms import ecms_sweep
from .sensitivities import sensitivity
from .sizing import size

__version__ = "0.1.0"

__all__ = [
    "cycles",
    "formulations",
    "options",
    "settings",
    "solve",
    "solve_collocation",
    "compare",
    "sweep",
    "costate_report",
    "ecms_sweep",
    "sensitivity",
    "size",
    "METHODS",
    "load_problem",
    "parameters",
    "Problem",
    "Solution",
    "SeriesHybrid",
    "Battery",
    "AffineGenset",
    "Vehicle",
    "Traction",
    "ChargeSustaining",
    "PlugIn",
    "PlugInDollars",
    "SoeCorrected",
    "CustomCost",
    "Prices",
    "HevocError",
    "ParameterError",
    "UnknownKeyError",
    "CustomCostError",
    "UnknownSymbolError",
    "InsufficientMemoryError",
    "CycleError",
    "InfeasibleProblemError",
    "SolverError",
    "SensitivityError",
    "OutputError",
]

#: the method packages ``hevoc.<name>`` reaches without an import of its own, loaded on first
#: use (``import hevoc`` stays light: numba and the compiled kernels load with DP and the rollouts)
_LAZY_SUBMODULES = ("dp", "pmp", "mpc", "sdp", "rules", "closed_loop", "ocp", "plotting", "rollout", "style")


def __getattr__(name: str):
    if name in _LAZY_SUBMODULES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
