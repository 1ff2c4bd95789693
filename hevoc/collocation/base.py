"""What every transcription of the one-state NLP shares: the variables, the bus power with the
friction brakes, the genset rows of the braking steps, the bounds, the scaling, the primal guess
and the unpacking of the solution; the NLP assembled from the interval Function mapped over the
mesh (CasADi's derivatives).

A transcription (:mod:`~hevoc.collocation.trapezoidal`, :mod:`~hevoc.collocation.rk4`,
:mod:`~hevoc.collocation.radau`) gives the equations of one mesh interval
(:meth:`Transcription.interval_equations`), how they make the defect rows
(:meth:`Transcription.collocation_rows`), where its states are (:meth:`Transcription.n_states`,
:meth:`Transcription.guess_states`, :meth:`Transcription.node_soe`) and how its multipliers map
to the co-state (:meth:`Transcription.defect_weights`, :meth:`Transcription.node_costate`).

Examples
--------
>>> import hevoc
>>> from hevoc.guess import constant_power_guess
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> u, _ = constant_power_guess(p)
>>> round(objective_scale(p, u), 6)
0.1
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..numeric import median
from ..problem import row
from .rows import KW, genset_rows, limits_bind_at_step_ends, sparse

__all__ = ["Transcription", "objective_scale"]

#: how the interval Function is mapped over the mesh (CasADi's serial map; "thread" measured ~10 %
#: faster on two cores but competes with other work on a shared machine)
MAP_MODE: tuple = ()


def objective_scale(problem, u_guess) -> float:
    """Marginal running cost of 1 kW over a mean step, from the guess (so NLP gradients are O(1))."""
    N = problem.n_steps
    dLdP, _ = problem.evaluate("hamiltonian_u", np.full(N, problem.zeta_initial), u_guess, problem.P_bus_W,
                               problem.t_s[:-1], problem.exogenous(), np.zeros(N))
    g = np.abs(np.asarray(dLdP, dtype=float).ravel())
    g = g[np.isfinite(g) & (g > 0)]
    scale = median(g) * KW * float(np.mean(problem.h_s)) if g.size else 1.0
    return scale if scale > 0 else 1.0


class Transcription:
    """The NLP of one transcription on a mesh, and the map of its solution to the cycle nodes.

    Variables ``x`` (the states, :meth:`n_states`), ``u`` (storage power per step, kW), ``b``
    (friction-brake power per braking step, kW); rows: the defects (``D`` times the equations,
    ``D = E / (1 kW mean h)``), the genset rows of the braking steps, :meth:`extra_rows`, the
    path rows of SOE-dependent storage limits. The objective is divided by ``J_scale``
    (:func:`objective_scale`).

    A transcription sets what :meth:`n_states` and :meth:`defect_weights` need before calling
    this constructor.

    Attributes
    ----------
    p : hevoc.Problem
    mesh : StepMesh or CoarseMesh
        The mesh (:mod:`hevoc.collocation.mesh`).
    name : str
        The transcription (``solve_collocation``'s ``transcription=``).
    d : int
        Collocation points per mesh interval.
    signature : tuple
        What a warm start's NLP must match (completed by :meth:`build`).
    kernel : str
        How the NLP's derivatives are computed (set by :meth:`build`).
    """

    name: str = ""
    d: int = 1
    #: Ipopt options of the transcription, under the user's (none by default)
    ipopt_options: dict = {}
    #: whether the NLP's variable of a braking step is the genset power instead of the storage power
    #: (:func:`~hevoc.collocation.rows.genset_variables_hold`; set by :meth:`build`): the NLP point
    #: differs from the canonical one (:meth:`nlp_point`, :meth:`canonical_point`)
    genset_variables: bool = False

    def __init__(self, problem, mesh) -> None:
        self.p = problem
        self.mesh = mesh
        self.S = mesh.S
        self.D = problem.model.energy_J / (KW * float(np.mean(mesh.sub_h)))
        self.ends_bind = limits_bind_at_step_ends(problem)
        self.ns = self.n_states()
        self.nb = problem.brake_steps.size
        self.n_defects = self.defect_weights().size
        self.base_signature = (self.name, self.d, mesh.n, mesh.m, problem.n_steps, self.nb,
                               problem.soe_dependent_bounds, self.ends_bind)
        self.signature = self.base_signature
        #: which path rows (rows x intervals) the NLP holds, beside those the step bounds make
        #: redundant; None: all (:meth:`start_path_rows`)
        self.row_mask = None
        self.nlpsol_options: dict = {}
        self.kernel = "casadi graph"

    # -- what a transcription defines ----------------------------------------------------------
    def n_states(self) -> int:
        """Number of state variables."""
        raise NotImplementedError

    def interval_equations(self, u, bus, t, h, exo, P) -> ca.Function:
        """The interval Function from the symbols of its control (kW), bus power (W), start
        time, length, exogenous signals and the storage power ``P`` (W)."""
        raise NotImplementedError

    def collocation_rows(self, X, U, B, F, Fc, data):
        """``(defects, costs, path rows)`` of the mesh from the variables ``X, U, B``, the interval
        Function ``F`` and its cost-only copy ``Fc`` (both mapped over the mesh) and the per
        interval ``data = (u, bus, t, h, exo)``."""
        raise NotImplementedError

    def guess_states(self, zeta_nodes) -> np.ndarray:
        """The state variables interpolated from an SOE at the cycle nodes."""
        raise NotImplementedError

    def defect_weights(self) -> np.ndarray:
        """Per defect row, the quadrature weight relating its multiplier to the co-state (one
        entry per defect row: their number)."""
        raise NotImplementedError

    def node_soe(self, w) -> np.ndarray:
        """The SOE at the cycle nodes from the NLP solution ``w``."""
        raise NotImplementedError

    def node_costate(self, zeta_rows, u, brake, lam) -> np.ndarray:
        """The co-state (cost units) at the cycle nodes from the scaled defect multipliers
        ``lam = -nu D J_scale``."""
        raise NotImplementedError

    def start_path_rows(self) -> None:
        """Choose the path rows of the first NLP (:attr:`row_mask`; by default all of them)."""
        self.row_mask = None

    def add_violated_path_rows(self, w) -> bool:
        """Add the path rows the NLP left out that the NLP point ``w`` violates; True if any (the
        NLP is then solved again). By default the NLP leaves none out."""
        return False

    def restart_point(self, w, lam_x, lam_g) -> dict:
        """The NLP point of a solve before :meth:`add_violated_path_rows` added rows, as the start of
        the next NLP (``x0, lam_x0, lam_g0``). By default the NLP adds none."""
        raise NotImplementedError

    def path_rows_summary(self, rounds: int) -> str:
        """Which path rows the NLP held, for the diagnostics."""
        return "all"

    def describe(self) -> str:
        """The transcription in words, for the diagnostics."""
        return self.name

    def presolve(self):
        """A cheaper transcription of the same NLP (the same variables, rows and sparsity) whose
        solution starts this one's, or None (the default)."""
        return None

    def extra_rows(self, X, U, B) -> list:
        """Rows after the genset rows (none unless a transcription adds some)."""
        return []

    def extra_row_bounds(self):
        """``(lower, upper)`` of :meth:`extra_rows`."""
        return np.zeros(0), np.zeros(0)

    # -- the NLP -------------------------------------------------------------------------------
    def interval_function(self) -> ca.Function:
        """The equations of one mesh interval as an SX Function (mapped over the mesh)."""
        u = ca.SX.sym("u_kW")
        bus = ca.SX.sym("P_bus_W")
        t = ca.SX.sym("t_s")
        h = ca.SX.sym("h_s")
        exo = ca.SX.sym("exo", self.p.exogenous().shape[0])
        return self.interval_equations(u, bus, t, h, exo, KW * u)

    def build(self, objective_scale: float, twin=None):
        """``(nlp, lbx, ubx, lbg, ubg)``: the NLP and its bounds. A transcription may let the NLP
        hold its :meth:`presolve` ``twin``'s equations too, picked by the NLP's parameter ``p`` (0
        its own, 1 the twin's); this one does not (``nlp`` has no ``p``)."""
        return self.graph_nlp(objective_scale)

    def graph_nlp(self, objective_scale: float):
        """The NLP as MX, the interval Function mapped over the mesh, with its bounds (CasADi
        derives the gradient, Jacobian and Hessian)."""
        p = self.p
        N, nb, ns = p.n_steps, self.nb, self.ns
        X = ca.MX.sym("x", ns)
        U = ca.MX.sym("u_kW", N)
        B = ca.MX.sym("b_kW", nb)
        bus = ca.MX(ca.DM(p.P_bus_W).T)
        if nb:
            pick = sparse(np.arange(nb), p.brake_steps, KW, (nb, N))
            bus = bus + ca.mtimes(B.T, pick)
        sel = self.mesh.sub_step
        if sel.size == N and np.array_equal(sel, np.arange(N)):
            u_sub, bus_sub = U.T, bus
        else:
            rep = sparse(sel, np.arange(self.S), 1.0, (N, self.S))
            u_sub, bus_sub = ca.mtimes(U.T, rep), ca.mtimes(bus, rep)
        data = (u_sub, bus_sub, row(self.mesh.sub_t), row(self.mesh.sub_h), p.exogenous()[:, sel])
        f_int = self.interval_function()
        F = f_int.map(self.S, *MAP_MODE)
        # the objective through a cost-only copy of the interval Function: its gradient then does
        # not sweep back through the defect equations (half of Ipopt's function time otherwise)
        sx_in = f_int.sx_in()
        Fc = ca.Function(f"{f_int.name()}_cost", sx_in, [f_int(*sx_in)[1]]).map(self.S, *MAP_MODE)
        defect, cost, path = self.collocation_rows(X, U, B, F, Fc, data)
        g = [self.D * defect]
        if nb:
            g.append(genset_rows(p, U, B))
        g += self.extra_rows(X, U, B)
        if path.numel():
            g.append(ca.reshape(path, path.numel(), 1))
        J = (ca.sum2(cost) + p.functions()["terminal"](X[-1])) / objective_scale
        nlp = {"x": ca.vertcat(X, U, B), "f": J, "g": ca.vertcat(*g)}
        return (nlp,) + self.bounds(int(path.numel()))

    def storage_bounds_W(self):
        """The storage power's bounds per step (W) that the NLP's variables hold: the step's own
        ``P_lo_W, P_hi_W``, at a braking step with :attr:`genset_variables` those its brake's and
        genset's bounds imply."""
        p = self.p
        lo, hi = p.P_lo_W, p.P_hi_W
        if self.genset_variables:
            kb = p.brake_steps
            lo, hi = lo.copy(), hi.copy()
            lo[kb] = p.P_bus_W[kb] - p.P_gen_max_W[kb]
            hi[kb] = p.P_bus_W[kb] + p.brake_max_W[kb] - p.model.genset.power_min_W
        return lo, hi

    def nlp_bounds(self, n_path: int):
        """:meth:`bounds` of the NLP's own variables and rows: with :attr:`genset_variables`, the
        genset's limits on the braking steps' variables and no genset rows."""
        lbx, ubx, lbg, ubg = self.bounds(n_path)
        if self.genset_variables:
            p = self.p
            kb, ns, nd = p.brake_steps, self.ns, self.n_defects
            lbx[ns + kb] = p.model.genset.power_min_W / KW
            ubx[ns + kb] = p.P_gen_max_W[kb] / KW
            gen = np.arange(nd, nd + self.nb)
            lbg, ubg = np.delete(lbg, gen), np.delete(ubg, gen)
        return lbx, ubx, lbg, ubg

    def n_rows(self, n_nlp_rows: int) -> int:
        """The canonical rows (those of :meth:`bounds`) of an NLP of ``n_nlp_rows`` rows."""
        return n_nlp_rows + (self.nb if self.genset_variables else 0)

    def nlp_point(self, args: dict) -> dict:
        """A starting point ``x0`` (and ``lam_x0, lam_g0``) of the canonical NLP (:meth:`bounds`:
        storage power per step, brake per braking step, genset rows) as the NLP's own: with
        :attr:`genset_variables`, a braking step's genset power ``g = P_bus + b - u`` (kW) instead of
        ``u``, clipped to its bounds; the genset rows' multipliers become those of ``g``'s bounds
        (the storage power's bound multipliers there are dropped). With multipliers, first the brake
        raised where ``g`` would fall below the genset's minimum, so the storage power they were
        computed at stays (the PMP start of a charge-sustaining solve: Route 3 40 -> 26 iterations,
        Return 77 -> 28); without, the genset power alone clipped, as Ipopt projects a canonical
        start's genset rows (the shift's first 3,900 / 7,800 / 15,600 / 31,200 steps: 25 / 28 / 28 /
        31 iterations, one fewer than with the brake raised, as many as the canonical NLP's or one
        fewer)."""
        if not self.genset_variables:
            return args
        p = self.p
        kb, ns, N, nd, nb = p.brake_steps, self.ns, p.n_steps, self.n_defects, self.nb
        gmin, gmax = p.model.genset.power_min_W / KW, p.P_gen_max_W[kb] / KW
        out = dict(args)
        x = np.array(args["x0"], dtype=float).ravel()
        u, b = x[ns + kb], x[ns + N:]
        bus = p.P_bus_W[kb] / KW
        if "lam_g0" in args:  # the storage power the multipliers were computed at, kept
            b = np.clip(np.maximum(b, u + gmin - bus), 0.0, p.brake_max_W[kb] / KW)
        x[ns + N:] = b
        x[ns + kb] = np.clip(bus + b - u, gmin, gmax)
        out["x0"] = x
        if "lam_g0" in args:
            lam_x = np.array(args["lam_x0"], dtype=float).ravel()
            lam_g = np.asarray(args["lam_g0"], dtype=float).ravel()
            lam_x[ns + kb] = lam_g[nd:nd + nb]
            out["lam_x0"], out["lam_g0"] = lam_x, np.delete(lam_g, np.arange(nd, nd + nb))
        return out

    def canonical_point(self, w, lam_x, lam_g):
        """The NLP's point ``(w, lam_x, lam_g)`` as the canonical NLP's (:meth:`nlp_point`'s inverse):
        with :attr:`genset_variables`, the storage power ``u = P_bus + b - g`` of a braking step, the
        multiplier of ``g``'s bounds that of its genset row, the storage power's bound multiplier
        zero (its bounds are implied: a KKT point of the one NLP is one of the other)."""
        w, lam_x, lam_g = (np.array(v, dtype=float).ravel() for v in (w, lam_x, lam_g))
        if not self.genset_variables:
            return w, lam_x, lam_g
        p = self.p
        kb, ns, N, nd = p.brake_steps, self.ns, p.n_steps, self.n_defects
        g = w[ns + kb].copy()
        w[ns + kb] = p.P_bus_W[kb] / KW + w[ns + N:] - g
        mu = lam_x[ns + kb].copy()
        lam_x[ns + kb] = 0.0
        return w, lam_x, np.concatenate([lam_g[:nd], mu, lam_g[nd:]])

    def bounds(self, n_path: int):
        """``(lbx, ubx, lbg, ubg)`` of the canonical NLP: variables ``x, u, b``; rows: defects,
        genset rows of the braking steps, :meth:`extra_rows`, ``n_path`` path rows."""
        p = self.p
        ns, nb = self.ns, self.nb
        lo_extra, hi_extra = self.extra_row_bounds()
        lbg = [np.zeros(self.n_defects), np.full(nb, p.model.genset.power_min_W / KW), lo_extra,
               np.zeros(n_path)]
        ubg = [np.zeros(self.n_defects), p.P_gen_max_W[p.brake_steps] / KW, hi_extra,
               np.full(n_path, np.inf)]
        lbx = np.concatenate([np.full(ns, p.zeta_min), p.P_lo_W / KW, np.zeros(nb)])
        ubx = np.concatenate(
            [np.full(ns, p.zeta_max), p.P_hi_W / KW, p.brake_max_W[p.brake_steps] / KW]
        )
        lbx[0] = ubx[0] = p.zeta_initial
        if p.formulation.final_soe == "fixed":
            lbx[ns - 1] = ubx[ns - 1] = p.zeta_initial
        return lbx, ubx, np.concatenate(lbg), np.concatenate(ubg)

    # -- guesses and results -------------------------------------------------------------------
    def guess_from(self, P_steps_W, zeta_nodes, brake_W=None) -> np.ndarray:
        """Primal starting point from per-step powers and node SOEs (and the brake powers)."""
        p = self.p
        x = self.guess_states(zeta_nodes)
        u = np.clip(np.asarray(P_steps_W, float), p.P_lo_W, p.P_hi_W) / KW
        if brake_W is None:
            b = np.zeros(self.nb)
        else:
            b = np.maximum(0.0, np.asarray(brake_W, float) - p.P_brake_fixed_W)[p.brake_steps] / KW
        return np.concatenate([x, u, b])

    def unpack(self, w, lam_g, objective_scale):
        """Node SOE, step powers, brake, and the co-state (cost units) at the cycle nodes."""
        p = self.p
        N, ns, nb = p.n_steps, self.ns, self.nb
        u = w[ns:ns + N] * KW
        brake = p.P_brake_fixed_W.copy()
        if nb:
            brake[p.brake_steps] += w[ns + N:] * KW
        nu = lam_g[: self.n_defects]
        zeta_rows = self.node_soe(w)
        lam = -nu * (self.D * objective_scale)  # the co-state in cost units, before the mapping
        return zeta_rows, u, brake, self.node_costate(zeta_rows, u, brake, lam)
