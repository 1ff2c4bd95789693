"""The memory the general dynamic programme's tables take, checked before it allocates them
(:func:`check_memory`)."""

from __future__ import annotations

import numpy as np

from ..._memory import check_fits

__all__ = ["check_memory", "table_bytes"]


def table_bytes(ocp, grid: dict) -> dict:
    """``{part: bytes}`` of the tables kept over the whole horizon for the checked ``grid``
    (:attr:`hevoc.ocp.dp.options.Options.grid`): the cost-to-go (8 bytes per node and time node),
    its penalty masks (two flags) and the grid's masks of the nodes outside the state bounds (one
    flag, :meth:`hevoc.ocp.dp.grid.Grid.outside`)."""
    points = float(np.prod([float(spec) if np.ndim(spec) == 0 else float(np.size(spec)) for spec in grid.values()]))
    nodes = ocp.n_steps + 1
    return {"cost-to-go": 8.0 * nodes * points, "its penalty masks": 2.0 * nodes * points,
            "outside-bound masks": 1.0 * nodes * points}


def check_memory(ocp, grid: dict) -> None:
    """Refuse a ``grid`` whose tables cannot fit in the memory available
    (:func:`hevoc._memory.check_fits`, limit ``hevoc.settings.memory_limit_MB``), before any of
    it is allocated.

    Raises
    ------
    InsufficientMemoryError
        Naming the bytes needed, those available and what to reduce.
    """
    parts = table_bytes(ocp, grid)
    sizes = ", ".join(f"{k}={v if np.ndim(v) == 0 else np.size(v)}" for k, v in grid.items())
    check_fits(sum(parts.values()), f"dynamic programming on {ocp.name} ({ocp.n_steps} steps, grid {sizes})",
               "the grid points of the states (grid={state: points}) or the cycle's length", parts)
