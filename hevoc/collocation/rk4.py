"""The rk4 transcription: the one-step defect ``x_{j+1} - x_j - F(x_j, u_j)`` with ``F`` the
explicit RK4 increment of the interval (:data:`RK4_SUBSTEPS` substeps, those of the re-evaluation), the
cost by the same RK4 quadrature; states at the mesh nodes.

For models whose rates depend on the SOE (an ultracapacitor's ``V_oc = V_max sqrt(zeta)``) the
trapezoidal rule is only second order: over a 30,000-step shift its SOE drifts far from the
re-evaluated one, while this transcription has no model error at all.

The solve runs the NLP with 1 substep first (:meth:`RK4.presolve`, :data:`PRESOLVE_SUBSTEPS`; one NLP
holds both, its parameter picking the substeps' kernels: :meth:`~hevoc.collocation.nodal.NodalTranscription.build`)
and starts this one from its primal-dual point, and leaves out the charge rows regeneration cannot reach
until a solution violates one (:attr:`RK4.lazy_path_rows`): the truck's 31,200-step shift in 15.6
-> 9.5 s CPU (29.4 -> 19.2 s wall at a load of 6 on 2 cores; ``bench/bench_truck_collocation.py
--previous``, the same run), 33 + 1 iterations, the same optimum (68190.4607 g) and model error
(2.9e-11); 30 + 1 iterations since the cold start's bound multipliers are ``mu / slack``
(:attr:`RK4.ipopt_options`; the same optimum, model error 2.6e-11); 29 + 1 with the presolve run to
Ipopt tol 1e-8 (:data:`hevoc.collocation.solve.PRESOLVE_TOL`; model error 1.9e-11).

Examples
--------
>>> import hevoc
>>> from hevoc.collocation.mesh import StepMesh
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> tr = RK4(p, StepMesh(p, 1))
>>> tr.interval_function().name(), tr.substeps
('rk4', 4)
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .multipliers import rk4_adjoint_costate
from .nodal import NodalTranscription
from .rows import step_limit_rows

__all__ = ["RK4", "RK4_SUBSTEPS", "PRESOLVE_SUBSTEPS", "PRESOLVE_FROM_INTERVALS"]

#: RK4 substeps per mesh interval: 4, those of the continuous-model re-evaluation
#: (``Problem.simulate``), so the NLP's arcs are the re-evaluation's own. Two substeps are within
#: ~1e-9 per step of it, but the charging dynamics of the ultracapacitor amplify a difference (a
#: lower SOE stores less of the same charging power): over the truck's 31,200-step shift the
#: re-evaluated SOE ended 2.65e-4 above ``zeta_max`` (flagged invalid) with 2 substeps and Ipopt's
#: 1e-8 bound relaxation; with 4 and no relaxation (:data:`~hevoc.collocation.ipopt.IPOPT_DEFAULTS`)
#: the model error is 1.7e-14 on its first 7,800 steps (3.8e-7 before), at ~35 % more CPU there.
RK4_SUBSTEPS = 4
#: RK4 substeps of the presolve (:meth:`RK4.presolve`): the same NLP (variables, rows, sparsity)
#: with 1 substep, whose kernels cost a quarter (the Hessian kernel 2,277 -> ~600 instructions on
#: the truck), solved first; its primal-dual point then starts the 4-substep NLP, which converges
#: from it in 1 iteration on the truck's shift (its optimum is within ~1e-9 per step of the other's)
PRESOLVE_SUBSTEPS = 1
#: mesh intervals from which the presolve runs: it adds the twin's kernels to the NLP and an Ipopt
#: set-up, which short horizons do not earn back. CPU with and without it, medians of 5 in one process
#: at a load of ~4.7 (the presolve in the NLP itself, no NLP build of its own): Route 1's first 240 /
#: 400 / 800 steps 0.17 / 0.14, 0.12 / 0.11, 0.26 / 0.24 s; Approach (1,200) 0.22 / 0.26, Return
#: (1,200) 0.31 / 0.34, Route 1 / 2 (1,800) 0.37 / 0.41, 0.39 / 0.46, the shift's first 3,900 / 7,800
#: 0.81 / 1.10, 1.61 / 2.09 s (it ran from 5,000 when it cost an NLP build of its own: 3,900 steps
#: 1.12 / 1.06 s then). From 2,000: a first solve in a process also looks its kernels up (~50 ms)
PRESOLVE_FROM_INTERVALS = 2000


class RK4(NodalTranscription):
    """Explicit RK4 over each mesh interval with ``substeps`` substeps. The defect multiplier is
    the co-state at the interval's end node; on the cycle steps the node values are the exact
    discrete adjoint of the one-step defect."""

    name = "rk4"
    #: Ipopt's options of this transcription: Mehrotra's predictor-corrector (the probing barrier
    #: oracle, no line search), which halves the iterations on the SOE-dependent models (refuse truck,
    #: ``hevoc.solve`` defaults otherwise: Approach 30 -> 20, Route 1-3 26/36/39 -> 20/22/27, Return
    #: 30 -> 23, the shift's first 7,800 steps 54 -> 32, the full shift 55 -> 32 at 13.6 s CPU instead
    #: of 20.7 s; EcoCAR with a V_oc(zeta) table, UDDS / US06 cs 53 / 44 -> 15 / 13; the same optima
    #: to 1e-9); without a line search it is not globalized, so a solve it does not finish is run again
    #: with the defaults (:func:`~hevoc.collocation.solve.solve_collocation`). Not for the trapezoidal
    #: EcoCAR: UDDS cd 24 -> 29, from the PMP start 2 -> 4.
    #: ``min_refinement_steps=0``: no iterative refinement unless the residual asks for it (Ipopt
    #: refines once by default): MUMPS solves 97 -> 68 over the 32 iterations of the shift's first
    #: 7,800 steps, the same iterations and optimum; ``fast_step_computation``: nor the residuals
    #: of the step (the system is well conditioned, no regularization ran): Ipopt's linear-system
    #: time there 1.61 -> 1.23 and 1.63 -> 1.04 s CPU (two pairs in one process), the same 33
    #: iterations and optimum (a step solved badly would show in the iterations and in the
    #: re-evaluation, which the Solution checks).
    #: ``bound_mult_init_method=mu-based``: a cold start's bound multipliers ``mu / slack`` instead of 1
    #: (a warm start keeps its own): fewer iterations on every truck cycle, the same optima to Ipopt's
    #: tolerance (fuel within 1e-10 g): Approach 18 -> 18, Route 1-3 20/20/23 -> 15/18/22, Return 21 -> 19,
    #: the shift's first 3,900 / 15,600 steps 28 / 32 -> 25 / 28, the shift's presolve 33 -> 30.
    #: ``mumps_mem_percent=100``: MUMPS's workspace twice its own estimate instead of Ipopt's 11 times
    #: (1000 %; a factorization that runs short is retried with the margin doubled): the truck's shift
    #: 179,000 -> 78,000 minor page faults and 0.65 -> 0.29 s system CPU in a fresh process (medians of 3
    #: at a load of ~3.5), the same iterates to the bit (point, multipliers and fuel)
    ipopt_options = {"mehrotra_algorithm": "yes", "min_refinement_steps": 0, "fast_step_computation": "yes",
                     "bound_mult_init_method": "mu-based", "mumps_mem_percent": 100}
    #: the charge rows no regeneration reaches left out until a solution violates one
    #: (:meth:`~hevoc.collocation.nodal.NodalTranscription.start_path_rows`)
    lazy_path_rows = True

    def __init__(self, problem, mesh, substeps: int = RK4_SUBSTEPS) -> None:
        self.substeps = substeps
        super().__init__(problem, mesh)

    def describe(self) -> str:
        return f"rk4 with {self.substeps} substep{'s' if self.substeps != 1 else ''}"

    def presolve(self):
        """The cheaper transcription of the same NLP to solve first (:data:`PRESOLVE_SUBSTEPS`
        substeps), or None when this one has no more substeps than that or fewer than
        :data:`PRESOLVE_FROM_INTERVALS` mesh intervals."""
        if PRESOLVE_SUBSTEPS is None or self.substeps <= PRESOLVE_SUBSTEPS or self.S < PRESOLVE_FROM_INTERVALS:
            return None
        twin = type(self)(self.p, self.mesh, PRESOLVE_SUBSTEPS)
        twin.row_mask = self.row_mask
        return twin

    def interval_equations(self, u, bus, t, h, exo, P) -> ca.Function:
        xl, xr = ca.SX.sym("xl"), ca.SX.sym("xr")
        inc, cost, _ = self.p.rk4_increment(self.substeps)(xl, P, bus, t, h, exo)
        path = step_limit_rows(self.p, P, xl, xr)
        return ca.Function("rk4", [xl, xr, u, bus, t, h, exo], [inc, cost, path])

    def multiplier_times(self, j) -> np.ndarray:
        return self.mesh.interval_t1[j]

    def node_costate(self, zeta_rows, u, brake, lam) -> np.ndarray:
        if self.mesh.n == 1:
            return rk4_adjoint_costate(self.p, self.substeps, zeta_rows, u, brake, lam)
        return super().node_costate(zeta_rows, u, brake, lam)
