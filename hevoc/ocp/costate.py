"""Co-state validation on a general model: every state's co-state from three estimates, and the
analytical checks of the theory, state by state.

:func:`ocp_costate_report` takes the collocation Solution (the multipliers) and optionally the
PMP (shooting) and DP (cost-to-go gradient) Solutions of the same :class:`~hevoc.ocp.OCP`, and
checks for each state ``x_i``:

1. ``lambda_i' = -dH/dx_i``: along the collocation solution, ``(lambda_{k+1} - lambda_k) / h``
   against ``-H_x`` at the step midpoint (a model in continuous time: the midpoint rule, second
   order in ``h``), or, for a model whose step *is* one explicit Euler step
   (``Model(step="euler")``, a discrete-time model such as the P2's), against
   ``-H_x(x_k, u_k, lambda_{k+1})``: the co-state equation of that step,
   ``lambda_k = lambda_{k+1} + h H_x(x_k, u_k, lambda_{k+1})``, exact. The midpoint rule is wrong
   there: a rate whose derivative in the state jumps (the P2's V_oc and resistances are linear
   between SOC breakpoints 0.1 apart, and a cs trajectory runs about the 0.6 one) has a different
   ``H_x`` at the midpoint than at the step's start, where the model's step evaluates it (on UDDS
   cs the midpoint rule measured 0.425 of ``max |H_x|``). On steps where no state bound, no
   state-dependent control bound and no state-dependent path constraint is active, nor on the
   steps next to one (there the multipliers of those constraints enter the co-state equation);
   the error is relative to the larger of ``max |H_x|`` and the co-state's range over the
   horizon.
2. ``lambda_i(tf) = dphi/dx_i``: transversality, for a free final state off its bounds at tf.
3. ``lambda_i = 0 throughout``: when ``x_i`` reaches neither the running cost nor a constraint
   (directly or through another state's rate), its final value is free and unpriced (a sink:
   ``OCP.sinks``) and its bounds are never active, the state cannot affect the cost and its
   co-state is zero at every node.
4. ``lambda_i constant when dH/dx_i = 0``: between the nodes where a bound of ``x_i`` is active,
   when no rate, cost or constraint depends on ``x_i`` (e.g. the SOE with a constant V_oc).
5. ``estimates agree``: PMP and DP within 2 % of collocation (relative to the largest
   ``|lambda_i|`` of collocation) at the nodes where every estimate is resolved and no bound is
   active within two steps (for DP, with a fixed final state, before the last 5 % of the horizon,
   where its cost-to-go is penalised around the target, as the one-state report).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..costate import CostateReport
from .solution import costate_column

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ocp_costate_report", "OcpCostateReport"]

#: relative tolerances of the checks
DYNAMICS_TOL = 0.01
TERMINAL_TOL = 1e-6
AGREEMENT_TOL = 0.02
#: how close (of a state's span) a state counts as on its bound
BOUND_TOL = 1e-6


@dataclasses.dataclass(repr=False)  # the short repr of CostateReport
class OcpCostateReport(CostateReport):
    """The co-state estimates of every state (``table``: ``lambda_<state>_<method>_<unit>``)
    and the checks (``checks``, one row per check and state)."""

    states: tuple = ()
    cost_unit: str = "g"
    #: state -> unit (for the axis labels)
    state_units: dict | None = None
    #: what "collocation" is in the checks, where it is not the method's own solution (the P2: the
    #: NLP on PMP's schedule)
    reference: str = ""

    def to_markdown(self) -> str:
        text = super().to_markdown()
        if not self.reference:
            return text
        title, rest = text.split("\n", 1)
        return f"{title}\n\nCollocation's co-state: {self.reference}.\n{rest}"

    def plot(self, ax=None):
        """Every state's estimates against time, one panel per state: a colour per method
        (:mod:`hevoc.style`), DP's unresolved nodes not drawn (the legend says how many)."""
        from .. import style

        n = len(self.states)
        if ax is None:
            import matplotlib.pyplot as plt

            fig, axes = plt.subplots(n, 1, sharex=True, figsize=(10.5, 3 * n), layout="constrained", squeeze=False)
            axes = axes[:, 0]
        else:
            axes = np.atleast_1d(ax)
        t = self.table["t_s"]
        units = self.state_units or {}
        shown = []
        for a, state in zip(axes, self.states):
            methods = [m for m in ("collocation", "pmp", "dp") if _col(state, m, self.cost_unit) in self.table]
            for layer, method in enumerate(methods):
                col = _col(state, method, self.cost_unit)
                resolved = self.table["dp_resolved"] if method == "dp" and "dp_resolved" in self.table else None
                y, n_bad = style.mask_unresolved(self.table[col], resolved)
                a.plot(t, y, label=style.unresolved_label(method, n_bad),
                       **style.line_style("costate", method, layer=layer, n_layers=len(methods)))
                if method not in shown:
                    shown.append(method)
            a.set_ylabel(f"lambda {state} ({self.cost_unit}/{units.get(state, 'unit')})")
            style.fit_constant(a)
            a.grid(True, alpha=0.3)
            style.legend(a)
        axes[-1].set_xlabel("time (s)")
        axes[0].set_title(f"Co-state estimates of {', '.join(shown)}: {self.problem}")
        return axes[0].figure


