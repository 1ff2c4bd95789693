"""The Markov chain of the driving: the power request per step, estimated from training cycles.

The driving state is the bin of the step's electric power request ``P_req`` (after the motor
limits, accessories included): in the series hybrid the request is all that the storage-power
decision depends on (the genset covers the rest, (4.55)). The bins are quantiles of the training
requests (equal shares of the training steps; repeated values such as the idle request merge into
one bin), so the resolution follows where the driving is. The transition matrix counts consecutive
steps of each training cycle, ``T[i, j] = Pr(bin j at step k + 1 | bin i at step k)``, with one
more, absorbing, state: the trip's end (key-off), entered from a cycle's last step. Each bin is
represented by a real training step, the one at the bin's median request (its step data: bus
power, control bounds (4.59), brakes, genset limit and shaft loads, as the problem's own
discretisation gave them).

Examples
--------
>>> import hevoc
>>> train = [hevoc.load_problem("ecocar_phev", cycle=c, mode="cs") for c in ("hwfet", "us06")]
>>> chain = DrivingChain.estimate(train, bins=20)
>>> chain.n_bins <= 20, chain.transitions.shape[1] == chain.n_bins + 1
(True, True)
>>> bool(abs(chain.transitions.sum(axis=1) - 1).max() < 1e-12), int(chain.counts[:, -1].sum())
(True, 2)
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError

__all__ = ["DrivingChain"]


class DrivingChain:
    """A Markov chain of the power-request bin with an absorbing trip end.

    Attributes
    ----------
    edges_W : ndarray (W + 1,)
        The bin edges of the power request, W (the outer ones the training extremes).
    representative_W : ndarray (W,)
        The request of each bin's representative step, W (increasing).
    transitions : ndarray (W, W + 1)
        Row-stochastic; the last column is the trip's end.
    counts : ndarray (W, W + 1)
        The transition counts behind it.
    step_s : float
        The step length of the training cycles.
    representative_step : list of (int, int)
        Per bin, (training problem, step) of its representative.
    """

    def __init__(self, edges_W, representative_W, transitions, counts, step_s, representative_step=None):
        self.edges_W = np.asarray(edges_W, dtype=float)
        self.representative_W = np.asarray(representative_W, dtype=float)
        self.transitions = np.asarray(transitions, dtype=float)
        self.counts = np.asarray(counts, dtype=float)
        self.step_s = float(step_s)
        self.representative_step = representative_step

    @property
    def n_bins(self) -> int:
        return int(self.representative_W.size)

    def bin_of(self, P_req_W) -> np.ndarray:
        """The bin of each request (requests beyond the training range go to the outer bins)."""
        return np.searchsorted(self.edges_W[1:-1], np.asarray(P_req_W, dtype=float), side="right")

    @classmethod
    def estimate(cls, problems, bins: int = 24) -> "DrivingChain":
        """Estimate the chain from the steps of training ``problems`` (hevoc.Problem, one per cycle)."""
        if not problems:
            raise ParameterError("the driving chain needs at least one training cycle")
        steps = [np.asarray(q.P_req_W, dtype=float) for q in problems]
        h = np.concatenate([np.asarray(q.h_s, dtype=float) for q in problems])
        if np.ptp(h) > 1e-9 * h[0]:
            raise ParameterError(f"the training cycles have steps of {h.min():g} to {h.max():g} s; the chain's "
                                 "transitions are per step, so the training cycles need one step length")
        allp = np.concatenate(steps)
        inner = np.unique(np.quantile(allp, np.linspace(0.0, 1.0, int(bins) + 1)[1:-1]))
        edges = np.concatenate([[allp.min()], inner, [allp.max()]])
        W = inner.size + 1
        counts = np.zeros((W, W + 1))
        binned = []
        for P in steps:
            b = np.searchsorted(inner, P, side="right")
            binned.append(b)
            np.add.at(counts, (b[:-1], b[1:]), 1.0)
            counts[b[-1], W] += 1.0
        # a bin entered only at a cycle's last step has its one exit there: every row has a count
        T = counts / counts.sum(axis=1, keepdims=True)
        reps, where = np.empty(W), []
        for w in range(W):
            members = [(i, np.flatnonzero(b == w)) for i, b in enumerate(binned)]
            vals = np.concatenate([steps[i][ks] for i, ks in members])
            median = np.sort(vals)[(vals.size - 1) // 2]
            i, ks = next((i, ks) for i, ks in members if ks.size and np.any(steps[i][ks] == median))
            k = int(ks[np.flatnonzero(steps[i][ks] == median)[0]])
            reps[w] = median
            where.append((i, k))
        return cls(edges, reps, T, counts, float(h[0]), where)
