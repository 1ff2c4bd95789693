"""Pontryagin's minimum principle on a general OCP: a co-state per state, shot from ``t0``.

The formulation is :func:`hevoc.pmp.solve_pmp`'s, state by state (``../shared/DESIGN.md``
sections 2, 3, 5b): ``H = L + lam^T f``, each co-state in cost units per unit of its state
(``lambda_g`` for the SOE ``zeta``, ``lambda_T_K_g`` for a temperature).

**Minimiser.** At every step the control minimises the step's Hamiltonian over the shared
candidates of :mod:`hevoc.ocp.candidates` (the gridded continuous controls on their tensor grid
between their bounds at the current state, ``control_points`` each as DP's default, every
combination of the discrete controls, the ruled controls at their rule); then, for the best
candidate of every discrete combination, each gridded control is refined by golden-section
search between its grid neighbours and by parabolic steps (a Hamiltonian flat to rounding stalls
comparisons at ~1e-2 W on the EcoCAR, its differences over a stencil do not: the shooting
residuals become smooth in the co-state), on the step's RK4 Hamiltonian
``cost + lam^T (x_{k+1} - x_k)`` (the model's own step, the increment accumulated without
cancellation); the best combination is kept. A control within ``1e-6`` of a spacing of a bound
(refined, or the grid's end point ``lo + 1 (hi - lo)``, which may miss ``hi`` by an ulp) is put
exactly on it: the active-bound flags of the co-state compare exactly.

**Co-states.** ``lam' = -H_x`` from CasADi's gradient of the reduced Hamiltonian (ruled controls
through their rule), plus ``H_u dB/dx`` where a gridded control sits on a state-dependent
bound ``B(x)`` (the multiplier of that mixed constraint), integrated by the **trapezoidal rule**
over each step with the step's control held, as the one-state PMP: the rate is affine in
``lam``, so the implicit rule is one small linear system per step
(:mod:`hevoc.ocp._pmp_kernels`). On a step whose control sits on a bound that depends on the
state, the step's own sensitivity instead, ``lam_k = d/dx_k [cost + lam_{k+1}^T x_{k+1}]`` with
the held control ``B(x_k)`` (the RK4 step; the trapezoidal rule's end values of a held control that
has left its moving bound are off where the rates change fast with it: a current limit near the
pack's maximum power, lambda_T(0) 0.2 % off ``dJ*/dT0`` on US06 cd). A state is a *sink*
(:attr:`hevoc.ocp.OCP.sinks`) when only sink states' rates depend on it and its final value is
free and unpriced (a pack temperature whose resistance does not depend on it): its co-state is
identically zero (the homogeneous linear co-state equation from a zero terminal value), exactly.
Every other state's co-state is an unknown of the shooting (constant when nothing depends on
the state).

**Rollouts.** When nothing the minimisation reads depends on a state (the one-state EcoCAR
with a constant ``V_oc``), the candidates are evaluated once for the whole horizon and a batch of
co-states is minimised at once with numpy (:class:`SeparableRollout`); otherwise a numba kernel
compiled from the same CasADi Functions runs the batch forward step by step
(:class:`CompiledRollout`: ~5 s to compile, once per model expressions and process; serial by
default, ``threads`` > 1 runs the batch in parallel).

**Shooting.** Residuals, each increasing in its state's co-state: the complementarity form of the
terminal condition ``median(s (lam_N - phi_x), lo_f - x_N, hi_f - x_N)`` (``[lo_f, hi_f]`` the
final window: a point for ``fixed``, the bounds at ``tf`` for ``free``; ``s`` scales co-state
units to state units), which is ``target - x_N`` for a fixed final state and ``lam_N - phi_x``
for a free one. One unknown: batched bracketing, then Illinois regula falsi
(:func:`hevoc.numeric.illinois`). Two unknowns: nested -- an outer secant/Illinois on the
secondary co-state's initial value, each residual an inner solve of the primary (``zeta`` if
present) with its state constraints; chosen over a 2-D Newton/Broyden because the inner
solution's arcs change the residual by small jumps a Jacobian would not see, while bracketing
needs only monotonicity. With discrete controls (or a constraint that switches with the
co-state, such as the brakes) the final state moves by jumps with the co-state, and a fixed final
state may have no root: the SolverError says so (give the state a window or a terminal cost).

**State constraints.** The primary state's bounds by tangency arcs, as the one-state PMP does on
a model whose co-state is constant: when the unconstrained arc leaves the bounds, the co-state
whose arc just touches the first violated bound is found (a monotone root), the arc is cut at the
touching node, and the rest is solved from there on the bound; the primary co-state jumps at
the touch, the other co-states are continuous. A bound of another state that the solution meets
is not treated: the Solution says so (``success=False``). The one-state PMP's *contact arcs*
(clamped rollouts, for a storage that braking fills whatever the co-state, the refuse truck) are
not carried over: such a problem stops with a :class:`~hevoc.errors.SolverError` naming the
reason (an arc that crosses both bounds, a residual that jumps), never with a wrong optimum.

Examples
--------
>>> import hevoc
>>> from hevoc.ocp import from_problem
>>> from hevoc.ocp.pmp import solve_pmp
>>> cyc = hevoc.cycles.load("udds").head(120)
>>> sol = solve_pmp(from_problem(hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cs")))
>>> sol.success, sol.diagnostics["rollout"], round(sol.fuel_g, 3) > 0
(True, 'vectorised', True)
"""

