"""The one-state dynamic programme's solve: grid, terminal cost-to-go, backward recursion through
an arc evaluator, forward pass, co-state, Solution (the method: :mod:`hevoc.dp`)."""

from __future__ import annotations

import resource
import time

import numpy as np

from .._threads import kernel_threads, kernel_threads_block
from ..candidates import BRAKE_POINTS, control_candidates
from ..errors import SolverError
from ..options import DPOptions, takes
from ..solution import build_solution
from . import loops as K
from .arcs import CHUNK_STEPS, arc_evaluator
from .costate import costate
from .grid import Grid
from .progress import Progress
from .terminal import final_step, terminal_cost_to_go

__all__ = ["solve_dp"]


@takes(DPOptions)
def solve_dp(problem, *, grid_soe: int = 601, grid_control: int = 201, quiet: bool | None = None):
    """Solve ``problem`` by dynamic programming on an SOE grid.

    Parameters
    ----------
    problem : hevoc.Problem
    grid_soe : int
        SOE grid points spanning ``[zeta_min, zeta_max]`` (>= 3).
    grid_control : int
        Candidate controls per step, spanning the step's admissible interval (>= 2).
    quiet : bool or None
        True: no progress bar; False: always one; None (default): where someone watches, a
        terminal or Jupyter (:mod:`hevoc.progress`; a bar appears only after half a second).

    Returns
    -------
    Solution
        ``method="dp"``; fuel and cost re-evaluated on the continuous model from the forward
        pass; ``lambda_g`` = dV/dzeta along the trajectory; figures ``grid_soe``,
        ``grid_control``, ``arc_evaluations``, ``arcs_per_s``, ``memory_value_function_MB``,
        ``peak_rss_MB``, ``separable``, ``arc_path`` (the arc evaluator, :mod:`hevoc.dp.arcs`).

    Examples
    --------
    >>> import hevoc
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> sol = hevoc.solve(p, method="dp")
    >>> round(sol.fuel_g, 0), round(sol.zeta_final, 6)
    (845.0, 0.35)
    """
    if _c_loops_only(problem):  # one thread of C (hevoc.dp.loops): numba is not even imported
        return _solve(problem, int(grid_soe), int(grid_control), quiet)
    with kernel_threads_block():  # numba's threads: the CPUs available, or hevoc.settings.threads
        return _solve(problem, int(grid_soe), int(grid_control), quiet)


def _c_loops_only(problem) -> bool:
    """True where the separable path runs on the C loops of :mod:`hevoc.dp.loops` (no numba kernel)."""
    return (problem.structure.arcs_separable and not problem.soe_dependent_bounds
            and K.backend()[0] == "C")


def _solve(problem, grid_soe: int, grid_control: int, quiet):
    """The body of :func:`solve_dp`, with numba's thread count set."""
    t0 = time.perf_counter()
    M, N = int(grid_control), problem.n_steps  # validated by DPOptions
    check_memory(problem, int(grid_soe), M)
    K.warm_up()
    grid = Grid(problem.zeta_min, problem.zeta_max, grid_soe)
    arcs = arc_evaluator(problem, grid, M)
    V = np.empty((N + 1, grid.n))
    soft = np.zeros((N + 1, grid.n), dtype=bool)  # penalised (infeasible) nodes, see Grid.soften
    k_end = terminal_cost_to_go(problem, grid, arcs, M, V, soft)

    prog, k1 = Progress(k_end, "DP backward", quiet), k_end
    while k1 > 0:
        k0 = max(0, k1 - CHUNK_STEPS)
        arcs.begin_chunk(k0, control_candidates(problem, M, k0, k1))
        arcs.backward_chunk(V, soft, k0, k1, lambda k: prog.update(k_end - k))
        k1 = k0
    t_back = time.perf_counter()
    v0 = _start_value(problem, grid, V, soft)

    prog, zeta, P = Progress(N, "DP forward", quiet), np.empty(N + 1), np.empty(N)
    zeta[0] = problem.zeta_initial
    fixed = problem.formulation.final_soe == "fixed"
    n_free = N - 1 if fixed else N  # steps chosen against the cost-to-go
    for k0 in range(0, n_free, arcs.forward_steps):
        k1 = min(n_free, k0 + arcs.forward_steps)
        P[k0:k1], zeta[k0 + 1:k1 + 1] = arcs.forward(V, k0, control_candidates(problem, M, k0, k1), zeta[k0])
        prog.update(k1)
    if fixed:
        P[N - 1], zeta[N] = final_step(problem, zeta[N - 1])
    t_fwd = time.perf_counter()

    lam, resolved = costate(problem, V, soft, grid, zeta, P)
    grams = problem.formulation.grams_per_unit(problem)
    extra = _diagnostics(arcs, grid, M, k_end, V, soft, float(v0) * grams, (t0, t_back, t_fwd))
    extra["threads"] = 1 if _c_loops_only(problem) else kernel_threads()
    return build_solution(problem, "dp", zeta, P, lam * grams, P_brake_W=problem.brake_W(P), lambda_resolved=resolved,
                          status="optimal_on_grid", success=True, iterations=0, transcription_s=0.0,
                          solve_s=t_fwd - t0, extra=extra)


