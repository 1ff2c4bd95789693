"""The shooting strategies: :class:`ArcShooting` (one unknown co-state, tangency arcs at the
primary state's bounds) and :class:`NestedShooting` (two: an outer secant/Illinois on the
secondary co-state over inner arc shootings); :func:`shoot` chooses."""

from __future__ import annotations

import numpy as np

from ...errors import SolverError
from ...numeric import illinois
from ...options import OcpPMPOptions as PMPOptions
from ...roots import OFFSETS, find_root
from .estimates import initial_costates
from .rollouts import Batch, Plateaus
from .staircase import staircase_root
from .terminal import Terminal, Trajectory
from .ties import break_ties

__all__ = ["ArcShooting", "NestedShooting", "shoot"]

#: offsets of a warm start (a guess from a neighbouring solve, its expected error the scale)
_WARM_OFFSETS = np.array([-1.0, 0.0, 1.0])
#: bracket scale of an inner solve warm-started from one earlier solve, and the least one from an
#: extrapolation of two (relative to the primary co-state's scale)
_FIRST_WARM = 5e-3
_MIN_WARM = 1e-6
#: the advice of a terminal or tangency residual that jumps across zero
_JUMP_ADVICE = (": a control switches with the co-state (a discrete control, a constraint such as the brakes); "
                "give the final state a window or a terminal cost, or use DP")


def _root(fun, guess, scale, tol, what, offsets=None, accept=None):
    """Root of a monotone residual of a co-state (:func:`hevoc.roots.find_root`, a non-finite residual
    stopping the search); ``offsets`` default :data:`hevoc.roots.OFFSETS`; ``accept`` as there."""
    return find_root(fun, guess, max(abs(scale), 1e-300), tol, what, offsets=OFFSETS if offsets is None else offsets,
                     require_finite=True, accept=accept, advice=_JUMP_ADVICE)


class _Tried:
    """An ``accept`` for :func:`hevoc.roots.find_root` that takes none of the co-states it is shown
    and keeps them (the bracket of a jump, for :meth:`ArcShooting._ties`)."""

    jump = None

    def __init__(self) -> None:
        self.values = np.array([])

    def __call__(self, cs):
        self.values = np.asarray(cs, dtype=float)
        return np.zeros(self.values.shape, dtype=bool)


#: rollouts of one arc kept for a second look (about 55 kB each on the UDDS P2)
_SEEN_MAX = 512


def _take(b: Batch, idx) -> Batch:
    """The rows ``idx`` of the batch ``b``."""
    pl = b.plateaus
    return Batch(b.X[idx], b.U[idx], b.D[idx], b.Lam[idx], b.fail[idx],
                 plateaus=None if pl is None else Plateaus(pl.lo[idx], pl.hi[idx], pl.dlam[idx]))


def _stack(parts) -> Batch:
    pls = [p.plateaus for p in parts]
    plateaus = None if any(p is None for p in pls) else Plateaus(*(np.concatenate([getattr(p, f) for p in pls])
                                                                   for f in ("lo", "hi", "dlam")))
    return Batch(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("X", "U", "D", "Lam", "fail")),
                 plateaus=plateaus)