def _col(state: str, method: str, unit: str) -> str:
    return f"lambda_{method}_{unit}" if state == "zeta" else f"lambda_{state}_{method}_{unit}"


def _check(name, state, applicable, error, tol, detail):
    return {"check": f"{name} [{state}]", "applicable": bool(applicable),
            "passed": bool(applicable and error <= tol), "error": float(error) if applicable else float("nan"),
            "tolerance": float(tol), "detail": detail}


def _arrays(problem, sol):
    fn = problem.functions
    tab = sol.table
    X = tab[problem.state_names].to_numpy().T
    n = problem.n_steps
    U = tab[problem.model.control_names].to_numpy()[:-1].T.reshape(fn.nu, n)
    D = tab[problem.model.discrete_names].to_numpy()[:-1].T.reshape(fn.nd, n)
    Lam = np.vstack([tab[costate_column(s, problem.model.cost_unit)].to_numpy() for s in problem.state_names])
    return X, U, D, Lam


def _active_steps(problem, X, U, D, sol) -> np.ndarray:
    """Steps (n,) where a state bound, a state-dependent control bound or a state-dependent path
    constraint is active at either end."""
    fn = problem.functions
    n = problem.n_steps
    span = np.max(problem.x_hi, axis=1) - np.min(problem.x_lo, axis=1)
    tol = BOUND_TOL * np.where(np.isfinite(span) & (span > 0), span, 1.0)[:, None]
    on = np.any((X - problem.x_lo <= tol) | (problem.x_hi - X <= tol), axis=0)  # (n + 1,)
    active = on[:-1] | on[1:]
    if fn.state_dependent_controls:
        idx = fn.state_dependent_controls
        for Xe in (X[:, :-1], X[:, 1:]):
            lo, hi = fn.numpy("control_bounds")(Xe, D, problem.W)
            lo = np.broadcast_to(lo, (fn.nu, n))[idx]
            hi = np.broadcast_to(hi, (fn.nu, n))[idx]
            scale = np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
            active |= np.any((np.abs(U[idx] - lo) <= 1e-6 * scale) | (np.abs(hi - U[idx]) <= 1e-6 * scale), axis=0)
    if fn.path_depends_on_state:
        mu_cols = [f"mu_{p.name}" for p in problem.model.paths]
        if all(c in sol.table for c in mu_cols):
            mu = sol.table[mu_cols].to_numpy()[:-1].T
            active |= np.any(np.abs(mu) > 1e-9 * max(1.0, float(np.nanmax(np.abs(mu)))), axis=0)
        else:
            for Xe in (X[:, :-1], X[:, 1:]):
                g = fn.numpy("path")(Xe, U, D, problem.W)[0]
                near = np.zeros(n, dtype=bool)
                for i in range(g.shape[0]):
                    for b in (fn.path_lower[i], fn.path_upper[i]):
                        if np.isfinite(b):
                            near |= np.abs(g[i] - b) <= 1e-6 * max(1.0, abs(b))
                active |= near
    return active


