"""The mesh a transcription is written on: the cycle steps, split in equal intervals
(:class:`StepMesh`), or spanned several at a time (:class:`CoarseMesh`, trapezoidal only).

Both give, per *sub-step* (a cycle step, or a part of one), its step ``sub_step``, start time
``sub_t`` and length ``sub_h`` (the data the interval equations are evaluated with) and its mesh
interval ``interval_of_sub``; the ``M`` mesh nodes; per cycle node the mesh interval whose
multiplier gives its co-state (``row_interval``); and the intervals' start and end times.

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> fine, coarse = StepMesh(p, 2), CoarseMesh(p, 3)
>>> p.n_steps, fine.S, fine.M, coarse.S, coarse.M
(1369, 2738, 2739, 1369, 458)
"""

from __future__ import annotations

import numpy as np

from .rows import sparse

__all__ = ["StepMesh", "CoarseMesh"]


class StepMesh:
    """``n`` equal mesh intervals in each cycle step (``n = 1``: the cycle steps themselves)."""

    #: cycle steps per mesh interval
    m = 1

    def __init__(self, problem, intervals_per_step: int) -> None:
        N, h, t = problem.n_steps, problem.h_s, problem.t_s
        n = self.n = int(intervals_per_step)
        self.sub_step = np.repeat(np.arange(N), n)
        self.sub_h = np.repeat(h / n, n)
        self.sub_t = (np.repeat(t[:-1], n) + np.tile(np.arange(n), N) * self.sub_h)
        self.M = N * n + 1
        self.interval_of_sub = np.arange(N * n)
        self.row_interval = np.concatenate([np.arange(N) * n, [N * n - 1]])
        self.interval_t0 = self.sub_t
        self.interval_t1 = self.sub_t + self.sub_h
        self.S = self.sub_h.size


class CoarseMesh:
    """Mesh intervals of ``m`` cycle steps each (the last one shorter); the sub-steps are the
    cycle steps.

    The SOE at a cycle node inside an interval is its start node's plus the step increments so
    far: ``start_pick @ X + cumulate @ increments``; ``A`` interpolates the mesh nodes linearly
    at every cycle node (where the interval equations are evaluated), ``inner_nodes`` are the
    cycle nodes that are not mesh nodes.
    """

    #: mesh intervals per cycle step
    n = 1

    def __init__(self, problem, steps_per_interval: int) -> None:
        N, h, t = problem.n_steps, problem.h_s, problem.t_s
        self.m = int(steps_per_interval)
        nodes = np.unique(np.concatenate([np.arange(0, N, self.m), [N]]))
        self.sub_step = np.arange(N)
        self.sub_h = h.copy()
        self.sub_t = t[:-1].copy()
        self.M = nodes.size
        interval_of_step = np.searchsorted(nodes, np.arange(N), side="right") - 1
        self.interval_of_sub = interval_of_step
        ks = np.arange(N + 1)
        j = np.minimum(np.searchsorted(nodes, ks, side="right") - 1, self.M - 2)
        a = (t[ks] - t[nodes[j]]) / (t[nodes[j + 1]] - t[nodes[j]])
        self.A = sparse(np.r_[ks, ks], np.r_[j, j + 1], np.r_[1 - a, a], (N + 1, self.M))
        js = np.minimum(np.searchsorted(nodes, ks, side="right") - 1, self.M - 1)
        self.start_pick = sparse(ks, js, 1.0, (N + 1, self.M))
        rr = np.concatenate([np.full(k - nodes[jj], k) for k, jj in zip(ks, js)])
        cc = np.concatenate([np.arange(nodes[jj], k) for k, jj in zip(ks, js)])
        self.cumulate = sparse(rr, cc, 1.0, (N + 1, N))
        self.inner_nodes = np.setdiff1d(np.arange(N + 1), nodes)
        self.row_interval = np.minimum(interval_of_step.tolist() + [self.M - 2], self.M - 2)
        self.interval_t0 = t[nodes[:-1]]
        self.interval_t1 = t[nodes[1:]]
        self.S = self.sub_h.size