from __future__ import annotations

import dataclasses
import time
import types

import casadi as ca
import numpy as np

from ..._threads import numba_threads
from ...errors import ParameterError, SolverError
from ...numeric import array_function, golden_section, illinois
from ...options import OcpPMPOptions as PMPOptions
from ...options import takes
from ...roots import OFFSETS, find_root
from .kernels import POLISH_STEP, POLISH_STEPS, ROUNDING, SNAP, compiled_rollout, pmp_functions, reduced
from ..candidates import step_candidates, unit_grid
from ..solution import build_ocp_solution

__all__ = ["solve_pmp", "analyse", "SeparableRollout", "CompiledRollout"]

#: candidate evaluations per chunk of the vectorised minimisation (about 40 MB per array)
_CHUNK_ELEMENTS = 5_000_000
#: offsets of a warm start (a guess from a neighbouring solve, its expected error the scale)
_WARM_OFFSETS = np.array([-1.0, 0.0, 1.0])
#: bracket scale of an inner solve warm-started from one earlier solve, and the least one from an
#: extrapolation of two (relative to the primary co-state's scale)
_FIRST_WARM = 5e-3
_MIN_WARM = 1e-6
#: share of a state's final window that a co-state residual of the co-state's scale weighs
_WINDOW_SHARE = 1e-3


# -- options and structure ----------------------------------------------------------------------
def analyse(ocp) -> types.SimpleNamespace:
    """What PMP needs to know of the problem's structure, answered once.

    Returns ``sinks`` (per state: co-state identically zero), ``unknowns`` (indices of the shot
    co-states), ``primary`` (the one whose bounds are treated: ``zeta`` if shot, else the first),
    ``secondary`` (the other unknown, or None; both None when every state is a sink: the controls
    then minimise the running cost alone) and ``separable`` (nothing the minimisation
    reads depends on a state: the vectorised rollout applies).
    """
    fn = ocp.functions
    r = reduced(fn)
    common = ca.vertcat(r.L, r.g, r.lo, r.hi, r.u)
    sinks = {i for i in range(fn.nx) if ocp.sinks[i]}
    unknowns = [i for i in range(fn.nx) if i not in sinks]
    if len(unknowns) > 2:
        names = ", ".join(ocp.state_names[i] for i in unknowns)
        raise ParameterError(f"PMP shoots at most two co-states; problem '{ocp.name}' has {len(unknowns)} "
                             f"({names}): use collocation or DP")
    names = ocp.state_names
    primary = names.index("zeta") if "zeta" in names and names.index("zeta") in unknowns else \
        (unknowns[0] if unknowns else None)
    secondary = next((i for i in unknowns if i != primary), None)
    priced_f = ca.vertcat(*[r.f[j] for j in unknowns])
    separable = not ca.depends_on(ca.vertcat(common, priced_f), fn.x)
    return types.SimpleNamespace(sinks=np.array([i in sinks for i in range(fn.nx)]), unknowns=unknowns,
                                 primary=primary, secondary=secondary, separable=bool(separable))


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


