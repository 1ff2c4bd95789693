"""Transcriptions with the states at the mesh nodes only (trapezoidal, rk4): one defect per mesh
interval, ``x_{j+1} - x_j - increment_j``, and on the cycle steps (or finer) the NLP's
derivatives from the per-interval kernels (:mod:`hevoc.collocation.kernel`) unless
``hevoc.settings.nlp_kernels`` is False."""

from __future__ import annotations

import hashlib

import numpy as np

from ..settings import settings
from .base import Transcription
from .kernel import nodal_nlp
from .rows import KW, genset_variables_hold
from .multipliers import half_step_costate

__all__ = ["NodalTranscription", "LAZY_DISCHARGE_FROM_INTERVALS", "GENSET_VARIABLES", "PATH_ROW_TOL_KW"]


#: mesh intervals from which the NLP leaves out every discharge row until a solution violates one
#: (:meth:`NodalTranscription.start_path_rows`). The storage discharges at its limit only where that
#: pays more than the genset's fuel, over a low co-state: the truck's optimum on its shift leaves
#: 31.6 kW or more to every one of its 2,711 discharge limits (40,088 -> 37,377 NLP rows; Ipopt's
#: linear solves 3.56 -> 3.25 s CPU, medians of 4 in one process at a load of ~4, the same 31
#: iterations and optimum), and on every other truck cycle in free mode; but Route 3's
#: charge-sustaining optimum rides one (the co-state's magnitude falls to 87 g at its end), and
#: the NLP solved again for it costs more than the rows on short meshes (0.71 -> 1.34 s CPU)
LAZY_DISCHARGE_FROM_INTERVALS = 2000
#: whether the kernel NLP takes the genset power as the variable of each braking step where it may
#: (:func:`~hevoc.collocation.rows.genset_variables_hold`)
GENSET_VARIABLES = True
#: how far (kW) a solution may violate a path row the NLP left out before the row is added
PATH_ROW_TOL_KW = 1e-9


