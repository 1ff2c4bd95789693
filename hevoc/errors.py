"""Exception hierarchy of hevoc.

Every error hevoc raises on purpose derives from :class:`HevocError`, and each
also subclasses the built-in exception a Python user would expect
(``ValueError`` for bad input, ``RuntimeError`` for a solver that failed), so
``except ValueError`` keeps working in user code.
"""

from __future__ import annotations

__all__ = [
    "HevocError",
    "ParameterError",
    "UnknownKeyError",
    "CustomCostError",
    "UnknownSymbolError",
    "InsufficientMemoryError",
    "CycleError",
    "InfeasibleProblemError",
    "SolverError",
    "OutputError",
]


class HevocError(Exception):
    """Root of every error hevoc raises on purpose."""


class ParameterError(HevocError, ValueError):
    """A parameter or option has a bad value (wrong sign, out of range, inconsistent)."""


class UnknownKeyError(ParameterError, KeyError):
    """A parameter or option name that hevoc does not know.

    The message names the nearest valid key.
    """

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return str(self.args[0]) if self.args else ""


class CustomCostError(ParameterError):
    """A custom cost (:class:`hevoc.CustomCost`) that cannot be used: its function raised, or returned
    something other than one scalar CasADi expression of the symbols it was given (None, a string,
    a Python number for a running cost, a vector, an MX expression, an expression of symbols of
    its own). The message names the cost, what it returned and what is expected."""


class UnknownSymbolError(CustomCostError, UnknownKeyError, AttributeError):
    """A cost read a symbol that does not exist (``s.fuel_rate`` for ``s.fuel_rate_gps``); the
    message names it, the nearest valid symbol and every valid one. Also an ``AttributeError``, as
    for any attribute that is not there."""


class InsufficientMemoryError(ParameterError, MemoryError):
    """A method's tables or mesh would need more memory than the machine has available (estimated
    before allocating); the message says how much and what to reduce."""


class CycleError(HevocError, ValueError):
    """A drive cycle is malformed (bad CSV, NaN, negative speed, time not increasing, ...)."""


class InfeasibleProblemError(HevocError, ValueError):
    """The problem cannot be solved as stated (power request beyond the powertrain, an
    unreachable charge-sustaining target, ...). The message says which steps and by how much."""


class SolverError(HevocError, RuntimeError):
    """A numerical method did not converge.

    Attributes
    ----------
    status : str
        The solver's own return status (for Ipopt, e.g. ``"Maximum_Iterations_Exceeded"``).
    iterations : int
        Iterations the solver performed.
    last_iterate : object or None
        The :class:`hevoc.Solution` built from the solver's last iterate, for inspection.
    """

    def __init__(self, message: str, status: str = "", iterations: int = 0, last_iterate=None):
        super().__init__(message)
        self.status = status
        self.iterations = iterations
        self.last_iterate = last_iterate


class SensitivityError(SolverError):
    """The derivatives of an optimum cannot be computed: the NLP's structure changes within the
    step of a parameter, or the solution is not a KKT point (:func:`hevoc.sensitivity`)."""


class OutputError(HevocError, OSError):
    """An output file or folder could not be written (a full disk, a folder that became
    unwritable during the run). Outputs are written atomically: what was there before is left as
    it was."""