# -- rollouts ----------------------------------------------------------------------------------
class SeparableRollout:
    """Rollouts of a model whose minimisation reads no state, vectorised over the horizon.

    The candidates of every step (at the initial state: none depends on it) and their RK4 arcs are
    evaluated once; a batch of (constant) co-states is then minimised at every step at once, and
    refined by a vectorised golden-section search. Sink states are not integrated (NaN).
    """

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
            v = np.where(snap_lo, lo[i], np.where(snap_hi, hi[i], self._polish(k0, lam, ug, D, i, v, a, b, sp[i])))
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
    """Rollouts of a state-dependent model in the compiled kernel of :mod:`hevoc.ocp._pmp_kernels`
    (a batch of co-states in parallel, forward step by step)."""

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


# -- shooting ----------------------------------------------------------------------------------
#: the advice of a terminal or tangency residual that jumps across zero
_JUMP_ADVICE = (": a control switches with the co-state (a discrete control, a constraint such as the brakes); "
                "give the final state a window or a terminal cost, or use DP")


def _root(fun, guess, scale, tol, what, offsets=None, accept=None):
    """Root of a monotone residual of a co-state (:func:`hevoc.roots.find_root`, a non-finite residual
    stopping the search); ``offsets`` default :data:`hevoc.roots.OFFSETS`; ``accept`` as there."""
    return find_root(fun, guess, max(abs(scale), 1e-300), tol, what, offsets=OFFSETS if offsets is None else offsets,
                     require_finite=True, accept=accept, advice=_JUMP_ADVICE)


class Terminal:
    """The terminal residuals, each increasing in its state's co-state (see the module notes)."""

    def __init__(self, ocp, tol, lam_scale) -> None:
        self.ocp = ocp
        span = ocp.x_final_hi - ocp.x_final_lo
        wide = np.where(np.isfinite(span) & (span > 0), span, np.maximum(1.0, np.abs(ocp.x0)))
        #: tolerance of each state's residual (state units)
        self.tol_x = tol * wide
        #: co-state units -> state units: a co-state residual of ``lam_scale`` weighs 1e-3 of the
        #: final window, so the complementarity form saturates (meets the window's edges) only for
        #: co-states a thousand times off; the tolerance on the co-state is then 1e3 tol lam_scale
        self.s = _WINDOW_SHARE * wide / np.maximum(np.abs(lam_scale), 1e-300)
        xf = ca.SX.sym("xf", ocp.functions.nx)
        self._phi_x = array_function(ca.Function("phi_x", [xf], [ocp.terminal(xf)[1]]))

    def __call__(self, i, xN, lamN):
        """Residual of state ``i`` for final states ``xN`` ``(nx, B)`` and co-states ``lamN``."""
        phi_x = np.broadcast_to(self._phi_x(xN)[0], np.shape(lamN))[i]
        a = self.s[i] * (lamN[i] - phi_x)
        lo, hi = self.ocp.x_final_lo[i] - xN[i], self.ocp.x_final_hi[i] - xN[i]
        return np.median(np.stack(np.broadcast_arrays(a, lo, hi)), axis=0)


@dataclasses.dataclass
class Trajectory:
    """A whole-horizon solution: ``X`` ``(nx, N + 1)``, ``U``, ``D``, ``Lam``, the touching steps
    (the primary co-state's jumps) and the rollouts it took."""

    X: np.ndarray
    U: np.ndarray
    D: np.ndarray
    Lam: np.ndarray
    touches: list
    evals: int
    #: per arc, the primary co-state of its terminal root and of its tangency root (warm starts)
    hints: list = dataclasses.field(default_factory=list)
    #: the terminal residual where the final root was taken at a jump of the residual inside the
    #: final window (:func:`_root`'s ``accept``), else None
    terminal_jump: float | None = None


