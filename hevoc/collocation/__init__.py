"""Direct collocation of the optimal control problem, solved with Ipopt.

Three transcriptions of ``d zeta/dt = f(zeta, u)`` with the control ``u`` (the
storage power) piecewise constant over each cycle step:

``trapezoidal``
    Defect per mesh interval ``x_{j+1} - x_j - sum_s h_s/2 (f(x_s, u_s) + f(x_{s+1}, u_s))``
    and the same rule for the running cost. By default one mesh interval per cycle
    step; ``intervals_per_step=n`` splits each step in ``n`` (finer);
    ``steps_per_interval=m`` spans ``m`` steps per interval (coarser): the rates inside an
    interval are evaluated at the linear interpolation of its end nodes, and the SOE bounds
    are imposed at every cycle node on the states the step increments accumulate to.
``rk4``
    One-step defect ``x_{j+1} - x_j - F(x_j, u_j)`` with ``F`` the RK4 increment of the step
    (4 substeps, :data:`hevoc.collocation.rk4.RK4_SUBSTEPS`, those the continuous-model
    re-evaluation integrates with), the cost by the same RK4 quadrature; states at the
    nodes, as trapezoidal. For models whose rates depend on the SOE (an ultracapacitor's
    ``V_oc = V_max sqrt(zeta)``) the trapezoidal rule is only second order: over a
    30,000-step shift its SOE drifts far from the re-evaluated one, while this transcription
    has no model error at all.
``auto`` (default)
    ``trapezoidal`` when the rates do not depend on the SOE (then the trapezoidal rule is
    exact for a piecewise-constant control), ``rk4`` otherwise.
``radau``
    Radau IIA collocation of degree ``d`` (1 to 5, order ``2d - 1``) in each mesh interval
    (one per step, or ``intervals_per_step`` per step): ``sum_r C_{r,j} x_r - h f(x_j, u) = 0``
    at the ``d`` Radau points (``tau_d = 1``), the cost by the Radau quadrature. State
    bounds hold at every collocation point.

The NLP and its derivatives
---------------------------
Variables: the SOE at the mesh nodes (Radau: also at its collocation points), the storage power
per step (kW), the friction-brake power of each braking step (kW). Rows: the defects, the genset
limits of the braking steps (the kernel NLP of a model with SOE-dependent storage limits takes the
genset power of a braking step as its variable instead, the storage power ``P_bus + b - g``, so
the genset limits become variable bounds: the truck's shift 5,436 rows fewer, each with its slack
in Ipopt's linear system; the Solution's point is mapped back,
:meth:`hevoc.collocation.base.Transcription.canonical_point`), and (when the storage limits
depend on the SOE) the path rows
``P - P_min(x) >= 0``, ``P_max(x) - P >= 0``. The limits at both ends of a step bound all of
it (they are monotone in the SOE, which is monotone over a step of constant power); where the
charge limit falls and the discharge limit rises with the SOE (an ultracapacitor's or battery's
current limits), only the step's start binds a charge and only its end a discharge, so two rows
per step remain, and a row is dropped where the step's own power bound is already tighter than
the storage limit at its tightest (``zeta_min``). The rk4 NLP also leaves out the charge rows where
regeneration alone cannot reach the limit (only the genset charging the storage harder than that
could), and on meshes of 2,000 intervals or more every discharge row (``LAZY_DISCHARGE_FROM_INTERVALS``
in :mod:`hevoc.collocation.nodal`), and adds those its solution violates, solving again from that
solution's point (the optimum is that of the NLP with every row: the truck's shift 741 charge rows
of 31,200 and no discharge row, none added, 67,836 -> 37,377 NLP rows).
The rk4 NLP is first solved with 1 RK4 substep (the same variables, rows and sparsity, the kernels
about half the cost), and that primal-dual point starts the 4-substep NLP, which then takes one
iteration on the truck's shift (:meth:`hevoc.collocation.rk4.RK4.presolve`); both are one NLP, built
once, whose parameter ``p`` picks the substeps' kernels (0 the solve's, 1 the presolve's). For the nodal transcriptions on the cycle
steps (or finer) the gradient, Jacobian and Hessian come from per-interval kernels
(:mod:`hevoc.collocation.kernel`, compiled to C when the machine has a compiler, for meshes of
2,000 intervals or more, or fewer of costlier kernels: ``hevoc.settings.compile_from_work``); the
coarse mesh and Radau use CasADi's derivatives of the mapped interval Function. Both give the same NLP (the tests compare them).

Co-state from the multipliers (the derivation)
----------------------------------------------
CasADi/Ipopt use the Lagrangian ``J + nu^T g``. Take the trapezoidal defect
``g_j = x_{j+1} - x_j - h/2 (f_j + f_{j+1})`` and ``J = sum h/2 (L_j + L_{j+1}) + phi``.
Stationarity in an interior node ``x_j`` reads

    h/2 (L_x(j-) + L_x(j+)) + nu_{j-1} (1 - h/2 f_x(j-)) - nu_j (1 + h/2 f_x(j+)) = 0.

With ``lambda = -nu`` this is ``(lambda_j - lambda_{j-1}) / h = -(L_x + lambda f_x)``
averaged over the node, the discrete ``lambda' = -dH/dzeta`` of ``H = L + lambda f``;
at the last node it gives ``lambda(tf) = dphi/dzeta`` (plus the multiplier of an
active bound, which is the jump). So the multiplier of interval ``j`` is
``lambda`` at its midpoint; values at the nodes follow by the half-step
correction ``lambda(t) = lambda_mid - (t - t_mid) dH/dzeta``. For Radau with the
cost ``h sum_j w_j L_j``, stationarity in ``x_{j}`` gives
``h w_j H_x(j) = sum_i w_i lambda_i C_{j,i}`` when ``lambda_i = -nu_i / w_i``, the
collocation form of ``lambda' = -H_x``; node values are extrapolated from the
``d`` collocation values. Finally the NLP is scaled: the objective is divided by
``J_scale`` and each defect multiplied by ``D``, so the NLP multiplier is
``nu / (D J_scale)`` and ``lambda = -nu_NLP D J_scale`` (divided by ``w_i`` for
Radau), in cost units, then converted to grams. Writing a defect the other way
round flips the sign; the tests check the mapping on problems with a known
analytic co-state (constant for a constant V_oc, ``dphi/dzeta`` at ``tf``).

The modules
-----------
- :mod:`~hevoc.collocation.solve`: :func:`solve_collocation` (options, transcription, starting
  point, Ipopt, Solution);
- :mod:`~hevoc.collocation.transcriptions`: the transcription object of a name
  (:func:`~hevoc.collocation.transcriptions.make_transcription`);
- :mod:`~hevoc.collocation.base`: what every transcription shares (variables, bus power and
  brakes, genset rows, bounds, scaling, guess, unpacking; the NLP from CasADi's derivatives);
  :mod:`~hevoc.collocation.nodal` (states at the mesh nodes),
  :mod:`~hevoc.collocation.trapezoidal`, :mod:`~hevoc.collocation.rk4`,
  :mod:`~hevoc.collocation.radau`: the transcriptions; :mod:`~hevoc.collocation.mesh`: the
  meshes;
- :mod:`~hevoc.collocation.kernel`: the nodal NLP from per-interval kernels;
  :mod:`~hevoc.collocation.rows`: the rows and units they share with the transcriptions;
- :mod:`~hevoc.collocation.multipliers`: the co-state from the multipliers (and back, for the
  start); :mod:`~hevoc.collocation.start`: Ipopt's starting point;
- :mod:`~hevoc.collocation.ipopt`, :mod:`~hevoc.collocation.quadrature`: Ipopt's options and the
  Radau coefficients, shared with the general-model collocation (:mod:`hevoc.ocp.collocation`).

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> sol = solve_collocation(p, transcription="radau", degree=2)
>>> sol.diagnostics["transcription"], round(sol.fuel_g, 1)
('radau', 845.4)
"""

from .ipopt import IPOPT_DEFAULTS, ipopt_settings
from .quadrature import radau_coefficients
from .rows import genset_rows
from .solve import solve_collocation
from .start import START
from .transcriptions import TRANSCRIPTIONS

# the public names of the former module hevoc/collocation.py
__all__ = ["solve_collocation", "TRANSCRIPTIONS", "radau_coefficients", "IPOPT_DEFAULTS",
           "ipopt_settings", "genset_rows", "START"]