def check_memory(problem, nz: int, M: int) -> None:
    """Refuse, before allocating, a grid whose arrays do not fit in memory
    (:func:`hevoc._memory.check_fits`): the cost-to-go and its penalty mask ((N + 1) x grid_soe),
    a chunk of candidate controls and their arcs (CHUNK_STEPS x candidates), the (grid_soe x
    candidates) arcs of a state-dependent step and the increment table of the tabulated path (with its
    transpose, which the walk reads)."""
    from .._memory import check_fits
    from .arcs import TABLE_POWER_POINTS

    N, C = problem.n_steps, M + BRAKE_POINTS - 1
    chunk = min(CHUNK_STEPS, N) * C
    parts = {"cost-to-go": 8.0 * (N + 1) * nz, "its penalty mask": 1.0 * (N + 1) * nz,
             "candidate controls and arcs": 3 * 8.0 * chunk}
    structure = problem.structure
    if not (structure.arcs_separable and not problem.soe_dependent_bounds):
        parts["arcs of a step from every grid state"] = 4 * 8.0 * nz * C
        if structure.arcs_tabulable:
            parts["increment table and its transpose"] = 2 * 8.0 * nz * TABLE_POWER_POINTS
    check_fits(sum(parts.values()), f"dynamic programming on {problem.name} ({N} steps, grid_soe={nz}, "
               f"grid_control={M})", "grid_soe (the SOE grid), grid_control (the candidates per step) or the "
               "cycle's length", parts)


def _diagnostics(arcs, grid, M, k_end, V, soft, cost_to_go_g, times) -> dict:
    """The Solution's method figures (``sol.diagnostics``); ``times``: the start of the solve, the
    end of the backward recursion, the end of the forward pass."""
    t0, t_back, t_fwd = times
    return {
        "grid_soe": grid.n,
        "grid_control": M,
        "separable": arcs.state_independent,
        "arc_path": arcs.name,
        "arc_evaluations": int(arcs.arc_count),
        "backward_s": t_back - t0,
        "forward_s": t_fwd - t_back,
        "arcs_per_s": float(arcs.arc_count / max(t_fwd - t0, 1e-12)),
        "interpolations": int(k_end) * grid.n * (M + BRAKE_POINTS - 1),  # candidates incl. the braking ones
        "memory_value_function_MB": V.nbytes / 2**20 + soft.nbytes / 2**20,
        "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "cost_to_go_g": cost_to_go_g,
        **_search(arcs),
        **arcs.diagnostics(),
    }


def _search(arcs) -> dict:
    """How the separable path's backward steps ran (:mod:`hevoc.dp.loops`): ``loops`` ("C" or
    "numba"), ``backward_search`` ("monotone" where any row was found by the monotone search, else
    "full") and ``full_rows``, the rows searched over every candidate, of ``backward_rows``."""
    if not hasattr(arcs, "full_rows"):
        return {}
    from .loops import backend

    return {"loops": backend()[0], "backward_search": "monotone" if arcs.full_rows < arcs.rows else "full",
            "backward_rows": int(arcs.rows), "full_rows": int(arcs.full_rows)}


def _start_value(problem, grid, V, soft) -> float:
    """The cost-to-go at the initial SOE; raises :class:`hevoc.SolverError` if it is infeasible
    or penalised there."""
    z = problem.zeta_initial
    v0 = grid.value(V[0], z)
    if v0 >= K.BIG / 2 or grid.value(soft[0].astype(np.float64), z) > 0.5:
        raise SolverError(
            f"dynamic programming found no feasible trajectory from zeta0 = {z} "
            f"on the {grid.n}-point SOE grid (the cost-to-go is infeasible there); refine grid_soe or "
            "check the SOE bounds and the final-SOE target",
            status="infeasible_on_grid",
        )
    return v0
