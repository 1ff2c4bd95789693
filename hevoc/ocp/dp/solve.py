"""The general dynamic programme's solve: options, arcs, state grid, backward recursion, forward
pass, co-states, Solution (the method: :mod:`hevoc.ocp.dp`)."""

from __future__ import annotations

import time

import numpy as np

from ...options import OcpDPOptions, takes
from ...progress import progress
from ..solution import build_ocp_solution
from .arcs import Arcs
from .backward import backward, start_value
from .costate import costates
from .diagnostics import diagnostics
from .forward import forward
from .grid import Grid
from .kernels import warm_up
from .memory import check_memory
from .options import parse_options
from .tail import extend, split_tail, uncontrolled_tail
from .terminal import check_terminal

__all__ = ["solve_dp"]


@takes(OcpDPOptions)
def solve_dp(ocp, *, grid=None, control_points=101, refine: int = 8, refine_minima: int = 1, refine_limits: bool = False,
             backend: str = "auto", threads: int = 1, quiet: bool | None = None):
    """Solve the general ``ocp`` (one or two states) by dynamic programming.

    Parameters
    ----------
    ocp : hevoc.ocp.OCP
    grid : dict, optional
        ``{state: points or array of nodes}``; defaults :data:`~hevoc.ocp.dp.options.DEFAULT_GRID` (601 points for one
        state, 201 x 25 for two). Points span, at every time node, the state's bounds within the
        set reachable from ``x0``; arrays are the same nodes at every time node (increasing,
        possibly non-uniform), nodes outside the bounds infeasible.
    control_points : int or sequence of int
        Candidate values of each gridded control per step, both bounds included (>= 2): one
        number, or one per gridded control. Discrete controls are enumerated, ruled controls
        follow their rule.
    refine : int
        Local refinement of the innermost gridded control (>= 1; 1: none): between the two
        neighbours of each state's best candidate, positions ``refine`` times finer are tried,
        backwards and forwards. The DP's error from the control grid is linear in its spacing
        where the optimum sits on a kink of the cost (the genset reaching its minimum as the
        brakes start, a bound of another control), so this pays: UDDS charge-sustaining, 101
        candidates, ``V_0`` 1.1 g above the optimum without it, 0.1 g with 8.
    refine_minima : int
        How many local minima of the candidates' cost (arc plus cost-to-go) along their lines are
        refined (>= 1; a line is one combination of the discrete controls and the outer gridded
        ones, the innermost gridded control along it): the ``refine_minima`` least, not only the
        best candidate (1, the default). Where the cost along the split has a minimum in every
        gear and engine state (the P2), the best coarse candidate may lie in another basin than
        the refined optimum. Costs one refinement per minimum.
    refine_limits : bool
        The refined positions include each coarse position's one-sided limits
        (:func:`~hevoc.ocp.dp.arcs.fine_axis`, :data:`~hevoc.ocp.dp.arcs.LIMIT_OFFSET` inside):
        where the model tests a control for an exact value, the supremum may be the limit beside
        it, which no grid holds. The P2's published model keeps the engine's inertia in the torque
        request at every split but exactly 1, so braking at a split just below 1 regenerates the
        engine's kinetic energy as well (PMP's refinement finds 1 - 3e-8). UDDS cs at the data's
        grids, ``refine=8`` (``bench/bench_p2_dp_convergence.py``, PMP 337.111 g): 339.903 g as
        before, 338.211 g with the limits, 337.266 g with them and 10 minima; 337.158 g on 41
        split values, 337.110 g on 81.
    backend : {"auto", "split", "compiled", "numpy"}
        Evaluation of the model's arcs: ``split``, the state-free part of the model's step once per
        candidate and step, the small state-dependent rest at every node
        (:class:`~hevoc.ocp.dp.split_backend.SplitBackend`; ``auto`` takes it where it saves at
        least :data:`~hevoc.ocp.dp.arcs.SPLIT_GAIN` of the work per state, single-threaded);
        ``compiled``, the whole arc with numba at every node (``auto`` otherwise, unless the model
        uses an operation the compiler does not translate); or numpy on whole arrays (slower, no
        compile). The values are the same to round-off.
    threads : int
        Threads of the compiled candidate evaluation (1: single-threaded, which suits a busy
        machine; the recursion itself is single-threaded), at most the CPUs available
        (:func:`hevoc._threads.kernel_threads`).
    quiet : bool or None
        True: no progress bar; False: always one; None (default): where someone watches, a
        terminal or Jupyter (:mod:`hevoc.progress`; a bar appears only after half a second).

    Returns
    -------
    Solution
        ``method="dp"``, built by :func:`~hevoc.ocp.solution.build_ocp_solution` (fuel and cost
        re-evaluated on the continuous model); ``diagnostics``: ``grid`` (points per state),
        ``grid_varying``, ``control_points``, ``candidates_per_step``, ``backend``, ``threads``,
        ``passive_states``, ``arc_grid`` (the states the arcs are evaluated on), ``landing``
        (the fixed final state landed on), ``arc_evaluations``, ``cost_to_go_bytes``,
        ``cost_to_go_shape``, ``edge_node_fraction``, ``cost_to_go`` (``V_0(x0)``, cost units),
        ``compile_s``, ``grid_s``, ``backward_s``, ``forward_s``, ``uncontrolled_tail_steps``
        (trailing steps without authority over the state, e.g. a car at rest at the end of the
        cycle: the recursion lands at the last step that moves the state and the tail is run
        forward, :mod:`hevoc.ocp.dp.tail`).

    Raises
    ------
    ParameterError
        More than two states, bad options, more than one fixed final state, a fixed final state
        without a gridded control to land with.
    SolverError
        No feasible trajectory on the grid (``status``: ``infeasible_on_grid``,
        ``infeasible_forward``, ``infeasible_reachable_set``).

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.ocp import from_problem
    >>> from hevoc.ocp.dp import solve_dp
    >>> ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("udds").head(100), mode="cs"))
    >>> sol = solve_dp(ocp, grid={"zeta": 101}, backend="numpy")  # numpy: no compile for a short run
    >>> round(sol.fuel_g, 2), round(sol.final_state["zeta"], 9), sol.diagnostics["arc_grid"]
    (69.66, 0.35, 'none (every state passive)')
    """
    t0 = time.perf_counter()
    opts = parse_options(ocp, grid, control_points, refine, backend, threads, refine_minima, refine_limits)
    check_memory(ocp, opts.grid)
    check_terminal(ocp)
    n_tail = uncontrolled_tail(ocp)
    if n_tail:  # land at the last step that moves the state (hevoc.ocp.dp.tail)
        full, tail = ocp, split_tail(ocp, n_tail)
        ocp = tail.short
    warm_up()
    arcs = Arcs(ocp, opts.control_points, opts.refine, opts.backend, opts.threads, opts.refine_minima,
                opts.refine_limits)
    t_compile = time.perf_counter()
    state_grid = Grid(ocp, arcs, opts.grid)
    t_grid = time.perf_counter()
    shown = None if quiet is None else not quiet
    with progress(ocp.n_steps, "DP backward", enabled=shown) as bar:
        tables = backward(ocp, arcs, state_grid, bar)
    t_back = time.perf_counter()
    v0 = start_value(ocp, state_grid, tables)
    with progress(ocp.n_steps, "DP forward", enabled=shown) as bar:
        path = forward(ocp, arcs, state_grid, tables, bar)
    lam, resolved = costates(ocp, state_grid, tables, path)
    t_fwd = time.perf_counter()
    figures = diagnostics(ocp, opts, arcs, state_grid, tables, v0, (t0, t_compile, t_grid, t_back, t_fwd))
    figures["uncontrolled_tail_steps"] = n_tail
    X, U, D = path.X, path.U, path.D
    resolved = np.all(resolved, axis=0)
    if n_tail:
        X, U, D, lam = extend(full, tail, X, U, D, lam)
        resolved = np.concatenate([resolved, np.zeros(n_tail, dtype=bool)])
        ocp = full
    return build_ocp_solution(ocp, "dp", X, U, D, lam, status="optimal_on_grid", success=True,
                              iterations=0, solve_s=t_fwd - t0, lambda_resolved=resolved,
                              diagnostics=figures)
