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
from .rows import KW
from .multipliers import half_step_costate

__all__ = ["NodalTranscription"]


#: how far (kW) a solution may violate a charge row the NLP left out before the row is added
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
            return self.graph_nlp(objective_scale)
        variants = (twin.interval_function(),) if twin is not None else ()
        nlp, self.nlpsol_options, self.kernel, n_path, kept = nodal_nlp(
            self, self.interval_function(), objective_scale, variants=variants)
        # which path rows exist depends on the step bounds: part of what a warm start must match
        self.signature = self.base_signature + (hashlib.sha1(np.packbits(kept).tobytes()).hexdigest(),)
        return (nlp,) + self.bounds(n_path)

    def _lazy_path_rows(self) -> bool:
        """Whether the NLP may leave charge rows out: :attr:`lazy_path_rows`, the NLP kernels, one
        mesh interval per step, the two rows per step of limits binding at the step ends."""
        return bool(self.lazy_path_rows and settings.nlp_kernels and self.mesh.n == 1 and self.S == self.p.n_steps
                    and self.ends_bind)

    def start_path_rows(self) -> None:
        """Every discharge row; the charge rows (``P >= P_min(x_j)``) only where the regeneration
        alone (the bus power with the genset off) charges beyond the charge limit at ``zeta_min``,
        where the limit is tightest: elsewhere only the genset charging the storage at more than
        that could reach it. The rows a solution violates are added after it
        (:meth:`add_violated_path_rows`), so the optimum is that of the NLP with every row."""
        self.row_mask, self.rows_added = None, 0
        if not self._lazy_path_rows():
            return
        p = self.p
        lo_min, _ = (float(v) for v in p.functions()["power_bounds"](p.zeta_min))
        self.row_mask = np.ones((2, self.S), dtype=bool)
        self.row_mask[0] = p.P_bus_W < lo_min

    def add_violated_path_rows(self, w) -> bool:
        if self.row_mask is None:
            return False
        p = self.p
        u_kW = w[self.ns:self.ns + p.n_steps]
        lo_W, _ = p.evaluate("power_bounds", w[:self.ns - 1])
        charge_kW = u_kW - np.asarray(lo_W, dtype=float).ravel() / KW
        violated = ~self.row_mask[0] & (charge_kW < -PATH_ROW_TOL_KW)
        if not violated.any():
            return False
        self.row_mask[0] |= violated
        self.rows_added += int(violated.sum())
        return True

    def path_rows_summary(self, rounds: int) -> str:
        if self.row_mask is None:
            return "all"
        return (f"charge rows at {int(self.row_mask[0].sum())} of {self.S} steps ({self.rows_added} added "
                f"after violations, {rounds} NLP solve{'s' if rounds != 1 else ''})")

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
