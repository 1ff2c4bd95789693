"""The rollouts: a batch of co-states run forward from a step, by one of two strategies.

Both are called as ``rollout(k0, x0, lam0) -> Batch`` (:class:`Rollout`):
:class:`SeparableRollout` where nothing the minimisation reads depends on a state (numpy, the
candidates of the whole horizon evaluated once), :class:`CompiledRollout` otherwise (the numba
kernel of :mod:`hevoc.ocp.pmp.kernels`, step by step); :func:`make_rollout` chooses.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from ..._threads import numba_threads
from ...errors import ParameterError, SolverError
from ...numeric import golden_section
from ...options import OcpPMPOptions as PMPOptions
from ..candidates import step_candidates, unit_grid
from .kernels import POLISH_STEP, POLISH_STEPS, ROUNDING, SNAP, compiled_rollout

__all__ = ["Batch", "Plateaus", "Rollout", "SeparableRollout", "CompiledRollout", "make_rollout"]

#: candidate evaluations per chunk of the vectorised minimisation (about 40 MB per array)
_CHUNK_ELEMENTS = 5_000_000


@dataclasses.dataclass
class Plateaus:
    """Where each rollout of a batch stays the same (a rollout over a finite candidate set: the
    tabulated one): ``lo``, ``hi`` ``(B,)`` the interval of the primary co-state at the rollout's
    start over which every step keeps its control (the states unchanged, the co-states affine in
    it), predicted from each step's Hamiltonian gaps to its other candidates (to rounding: a switch
    exactly at an end is a tie); ``dlam`` ``(B, nx)`` the derivative of the final co-states in it.
    A rollout without an admissible control at some step has ``lo == hi``."""

    lo: np.ndarray
    hi: np.ndarray
    dlam: np.ndarray


@dataclasses.dataclass
class Batch:
    """Rollouts of a batch of co-states from step ``k0``: ``X`` ``(B, nx, n + 1)``, ``U``
    ``(B, nu, n)``, ``D`` ``(B, nd, n)``, ``Lam`` ``(B, nx, n + 1)``; ``fail`` ``(B,)``: the first
    step (from ``k0``) without a feasible candidate, ``n`` if none."""

    X: np.ndarray
    U: np.ndarray
    D: np.ndarray
    Lam: np.ndarray
    fail: np.ndarray
    #: :class:`Plateaus` where the rollout strategy gives them (the tabulated one), else None
    plateaus: Plateaus | None = None


class Rollout(Protocol):
    """What a rollout strategy provides.

    Attributes
    ----------
    name : str
        ``"vectorised"`` or ``"compiled"`` (the Solution's ``rollout`` diagnostic).
    integrates_sinks : bool
        The rollouts integrate the sink states (else they are NaN there, and the model's RK4
        integrates them along the solution: :func:`hevoc.ocp.pmp.status.integrate_sinks`).

    Examples
    --------
    >>> SeparableRollout.name, SeparableRollout.integrates_sinks, CompiledRollout.name
    ('vectorised', False, 'compiled')
    """

    name: str
    integrates_sinks: bool

    def __call__(self, k0: int, x0, lam0) -> Batch:
        """Rollouts from step ``k0`` and state ``x0`` of each row of the co-states ``lam0``
        ``(B, nx)`` (or one ``(nx,)``) to the end of the horizon."""
        ...


class SeparableRollout:
    """Rollouts of a model whose minimisation reads no state, vectorised over the horizon.

    The candidates of every step (at the initial state: none depends on it) and their RK4 arcs are
    evaluated once; a batch of (constant) co-states is then minimised at every step at once, and
    refined by a vectorised golden-section search. Sink states are not integrated (NaN).
    """

    name = "vectorised"
    integrates_sinks = False

    def __init__(self, ocp, pf, structure, opts: PMPOptions) -> None:
        self.ocp, self.pf, self.st, self.opts = ocp, pf, structure, opts
        fn = ocp.functions
        n = ocp.n_steps
        X0 = np.repeat(ocp.x0[:, None], n, axis=1)
        cand = step_candidates(ocp, np.arange(n), X0, points=opts.control_points)
        self.G = cand.U.shape[2] // ocp.model.discrete_combinations().shape[0]
        self.ug = cand.U[fn.gridded]
        self.D = cand.D
        self.spacing = cand.spacing
        self.w = ocp.W[:, :, None]
        self.h = ocp.h_s[:, None]
        dx, cost, _, feas, _ = pf.numpy("arc")(X0[:, :, None], self.ug, self.D, self.w, self.h[None])
        ok = cand.feasible & (feas[0] > 0.5) & np.isfinite(cost[0]) & np.all(np.isfinite(dx), axis=0)
        self.cost = np.where(ok, cost[0], np.inf)
        self.dx = np.where(ok[None], dx, 0.0)[structure.unknowns]
        combos = ocp.model.discrete_combinations().T[:, None, :]
        lo, hi = pf.numpy("bounds_g")(ocp.x0[:, None, None], combos, self.w)
        self.lo_g = np.broadcast_to(lo, (pf.ng, n, combos.shape[2]))
        self.hi_g = np.broadcast_to(hi, (pf.ng, n, combos.shape[2]))
        self.x0 = ocp.x0

    def _grid_best(self, k0, lam, cols):
        """Index (into ``cols``, the candidates of one discrete combination) of the best candidate of
        every step from ``k0`` for each co-state row, ``(B, n)``, and whether it is finite."""
        n = self.cost.shape[0] - k0
        B, C = lam.shape[0], cols.stop - cols.start
        step = max(1, _CHUNK_ELEMENTS // max(B * C, 1))
        best = np.empty((B, n), dtype=np.int64)
        finite = np.empty((B, n), dtype=bool)
        for j in range(0, n, step):
            sl = slice(k0 + j, k0 + min(n, j + step))
            H = self.cost[None, sl, cols] + np.einsum("bi,inc->bnc", lam, self.dx[:, sl, cols])
            best[:, j:j + step] = np.argmin(H, axis=-1)
            finite[:, j:j + step] = np.isfinite(np.take_along_axis(H, best[:, j:j + step, None], -1)[..., 0])
        return best, finite

    def _step_H(self, k0, lam, ug, D):
        """The RK4 Hamiltonian of steps k0.. at gridded controls ``ug`` (ng, B, n): (B, n)."""
        sl = slice(k0, None)
        x = self.x0[:, None, None]
        dx, cost, _, feas, _ = self.pf.numpy("arc")(x, ug, D, self.w[:, sl, 0][:, None, :], self.h[sl, 0][None])
        H = cost[0] + np.einsum("bi,ibn->bn", lam, dx[self.st.unknowns])
        return np.where((feas[0] > 0.5) & np.isfinite(H), H, np.inf)

    def _polish(self, k0, lam, ug, D, i, v, a, b, sp):
        """Parabolic steps from the golden-section point ``v`` within ``[a, b]``, kept where H is
        no worse to rounding (see the kernel's ``polish``)."""
        trial = ug.copy()
        trial[i] = v
        d = POLISH_STEP * sp
        for _ in range(POLISH_STEPS):
            u0 = trial[i].copy()
            Hs = []
            for off in (-d, d, 0.0):
                trial[i] = u0 + off
                Hs.append(self._step_H(k0, lam, trial, D))
            fm, fp, f0 = Hs
            with np.errstate(all="ignore"):  # infeasible stencil points are inf
                curv = fp - 2.0 * f0 + fm
                new = u0 - 0.5 * d * (fp - fm) / curv
            ok = (curv > 0) & np.isfinite(new) & (new >= a) & (new <= b)
            trial[i] = np.where(ok, new, u0)
        u_n = trial[i].copy()
        H_n = self._step_H(k0, lam, trial, D)
        trial[i] = v
        H_v = self._step_H(k0, lam, trial, D)
        return np.where(H_n <= H_v + ROUNDING * np.abs(H_v), u_n, v)

    def minimise(self, k0, lam):
        """Gridded controls ``(ng, B, n)`` and discrete ``(nd, B, n)`` from step ``k0`` for the
        co-states ``lam`` ``(B, n_unknowns)``: the best grid candidate of every discrete
        combination, refined, then the best combination."""
        steps = np.arange(k0, self.cost.shape[0])[None, :]
        B, n = lam.shape[0], steps.shape[1]
        best_H = np.full((B, n), np.inf)
        ug_best = np.zeros((self.pf.ng, B, n))
        D_best = np.zeros((self.D.shape[0], B, n))
        for c in range(self.lo_g.shape[2]):
            cols = slice(c * self.G, (c + 1) * self.G)
            m, finite = self._grid_best(k0, lam, cols)
            if not finite.any():
                continue
            ug, D = self.ug[:, steps, cols.start + m], self.D[:, steps, cols.start + m]
            ug, H = self._refine(k0, lam, ug, D, self.lo_g[:, steps, c], self.hi_g[:, steps, c], self.spacing[:, steps])
            better = finite & (H < best_H)
            ug_best = np.where(better[None], ug, ug_best)
            D_best = np.where(better[None], D, D_best)
            best_H = np.where(better, H, best_H)
        if not np.all(np.isfinite(best_H)):
            b, j = np.argwhere(~np.isfinite(best_H))[0]
            raise SolverError(f"PMP: no admissible control with a finite Hamiltonian at step {k0 + j}",
                              status="no_admissible_control")
        return ug_best, D_best

    def _refine(self, k0, lam, ug, D, lo, hi, sp):
        """Golden-section search on each gridded control between the grid neighbours, then the
        parabolic polish; returns the controls and their step Hamiltonian."""
        H0 = self._step_H(k0, lam, ug, D)
        for i in range(self.pf.ng):
            def H_at(v, i=i):
                trial = ug.copy()
                trial[i] = v
                return self._step_H(k0, lam, trial, D)

            a, b = np.maximum(lo[i], ug[i] - sp[i]), np.minimum(hi[i], ug[i] + sp[i])
            v = golden_section(H_at, a, b, self.opts.refine_iterations)
            snap_lo, snap_hi = np.abs(v - lo[i]) <= SNAP * sp[i], np.abs(v - hi[i]) <= SNAP * sp[i]
            near = snap_lo | snap_hi
            vb = np.where(snap_lo, lo[i], np.where(snap_hi, hi[i], v))
            Hg = H_at(v)
            on_bound = near & (H_at(vb) <= Hg + ROUNDING * np.abs(Hg))  # no worse there (a model may jump at it)
            v = np.where(on_bound, vb, np.where(near, v, self._polish(k0, lam, ug, D, i, v, a, b, sp[i])))
            Hv = H_at(v)
            better = Hv < H0
            ug[i] = np.where(better, v, ug[i])
            H0 = np.where(better, Hv, H0)
        return ug, H0

    def __call__(self, k0, x0, lam0) -> Batch:
        lam0 = np.atleast_2d(np.asarray(lam0, dtype=float))
        fn, st = self.ocp.functions, self.st
        B, n = lam0.shape[0], self.cost.shape[0] - k0
        ug, D = self.minimise(k0, lam0[:, st.unknowns])
        sl = slice(k0, None)
        dx, _, _, _, U = self.pf.numpy("arc")(self.x0[:, None, None], ug, D, self.w[:, sl, 0][:, None, :],
                                              self.h[sl, 0][None])
        X = np.full((B, fn.nx, n + 1), np.nan)
        inc = np.cumsum(np.moveaxis(np.broadcast_to(dx, (fn.nx, B, n)), 0, 1), axis=2)
        X[:, st.unknowns, 0] = np.asarray(x0)[st.unknowns]
        X[:, st.unknowns, 1:] = np.asarray(x0)[st.unknowns][None, :, None] + inc[:, st.unknowns]
        U = np.moveaxis(np.broadcast_to(U, (fn.nu, B, n)), 0, 1)
        D = np.moveaxis(np.broadcast_to(D, (fn.nd, B, n)), 0, 1)
        Lam = np.repeat(lam0[:, :, None], n + 1, axis=2)
        return Batch(X, U.copy(), D.copy(), Lam, np.full(B, n))


class CompiledRollout:
    """Rollouts of a state-dependent model in the compiled kernel of :mod:`hevoc.ocp.pmp.kernels`
    (a batch of co-states in parallel, forward step by step)."""

    name = "compiled"
    integrates_sinks = True

    def __init__(self, ocp, pf, structure, opts: PMPOptions) -> None:
        self.ocp, self.pf = ocp, pf
        self.threads = int(opts.threads)
        self.kernel = compiled_rollout(pf, parallel=self.threads > 1)
        ng = pf.ng
        pts = [opts.control_points] * ng if np.isscalar(opts.control_points) else list(opts.control_points)
        self.grid = np.ascontiguousarray(unit_grid(ng, pts if ng else 1).T)
        self.points = np.array(pts if ng else [1], dtype=float)
        self.combos = np.ascontiguousarray(ocp.model.discrete_combinations())
        self.W = np.ascontiguousarray(ocp.W.T)
        self.iters = int(opts.refine_iterations)

    def __call__(self, k0, x0, lam0) -> Batch:
        fn = self.ocp.functions
        lam0 = np.ascontiguousarray(np.atleast_2d(np.asarray(lam0, dtype=float)))
        B, n = lam0.shape[0], self.ocp.n_steps - k0
        X, L = np.empty((B, n + 1, fn.nx)), np.empty((B, n + 1, fn.nx))
        U, D = np.empty((B, n, fn.nu)), np.empty((B, n, fn.nd))
        fail, cost, fuel = np.empty(B, dtype=np.int64), np.empty(B), np.empty(B)
        with numba_threads(self.threads):
            self.kernel(lam0, np.array(x0, dtype=float), self.W[k0:], np.ascontiguousarray(self.ocp.h_s[k0:]),
                        self.grid, self.combos, self.points, self.iters, X, U, D, L, fail, cost, fuel)
        t = (0, 2, 1)
        return Batch(X.transpose(t), U.transpose(t), D.transpose(t), L.transpose(t), fail)


def make_rollout(ocp, pf, structure, opts: PMPOptions) -> Rollout:
    """The rollout strategy ``opts.rollout`` asks for: with ``"auto"``, vectorised when nothing the
    minimisation reads depends on a state (``structure.separable``), else compiled;
    ``"tabulated"``: :class:`~hevoc.ocp.pmp.tabulated.TabulatedRollout` (the grid's exact minimum,
    the state-free part of every candidate evaluated once; ``refine_iterations=0``).

    Raises
    ------
    ParameterError
        ``"vectorised"`` on a state-dependent model.
    """
    if opts.rollout == "tabulated":
        from .tabulated import TabulatedRollout

        return TabulatedRollout(ocp, pf, structure, opts)
    if opts.rollout == "vectorised" and not structure.separable:
        raise ParameterError(f"rollout='vectorised' needs a model whose minimisation reads no state; "
                             f"'{ocp.model.name}' is state-dependent: use 'auto' or 'compiled'")
    vectorised = structure.separable and opts.rollout != "compiled"
    return (SeparableRollout if vectorised else CompiledRollout)(ocp, pf, structure, opts)
