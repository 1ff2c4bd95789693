"""One case of a study, run where a worker runs it: load the problem, solve it, make its row.

:func:`run_case` never raises for a case that fails: an infeasible problem, a solver that does not
converge, a bad value met only when the model is built, any error of the method, all become a row
with ``success`` False, the ``status`` (the solver's own status, else the error's type) and the
``error`` text, so that one case cannot stop a study. Only an interrupt (Ctrl-C; Ipopt stopped by it)
is raised again.

The row holds the case's inputs (:meth:`hevoc.study.cases.Case.columns`), every figure of the
Solution (:meth:`hevoc.Solution.to_dict`, nested mappings flattened to dotted names:
``diagnostics.transcription``, ``options.tol``, ``final_state.T_K``; a list as its JSON text), and
``wall_s``, ``cpu_s`` (the whole case: loading, solving, the row; process CPU time), ``host`` and
``hevoc_version``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import time

__all__ = ["CaseResult", "configure_process", "flatten", "run_case"]

#: the Solution's figures that a case's own input columns already hold
_INPUT_FIGURES = ("method", "mode", "cycle")
#: the status CasADi's Ipopt returns when Ctrl-C stopped it
_INTERRUPTED_STATUS = "User_Requested_Stop"


@dataclasses.dataclass
class CaseResult:
    """A case's row and, when asked for, its Solution's table."""

    key: str
    row: dict
    trajectory: object = None


def flatten(mapping, prefix: str = "") -> dict:
    """``mapping`` with nested mappings as dotted names and lists as JSON text; values stay plain
    (None, bool, int, float, str).

    Examples
    --------
    >>> flatten({"fuel_g": 845.4, "diagnostics": {"grid": {"zeta": 51}}, "states": ["zeta", "T_K"]})
    {'fuel_g': 845.4, 'diagnostics.grid.zeta': 51, 'states': '["zeta", "T_K"]'}
    """
    out = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, (list, tuple)):
            out[name] = json.dumps(value, allow_nan=False, default=str)
        elif value is None or isinstance(value, (bool, int, float, str)):
            out[name] = value
        else:
            out[name] = str(value)
    return out


def configure_process(threads: int = 1) -> None:
    """Make this process a worker of ``threads`` threads: numba's pool (``NUMBA_NUM_THREADS``, read
    when numba is first imported) and OpenMP's, and ``hevoc.settings.threads`` for the parallel
    kernels, so that workers on a machine do not oversubscribe its cores (one worker per core)."""
    for name in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS"):
        os.environ[name] = str(threads)
    from ..settings import settings

    settings.threads = threads
    settings.progress = False


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 2000 else text[:1997] + "..."


def _figures(solution) -> dict:
    figures = flatten(solution.to_dict())
    for name in _INPUT_FIGURES:
        figures.pop(name, None)
    return figures


def _sensitivities(solution, names) -> dict:
    """The derivatives of the optimum (:func:`hevoc.sensitivity`) as columns; where they cannot be had
    (an unsuccessful solve, a structure change within the step) ``sensitivity_error`` says why and the
    case keeps its figures."""
    from ..errors import HevocError

    if not solution.success:
        return {"sensitivity_error": "the solve did not succeed"}
    try:
        sens = solution.sensitivity(list(names))
    except HevocError as exc:
        return {"sensitivity_error": _one_line(exc)}
    out = {k: float(v) for k, v in sens.items() if k.startswith("d") and "/d" in k}
    out["sensitivity_one_sided"] = json.dumps(sorted(sens.get("one_sided", [])))
    out["sensitivity_error"] = None
    return out


def run_case(case) -> CaseResult:
    """Solve ``case`` (a :class:`hevoc.study.cases.Case`) and return its row (see the module notes)."""
    from .. import __version__
    from ..config import load_problem
    from ..errors import SolverError
    from ..solve import solve

    wall0, cpu0 = time.perf_counter(), time.process_time()
    row = case.columns()
    figures, trajectory = {}, None
    try:
        problem = load_problem(case.problem.local_path(), cycle=case.cycle, mode=case.mode,
                               formulation=case.formulation, cap_power=case.cap_power, params=dict(case.params),
                               **dict(case.overrides))
        solution = solve(problem, method=case.method, **dict(case.options))
        if solution.status == _INTERRUPTED_STATUS:
            raise KeyboardInterrupt
        figures = _figures(solution)
        figures.setdefault("error", None)
        if case.sensitivities:
            figures.update(_sensitivities(solution, case.sensitivities))
        if case.trajectories:
            trajectory = solution.table
    except SolverError as exc:
        if exc.status == _INTERRUPTED_STATUS:
            raise KeyboardInterrupt from None
        if exc.last_iterate is not None:  # the figures where the solver stopped, flagged unsuccessful
            figures = _figures(exc.last_iterate)
        figures.update(status=exc.status or type(exc).__name__, success=False, error=_one_line(exc),
                       error_type=type(exc).__name__)
    except Exception as exc:  # noqa: BLE001 - any error of this case (a HevocError: a value met only when
        # its model is built, an infeasible cycle; a method's or a library's error on its numbers) is
        # recorded with its type, and the study goes on
        figures.update(status=type(exc).__name__, success=False, error=_one_line(exc), error_type=type(exc).__name__)
    row.update(figures)
    row["wall_s"] = time.perf_counter() - wall0
    row["cpu_s"] = time.process_time() - cpu0
    row["host"] = socket.gethostname()
    row["hevoc_version"] = __version__
    return CaseResult(case.key, row, trajectory)
