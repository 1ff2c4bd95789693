"""The state-free part of a model's step, evaluated once per candidate: shared by the grid methods.

A grid method evaluates one step of the model under every candidate control at every state it
visits (DP: every node of the state grid; PMP: the current state of every rollout). Where the
state enters only a small part of the step (the P2 parallel hybrid: the SOC enters only the
battery's open-circuit voltage, resistances and limits, while wheel torque, gearbox, engine fuel,
machine power and the battery power request depend on the candidate and the stage alone), most
of the arithmetic is the same at every state. :class:`StateSplit` cuts the model's own CasADi
graph there, without restating any equation:

- ``Q(p)``: every maximal subexpression of the outputs that depends on the parameters ``p`` (the
  candidate and the stage: controls' positions, discrete values, signals, step) only, and the
  outputs that do not depend on the state at all;
- ``S(x)``: every maximal subexpression of the rest that depends on the state only;
- ``H(x, s, q, p)``: what is left, the state-dependent outputs from those pieces (for the P2: the
  battery current from ``V_oc(SOC)``, ``R(SOC)`` and the power, a few dozen operations).

``H(x, S(x), Q(p), p)`` is the original outputs, operation for operation (the graph is cut, not
rewritten: the values agree to the last bit but for what the compiler reorders). The cuts come
from :func:`casadi.extract_parametric`. A model gains where ``H`` and ``S`` are small beside the
whole (:attr:`StateSplit.gain`); the compiled scalar functions (:func:`hevoc.numeric.compiled_scalar`)
are in :attr:`StateSplit.compiled`.

Examples
--------
>>> import casadi as ca
>>> z = ca.SX.sym("z", 3)  # x = z[0], p = z[1:]
>>> out = [z[0] * ca.sin(z[1]) + z[2] ** 2, ca.cos(z[1]) * z[2]]
>>> sp = StateSplit(ca.Function("f", [z], out), nx=1)
>>> sp.free, sp.dep
([1], [0])
>>> import numpy as np
>>> zz = np.array([0.5, 0.3, 2.0])
>>> q = sp.q_values(zz[1:])
>>> s = sp.s_values(zz[:1])
>>> bool(abs(sp.h_values(zz[:1], s, q, zz[1:])[0] - (0.5 * np.sin(0.3) + 4.0)) < 1e-15)
True
>>> sp.outputs(zz).tolist() == [0.5 * np.sin(0.3) + 4.0, np.cos(0.3) * 2.0]
True
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._numba_cache import njit
from ..errors import ParameterError
from ..numeric import compiled_scalar, numpy_function

__all__ = ["StateSplit", "distinct_rows", "distinct_steps", "projection_weights", "repeated_rows"]


def _as_list(v) -> list:
    if isinstance(v, (list, tuple)):
        return list(v)
    return [v[i] for i in range(v.numel())]


class StateSplit:
    """The outputs of an SX Function of one packed input ``z = [x, p]`` (``x`` the first ``nx``
    entries), all scalar, cut into a state-free part ``Q``, a parameter-free part ``S`` and the
    mixed rest ``H`` (module docstring).

    Parameters
    ----------
    F : casadi.Function
        One input of ``nx + np`` entries, scalar outputs.
    nx : int
        Number of state entries at the start of the input.

    Attributes
    ----------
    free, dep : list of int
        Output indices free of the state (their values are outputs of ``Q``, after the ``nq``
        cut values) and depending on it (outputs of ``H``, in this order).
    nq, ns : int
        Cut values of ``Q`` and of ``S``.
    nqe : int
        ``max(nq, 1)``: the free outputs follow that many entries of ``Q``'s output.
    Q, S, H : casadi.Function
        ``Q(p) -> (q_0 .. q_{nqe-1}, out[free] ...)`` (one placeholder ``q_0`` when ``nq == 0``), ``S(x) -> (s ...)``, ``H(x, s, q, p) -> (out[dep] ...)``.
    gain : float
        Instructions of ``F`` over those of ``H`` and ``S`` (what one state's evaluation saves
        once ``Q`` is shared).
    """

    def __init__(self, F: ca.Function, nx: int):
        if not F.is_a("SXFunction"):
            F = F.expand()
        z = ca.SX.sym("z", F.nnz_in(0))
        outs = [o for o in F.call([z])]
        x, p = z[:nx], z[nx:]
        self.nx, self.np_, self.nout = nx, z.numel() - nx, len(outs)
        self.dep = [i for i, o in enumerate(outs) if ca.depends_on(o, x)]
        self.free = [i for i in range(len(outs)) if i not in self.dep]
        e_dep = ca.vertcat(*[outs[i] for i in self.dep]) if self.dep else ca.SX(0, 1)
        e1, q_sym, q_expr = ca.extract_parametric(e_dep, p)
        e2, s_sym, s_expr = ca.extract_parametric(e1, x)
        q_sym, q_expr, s_sym, s_expr = (_as_list(v) for v in (q_sym, q_expr, s_sym, s_expr))
        self.nq, self.ns = len(q_sym), len(s_sym)
        q = ca.vertcat(*q_sym) if q_sym else ca.SX.sym("q_none", 1)
        s = ca.vertcat(*s_sym) if s_sym else ca.SX.sym("s_none", 1)
        #: entries of Q's output before the free outputs: the cut values, or one placeholder
        self.nqe = max(self.nq, 1)
        self.Q = ca.Function("state_free", [p], (q_expr or [ca.SX(0.0)]) + [outs[i] for i in self.free])
        self.S = ca.Function("state_only", [x], s_expr or [ca.SX(0.0)])
        self.H = ca.Function("state_mixed", [x, s, q, p], _as_list(e2) or [ca.SX(0.0)])
        self.gain = F.n_instructions() / max(1, self.H.n_instructions() + self.S.n_instructions())
        self._np = None
        self._compiled = None
        self._q_eval = None
        self._q_masked: dict = {}

    @property
    def compiled(self):
        """``(S, H)`` compiled with numba (functions of arrays, even of one entry, returning
        tuples; ``S`` of ``x`` (its machine code kept on disk), ``H`` of ``(x, s, q, p)``, where
        ``q`` is at least one entry; ``H``, small and called per state, inlined into the loops
        that call it). ``Q``, large and
        evaluated on whole tables, is :meth:`q_table`'s."""
        if self._compiled is None:
            self._compiled = (compiled_scalar(self.S, scalar_inputs=(), cache=True),
                              compiled_scalar(self.H, scalar_inputs=(), inline=True))
        return self._compiled

    def q_table(self, PM, repeat=None, rows=None, columns=None) -> np.ndarray:
        """``Q`` at every row of ``PM`` ``(R, np)``: ``(R, nqe + len(free))``, compiled with numba
        (its machine code kept on disk: :func:`hevoc.numeric.compiled_scalar` with ``cache``, so
        a model's state-free part compiles once per machine).

        ``repeat`` ``(R,)`` bool, optional: rows whose ``Q`` values are those of the row before
        them (the caller knows: :func:`repeated_rows`), copied instead of evaluated (the first
        row, or one after a row left out, is evaluated). ``rows`` ``(R,)`` bool, optional: the
        rows evaluated, the others NaN. ``columns`` (indices into the output), optional: only
        these evaluated, by ``Q`` cut to them (its own compiled function: the same operations on
        the same inputs, so the same floats), and returned in this order: ``(R, len(columns))``."""
        PM = np.ascontiguousarray(PM, dtype=float)
        width = self.nqe + len(self.free)
        R = PM.shape[0]
        if repeat is None and rows is None and columns is None:
            if self._q_eval is None:
                self._q_eval = _numba_rows(compiled_scalar(self.Q, scalar_inputs=(), cache=True), width)
            out = np.empty((R, width))
            self._q_eval(PM, out)
            return out
        masks = []
        for name, m, default in (("repeat", repeat, False), ("rows", rows, True)):
            m = np.full(R, default) if m is None else np.ascontiguousarray(m, dtype=np.bool_)
            if m.shape != (R,):
                raise ParameterError(f"q_table: {name} has shape {m.shape}, expected ({R},)")
            masks.append(m)
        cols = tuple(range(width)) if columns is None else tuple(int(j) for j in columns)
        if any(not 0 <= j < width for j in cols):
            raise ParameterError(f"q_table: columns {list(cols)} outside the {width} of Q's output")
        if cols not in self._q_masked:
            f = self.Q
            if columns is not None:
                p = ca.SX.sym("p", self.np_)
                outs = f.call([p])
                f = ca.Function(f"state_free_{len(cols)}", [p], [outs[j] for j in cols])
            self._q_masked[cols] = _numba_masked_rows(compiled_scalar(f, scalar_inputs=(), cache=True), len(cols))
        out = np.empty((R, len(cols)))
        self._q_masked[cols](PM, masks[0], masks[1], out)
        if not masks[1].all():
            out[~masks[1]] = np.nan
        return out

    def _numpy(self):
        if self._np is None:
            self._np = tuple(numpy_function(f) for f in (self.Q, self.S, self.H))
        return self._np

    # -- plain evaluations (tests, small batches) -------------------------------------------------
    def q_values(self, p) -> np.ndarray:
        """``Q`` at the parameters ``p`` (``(np,)`` or ``(R, np)``): ``(..., nqe + len(free))``."""
        P = np.atleast_2d(np.asarray(p, dtype=float))
        out = self._numpy()[0](P.T)
        v = np.stack([np.broadcast_to(np.asarray(o, dtype=float).reshape(-1), (P.shape[0],)) for o in out], axis=1)
        return v[0] if np.ndim(p) == 1 else v

    def s_values(self, x) -> np.ndarray:
        """``S`` at the states ``x`` (``(nx,)`` or ``(R, nx)``): ``(..., max(ns, 1))``."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        out = self._numpy()[1](X.T)
        v = np.stack([np.broadcast_to(np.asarray(o, dtype=float).reshape(-1), (X.shape[0],)) for o in out], axis=1)
        return v[0] if np.ndim(x) == 1 else v

    def h_values(self, x, s, q, p) -> np.ndarray:
        """``H`` (the state-dependent outputs) from one state, its ``S`` values, the candidate's
        ``Q`` values (the first ``nq`` are read) and its parameters."""
        qq = np.asarray(q, dtype=float)[:self.nqe]
        out = self._numpy()[2](np.asarray(x, float), np.asarray(s, float)[:max(self.ns, 1)], qq, np.asarray(p, float))
        return np.array([float(np.asarray(o).reshape(-1)[0]) for o in out])

    def outputs(self, z) -> np.ndarray:
        """Every output of the original Function at one packed input ``z`` through the split
        (for checks)."""
        z = np.asarray(z, dtype=float)
        x, p = z[:self.nx], z[self.nx:]
        qv = self.q_values(p)
        h = self.h_values(x, self.s_values(x), qv, p)
        out = np.empty(self.nout)
        out[self.free] = qv[self.nqe:self.nqe + len(self.free)]
        out[self.dep] = h[:len(self.dep)]
        return out


_ROWS: dict = {}


def _numba_rows(Qc, width: int):
    """A numba loop of the compiled ``Q`` over the rows of a parameter table (one per compiled
    ``Q`` in the process)."""
    if (Qc, width) in _ROWS:
        return _ROWS[(Qc, width)]
    @njit(cache=True)  # found again by the next process (closure cells by fingerprint)
    def rows(PM, QT):
        for c in range(PM.shape[0]):
            r = Qc(PM[c])
            for j in range(width):
                QT[c, j] = r[j]

    _ROWS[(Qc, width)] = rows
    return rows


_MASKED: dict = {}


def _numba_masked_rows(Qc, n: int):
    """:func:`_numba_rows` over the rows flagged ``keep`` only (the others left as they are),
    those flagged ``repeat`` (after a kept row) copied from the row before; ``Qc`` has ``n``
    outputs."""
    if (Qc, n) in _MASKED:
        return _MASKED[(Qc, n)]
    @njit(cache=True)  # found again by the next process (closure cells by fingerprint)
    def rows(PM, repeat, keep, QT):
        for c in range(PM.shape[0]):
            if not keep[c]:
                continue
            if repeat[c] and c > 0 and keep[c - 1]:
                for j in range(n):
                    QT[c, j] = QT[c - 1, j]
                continue
            r = Qc(PM[c])
            for j in range(n):
                QT[c, j] = r[j]

    _MASKED[(Qc, n)] = rows
    return rows


def repeated_rows(PM) -> np.ndarray:
    """``(R,)`` bool: the rows of ``PM`` ``(R, m)`` equal to the row before them bit for bit (a
    function of the row alone gives them the same values: :meth:`StateSplit.q_table`'s
    ``repeat``); the first row is never repeated.

    >>> repeated_rows(np.array([[1.0, 2.0], [1.0, 2.0], [0.0, 2.0], [-0.0, 2.0]])).tolist()
    [False, True, False, False]
    """
    M = np.ascontiguousarray(PM, dtype=float)
    out = np.zeros(M.shape[0], dtype=bool)
    if M.shape[0] > 1:
        bits = M.view(np.int64)
        out[1:] = np.all(bits[1:] == bits[:-1], axis=1)
    return out


# -- the distinct candidates of a step: equal state-free values, equal arcs at every state ------------
def distinct_rows(M):
    """``(first, inverse)``: the first row of each distinct row of ``M`` (ascending) and every
    row's index among them, rows equal only where every entry is (a NaN equals nothing)."""
    h = M @ projection_weights(M.shape[1])
    _v, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    first, inverse = first[order], rank[np.asarray(inverse).ravel()]
    with np.errstate(invalid="ignore"):
        same = np.all(M == M[first[inverse]], axis=1)
    if same.all():
        return first, inverse
    seen: dict = {}  # a collision of the projections, or NaNs: exactly, by the rows' bytes
    inv = np.empty(M.shape[0], dtype=np.int64)
    firsts = []
    for r in range(M.shape[0]):
        key = M[r].tobytes() if np.all(np.isfinite(M[r])) else r
        if key not in seen:
            seen[key] = len(firsts)
            firsts.append(r)
        inv[r] = seen[key]
    return np.array(firsts, dtype=np.int64), inv