class NodalTranscription(Transcription):
    """States at the mesh nodes; the interval Function is ``(xl, xr, u_kW, bus, t, h, exo) ->
    (increment, cost, path)``, ``path`` the storage-limit rows of the interval (kW).

    The defect multiplier of interval ``j`` is the co-state at :meth:`multiplier_times` inside
    it; the node values follow by the half-step correction
    (:func:`~hevoc.collocation.multipliers.half_step_costate`).
    """

    #: whether the NLP may leave out the charge rows no regeneration can reach (the rk4
    #: transcription: :meth:`start_path_rows`)
    lazy_path_rows = False

    def n_states(self) -> int:
        return self.mesh.M

    def multiplier_times(self, j) -> np.ndarray:
        """Where in mesh interval ``j`` its defect multiplier is the co-state."""
        raise NotImplementedError

    def build(self, objective_scale: float, twin=None):
        """The NLP from the per-interval kernels (unless ``hevoc.settings.nlp_kernels`` is False:
        then from CasADi's derivatives, :meth:`graph_nlp`, without the twin). With ``twin``
        (:meth:`presolve`'s transcription, the same mesh and rows), the NLP holds its interval
        equations too, picked by the NLP's parameter ``p`` (0 this transcription's, 1 the twin's),
        unless their derivative patterns differ (``p`` then has no value)."""
        if not settings.nlp_kernels:
            self.genset_variables = False
            return self.graph_nlp(objective_scale)
        # the genset power as the braking steps' variable: no genset rows (the truck's shift 5,436
        # rows fewer, each with its slack in Ipopt's linear system)
        self.genset_variables = GENSET_VARIABLES and genset_variables_hold(self.p)
        variants = (twin.interval_function(),) if twin is not None else ()
        nlp, self.nlpsol_options, self.kernel, n_path, kept = nodal_nlp(
            self, self.interval_function(), objective_scale, variants=variants)
        # which path rows exist depends on the step bounds: part of what a warm start must match
        self.signature = self.base_signature + (hashlib.sha1(np.packbits(kept).tobytes()).hexdigest(),)
        self.kept = kept
        return (nlp,) + self.nlp_bounds(n_path)

    def _lazy_path_rows(self) -> bool:
        """Whether the NLP may leave charge rows out: :attr:`lazy_path_rows`, the NLP kernels, one
        mesh interval per step, the two rows per step of limits binding at the step ends."""
        return bool(self.lazy_path_rows and settings.nlp_kernels and self.mesh.n == 1 and self.S == self.p.n_steps
                    and self.ends_bind)

    def start_path_rows(self) -> None:
        """The charge rows (``P >= P_min(x_j)``) only where the regeneration alone (the bus power with
        the genset off) charges beyond the charge limit at ``zeta_min``, where the limit is tightest:
        elsewhere only the genset charging the storage at more than that could reach it; on meshes of
        :data:`LAZY_DISCHARGE_FROM_INTERVALS` intervals or more, no discharge row
        (``P <= P_max(x_{j+1})``) either. The rows a solution violates are added after it
        (:meth:`add_violated_path_rows`), so the optimum is that of the NLP with every row."""
        self.row_mask, self.rows_added = None, 0
        if not self._lazy_path_rows():
            return
        p = self.p
        lo_min, _ = (float(v) for v in p.functions()["power_bounds"](p.zeta_min))
        self.row_mask = np.ones((2, self.S), dtype=bool)
        self.row_mask[0] = p.P_bus_W < lo_min
        self.row_mask[1] = self.S < LAZY_DISCHARGE_FROM_INTERVALS

    def add_violated_path_rows(self, w) -> bool:
        if self.row_mask is None:
            return False
        p = self.p
        u_kW = w[self.ns:self.ns + p.n_steps]
        lo_W, hi_W = p.evaluate("power_bounds", w[:self.ns])
        lo_kW, hi_kW = (np.asarray(v, dtype=float).ravel() / KW for v in (lo_W, hi_W))
        # the charge row binds at the step's start, the discharge row at its end
        slack = np.vstack([u_kW - lo_kW[:-1], hi_kW[1:] - u_kW])
        violated = ~self.row_mask & (slack < -PATH_ROW_TOL_KW)
        if not violated.any():
            return False
        self.row_mask |= violated
        self.rows_added += int(violated.sum())
        self.violated = violated
        return True

    def restart_point(self, w, lam_x, lam_g) -> dict:
        """The NLP point ``(w, lam_x, lam_g)`` of the NLP before :meth:`add_violated_path_rows` added
        rows, as a start of the NLP with them: the same values, the added rows' multipliers zero
        (the path rows are ordered interval by interval, as :func:`~hevoc.collocation.kernel.nodal_nlp`
        keeps them). Route 3's charge-sustaining solve with every discharge row left out (one of them
        violated) finished the second NLP in 18 iterations from it, against 35 from the guess."""
        fixed = self.n_defects + self.nb
        new = self.kept | self.violated.T.ravel()
        path = np.zeros(int(new.sum()))
        path[np.cumsum(new)[self.kept] - 1] = lam_g[fixed:]
        return {"x0": w, "lam_x0": lam_x, "lam_g0": np.concatenate([lam_g[:fixed], path])}

    def path_rows_summary(self, rounds: int) -> str:
        if self.row_mask is None:
            return "all"
        charge, discharge = (int(n) for n in self.kept.reshape(self.S, 2).sum(axis=0))  # rows the NLP held
        return (f"charge rows at {charge} of {self.S} steps, discharge rows at {discharge} ({self.rows_added} "
                f"added after violations, {rounds} NLP solve{'s' if rounds != 1 else ''})")

    def node_states(self, X):
        """The SOE at the start and the end of each sub-step (1 x S rows)."""
        return X[:-1].T, X[1:].T

    def collocation_rows(self, X, U, B, F, Fc, data):
        xl, xr = self.node_states(X)
        incr, _, path = F(xl, xr, *data)
        cost = Fc(xl, xr, *data)
        return (X[1:].T - X[:-1].T - incr).T, cost, path

    def guess_states(self, zeta_nodes) -> np.ndarray:
        t = self.p.t_s
        return np.interp(np.concatenate([self.mesh.interval_t0, [t[-1]]]), t, zeta_nodes)

    def defect_weights(self) -> np.ndarray:
        return np.ones(self.mesh.M - 1)

    def node_soe(self, w) -> np.ndarray:
        return w[:self.ns][np.arange(self.p.n_steps + 1) * self.mesh.n]

    def node_costate(self, zeta_rows, u, brake, lam) -> np.ndarray:
        j = np.asarray(self.mesh.row_interval, dtype=int)
        return half_step_costate(self.p, zeta_rows, u, brake, lam[j], self.multiplier_times(j))
