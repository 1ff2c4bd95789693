"""Deterministic dynamic programming over an SOE grid (seed 4.7, eqs. 4.65-4.71).

The recursion
    V_N(zeta) = phi(zeta)   (free final SOE)
    V_k(zeta) = min_u  c_k(zeta, u) + V_{k+1}(zeta + d_k(zeta, u))
runs backwards on a uniform grid of ``grid_soe`` SOE points spanning exactly
``[zeta_min, zeta_max]``, with ``V_{k+1}`` interpolated linearly between grid points.
The arc ``(d_k, c_k)`` -- SOE increment and running cost over step ``k`` -- is one
RK4 step of the problem's CasADi model (``Problem.functions()["rk4_step"]``, the same
Functions the collocation uses). The candidate controls of step ``k`` are
``grid_control`` points spanning that step's admissible interval (4.59), both bounds
included (:func:`hevoc.candidates.control_candidates`), so every candidate is admissible
and the resolution adapts to the step.

How the arcs are evaluated is a strategy (:mod:`hevoc.dp.arcs`), chosen from
``problem.structure``; the Solution reports it as ``arc_path``:

- "separable": arcs whose increment and cost do not depend on the SOE (a constant V_oc) are
  evaluated once per control and step (``grid_control`` evaluations, not
  ``grid_soe x grid_control``);
- "tabulated": an increment that depends on the SOE and the power only, a cost independent of
  the SOE and a uniform step: one increment table over (SOE x power) serves every step, and a
  step is searched by a walk along each state's candidates where its certificates hold (a few
  candidates per state, the full search's minima; ``backward_search`` "walk"), on one thread
  unless the user chose the threads (``walk_threads``);
- "compiled": otherwise, for large problems (above ``hevoc.settings.dp_compile_above`` arc
  evaluations), the model compiled into the numba loop (:func:`hevoc.numeric.compiled_scalar`,
  straight-line code generated from the same SX Functions);
- "numpy": otherwise, the model in numpy on the whole (grid x controls) arrays each step.

Fixed final SOE without boundary bias: the last step is an *exact landing*
(:mod:`hevoc.dp.terminal`). From every grid state the control that ends exactly on
``zeta(t0)`` is found by inverting the (monotone) SOE increment on a fine control grid, so
``V_{N-1}`` is exact where the target is reachable and infeasible elsewhere; no interpolation
against infinite cells enters near the target (the bias DPM's boundary-line and DynaProg's
level-set methods address). Infeasible states and arcs carry ``BIG`` (1e30), never NaN or Inf,
and an interpolation next to an infeasible node is itself infeasible (conservative); infeasible
nodes of the cost-to-go carry a steep penalty instead (:meth:`hevoc.dp.grid.Grid.soften`).

Forward pass on the continuous model: from ``zeta(t0)`` each step evaluates every
candidate control at the *actual* state (no snapping to the grid), picks the best
against the stored ``V_{k+1}``, refines it on a local grid between its neighbours,
and integrates the model (RK4). The co-state estimate (:mod:`hevoc.dp.costate`) is
``lambda = dV_k/dzeta`` at the trajectory's state, from the stored cost-to-go (central
differences on the grid, interpolated). Memory: the cost-to-go of every step,
``(N + 1) x grid_soe`` floats, plus one chunk of arcs; the solution reports both and the
process's peak RSS.

The package: :mod:`~hevoc.dp.solve` (:func:`solve_dp`), :mod:`~hevoc.dp.arcs` (the arc
evaluators), :mod:`~hevoc.dp.terminal` (terminal cost-to-go, exact landing),
:mod:`~hevoc.dp.costate`, :mod:`~hevoc.dp.grid` (the SOE grid, the penalty on infeasible nodes),
:mod:`~hevoc.dp.model` (the model's arcs on numpy arrays), :mod:`~hevoc.dp.kernels` (the numba
loops, cached on disk; the model's arcs four at a time, for the increment table and the compiled
forward pass, by :func:`hevoc.numeric.compiled_map`), :mod:`~hevoc.dp.walk` (the tabulated
path's backward step: the walk and the full search), :mod:`~hevoc.dp.progress`.
"""

from .solve import solve_dp

__all__ = ["solve_dp"]