class ArcShooting:
    """1-D shooting on the primary co-state with tangency arcs at the primary state's bounds (the
    other co-states start from given values and are continuous)."""

    def __init__(self, ocp, rollout, structure, terminal: Terminal, opts: PMPOptions, pf=None) -> None:
        self.ocp, self.roll, self.st, self.term, self.opts = ocp, rollout, structure, terminal, opts
        #: the reduced Functions (:class:`~hevoc.ocp.pmp.kernels.PMPFunctions`): breaking ties needs them
        self.roll_pf = pf
        self.p = structure.primary
        self._partial, self._last = None, None
        self._seen_key, self._seen = None, {}

    def _batch(self, k0, x, lam, values):
        """The rollouts of the primary co-states ``values`` from ``(k0, x)``, the other co-states
        ``lam``: rollouts are deterministic, so those of this arc already run are taken as they were
        (the accepting and tie-breaking passes look again at co-states the root finder tried)."""
        values = np.asarray(values, dtype=float).ravel()
        key = (k0, np.asarray(x, dtype=float).tobytes(), np.asarray(lam, dtype=float).tobytes())
        if key != self._seen_key:
            self._seen_key, self._seen = key, {}
        new = [v for v in dict.fromkeys(values.tolist()) if v not in self._seen]
        if new:
            L = np.repeat(lam[None, :], len(new), axis=0)
            L[:, self.p] = new
            got = self.roll(k0, x, L)
            if len(self._seen) + len(new) > _SEEN_MAX:
                self._seen = {}
            for j, v in enumerate(new):
                self._seen[v] = (got, j)
        rows = [self._seen[v] for v in values.tolist()]
        if len(rows) == 1 or all(r[0] is rows[0][0] for r in rows):
            src, idx = rows[0][0], np.array([r[1] for r in rows])
            b = src if len(idx) == src.fail.size and np.array_equal(idx, np.arange(idx.size)) else _take(src, idx)
        else:
            b = _stack([_take(r[0], np.array([r[1]])) for r in rows])
        self._last = (k0, b)
        return b

    def last_iterate(self):
        """``(X, U, D, Lam)``: the arcs kept so far and, from there, the last rollout tried (the
        state of a failed shooting, for :attr:`SolverError.last_iterate`); None before a solve."""
        if self._partial is None:
            return None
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
            fixed = not np.all(ocp.x_final_hi > ocp.x_final_lo)
            tried = _Tried()
            if self._stairs:
                l_a, n = self._stair_root(k0, x, lam, hint[0], guess_scale, fixed, inside)
                if l_a is None:  # the jump of a fixed final state: its ties broken
                    return self._ties(x, lam, n[1], evals + n[0])
            else:
                try:
                    l_a, n = _root(self._terminal(k0, x, lam), hint[0], guess_scale, tol_x, f"lambda0 of {self._name}",
                                   offsets=offsets, accept=tried if fixed else inside)
                except SolverError as exc:
                    if not (fixed and k0 == 0 and exc.status == "no_root" and tried.values.size and self.roll_pf):
                        raise
                    return self._ties(x, lam, tried.values, evals + exc.iterations)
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
    def _stairs(self) -> bool:
        """The rollouts report their plateaus (a finite candidate set): shoot on the staircase."""
        return bool(getattr(self.roll, "plateaus", False))

    def _stair_root(self, k0, x, lam, guess, scale, fixed, inside):
        """The terminal root on the staircase of a rollout over a finite candidate set
        (:func:`~hevoc.ocp.pmp.staircase.staircase_root`): ``(root, evaluations)``; at a jump, for a
        window the side of it inside (``inside.jump`` its residual, as :func:`hevoc.roots.find_root`'s
        ``accept``), for a fixed final state ``(None, (evaluations, the two sides))`` (the ties to
        break: the whole horizon only, as with the other rollouts)."""
        p, what = self.p, f"lambda0 of {self._name}"
        residual = self._terminal(k0, x, lam)

        def fun(values):
            b = self._batch(k0, x, lam, values)
            pl = b.plateaus
            t = self.term.costate_zero(p, b.X[:, :, -1].T, b.Lam[:, :, -1].T, pl.dlam.T)
            zero = np.asarray(values) + t
            zero = np.where((zero >= pl.lo) & (zero <= pl.hi), zero, np.nan)
            return residual(values), pl.lo, pl.hi, zero

        res = staircase_root(fun, guess, scale, self.term.tol_x[p], what)
        if res.root is not None:
            return res.root, res.evaluations
        ends = np.array([res.below, res.above])
        r = residual(ends)
        n = res.evaluations + 2
        if fixed:
            if k0 == 0 and self.roll_pf is not None and r[0] < 0 < r[1]:
                return None, (n, ends)
        else:
            ok = inside(ends) & (r[0] < 0) & (r[1] > 0)
            if ok.any():
                j = int(np.flatnonzero(ok)[np.argmin(np.abs(r[ok]))])
                inside.jump = float(abs(r[j]))
                return float(ends[j]), n
        raise SolverError(f"PMP: {what} has no root in [{ends[0]:.10g}, {ends[1]:.10g}]: the residual jumps there "
                          f"(|residual| {np.min(np.abs(r)):.3g}){_JUMP_ADVICE}", status="no_root", iterations=n)

    def _ties(self, x, lam, tried, evals) -> Trajectory:
        """The whole horizon landed on the fixed final state across the jump of the terminal
        residual (:func:`hevoc.ocp.pmp.ties.break_ties`), from the end of the narrowest bracket of
        the co-states ``tried`` nearer the target."""
        ocp, p = self.ocp, self.p
        cs = np.unique(tried)
        b = self._batch(0, x, lam, cs)
        res = self.term(p, b.X[:, :, -1].T, b.Lam[:, :, -1].T)
        full = b.fail == b.X.shape[2] - 1
        change = np.flatnonzero(full[:-1] & full[1:] & (np.sign(res[:-1]) != np.sign(res[1:])))
        if not change.size:
            raise SolverError(f"PMP: lambda0 of {self._name}: no bracket of the jump to break its ties in",
                              status="no_root", iterations=evals)
        i = change[np.argmin(cs[change + 1] - cs[change])]
        gap = np.abs(b.X[[i, i + 1], p, -1] - ocp.x_final_lo[p])
        e = i + int(np.argmin(gap))
        X, U, D, Lam = b.X[e], b.U[e], b.D[e], b.Lam[e]
        Xn, Un, Dn, switched = break_ties(ocp, self.roll_pf, self.st, X, U, D, Lam,
                                          control_points=self.opts.control_points, tol_x=self.term.tol_x[p],
                                          candidates=getattr(self.roll, "candidates_along", None))
        traj = Trajectory(Xn, Un, Dn, Lam, [], evals + cs.size, [(cs[e], cs[e])])
        traj.ties = {"lambda0_bracket": [float(cs[i]), float(cs[i + 1])], "switched_steps": switched,
                     "final_gap_closed": float(ocp.x_final_lo[p] - X[p, -1])}
        return traj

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