@njit(cache=True)
def distinct_steps(H, OK, M, umap, cols, ncols, bad):
    """The distinct candidates of every step, into ``umap``, ``cols``, ``ncols``, ``bad``.

    Per step (row of ``H``, the projections of the rows of ``M``; ``OK`` the feasible
    candidates): candidates of equal projection grouped (a stable sort: each group's first
    is its smallest candidate), every member checked equal to its first entry by entry
    (``bad[k]`` where one is not), the groups in the order of their first candidates
    (``cols[k, :ncols[k]]``) and every candidate's group (``umap``, -1 infeasible). Where ``bad[k]``
    two grouped rows differ (a collision of the projections, NaNs): group that step again with
    :func:`distinct_rows`."""
    N, C = H.shape
    m = M.shape[1]
    rep = np.empty(C, dtype=np.int64)
    rank = np.empty(C, dtype=np.int64)
    for k in range(N):
        order = np.argsort(H[k], kind="mergesort")
        g = -1
        prev = 0.0
        for t in range(C):
            c = order[t]
            rep[c] = -1
            if not OK[k, c]:
                continue
            if g < 0 or not (H[k, c] == prev):
                g = c
                prev = H[k, c]
            rep[c] = g
        for c in range(C):
            r = rep[c]
            if r >= 0 and r != c:
                for j in range(m):
                    if not (M[k * C + c, j] == M[k * C + r, j]):
                        bad[k] = True
        n = 0
        for c in range(C):
            if rep[c] == c:
                cols[k, n] = c
                rank[c] = n
                n += 1
        ncols[k] = n
        for c in range(C):
            umap[k, c] = rank[rep[c]] if rep[c] >= 0 else -1
    return 0