class ArcShooting:
    """1-D shooting on the primary co-state with tangency arcs at the primary state's bounds (the
    other co-states start from given values and are continuous)."""

    def __init__(self, ocp, rollout, structure, terminal: Terminal, opts: PMPOptions) -> None:
        self.ocp, self.roll, self.st, self.term, self.opts = ocp, rollout, structure, terminal, opts
        self.p = structure.primary
        self._partial, self._last = None, None

    def _batch(self, k0, x, lam, values):
        L = np.repeat(lam[None, :], len(values), axis=0)
        L[:, self.p] = values
        b = self.roll(k0, x, L)
        self._last = (k0, b)
        return b

    def last_iterate(self):
        """``(X, U, D, Lam)``: the arcs kept so far and, from there, the last rollout tried (the
        state of a failed shooting, for :attr:`SolverError.last_iterate`)."""
        X, U, D, Lam = (a.copy() for a in self._partial)
        if self._last is not None:
            k0, b = self._last
            self._keep(X, U, D, Lam, k0, b, X.shape[1] - 1 - k0)
        return X, U, D, Lam

    def _terminal(self, k0, x, lam):
        def r(values):
            b = self._batch(k0, x, lam, values)
            res = self.term(self.p, b.X[:, :, -1].T, b.Lam[:, :, -1].T)
            return np.where(b.fail == b.X.shape[2] - 1, res, self._failed(k0, b))
        return r

    def _failed(self, k0, b):
        """The terminal residual of rollouts that found no admissible control at some step: where
        the primary state had left its bounds there (a co-state far off the root: the storage
        emptied or filled past them), the distance to the final window, of the right sign;
        NaN otherwise (then the shooting stops with the reason)."""
        ocp, p = self.ocp, self.p
        j = np.minimum(b.fail, b.X.shape[2] - 1)
        x_last = b.X[np.arange(j.size), p, j]
        k = k0 + j
        below, above = x_last < ocp.x_lo[p, k], x_last > ocp.x_hi[p, k]
        return np.where(below, ocp.x_final_lo[p] - x_last, np.where(above, ocp.x_final_hi[p] - x_last, np.nan))

    def _inside(self, k0, x, lam):
        """``co-states -> bool``: the rollout reaches tf with every final state inside its final
        window (to the terminal tolerance): the terminal condition holds without a root."""
        ocp, tol = self.ocp, self.term.tol_x

        def ok(values):
            b = self._batch(k0, x, lam, values)
            xN = b.X[:, :, -1]
            inside = np.all((xN >= ocp.x_final_lo - tol) & (xN <= ocp.x_final_hi + tol), axis=1)
            return inside & (b.fail == b.X.shape[2] - 1)
        ok.jump = None
        return ok

    def _tangency(self, k0, x, lam, upper):
        bound = (self.ocp.x_hi if upper else self.ocp.x_lo)[self.p, k0 + 1:]

        def r(values):
            b = self._batch(k0, x, lam, values)
            gap = b.X[:, self.p, 1:] - bound  # NaN after a step without admissible control
            with np.errstate(all="ignore"):
                ext = np.nanmax(gap, axis=1) if upper else np.nanmin(gap, axis=1)
            return ext
        return r

    def solve(self, lam_init, guess_scale, hints=()) -> Trajectory:
        """The trajectory from ``x0`` with the other co-states starting at ``lam_init`` (the primary
        entry is the first guess); ``guess_scale`` the first bracket's half-width scale; ``hints``
        the :attr:`Trajectory.hints` of a neighbouring solve (warm starts, arc by arc)."""
        ocp, p, tol_x = self.ocp, self.p, self.term.tol_x[self.p]
        N, nx = ocp.n_steps, ocp.functions.nx
        X, Lam = np.full((nx, N + 1), np.nan), np.full((nx, N + 1), np.nan)
        U, D = np.full((ocp.functions.nu, N), np.nan), np.full((ocp.functions.nd, N), np.nan)
        k0, x, lam, touches, evals, used = 0, ocp.x0.copy(), np.array(lam_init, dtype=float), [], 0, []
        jump = None
        self._partial, self._last = (X, U, D, Lam), None
        while True:
            warm = len(used) < len(hints)
            hint = hints[len(used)] if warm else (lam[p], lam[p])
            offsets = _WARM_OFFSETS if warm else None
            inside = self._inside(k0, x, lam)
            l_a, n = _root(self._terminal(k0, x, lam), hint[0], guess_scale, tol_x, f"lambda0 of {self._name}",
                           offsets=offsets, accept=inside if np.all(ocp.x_final_hi > ocp.x_final_lo) else None)
            evals += n
            b = self._batch(k0, x, lam, [l_a])
            xs = b.X[0, p]
            above = xs[1:] - ocp.x_hi[p, k0 + 1:] > tol_x
            below = ocp.x_lo[p, k0 + 1:] - xs[1:] > tol_x
            if not (above.any() or below.any()):
                self._keep(X, U, D, Lam, k0, b, N - k0)
                used.append((l_a, l_a))
                jump = inside.jump
                break
            upper = (np.argmax(above) if above.any() else N) < (np.argmax(below) if below.any() else N)
            l_t, n = _root(self._tangency(k0, x, lam, upper), hint[1] if warm else l_a, guess_scale, tol_x,
                           f"the co-state of {self._name} touching its {'upper' if upper else 'lower'} bound",
                           offsets=offsets)
            evals += n
            used.append((l_a, l_t))
            b = self._batch(k0, x, lam, [l_t])
            kt, j = self._touch(b, k0, upper)
            self._keep(X, U, D, Lam, k0, b, j)
            X[p, kt] = (ocp.x_hi if upper else ocp.x_lo)[p, kt]  # the tangency holds to tol; continue on the bound
            touches.append(kt)
            if kt >= N:
                break
            if len(touches) >= self.opts.max_arcs:
                raise SolverError(f"PMP: more than max_arcs = {self.opts.max_arcs} arcs on the bounds of "
                                  f"{self._name}", status="too_many_arcs", iterations=evals)
            k0, x, lam = kt, X[:, kt].copy(), Lam[:, kt].copy()
        r = self.term(p, X[:, -1:], Lam[:, -1:])[0]
        tol_all = self.term.tol_x
        if jump is not None and np.all((X[:, -1] >= ocp.x_final_lo - tol_all) & (X[:, -1] <= ocp.x_final_hi + tol_all)):
            return Trajectory(X, U, D, Lam, touches, evals, used, terminal_jump=jump)
        if not abs(r) <= 1e3 * tol_x:
            raise SolverError(f"PMP: the last arc of {self._name} ends on its bound at tf, missing the terminal "
                              f"condition (residual {r:.3g}); use collocation or DP", status="terminal_condition_not_met",
                              iterations=evals)
        return Trajectory(X, U, D, Lam, touches, evals, used)

    @property
    def _name(self):
        return self.ocp.state_names[self.p]

    def _touch(self, b, k0, upper):
        """The touching node (absolute, and from ``k0``); raises if the arc crosses the other bound first."""
        ocp, p, tol_x = self.ocp, self.p, self.term.tol_x[self.p]
        xs = b.X[0, p]
        gap = xs[1:] - (ocp.x_hi if upper else ocp.x_lo)[p, k0 + 1:]
        j = int(np.argmax(gap) if upper else np.argmin(gap)) + 1
        other = (ocp.x_lo[p, k0:k0 + j + 1] - xs[:j + 1] > tol_x) if upper else \
            (xs[:j + 1] - ocp.x_hi[p, k0:k0 + j + 1] > tol_x)
        if other.any():
            raise SolverError(f"PMP: the arc touching a bound of {self._name} at step {k0 + j} crosses the other "
                              "bound first (both bounds active within one arc); use collocation or DP",
                              status="two_bound_arc")
        return k0 + j, j

    @staticmethod
    def _keep(X, U, D, Lam, k0, b, n):
        X[:, k0:k0 + n + 1] = b.X[0, :, :n + 1]
        Lam[:, k0:k0 + n + 1] = b.Lam[0, :, :n + 1]
        U[:, k0:k0 + n] = b.U[0, :, :n]
        D[:, k0:k0 + n] = b.D[0, :, :n]