def ocp_costate_report(problem, collocation, pmp=None, dp=None, *, reference: str = "") -> OcpCostateReport:
    """The co-state report of a general OCP (see the module docstring).

    Parameters
    ----------
    problem : OCP
    collocation : Solution
        The collocation solution (the reference estimate: the NLP multipliers).
    pmp, dp : Solution, optional
        PMP and DP solutions of the same problem.
    reference : str
        What ``collocation`` is, where it is not the comparison's own collocation (stated in the
        report).
    """
    import pandas as pd

    fn = problem.functions
    unit = problem.model.cost_unit
    names = problem.state_names
    X, U, D, Lam = _arrays(problem, collocation)
    n = problem.n_steps
    h = problem.h_s
    active = _active_steps(problem, X, U, D, collocation)
    # a node shared with a step whose constraint is active carries that constraint's multiplier:
    # the steps next to an active one are not checked either
    free = ~(active | np.r_[False, active[:-1]] | np.r_[active[1:], False])
    euler = problem.model.step == "euler"
    if euler:  # the co-state equation of the model's own step (module docstring, check 1)
        Hx = fn.numpy("hamiltonian")(X[:, :-1], U, D, problem.W, Lam[:, 1:])[1]
        rule = "the explicit Euler step's co-state equation, H_x at x_k with lambda_k+1"
    else:
        mid = 0.5 * (X[:, :-1] + X[:, 1:])
        lam_mid = 0.5 * (Lam[:, :-1] + Lam[:, 1:])
        Hx = fn.numpy("hamiltonian")(mid, U, D, problem.W, lam_mid)[1]
        rule = "midpoint rule"
    dlam = np.diff(Lam, axis=1) / h
    phi_x = np.asarray(problem.terminal(X[:, -1])[1]).ravel()
    table = pd.DataFrame({"t_s": problem.t_s})
    for i, s in enumerate(names):
        table[s] = X[i]
        table[_col(s, "collocation", unit)] = Lam[i]
    others = {}
    for method, sol in (("pmp", pmp), ("dp", dp)):
        if sol is not None:
            _, _, _, L = _arrays(problem, sol)
            others[method] = (L, sol.table["lambda_resolved"].to_numpy().astype(bool))
            for i, s in enumerate(names):
                table[_col(s, method, unit)] = L[i]
            if method == "dp":
                table["dp_resolved"] = others[method][1]
    checks = []
    span = np.max(problem.x_hi, axis=1) - np.min(problem.x_lo, axis=1)
    tol_state = BOUND_TOL * np.where(np.isfinite(span) & (span > 0), span, 1.0)
    on_bound = (X - problem.x_lo <= tol_state[:, None]) | (problem.x_hi - X <= tol_state[:, None])
    lam_ref = max(1e-300, float(np.max(np.abs(Lam))))
    for i, s in enumerate(names):
        rng = float(np.ptp(Lam[i]))
        tol_b = tol_state[i]
        on_b = on_bound[i]
        inert = problem.sinks[i] and not on_b.any()
        # each node's co-state is resolved to ~1e-7 of its magnitude (Ipopt's tolerance), so the
        # difference of two nodes over one step resolves no rate below ~1e-6 |lambda| / h
        duration = problem.t_s[-1] - problem.t_s[0]
        scale = max(float(np.max(np.abs(Hx[i][free]))) if free.any() else 0.0, rng / duration,
                    1e-6 * float(np.max(np.abs(Lam[i]))) / float(np.mean(h)), 1e-300)
        err = float(np.max(np.abs(dlam[i][free] + Hx[i][free]))) / scale if free.any() else np.nan
        checks.append(_check("lambda' = -dH/dx", s, free.any() and not inert, err, DYNAMICS_TOL,
                             f"max |dlambda/dt + dH/dx| over {scale:.3g} {unit}/s (max |dH/dx|, or range / "
                             f"duration), {rule}; {int(free.sum())} of {n} steps (no active bound)"))
        at_bound = X[i, -1] - problem.x_lo[i, -1] <= tol_b or problem.x_hi[i, -1] - X[i, -1] <= tol_b
        term_ok = problem.final_kind[s] == "free" and not at_bound
        terr = abs(Lam[i, -1] - phi_x[i]) / max(1.0, float(np.max(np.abs(Lam[i]))))
        checks.append(_check("lambda(tf) = dphi/dx", s, term_ok, terr, TERMINAL_TOL,
                             f"lambda(tf) = {Lam[i, -1]:.6g}, dphi/dx = {phi_x[i]:.6g} {unit}"))
        ierr = float(np.max(np.abs(Lam[i]))) / lam_ref if inert else np.nan
        checks.append(_check("lambda = 0 throughout (the state cannot affect the cost)", s, inert, ierr,
                             TERMINAL_TOL, f"max |lambda| relative to the largest co-state ({lam_ref:.4g} {unit}); it "
                             "reaches neither cost nor constraint, free final value, no active bound"))
        const = not inert and not (fn.rates_depend_on_state[i] or fn.constraints_depend_on_state[i])
        # arcs: the runs of nodes at least one node away from a contact with a bound of x_i (the
        # co-state jumps at a contact; the node values next to it mix both sides)
        touch = on_b | np.r_[on_b[1:], False] | np.r_[False, on_b[:-1]]
        arcs = [a for a in np.split(np.arange(n + 1), np.flatnonzero(np.diff(touch.astype(int)) != 0) + 1)
                if not touch[a[0]] and a.size > 1]
        spread = max((np.ptp(Lam[i][a]) for a in arcs), default=0.0) / max(1.0, float(np.max(np.abs(Lam[i]))))
        checks.append(_check("lambda constant when dH/dx = 0", s, const and bool(arcs), spread, 1e-6,
                             f"{len(arcs)} arc(s) between bound contacts; relative spread within an arc"))
        near = np.zeros(n + 1, dtype=bool)
        idx = np.flatnonzero(np.r_[active, active[-1]] | np.r_[active[0], active])
        for k in idx:
            near[max(0, k - 2):k + 3] = True
        big = max(float(np.max(np.abs(Lam[i]))), 1e-12)
        # DP's cost-to-go is penalised in the last steps before a fixed final state (the landing
        # band): as the one-state report, its co-state is compared before the last 5 % only
        tail = np.zeros(n + 1, dtype=bool)
        if problem.fixed_final.any():
            tail[int(np.floor(0.95 * n)):] = True
        for method, (L, resolved) in others.items():
            ok = resolved & ~near & ~(tail if method == "dp" else False)
            e = float(np.max(np.abs(L[i][ok] - Lam[i][ok]))) / big if ok.any() else np.nan
            checks.append(_check(f"{method} agrees with collocation", s, ok.any(), e, AGREEMENT_TOL,
                                 f"max |lambda_{method} - lambda_collocation| over max |lambda| = {big:.4g} "
                                 f"{unit}, {int(ok.sum())} nodes (resolved, no active bound within 2 steps)"))
    return OcpCostateReport(table=table, checks=pd.DataFrame(checks), problem=problem.name,
                            states=tuple(names), cost_unit=unit,
                            state_units={s.name: s.unit for s in problem.model.states}, reference=reference)
