"""Pontryagin's minimum principle by co-state shooting (seed 4.8, eqs. 4.72-4.78).

At each step the control minimises the Hamiltonian of the step's arc,
``H_k(u) = c_k(zeta, u) + lambda * d_k(zeta, u)`` (``c``: running cost, ``d``: SOE
increment, both from the problem's CasADi ``arc_increment`` Function; for a step of
length ``h`` this is ``h (L + lambda f)``), over the admissible set (4.59): first on a
grid spanning it, then by golden-section search between the grid neighbours of the
best point (the minimum is found to a small fraction of a watt, never by a coarse
enumeration alone); the arcs, the grid and the minimisation are the shared
:class:`hevoc.rollout.ArcModel`. The co-state follows ``lambda' = -dH/dzeta`` from the CasADi
gradient (constant when nothing depends on zeta, e.g. a constant V_oc), integrated by the
trapezoidal rule over each step with the step's control held (affine in lambda, so the implicit
rule is explicit; Euler's one-sided rate put the co-state 2.7 % off collocation's after the truck's
charging at the current limit, the trapezoidal rule 0.16 %).

Shooting (:mod:`hevoc.pmp.shooting`). With a fixed final SOE, ``lambda0`` is found by
bracketing and a safeguarded root finder on ``zeta(tf; lambda0) = zeta(t0)``, which is
monotone in ``lambda0``. With a terminal cost, on ``lambda(tf) = dphi/dzeta`` (4.78). The
first estimate is stationarity along the constant-power guess (:mod:`hevoc.guess`).

State constraints: one of two arc algorithms, chosen by the problem's structure
(:func:`hevoc.pmp.solve.arc_algorithm`), both behind one interface
(:class:`hevoc.pmp.arcs.ArcAlgorithm`).

- *Tangency* (:class:`hevoc.pmp.tangency.TangencyArcs`), where every arc is the same from any
  state (:attr:`hevoc.problem.ProblemStructure.separable`). When the trajectory of the
  unconstrained co-state leaves ``[zeta_min, zeta_max]``, the optimal one touches the bound and
  the co-state jumps there. The solver builds it arc by arc, forward: on the current arc it
  finds the ``lambda`` whose trajectory just touches the violated bound (tangency: the extreme of
  zeta over the arc equals the bound, a monotone root in ``lambda``), cuts the arc at the
  touching point, and solves the rest of the horizon from that point on the bound with the
  original terminal condition; the co-state jumps between arcs. For a problem whose rates do not
  depend on zeta this reproduces the "taut" trajectory of the constrained optimum (e.g. the
  plug-in composite touches zeta_min twice, and lambda takes three constant values).
- *Contact arcs* (:class:`hevoc.pmp.contact.ContactArcs`), on state-dependent models (an
  ultracapacitor: V_oc = V_max sqrt(zeta)). Their rollouts run in compiled code
  (:mod:`hevoc._rollout_kernels`) and include the mixed constraint of the storage's
  SOE-dependent power limits in the co-state: where the control sits on ``P_min(zeta)`` or
  ``P_max(zeta)``, ``lambda' = -(H_zeta + H_u dP_lim/dzeta)`` (its multiplier is ``|dH/du|``).
  From each contact on, the co-states are classed by the bound their (clamped) trajectory
  presses on first, the class boundaries found by batched bisection, and the arc's co-state is
  the terminal condition's root among the contact-free ones, or the boundary whose trajectory
  makes the earlier contact. On the refuse truck, where braking fills the small pack and the
  optimum empties it just before (the co-state jumps at both contacts), this meets collocation
  within 0.05 % on the five cycles (results/refuse_truck/summary.md).

Modules: :mod:`~hevoc.pmp.solve` (:func:`solve_pmp`), :mod:`~hevoc.pmp.shooting` (terminal
condition, first estimate, root finder), :mod:`~hevoc.pmp.arcs` (the arc algorithms'
interface and result), :mod:`~hevoc.pmp.tangency`, :mod:`~hevoc.pmp.contact`.
"""

from .solve import solve_pmp

__all__ = ["solve_pmp"]