class NestedShooting:
    """Two unknowns: an outer secant/Illinois on the secondary co-state's initial value, each
    residual an inner :class:`ArcShooting` of the primary, warm-started arc by arc from the inner
    solves before (their arc co-states extrapolated linearly in the secondary co-state)."""

    def __init__(self, inner: ArcShooting, structure, terminal: Terminal, opts: PMPOptions) -> None:
        self.inner, self.st, self.term, self.opts = inner, structure, terminal, opts
        self.s = structure.secondary
        self.evals = 0
        self.history: list = []  # (q, Trajectory)
        self.last: Trajectory | None = None

    def _hints(self, q, scale_p):
        """Arc co-state guesses for the secondary co-state ``q`` and the bracket scale to use."""
        if not self.history:
            return (), scale_p
        near = sorted(self.history, key=lambda h: abs(h[0] - q))
        q1, t1 = near[0]
        if len(near) == 1 or len(near[1][1].hints) != len(t1.hints) or near[1][0] == q1:
            return t1.hints, _FIRST_WARM * scale_p
        q2, t2 = near[1]
        c = (q - q1) / (q2 - q1)
        hints = [tuple(a + c * (b - a) for a, b in zip(h1, h2)) for h1, h2 in zip(t1.hints, t2.hints)]
        shift = max(abs(h[0] - g[0]) for h, g in zip(hints, t1.hints))
        return hints, max(_MIN_WARM * scale_p, shift)

    def _residual(self, lam_init, scale_p, q):
        lam = np.array(lam_init, dtype=float)
        lam[self.s] = q
        hints, scale = self._hints(q, scale_p)
        traj = self.inner.solve(lam, scale, hints)
        self.evals += traj.evals
        self.history.append((q, traj))
        self.last = traj
        return float(self.term(self.s, traj.X[:, -1:], traj.Lam[:, -1:])[0])

    def solve(self, lam_init, scale_p, scale_s) -> Trajectory:
        ocp, s = self.term.ocp, self.s
        name, tol = ocp.state_names[s], self.term.tol_x[s]
        q0 = float(lam_init[s])
        r0 = self._residual(lam_init, scale_p, q0)
        if abs(r0) <= tol:
            return self._done()
        warm = scale_p  # (the inner solves scale their brackets to the predicted change)
        # a free final state's residual is s (lam_N - phi_x), lam_N ~ lam_0: the secant's first step;
        # for a fixed one a tenth of the co-state's scale against the residual's sign (it increases)
        free = ocp.final_kind[name] != "fixed"
        q1 = q0 - r0 / self.term.s[s] if free else q0 - np.sign(r0) * 0.1 * max(abs(q0), scale_s)
        r1 = self._residual(lam_init, warm, q1)
        for _ in range(30):
            if abs(r1) <= tol:
                return self._done()
            if np.sign(r1) != np.sign(r0):
                break
            secant = -r1 * (q1 - q0) / (r1 - r0) if r1 != r0 else np.inf
            step = float(np.clip(secant, -4 * abs(q1 - q0), 4 * abs(q1 - q0))) if np.isfinite(secant) else 2 * (q1 - q0)
            q0, r0, q1 = q1, r1, q1 + 1.5 * step  # overshoot the secant a little: a bracket, not a guess
            r1 = self._residual(lam_init, warm, q1)
        else:
            raise SolverError(f"PMP: could not bracket lambda0 of {name}", status="no_bracket", iterations=self.evals)
        _, _, res = illinois(lambda q: self._residual(lam_init, warm, q), q0, q1, r0, r1, tol,
                             1e-14 * max(abs(q0), abs(q1), 1e-300), 60)
        if not abs(res) <= 1e3 * tol:
            raise SolverError(f"PMP: lambda0 of {name} has no root in [{q0:.10g}, {q1:.10g}] (|residual| "
                              f"{abs(res):.3g}); use collocation or DP", status="no_root", iterations=self.evals)
        return self._done()

    def _done(self):
        t = self.last
        return Trajectory(t.X, t.U, t.D, t.Lam, t.touches, self.evals, t.hints)


