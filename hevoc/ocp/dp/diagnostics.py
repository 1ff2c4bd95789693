"""The figures a general dynamic programme reports (``sol.diagnostics``, :func:`diagnostics`)."""

from __future__ import annotations

from .arcs import Arcs
from .backward import Tables
from .grid import Grid
from .options import Options
from .terminal import terminal_targets

__all__ = ["diagnostics"]


def diagnostics(ocp, opts: Options, arcs: Arcs, grid: Grid, tables: Tables, v0: float, times) -> dict:
    """The Solution's method figures (listed in :func:`~hevoc.ocp.dp.solve_dp`); ``v0`` the
    cost-to-go at ``x0``; ``times``: the start of the solve and the ends of the arcs' build, the
    grid, the backward recursion and the forward pass with the co-states."""
    t0, t_compile, t_grid, t_back, t_fwd = times
    names = ocp.state_names
    passive = [n for n, p in zip(names, arcs.passive) if p]
    active = [n for n, p in zip(names, arcs.passive) if not p]
    fixed, _ = terminal_targets(ocp)
    return {
        "grid": dict(zip(names, grid.shape)),
        "grid_varying": bool(grid.varying),
        "control_points": list(opts.control_points),
        "candidates_per_step": int(arcs.C),
        "refine": arcs.refine,
        "refine_minima": arcs.refine_minima,
        "refine_limits": arcs.refine_limits,
        "backend": arcs.backend,
        "threads": opts.threads,
        "passive_states": passive,
        "arc_grid": ", ".join(active) if passive and active else ("none (every state passive)" if passive else "full"),
        "landing": names[fixed] if fixed is not None else None,
        "arc_evaluations": int(arcs.evaluations),
        "cost_to_go_bytes": tables.nbytes,
        "cost_to_go_shape": list(tables.V.shape),
        "edge_node_fraction": float(tables.S.mean()),
        "cost_to_go": v0,
        "compile_s": t_compile - t0,
        "grid_s": t_grid - t_compile,
        "backward_s": t_back - t_grid,
        "forward_s": t_fwd - t_back,
    }
