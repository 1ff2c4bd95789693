"""Pontryagin's minimum principle on a general OCP: a co-state per state, shot from ``t0``.

The formulation is :func:`hevoc.pmp.solve_pmp`'s, state by state (``../shared/DESIGN.md``
sections 2, 3, 5b): ``H = L + lam^T f``, each co-state in cost units per unit of its state
(``lambda_g`` for the SOE ``zeta``, ``lambda_T_K_g`` for a temperature).

**Minimiser.** At every step the control minimises the step's Hamiltonian over the shared
candidates of :mod:`hevoc.ocp.candidates` (the gridded continuous controls on their tensor grid
between their bounds at the current state, ``control_points`` each as DP's default, every
combination of the discrete controls, the ruled controls at their rule); then, for the best
candidate of every discrete combination, each gridded control is refined by golden-section
search between its grid neighbours and by parabolic steps (a Hamiltonian flat to rounding stalls
comparisons at ~1e-2 W on the EcoCAR, its differences over a stencil do not: the shooting
residuals become smooth in the co-state), on the step's RK4 Hamiltonian
``cost + lam^T (x_{k+1} - x_k)`` (the model's own step, the increment accumulated without
cancellation); the best combination is kept. A control within ``1e-6`` of a spacing of a bound
(refined, or the grid's end point ``lo + 1 (hi - lo)``, which may miss ``hi`` by an ulp) is put
exactly on it: the active-bound flags of the co-state compare exactly.

**Co-states.** ``lam' = -H_x`` from CasADi's gradient of the reduced Hamiltonian (ruled controls
through their rule), plus ``H_u dB/dx`` where a gridded control sits on a state-dependent
bound ``B(x)`` (the multiplier of that mixed constraint), integrated by the **trapezoidal rule**
over each step with the step's control held, as the one-state PMP: the rate is affine in
``lam``, so the implicit rule is one small linear system per step
(:mod:`hevoc.ocp.pmp.kernels`). On a step whose control sits on a bound that depends on the
state, the step's own sensitivity instead, ``lam_k = d/dx_k [cost + lam_{k+1}^T x_{k+1}]`` with
the held control ``B(x_k)`` (the RK4 step; the trapezoidal rule's end values of a held control that
has left its moving bound are off where the rates change fast with it: a current limit near the
pack's maximum power, lambda_T(0) 0.2 % off ``dJ*/dT0`` on US06 cd). A state is a *sink*
(:attr:`hevoc.ocp.OCP.sinks`) when only sink states' rates depend on it and its final value is
free and unpriced (a pack temperature whose resistance does not depend on it): its co-state is
identically zero (the homogeneous linear co-state equation from a zero terminal value), exactly.
Every other state's co-state is an unknown of the shooting (constant when nothing depends on
the state).

**Rollouts.** When nothing the minimisation reads depends on a state (the one-state EcoCAR
with a constant ``V_oc``), the candidates are evaluated once for the whole horizon and a batch of
co-states is minimised at once with numpy (:class:`~hevoc.ocp.pmp.rollouts.SeparableRollout`);
otherwise a numba kernel compiled from the same CasADi Functions runs the batch forward step by
step (:class:`~hevoc.ocp.pmp.rollouts.CompiledRollout`: ~5 s to compile, once per model
expressions and process; serial by default, ``threads`` > 1 runs the batch in parallel).

**Shooting.** Residuals, each increasing in its state's co-state: the complementarity form of the
terminal condition ``median(s (lam_N - phi_x), lo_f - x_N, hi_f - x_N)`` (``[lo_f, hi_f]`` the
final window: a point for ``fixed``, the bounds at ``tf`` for ``free``; ``s`` scales co-state
units to state units), which is ``target - x_N`` for a fixed final state and ``lam_N - phi_x``
for a free one. One unknown: batched bracketing, then Illinois regula falsi
(:func:`hevoc.roots.find_root`, the one-state PMP's root finder too). Two unknowns: nested -- an
outer secant/Illinois on the secondary co-state's initial value, each residual an inner solve of
the primary (``zeta`` if present) with its state constraints; chosen over a 2-D Newton/Broyden because the inner
solution's arcs change the residual by small jumps a Jacobian would not see, while bracketing
needs only monotonicity. With discrete controls (or a constraint that switches with the
co-state, such as the brakes) the final state moves by jumps with the co-state, and a fixed final
state may have no root: on a single arc the jump is bracketed to a few ulps and the ties of the
Hamiltonian there are broken step by step, nearest first, until the final state lands
(:mod:`~hevoc.ocp.pmp.ties`; diagnostics ``terminal_ties``); otherwise the SolverError says so
(give the state a window or a terminal cost). Over a finite candidate set (the tabulated rollout)
the final state is a staircase in the co-state and every rollout reports its plateau (the
interval of the co-state over which it keeps every control): the shooting steps between the
plateaus that bracket the root (:mod:`~hevoc.ocp.pmp.staircase`) and finds the jump exactly, in a
handful of rollouts instead of bisecting it to rounding (UDDS window on the P2: 5 instead of 173).
Rollouts are deterministic: those of the current arc are kept, and the passes that look again at
co-states already tried (a window's accepting pass, the ties) do not roll them out again.

**State constraints.** The primary state's bounds by tangency arcs, as the one-state PMP does on
a model whose co-state is constant: when the unconstrained arc leaves the bounds, the co-state
whose arc just touches the first violated bound is found (a monotone root), the arc is cut at the
touching node, and the rest is solved from there on the bound; the primary co-state jumps at
the touch, the other co-states are continuous. A bound of another state that the solution meets
is not treated: the Solution says so (``success=False``). The one-state PMP's *contact arcs*
(clamped rollouts, for a storage that braking fills whatever the co-state, the refuse truck) are
not carried over: such a problem stops with a :class:`~hevoc.errors.SolverError` naming the
reason (an arc that crosses both bounds, a residual that jumps), never with a wrong optimum.

Modules: :mod:`~hevoc.ocp.pmp.solve` (:func:`solve_pmp`), :mod:`~hevoc.ocp.pmp.structure`
(:func:`analyse`: sinks, unknowns, the primary state, separability), :mod:`~hevoc.ocp.pmp.rollouts`
(the :class:`~hevoc.ocp.pmp.rollouts.Rollout` interface, its strategies and their
:class:`~hevoc.ocp.pmp.rollouts.Batch`), :mod:`~hevoc.ocp.pmp.shooting` (:class:`ArcShooting`,
:class:`NestedShooting`), :mod:`~hevoc.ocp.pmp.terminal` (the terminal residuals, the
:class:`Trajectory`), :mod:`~hevoc.ocp.pmp.estimates` (the initial co-states),
:mod:`~hevoc.ocp.pmp.status` (status, diagnostics, the last iterate of a failed shooting),
:mod:`~hevoc.ocp.pmp.kernels` (the reduced CasADi Functions and the numba rollout kernel),
:mod:`~hevoc.ocp.pmp.tabulated` (the grid's exact minimum with the state-free part tabulated),
:mod:`~hevoc.ocp.pmp.staircase` (the root finder on the plateaus of the tabulated rollouts).

Examples
--------
>>> import hevoc
>>> from hevoc.ocp import from_problem
>>> from hevoc.ocp.pmp import solve_pmp
>>> cyc = hevoc.cycles.load("udds").head(120)
>>> sol = solve_pmp(from_problem(hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cs")))
>>> sol.success, sol.diagnostics["rollout"], round(sol.fuel_g, 3) > 0
(True, 'vectorised', True)
"""

from .rollouts import Batch, CompiledRollout, SeparableRollout
from .shooting import ArcShooting, NestedShooting
from .solve import solve_pmp
from .structure import analyse
from .terminal import Terminal, Trajectory

__all__ = ["solve_pmp", "analyse", "SeparableRollout", "CompiledRollout", "Batch", "ArcShooting", "NestedShooting",
           "Terminal", "Trajectory"]