# -- the method --------------------------------------------------------------------------------
def _costate_estimate(ocp, pf, i, opts) -> float:
    """A first co-state of state ``i``: minus the median over steps of the least-squares slope of
    the step cost against the state's increment over the feasible candidates at ``x0`` (the
    exchange rate of cost for state; about ``-m1 E / eps`` for the SOE of a series hybrid)."""
    n = ocp.n_steps
    steps = np.unique(np.linspace(0, n - 1, min(n, 120)).astype(int))
    X0 = np.repeat(ocp.x0[:, None], steps.size, axis=1)
    cand = step_candidates(ocp, steps, X0, points=opts.control_points)
    dx, cost, _, feas, _ = pf.numpy("arc")(X0[:, :, None], cand.U[ocp.functions.gridded], cand.D,
                                           ocp.W[:, steps, None], ocp.h_s[None, steps, None])
    ok = cand.feasible & (feas[0] > 0.5) & np.isfinite(cost[0])
    d = np.where(ok, dx[i], np.nan)
    c = np.where(ok, cost[0], np.nan)
    with np.errstate(all="ignore"):
        dm, cm = np.nanmean(d, axis=1, keepdims=True), np.nanmean(c, axis=1, keepdims=True)
        slope = np.nansum((d - dm) * (c - cm), axis=1) / np.nansum((d - dm) ** 2, axis=1)
    slope = slope[np.isfinite(slope) & (np.sum(ok, axis=1) >= 3)]
    return float(-np.median(slope)) if slope.size else -1.0


