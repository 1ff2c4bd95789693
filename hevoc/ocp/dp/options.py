"""The options of the general dynamic programme, checked against the problem: the state grid
(points or explicit nodes per state), the candidate points of each gridded control, the local
refinement, the backend of the arcs and the threads (:func:`parse_options`)."""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np

from ..._checks import nearest
from ...errors import ParameterError, UnknownKeyError

__all__ = ["Options", "parse_options", "DEFAULT_GRID", "BACKENDS"]

#: default grid points per state, by number of states
DEFAULT_GRID = {1: (601,), 2: (201, 25)}
#: the evaluations of the model's arcs :class:`~hevoc.ocp.dp.arcs.Arcs` offers
BACKENDS = ("auto", "split", "compiled", "numpy")


@dataclasses.dataclass(frozen=True)
class Options:
    """The checked options of one solve (:func:`parse_options`).

    Attributes
    ----------
    grid : dict
        ``{state: points (int) or nodes (array)}`` for every state.
    control_points : tuple of int
        Candidate points of each gridded control.
    refine : int
        Local refinement of the innermost gridded control (1: none).
    refine_minima : int
        Local minima along the lines of candidates that are refined.
    refine_limits : bool
        Refined positions include the coarse ones' one-sided limits.
    backend : str
        One of :data:`BACKENDS`.
    threads : int
        Threads of the compiled candidate evaluation.
    """

    grid: dict
    control_points: tuple
    refine: int
    refine_minima: int
    refine_limits: bool
    backend: str
    threads: int


def _int_option(value, name: str, minimum: int) -> int:
    """``value`` as an int (an integral float counts), or a ParameterError naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) and not (
            isinstance(value, numbers.Real) and float(value).is_integer()):
        raise ParameterError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ParameterError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _bool_option(value, name: str) -> bool:
    """``value`` if it is a bool, else a ParameterError naming it."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _grid_option(ocp, grid) -> dict:
    """``{state: points (int) or nodes (array)}`` for every state, defaults filled in."""
    names = ocp.state_names
    if len(names) > 2:
        raise ParameterError(
            f"dynamic programming grids at most two states (its tables grow as the product of the "
            f"grids); this problem has {len(names)}: {', '.join(names)}. Use collocation or PMP")
    out = dict(zip(names, DEFAULT_GRID[len(names)]))
    if grid is None:
        return out
    if not isinstance(grid, dict):
        raise ParameterError(f"grid must be a dict {{state: points or array of nodes}}, got {grid!r}; "
                             f"states: {', '.join(names)}")
    for key, spec in grid.items():
        if key not in names:
            raise UnknownKeyError(f"unknown state '{key}' in grid{nearest(str(key), names)}; "
                                  f"states: {', '.join(names)}")
        if np.ndim(spec) == 0:
            out[key] = _int_option(spec, f"grid['{key}'] (points)", 3)
            continue
        nodes = np.asarray(spec, dtype=float).ravel()
        if nodes.size < 3 or not np.all(np.isfinite(nodes)) or np.any(np.diff(nodes) <= 0):
            raise ParameterError(f"grid['{key}']: give at least 3 finite, strictly increasing nodes, got {spec!r}")
        i = names.index(key)
        if not nodes[0] <= ocp.x0[i] <= nodes[-1]:
            raise ParameterError(f"grid['{key}'] spans [{nodes[0]}, {nodes[-1]}] but the initial value is {ocp.x0[i]}")
        out[key] = nodes
    return out


def parse_options(ocp, grid, control_points, refine, backend, threads, refine_minima=1, refine_limits=False) -> Options:
    """The options of :func:`~hevoc.ocp.dp.solve_dp` checked against ``ocp`` (see its parameters).

    Raises
    ------
    ParameterError
        More than two states, a bad grid, a number of points, refinement or threads below its
        minimum, one count per gridded control that does not match, an unknown backend.
    UnknownKeyError
        A grid key that is no state of ``ocp``.
    """
    fn = ocp.functions
    ng = len(fn.gridded)
    if np.ndim(control_points) == 0:
        points = (_int_option(control_points, "control_points", 2),) * ng
    else:
        points = tuple(_int_option(p, "control_points[]", 2) for p in control_points)
        if len(points) != ng:
            names = [ocp.model.control_names[j] for j in fn.gridded]
            raise ParameterError(f"control_points: give one number or one per gridded control ({ng}: "
                                 f"{', '.join(names)}), got {len(points)}")
    if backend not in BACKENDS:
        raise ParameterError(f"unknown backend {backend!r}{nearest(str(backend), BACKENDS)}; "
                             f"valid: {', '.join(BACKENDS)}")
    return Options(grid=_grid_option(ocp, grid), control_points=points,
                   refine=_int_option(refine, "refine", 1), refine_minima=_int_option(refine_minima, "refine_minima", 1),
                   refine_limits=_bool_option(refine_limits, "refine_limits"), backend=backend,
                   threads=_int_option(threads, "threads", 1))
