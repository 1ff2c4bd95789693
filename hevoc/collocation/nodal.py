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
from .multipliers import half_step_costate

__all__ = ["NodalTranscription"]


class NodalTranscription(Transcription):
    """States at the mesh nodes; the interval Function is ``(xl, xr, u_kW, bus, t, h, exo) ->
    (increment, cost, path)``, ``path`` the storage-limit rows of the interval (kW).

    The defect multiplier of interval ``j`` is the co-state at :meth:`multiplier_times` inside
    it; the node values follow by the half-step correction
    (:func:`~hevoc.collocation.multipliers.half_step_costate`).
    """

    def n_states(self) -> int:
        return self.mesh.M

    def multiplier_times(self, j) -> np.ndarray:
        """Where in mesh interval ``j`` its defect multiplier is the co-state."""
        raise NotImplementedError

    def build(self, objective_scale: float):
        """The NLP from the per-interval kernels (unless ``hevoc.settings.nlp_kernels`` is False:
        then from CasADi's derivatives, :meth:`graph_nlp`)."""
        if not settings.nlp_kernels:
            return self.graph_nlp(objective_scale)
        nlp, self.nlpsol_options, self.kernel, n_path, kept = nodal_nlp(
            self, self.interval_function(), objective_scale)
        # which path rows exist depends on the step bounds: part of what a warm start must match
        self.signature = self.signature + (hashlib.sha1(np.packbits(kept).tobytes()).hexdigest(),)
        return (nlp,) + self.bounds(n_path)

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