def _initial_costates(ocp, pf, st, opts):
    names = ocp.state_names
    guess = dict(opts.costate_guess or {})
    for key in guess:
        if key not in names:
            raise ParameterError(f"costate_guess: unknown state '{key}'; states: {', '.join(names)}")
    lam = np.zeros(ocp.functions.nx)
    lam[st.primary] = float(guess.get(names[st.primary], _costate_estimate(ocp, pf, st.primary, opts)))
    if st.secondary is not None:
        # a state with a final target trades against the cost like the primary; a free one starts at 0
        s = st.secondary
        est = _costate_estimate(ocp, pf, s, opts) if ocp.final_kind[names[s]] != "free" else 0.0
        lam[s] = float(guess.get(names[s], est))
    lam[st.sinks] = 0.0
    return lam


def _sink_states(ocp, st, X, U, D, vectorised):
    """The vectorised rollouts do not integrate the sink states: the model's RK4 does."""
    if vectorised and st.sinks.any() and np.all(np.isfinite(U)):
        X = X.copy()
        X[st.sinks] = ocp.simulate(U, D).x[st.sinks]
    return X


def _with_last_iterate(exc, ocp, st, inner, vectorised, t0):
    """``exc`` with the Solution of the last rollout tried as its ``last_iterate``."""
    sol = None
    if inner is not None and inner._partial is not None:
        X, U, D, Lam = inner.last_iterate()
        if np.all(np.isfinite(U)):
            X = _sink_states(ocp, st, X, U, D, vectorised)
            sol = build_ocp_solution(ocp, "pmp", X, U, D, Lam, status=exc.status or "failed", success=False,
                                     iterations=exc.iterations, solve_s=time.perf_counter() - t0)
    return SolverError(str(exc), status=exc.status, iterations=exc.iterations, last_iterate=sol)


def _status(ocp, st, X):
    """Status and success: a bound met by a state other than the primary is not treated."""
    names = ocp.state_names
    for i in range(ocp.functions.nx):
        if i == st.primary:
            continue
        treated = f"PMP treats the bounds of {names[st.primary]} only" if st.primary is not None else \
            "PMP treats no state bound here (every co-state is zero)"
        span = ocp.x_hi[i] - ocp.x_lo[i]
        tol = 1e-9 * np.where(np.isfinite(span), span, 1.0)
        on = (X[i] >= ocp.x_hi[i] - tol) | (X[i] <= ocp.x_lo[i] + tol)
        if np.any(on[1:]):
            k = int(np.flatnonzero(on[1:])[0]) + 1
            return f"state constraint of {names[i]} active from step {k}: {treated} (use collocation or DP)", False
    return "converged", True


