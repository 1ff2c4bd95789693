"""Contact arcs: PMP's state constraints on a state-dependent model."""

from __future__ import annotations

import numpy as np

from .arcs import ArcResult

__all__ = ["ContactArcs"]

#: co-state candidates per round of the batched bisections of the contact search (a multiple of
#: the two cores), and their tolerance relative to the co-state
_CONTACT_POINTS = 8
_CONTACT_TOL = 1e-8
#: half-width of the first bracket of an arc's co-state, relative to the last arc's co-state
_CONTACT_SPAN = 0.08
#: bracket expansions (doubling) before a class of trajectories is declared absent
_EXPANSIONS = 40


class ContactArcs:
    """State-constrained PMP on a state-dependent model: arcs between contacts with the SOE bounds.

    From the current point (the start, or where the last arc left a bound) every co-state
    ``lambda`` (continued by ``lambda' = -dH/dzeta``) gives one trajectory, clamped to the bounds
    (compiled rollouts, :meth:`hevoc.rollout.ArcModel.compiled_rollout`); its class is the bound
    it presses on first (upper, lower, or none before ``tf``). A more negative co-state stores
    more at every step, so the classes are ordered in ``lambda``: upper first, none, lower first.
    Batched bisections find their boundaries to 1e-8 of ``|lambda|``:

    - if some co-states reach ``tf`` without a contact, the arc's co-state meets the terminal
      condition among them (the last arc), or else is the end of that class nearest the root
      (the trajectory touches the bound; a new arc starts at the touching point);
    - otherwise the boundary co-state touches both bounds in the limit, and the optimal trajectory
      takes the earlier contact: the trajectory of that side is kept through its first stretch on
      the bound (the pack full while the brakes take the rest, or empty while the genset carries
      the load), and a new arc starts where it leaves the bound.

    This is the taut-string construction of the one-dimensional state-constrained optimum
    carried over to a co-state that evolves: the co-state is continuous along each arc and jumps
    only at contacts. The result's ``touches`` are the steps where a new arc starts (a touching
    point, or the end of a stretch on a bound).

    Parameters
    ----------
    tol_soe : float
        Tolerance on the final SOE (fixed final SOE), against which the result is judged.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.pmp.shooting import TerminalCondition, costate_estimate
    >>> from hevoc.rollout import ArcModel
    >>> p = hevoc.load_problem("refuse_truck", cycle=hevoc.cycles.load("approach").head(60), mode="free")
    >>> r = ContactArcs(1e-10).solve(p, ArcModel(p, 201), costate_estimate(p), TerminalCondition(p))
    >>> r.status, r.zeta.shape, r.evaluations > 0
    ('converged', (61,), True)
    """

    diagnostics: dict = {"state_constraints": "contact arcs"}

    def __init__(self, tol_soe: float = 1e-10):
        self.tol_soe = tol_soe

    def solve(self, problem, model, lambda_estimate, terminal) -> ArcResult:
        """The trajectory of ``problem`` (see :class:`hevoc.pmp.arcs.ArcAlgorithm`)."""
        p = problem
        search = _ContactSearch(p, model, lambda_estimate, terminal)
        k0, z0, guess = 0, p.zeta_initial, lambda_estimate
        while k0 < p.n_steps:  # every arc advances by at least one step; the last one returns None
            nxt = search.arc(k0, z0, guess)
            if nxt is None:
                break
            k0, z0, guess = nxt
        zeta = search.zeta
        # every rollout is clamped to the SOE bounds; a trajectory outside them (a model that cannot
        # be kept inside, e.g. a demand only the storage can meet) is reported, not hidden
        inside = bool(np.all(np.isfinite(zeta)) and zeta.min() >= p.zeta_min - 1e-6 and zeta.max() <= p.zeta_max + 1e-6)
        status = "converged" if inside else "leaves_soe_bounds"
        if inside and terminal.missed(zeta[-1], self.tol_soe):
            status = "terminal_condition_not_met"
        return ArcResult(zeta, search.u, search.lam, search.touches, search.count, status)