def shoot(ocp, pf, st, opts, roll) -> Trajectory:
    """The trajectory, by the shooting strategy the structure ``st`` (:class:`~hevoc.ocp.pmp.structure.Structure`)
    calls for: one rollout when every co-state is zero, :class:`ArcShooting` for one unknown,
    :class:`NestedShooting` for two; ``roll`` the :class:`~hevoc.ocp.pmp.rollouts.Rollout`.

    Raises
    ------
    SolverError
        The shooting failed; it carries the inner :class:`ArcShooting` as ``exc.inner`` (its last
        rollout makes the ``last_iterate``, :func:`hevoc.ocp.pmp.status.with_last_iterate`).
    """
    if st.primary is None:  # every co-state is zero: one rollout
        b = roll(0, ocp.x0, np.zeros((1, ocp.functions.nx)))
        if b.fail[0] < ocp.n_steps:
            raise SolverError(f"PMP: no admissible control at step {int(b.fail[0])}", status="no_admissible_control")
        return Trajectory(b.X[0], b.U[0], b.D[0], b.Lam[0], [], 1)
    lam0 = initial_costates(ocp, pf, st, opts, roll)
    scale = np.where(np.abs(lam0) > 0, np.abs(lam0), 1.0)
    term = Terminal(ocp, opts.tol, scale)
    inner = ArcShooting(ocp, roll, st, term, opts, pf=pf)
    try:
        if st.secondary is None:
            return inner.solve(lam0, scale[st.primary])
        return NestedShooting(inner, st, term, opts).solve(lam0, scale[st.primary], scale[st.secondary])
    except SolverError as exc:
        exc.inner = inner
        raise