@takes(PMPOptions)
def solve_pmp(ocp, *, control_points=101, refine_iterations: int = 30, tol: float = 1e-10,
              costate_guess: dict | None = None, rollout: str = "auto", max_arcs: int = 50, threads: int = 1):
    """Solve the general OCP ``ocp`` by Pontryagin's minimum principle and co-state shooting.

    Parameters
    ----------
    ocp : hevoc.ocp.OCP
    control_points : int or tuple of int
        Candidate grid points per gridded continuous control (the shared candidates of
        :mod:`hevoc.ocp.candidates`), >= 2; the minimum is then refined.
    refine_iterations : int
        Golden-section iterations of the refinement (the bracket shrinks by 0.618 per iteration
        from two grid spacings), >= 0.
    tol : float
        Relative tolerance of the terminal conditions and tangencies (of each state's final
        window, or of ``max(1, |x0|)``); a co-state residual is measured as ``tol`` of the
        co-state's scale.
    costate_guess : dict, optional
        ``{state name: co-state at t0}`` to start the shooting from (default: an estimate from
        the candidates for the primary state, 0 for the secondary).
    rollout : {"auto", "vectorised", "compiled"}
        ``"auto"``: vectorised when nothing the minimisation reads depends on a state.
    max_arcs : int
        Most tangency arcs on the primary state's bounds.
    threads : int
        numba threads of the compiled rollouts (a batch of co-states in parallel; 1: a serial
        kernel, which also compiles faster: ~5 s against ~8 s for the thermal EcoCAR).

    Returns
    -------
    Solution
        ``method="pmp"``; the co-state columns per state (``lambda_g`` for ``zeta``);
        ``iterations`` the rollouts the shooting took; ``diagnostics``: ``rollout``,
        ``unknowns``, ``sink_states``, ``primary``, ``arcs``, ``touch_steps``,
        ``shooting_evaluations``, ``control_points``, ``refine_iterations``,
        ``costate_integration``, ``shooting``.

    Raises
    ------
    ParameterError
        A bad option, or a problem with more than two co-states to shoot.
    SolverError
        The shooting failed (no bracket, a residual that jumps, no admissible control).
    """
    t0 = time.perf_counter()
    opts = PMPOptions(control_points, refine_iterations, tol, costate_guess, rollout, max_arcs, threads)
    st = analyse(ocp)
    pf = pmp_functions(ocp.functions, st.sinks)
    if opts.rollout == "vectorised" and not st.separable:
        raise ParameterError(f"rollout='vectorised' needs a model whose minimisation reads no state; "
                             f"'{ocp.model.name}' is state-dependent: use 'auto' or 'compiled'")
    vectorised = st.separable and opts.rollout != "compiled"
    roll = (SeparableRollout if vectorised else CompiledRollout)(ocp, pf, st, opts)
    try:
        traj = _shoot(ocp, pf, st, opts, roll)
    except SolverError as exc:
        raise _with_last_iterate(exc, ocp, st, getattr(exc, "inner", None), vectorised, t0) from None
    X = _sink_states(ocp, st, traj.X, traj.U, traj.D, vectorised)
    status, success = _status(ocp, st, X)
    return build_ocp_solution(ocp, "pmp", X, traj.U, traj.D, traj.Lam, status=status, success=success,
                              iterations=traj.evals, solve_s=time.perf_counter() - t0,
                              diagnostics=_diagnostics(ocp, st, opts, traj, vectorised))


def _shoot(ocp, pf, st, opts, roll):
    """The shooting strategy the structure calls for; returns the Trajectory. A SolverError carries
    the inner :class:`ArcShooting` (``exc.inner``: its last rollout makes the ``last_iterate``)."""
    if st.primary is None:  # every co-state is zero: one rollout
        b = roll(0, ocp.x0, np.zeros((1, ocp.functions.nx)))
        if b.fail[0] < ocp.n_steps:
            raise SolverError(f"PMP: no admissible control at step {int(b.fail[0])}", status="no_admissible_control")
        return Trajectory(b.X[0], b.U[0], b.D[0], b.Lam[0], [], 1)
    lam0 = _initial_costates(ocp, pf, st, opts)
    scale = np.where(np.abs(lam0) > 0, np.abs(lam0), 1.0)
    term = Terminal(ocp, opts.tol, scale)
    inner = ArcShooting(ocp, roll, st, term, opts)
    try:
        if st.secondary is None:
            return inner.solve(lam0, scale[st.primary])
        return NestedShooting(inner, st, term, opts).solve(lam0, scale[st.primary], scale[st.secondary])
    except SolverError as exc:
        exc.inner = inner
        raise


def _diagnostics(ocp, st, opts, traj, vectorised) -> dict:
    names = ocp.state_names
    return {
        "rollout": "vectorised" if vectorised else "compiled",
        "unknowns": [names[i] for i in st.unknowns],
        "sink_states": [names[i] for i in np.flatnonzero(st.sinks)],
        "primary": names[st.primary] if st.primary is not None else None,
        "arcs": len(traj.touches) + 1,
        "touch_steps": list(traj.touches),
        "shooting_evaluations": traj.evals,
        "terminal_jump": traj.terminal_jump,
        "control_points": opts.control_points,
        "refine_iterations": opts.refine_iterations,
        "threads": opts.threads,
        "costate_integration": "trapezoidal",
        "shooting": ("none (every co-state zero)" if st.primary is None else "bracketing + Illinois"
                     if st.secondary is None else "nested: secant/Illinois over bracketing + Illinois"),
    }
