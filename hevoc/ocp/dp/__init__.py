"""Dynamic programming on a general :class:`~hevoc.ocp.OCP` of one or two states.

The recursion of the one-state DP (:mod:`hevoc.dp`, seed 4.65-4.71) on a tensor grid of the
states, with the cost-to-go interpolated bilinearly (linearly for one state):

    V_k(x) = min_c  L_k(x, c) + V_{k+1}(x + Delta_k(x, c)),

``(Delta_k, L_k)`` the state increment and running cost of one RK4 step of the model
(:attr:`~hevoc.ocp.model.ModelFunctions.rk4`, the step :meth:`OCP.simulate` integrates) under
the candidate ``c``. The candidates are those of :mod:`hevoc.ocp.candidates`, shared with PMP:
the tensor grid of the gridded controls between their bounds at the state (``control_points``
each, both bounds included), times every combination of the discrete controls; controls with a
rule follow it; a candidate is feasible where :func:`~hevoc.ocp.candidates.step_candidates`
says so (same tolerance). Around each state's best candidate the innermost gridded control is
refined ``refine`` times finer (the gap of a control grid is linear in its spacing where the
optimum sits on a kink of the cost, the genset reaching its minimum as the brakes start). The
arcs that end exactly on a state bound, or on an edge of the feasible set, are taken too (by
interpolation between the two candidates that bracket it backwards, by root-finding on the model
forwards): holding a full storage while the brakes take the rest is no grid candidate, and the
cell lost at every such step adds up.

**State grid.** ``grid={"zeta": 301, "T_K": 25}`` (points) or explicit increasing arrays (the
same nodes at every time node). With points, each state's nodes at time node ``k`` span its
bounds at ``k`` intersected with the set reachable from ``x0`` (a forward sweep of the
candidates from a 3-point sample of each axis) and with the set from which the final condition
can still be reached (a backward sweep): time-varying bounds are grid edges, a pack temperature
that can only rise a few kelvin over a cycle is not spread over the 130 K of its bounds, the
grid of a fixed final state narrows to the band from which the target is reachable, and the
highest temperature from which a later forced heating still fits under a bound is a grid edge.
End states outside the bounds of the next node are infeasible (checked on the state, not on the
grid). Nodes that are infeasible nonetheless carry a steep penalty from the nearest feasible
node (:func:`hevoc.ocp.dp.kernels.soften`: pessimistic within the last cell, not optimistic).

**Grid size where a second state's bound is active.** Where the optimum runs into a bound of a
state (a pack heated to its limit at the end of the cycle) the cost-to-go bends sharply in that
state next to the bound, right where the trajectory runs, and linear interpolation across a
coarse cell is pessimistic: the EcoCAR with a 35 C pack bound on US06 (plug-in) is +0.83 % above
collocation at the default 201 x 25, +0.38 % with 49 temperature points, +0.043 % with 97 and
+0.025 % with 193 (``bench/study_dp_thermal_grid.py``), while 51 SOE points cost the same as 201
(a constant V_oc moves the cost-to-go linearly in the SOE). Give such a state the nodes:
``grid={"zeta": 51, "T_K": 97}``. Over the last ~50 s before that bound is reached the
temperature co-state changes by a fifth to a quarter of its value within one 0.1 K cell (the
slope of V_k rises from 18 to 23 g/K across the cell at 560 s): a trajectory 0.03 K from the
optimum's reads a co-state 4 % off. Such nodes are not resolved (``lambda_resolved`` False where
one cell changes the slope by more than 10 %) and the co-state there is interpolated between
resolved ones.

**Passive states.** A state on which neither the dynamics, the cost, the path constraints nor
the control bounds and rules depend (the SOE with a constant V_oc) has increments and costs
independent of its value: the arcs are evaluated on the grid of the other states only and
shared along its axis (exact; ``diagnostics["arc_grid"]`` says which grid the arcs ran on).

**Terminal conditions, without grid bias.** The last step is solved exactly against the
terminal condition, not against a grid: ``V_{N-1}(x) = min L + phi(x_N)`` with ``phi`` the
terminal cost evaluated at the arc's end state and every window checked on it; for a
``'fixed'`` state only the arcs that land on the target count, found by root-finding
(Illinois) along every line of candidates that brackets the target, so ``V_{N-1}`` is exact
where the target is reachable and infeasible elsewhere. One fixed state can be landed on (give
others a window).

**Forward pass on the model.** From ``x0``, each step evaluates the candidates at the actual
state, chooses against ``V_{k+1}`` (cubic Hermite interpolation, C1, where its stencil is
feasible: a choice on the bilinear interpolant is pulled to the grid lines; cells next to the
edge of the feasible set only if nothing else is feasible), refines between the neighbours of
the choice, tries the arcs that land on a bound, and takes the model's step (the last step lands
exactly). **Co-states** ``lambda_i = dV_k/dx_i`` at the trajectory's state (central differences
on the grid, interpolated; ``H = L + lambda^T f``), in cost units per unit of the state,
``lambda_resolved`` False where the stencil reads a node at the edge of the feasible set, where
the cost-to-go has a kink, and next to an edge of the feasible set the grid follows (over the
closing stretch before a fixed target); there the co-state is interpolated between the resolved
nodes around. At ``t_f`` a free state's co-state is ``dphi/dx``.

**Memory**: the cost-to-go of every time node, ``(N + 1) x n0 x n1`` floats and as many flags
(``diagnostics["cost_to_go_bytes"]``), plus one step's arcs.

The package: :mod:`~hevoc.ocp.dp.solve` (:func:`solve_dp`), :mod:`~hevoc.ocp.dp.options`,
:mod:`~hevoc.ocp.dp.arcs` (the candidates and their arcs), :mod:`~hevoc.ocp.dp.backends` (their
evaluation, compiled or numpy),
:mod:`~hevoc.ocp.dp.grid` (the state grid, the reachable and feasible sets),
:mod:`~hevoc.ocp.dp.terminal` (the exact last step, the landings on a value),
:mod:`~hevoc.ocp.dp.backward` (the cost-to-go tables), :mod:`~hevoc.ocp.dp.forward` (the
trajectory), :mod:`~hevoc.ocp.dp.costate`, :mod:`~hevoc.ocp.dp.diagnostics`,
:mod:`~hevoc.ocp.dp.kernels` (the numba loops, cached on disk), :mod:`~hevoc.ocp.dp.split_backend`
(the arcs with the state-free part once per candidate), :mod:`~hevoc.ocp.dp.dynaprog`
(:func:`solve_dynaprog`: DynaProg's own recursion on a fixed grid, the P2 example's setting).
"""

from .arcs import Arcs
from .dynaprog import solve_dynaprog
from .options import DEFAULT_GRID
from .solve import solve_dp

__all__ = ["solve_dp", "solve_dynaprog", "DEFAULT_GRID", "Arcs"]