def group_candidates(M, ok):
    """The distinct feasible candidates of every step: ``(umap, cols, ncols)`` as
    :func:`distinct_steps` gives them (``M`` ``(N * C, width)``: the rows candidates are equal by,
    ``ok`` ``(N, C)`` the feasible ones), the steps whose projections collided grouped again
    exactly by :func:`distinct_rows`. Shared by the DP's split backend and PMP's tabulated rollout."""
    N, C = ok.shape
    M = np.ascontiguousarray(M)
    with np.errstate(invalid="ignore"):
        hsh = np.where(ok, (M @ projection_weights(M.shape[1])).reshape(N, C), np.inf)
    umap = np.full((N, C), -1, dtype=np.int64)
    cols = np.zeros((N, C), dtype=np.int64)
    ncols = np.zeros(N, dtype=np.int64)
    bad = np.zeros(N, dtype=np.bool_)
    distinct_steps(hsh, ok, M, umap, cols, ncols, bad)
    M = M.reshape(N, C, -1)
    for k in np.flatnonzero(bad):
        idx = np.flatnonzero(ok[k])
        first, inverse = distinct_rows(M[k][idx])
        umap[k] = -1
        umap[k, idx] = inverse
        cols[k] = 0
        cols[k, :first.size] = idx[first]
        ncols[k] = first.size
    return umap, cols, ncols


_WEIGHTS: dict = {}


def projection_weights(n: int):
    """Fixed pseudo-random weights of a projection of ``n`` entries, whose equal values group
    candidate rows (every grouping is checked entry by entry)."""
    if n not in _WEIGHTS:
        _WEIGHTS[n] = np.random.default_rng(20261220).uniform(0.5, 1.5, n)
    return _WEIGHTS[n]