class _ContactSearch:
    """The state of one contact-arc construction: the trajectory so far and the rollouts spent."""

    def __init__(self, problem, model, lambda_estimate, terminal):
        self.p, self.model, self.terminal = problem, model, terminal
        N = problem.n_steps
        self.zeta = np.empty(N + 1)
        self.lam = np.empty(N + 1)
        self.u = np.empty(N)
        self.zeta[0] = problem.zeta_initial
        self.scale = max(abs(lambda_estimate), 1e-9)
        self.tol = _CONTACT_TOL * self.scale
        self.touches = []
        self.count = 0

    def run(self, k0, z0, lams, stop):
        """Clamped rollouts from node ``k0`` to ``tf``: class (-1 upper first, 0 none, 1 lower
        first), zeta, u, lambda, first clamped step, steps taken."""
        lams = np.atleast_1d(np.asarray(lams, dtype=float))
        mdl = self.model
        zs, us, ls, _ = mdl.compiled_rollout(k0, self.p.n_steps, z0, np.column_stack([lams, np.ones(lams.size)]),
                                             clamp=True, stop_after=stop)
        self.count += lams.size
        return -mdl.last_side.copy(), zs, us, ls, mdl.last_first.copy(), mdl.last_stop.copy()

    def classes(self, k0, z0, lams):
        return self.run(k0, z0, lams, 1)[0]

    def bisect(self, l, r, test):
        """Shrink [l, r] (test False at l, True at r, monotone) to the switch, batched."""
        for _ in range(200):  # (a bracket of 1e300 shrinks to 1e-16 in 200 rounds of 9)
            if r - l <= max(self.tol, 16 * np.finfo(float).eps * max(abs(l), abs(r))):
                break
            cands = np.linspace(l, r, _CONTACT_POINTS + 2)[1:-1]
            t = test(cands)
            i = int(np.argmax(t)) if t.any() else cands.size
            l, r = (cands[i - 1] if i > 0 else l), (cands[i] if i < cands.size else r)
        return l, r

    def keep(self, k0, zs, us, ls, n):
        """Store ``n`` steps of a rollout from node ``k0``."""
        self.zeta[k0:k0 + n + 1] = zs[:n + 1]
        self.u[k0:k0 + n] = us[:n]
        self.lam[k0:k0 + n + 1] = ls[:n + 1]

    def advance(self, k0, zs, us, ls, n):
        """Keep ``n`` steps and start a new arc there (the co-state jumps): its node, SOE, co-state."""
        self.keep(k0, zs, us, ls, n)
        self.touches.append(k0 + n)
        return k0 + n, float(zs[n]), float(ls[n])

    def bracket(self, k0, z0, guess):
        """A co-state bracket around ``guess``, widened until its ends press on the upper (lo) and
        the lower (hi) bound first, or ``_EXPANSIONS`` doublings: lo, hi and their classes."""
        span = _CONTACT_SPAN * max(abs(guess), 1e-2 * self.scale)
        lo, hi = guess - span, guess + span
        c_lo, c_hi = self.classes(k0, z0, [lo, hi])
        for i in range(_EXPANSIONS):
            if c_lo == -1:
                break
            lo -= span * 2.0**i
            c_lo = self.classes(k0, z0, [lo])[0]
        for i in range(_EXPANSIONS):
            if c_hi == 1:
                break
            hi += span * 2.0**i
            c_hi = self.classes(k0, z0, [hi])[0]
        return lo, hi, c_lo, c_hi

    def arc(self, k0, z0, guess):
        """Build the arc from node ``k0``; the next arc's node, SOE and co-state guess, or None
        after the last arc."""
        lo, hi, c_lo, c_hi = self.bracket(k0, z0, guess)
        # the upper-first class ends at a, the lower-first class starts at b
        a_l, a_r = self.bisect(lo, hi, lambda c: self.classes(k0, z0, c) >= 0) if c_lo == -1 else (lo, lo)
        c_ar = self.classes(k0, z0, [a_r])[0]
        if c_ar == 0:
            return self.contact_free(k0, z0, a_r, hi, c_hi)
        if c_ar == 1 and c_lo == -1:
            # no contact-free co-state: the boundary one touches both bounds; take the earlier contact
            _, zu, uu, lu, fu, su = self.run(k0, z0, [a_l], 2)
            _, zl, ul, ll, fl, sl = self.run(k0, z0, [a_r], 2)
            if fl[0] < fu[0]:
                return self.advance(k0, zl[0], ul[0], ll[0], int(sl[0]))
            return self.advance(k0, zu[0], uu[0], lu[0], int(su[0]))
        # every co-state tried presses the same bound first (the storage alone cannot keep the
        # trajectory off it, e.g. a demand above the genset's limit): the one that presses last
        # (a_r: the most negative tried for the lower bound, the least negative for the upper)
        _, zs, us, ls, _, s1 = self.run(k0, z0, [a_r], 2)
        return self.advance(k0, zs[0], us[0], ls[0], int(s1[0]))

    def contact_free(self, k0, z0, a_r, hi, c_hi):
        """Some co-states from ``a_r`` on reach ``tf`` without a contact: the last arc if the
        terminal condition's root is among them, else the touch of the class's end nearest it."""
        residual = self.terminal
        b_l, _ = self.bisect(a_r, hi, lambda c: self.classes(k0, z0, c) >= 1) if c_hi == 1 else (hi, hi)
        _, za, ua, la, _, _ = self.run(k0, z0, [a_r], 0)
        _, zb, ub, lb, _, _ = self.run(k0, z0, [b_l], 0)
        ra = residual(za[0, -1], la[0, -1])
        rb = residual(zb[0, -1], lb[0, -1])
        if ra >= 0.0 or rb <= 0.0:
            # the terminal condition lies beyond the contact-free co-states: touch the bound
            zs, us, ls = (za, ua, la) if ra >= 0.0 else (zb, ub, lb)
            # the touching point; where the trajectory runs along the bound, the end of that run
            z_arc = zs[0, 1:] if ra >= 0.0 else -zs[0, 1:]
            j = int(np.argmax(z_arc))
            while j + 1 < z_arc.size and z_arc[j + 1] >= z_arc[j] - 1e-12:
                j += 1
            return self.advance(k0, zs[0], us[0], ls[0], j + 1)

        def right_of_root(c):
            cls, zs, _, ls, _, _ = self.run(k0, z0, c, 0)
            return ((cls == 0) & (residual(zs[:, -1], ls[:, -1]) >= 0.0)) | (cls == 1)

        l, r = self.bisect(a_r, b_l, right_of_root)
        _, zs, us, ls, _, _ = self.run(k0, z0, [0.5 * (l + r)], 0)
        self.keep(k0, zs[0], us[0], ls[0], self.p.n_steps - k0)
        return None
