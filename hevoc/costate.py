"""Co-state validation: three independent estimates and the analytical properties of lambda.

:func:`costate_report` puts the co-state of the collocation multipliers, of Pontryagin
shooting and of the dynamic-programming cost-to-go on one table, and runs the checks of
the theory (seed 4.8), each reported with its measured error and tolerance:

1. ``lambda constant when d eps/d zeta = 0``: between the bound contacts the collocation
   co-state is constant when nothing in H depends on zeta.
2. ``lambda' = -dH/dzeta``: the co-state dynamics (4.76) along the collocation solution,
   ``(lambda_{k+1} - lambda_k) / h = -dH/dzeta`` at the step midpoint, away from jumps.
3. ``lambda(tf) = dphi/dzeta``: the transversality condition (4.78) with a terminal cost.
4. ``jump at an active SOE bound``: every jump sits on a bound, with the sign the bound
   dictates (up at zeta_min, down at zeta_max), where PMP touches the bound too.
5. ``dH/dP = 0 at interior controls``: stationarity of the Hamiltonian in the control.
6. ``i-ECMS factor s(t) = -lambda eps Q_lhv / E``: ECMS driven by the equivalence factor
   (4.84) of the collocation co-state reproduces the collocation optimum.
7. ``estimates agree``: PMP and DP within 2 % of collocation where no bound is active
   (for DP: its co-state resolved, ten grid cells from the bounds, and, before a fixed
   final SOE, not in the last 5 % of the horizon).
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from . import _atomic
from .problem import row
from .rollout import CausalRollout, linear_price

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["costate_report", "CostateReport"]


@dataclasses.dataclass
class CostateReport:
    """The three co-state estimates (``table``) and the checks (``checks``)."""

    table: pd.DataFrame
    checks: pd.DataFrame
    problem: str

    @property
    def passed(self) -> bool:
        """True if every applicable check passed."""
        app = self.checks[self.checks["applicable"]]
        return bool(app["passed"].all())

    def to_markdown(self) -> str:
        lines = [f"# Co-state report: {self.problem}", "",
                 "| check | result | measured error | tolerance | detail |", "|---|---|---|---|---|"]
        for _, r in self.checks.iterrows():
            res = "n/a" if not r["applicable"] else ("pass" if r["passed"] else "FAIL")
            err = "" if not np.isfinite(r["error"]) else f"{r['error']:.3g}"
            lines.append(f"| {r['check']} | {res} | {err} | {r['tolerance']:.3g} | {r['detail']} |")
        return "\n".join(lines) + "\n"

    def plot(self, ax=None):
        """The three estimates against time (the co-state figure of the comparison): a colour
        per method (:mod:`hevoc.style`), DP's unresolved nodes not drawn (the legend says how
        many)."""
        from . import style

        if ax is None:
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots(figsize=(10.5, 4), layout="constrained")
        t = self.table["t_s"]
        methods = [m for m in ("collocation", "pmp", "dp") if f"lambda_{m}_g" in self.table]
        for layer, method in enumerate(methods):
            col = f"lambda_{method}_g"
            resolved = self.table["dp_resolved"] if method == "dp" and "dp_resolved" in self.table else None
            y, n_bad = style.mask_unresolved(self.table[col], resolved)
            ax.plot(t, y, label=style.unresolved_label(method, n_bad),
                    **style.line_style("costate", method, layer=layer, n_layers=len(methods)))
        ax.set_xlabel("time (s)")
        ax.set_ylabel("co-state lambda (g per unit SOE)")
        ax.set_title(f"Co-state estimates of {', '.join(methods)}: {self.problem}")
        style.fit_constant(ax)
        ax.grid(True, alpha=0.3)
        style.legend(ax)
        return ax.figure

    def __repr__(self) -> str:
        from ._display import report_repr

        return report_repr(self)

    def _repr_html_(self) -> str:
        from ._display import report_html

        return report_html(self)

    def save(self, folder) -> dict:
        folder = pathlib.Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        paths = {
            "costate_table": folder / "costate_table.csv",
            "costate_checks": folder / "costate_checks.csv",
            "costate_report": folder / "costate_report.md",
        }
        with _atomic.write_file(paths["costate_table"], "w", newline="") as fh:
            self.table.to_csv(fh, index=False, float_format="%.10g")
        with _atomic.write_file(paths["costate_checks"], "w", newline="") as fh:
            self.checks.to_csv(fh, index=False)
        _atomic.write_text(paths["costate_report"], self.to_markdown())
        return paths


def _check(name, applicable, error, tol, detail):
    return {"check": name, "applicable": bool(applicable), "passed": bool(applicable and error <= tol),
            "error": float(error) if applicable else float("nan"), "tolerance": float(tol), "detail": detail}


def _jumps(lam, threshold):
    return np.flatnonzero(np.abs(np.diff(lam)) > threshold)


def costate_report(problem, collocation=None, pmp=None, dp=None) -> CostateReport:
    """Compare the co-state estimates of collocation, PMP and DP on ``problem`` and check the theory.

    Solutions not given are computed (collocation trapezoidal, PMP, DP at their defaults). On a
    general :class:`hevoc.ocp.OCP` this is :func:`hevoc.ocp.costate.ocp_costate_report` (every
    state's co-state; the solutions not given are computed by the methods the OCP has).
    """
    import pandas as pd

    from .ocp import OCP

    if isinstance(problem, OCP):
        from .ocp.costate import ocp_costate_report
        from .solve import ocp_methods, solve

        have = ocp_methods()
        col = collocation if collocation is not None else solve(problem)
        pm = pmp if pmp is not None or "pmp" not in have else solve(problem, method="pmp")
        dpp = dp if dp is not None or "dp" not in have else solve(problem, method="dp")
        return ocp_costate_report(problem, col, pm, dpp)
    from .solve import solve

    p = problem
    col = collocation if collocation is not None else solve(p)
    pm = pmp if pmp is not None else solve(p, method="pmp")
    if dp is None:
        # the general (SOE-dependent) DP path evaluates every grid state: use a lighter grid there
        dp_grid = {} if p.structure.separable else {"grid_soe": 201, "grid_control": 61}
        dp = solve(p, method="dp", **dp_grid)
    dpp = dp
    tab = col.table
    N = p.n_steps
    t = tab["t_s"].to_numpy()
    z = tab["zeta"].to_numpy()
    lam = tab["lambda_g"].to_numpy()
    u = tab["P_ress_W"].to_numpy()[:-1]
    bus = (tab["P_req_W"] + tab["P_brake_W"]).to_numpy()[:-1]
    grams = p.formulation.grams_per_unit(p)
    scale = max(1.0, float(np.max(np.abs(lam))))
    # steps where a constraint that depends on the SOE is active: the state on a bound, or the
    # control on a storage limit P_min(zeta) / P_max(zeta) (a mixed constraint, whose multiplier
    # mu adds mu dg/dzeta to the co-state's rate: lambda moves fast there without a bound contact)
    at_bound = np.zeros(N, dtype=bool)
    for b_ in (p.zeta_min, p.zeta_max):
        at_bound |= (np.abs(z[:-1] - b_) <= 1e-6) | (np.abs(z[1:] - b_) <= 1e-6)
    at_limit = np.zeros(N, dtype=bool)
    if p.soe_dependent_bounds:
        pb = p.numpy("power_bounds")
        tol_u = 1e-6 * max(1.0, float(np.max(np.abs(p.P_hi_W))))
        for zz in (z[:-1], z[1:]):
            lo_, hi_ = (np.broadcast_to(v, zz.shape) for v in pb(zz))
            at_limit |= (np.abs(u - lo_) <= tol_u) | (np.abs(u - hi_) <= tol_u)
    mixed = at_limit & ~at_bound
    jumps_all = _jumps(lam, 1e-2 * scale)  # changes of 1 % of lambda or more in a step
    # a jump belongs to a bound contact; a fast change on a mixed-constraint step is not a jump
    jumps = np.array([j for j in jumps_all if not mixed[j]], dtype=int)
    checks = []

    # 1. constant co-state
    constant = p.structure.costate_constant
    # arcs between the bound contacts (a contact may move lambda by less than the 1 % that makes
    # it a detected jump: it is still the end of an arc)
    arcs = np.split(lam, np.union1d(jumps, np.flatnonzero(at_bound)).astype(int) + 1)
    spread = max(float(np.ptp(a) / max(1e-12, np.max(np.abs(a)))) for a in arcs if a.size)
    checks.append(_check("lambda constant when d eps/d zeta = 0", constant, spread, 1e-6,
                         f"{len(arcs)} arc(s) between bound contacts; relative spread within an arc"))

    # 2. lambda' = -dH/dzeta along the collocation solution (midpoint rule, away from jumps)
    hx = p.numpy("hamiltonian_x")
    zm = 0.5 * (z[:-1] + z[1:])
    lm = 0.5 * (lam[:-1] + lam[1:]) / grams
    dHdz = hx(zm, u, bus, 0.5 * (t[:-1] + t[1:]), p.exogenous(), lm)[0] * grams
    resid = (lam[1:] - lam[:-1]) / p.h_s + dHdz
    keep = ~(at_limit | at_bound)
    keep[jumps] = False
    for j in jumps:
        keep[max(0, j - 1):j + 2] = False
    # scale: the larger of |dH/dzeta| and the rate that would move lambda by its own size over the trip
    ref = max(float(np.max(np.abs(dHdz[keep]))) if keep.any() else 0.0, scale / p.cycle.duration_s)
    err2 = float(np.max(np.abs(resid[keep])) / ref) if keep.any() else 0.0
    checks.append(_check("lambda' = -dH/dzeta along the collocation solution", keep.any(), err2, 1e-2,
                         f"max |dlambda/dt + dH/dzeta| over {ref:.3g} g/s (max |dH/dzeta|, or |lambda| / duration), "
                         f"midpoint rule; {int(keep.sum())} steps, excluding {int((at_limit | at_bound).sum())} with an "
                         "SOE bound or a storage power limit active"))

    # 3. transversality
    free = p.formulation.final_soe == "free"
    zf = ca.SX.sym("zf")
    dphi = float(ca.Function("d", [zf], [ca.gradient(p.functions()["terminal"](zf), zf)])(z[-1])) * grams
    on_bound = z[-1] <= p.zeta_min + 1e-7 or z[-1] >= p.zeta_max - 1e-7
    err3 = abs(lam[-1] - dphi) / max(1.0, abs(dphi))
    checks.append(_check("lambda(tf) = dphi/dzeta (4.78)", free and not on_bound, err3, 1e-3,
                         f"lambda(tf) = {lam[-1]:.4f} g, dphi/dzeta = {dphi:.4f} g"))

    # 4. jumps at active bounds
    ok, details = True, []
    for j in jumps:
        zj = z[j + 1] if abs(z[j + 1] - p.zeta_min) < abs(z[j] - p.zeta_min) else z[j]
        lower = min(abs(z[j] - p.zeta_min), abs(z[j + 1] - p.zeta_min)) <= 1e-6
        upper = min(abs(z[j] - p.zeta_max), abs(z[j + 1] - p.zeta_max)) <= 1e-6
        sign_ok = (lower and lam[j + 1] > lam[j]) or (upper and lam[j + 1] < lam[j])
        ok &= bool(sign_ok)
        details.append(f"t={t[j + 1]:g} s zeta={zj:.4f} {lam[j]:.1f}->{lam[j + 1]:.1f} g")
    pmp_touch = list(pm.diagnostics.get("touch_steps", []))
    lp_ = pm.table["lambda_g"].to_numpy()
    # PMP's own large jumps must each have a collocation jump within a step, and vice versa
    pmp_big = [k for k in pmp_touch if 0 < k <= N and abs(lp_[k] - lp_[k - 1]) > 1e-2 * scale]
    miss_col = [int(j) for j in jumps if not any(abs(int(j) + 1 - k) <= 1 for k in pmp_touch)]
    miss_pmp = [k for k in pmp_big if not any(abs(int(j) + 1 - k) <= 1 for j in jumps)]
    err4 = 0.0 if ok and not miss_col and not miss_pmp else 1.0 + len(miss_col) + len(miss_pmp)
    checks.append(_check("jump at an active SOE bound (sign and location)", jumps.size > 0 or bool(pmp_big), err4, 0.5,
                         "; ".join(details) + (f"; PMP touches at steps {pmp_touch}" if pmp_touch else "")
                         + (f"; unmatched collocation jumps {miss_col}" if miss_col else "")
                         + (f"; unmatched PMP jumps {miss_pmp}" if miss_pmp else "")))

    # 5. dH/dP = 0 at interior controls: the Hamiltonian of each step's arc (the same RK4 arc DP and
    # the re-evaluation use), d/du [c_k(u) + lambda_mid d_k(u)], relative to |dc_k/du|. With rates
    # that do not depend on zeta the arc is exact and so is the condition (tolerance 1e-5, the
    # solver's); otherwise the transcription's quadrature differs from the arc by O(h^2) (1e-3)
    hu = p.numpy("hamiltonian_u")
    Hp, _ = hu(z[:-1], u, bus, t[:-1], p.exogenous(), lam[:-1] / grams)
    inc = p.functions()["rk4_increment"]
    zs_, ps_ = ca.SX.sym("z"), ca.SX.sym("p")
    args = [zs_, ps_] + [ca.SX.sym(f"a{i}", inc.size_in(i)) for i in range(2, inc.n_in())]
    d_, c_, _ = inc(*args)
    grad = ca.Function("arc_du", args, [ca.gradient(d_, ps_), ca.gradient(c_, ps_)]).map(N)
    du, cu = (np.asarray(v).ravel() for v in grad(row(z[:-1]), row(u), row(bus), row(t[:-1]), row(p.h_s),
                                                    p.exogenous()))
    # the co-state that multiplies the step's increment: at the step's end for the one-step RK4
    # transcription (its discrete adjoint), at the step's midpoint for the others
    if col.diagnostics.get("transcription") == "rk4":
        lam_mid = lam[1:] / grams
    else:
        lam_mid = 0.5 * (lam[:-1] + lam[1:]) / grams
    Ha = cu + lam_mid * du
    interior = (u > p.P_lo_W + 1.0) & (u < p.P_hi_nobrake_W - 1.0) & ~at_limit & ~at_bound
    interior[jumps] = False
    err5 = float(np.max(np.abs(Ha[interior]) / np.maximum(np.abs(cu[interior]), 1e-30))) if interior.any() else 0.0
    # (rk4 transcription or SOE-independent rates: exact, the solver tolerance; otherwise O(h^2))
    tol5 = 1e-5 if (p.structure.costate_constant or col.diagnostics.get("transcription") == "rk4") else 5e-3
    checks.append(_check("dH/dP = 0 at interior controls", interior.any(), err5, tol5,
                         f"{int(interior.sum())} interior steps; |dH_k/dP| of the step's arc relative to |dc_k/dP|"))

    # 6. i-ECMS with s(t) = -lambda eps Q / E from the collocation co-state
    eng = CausalRollout(p, 201)
    # the co-state of each step as check 5 takes it (the step's end for the rk4 transcription)
    lam_steps = (lam[1:] if col.diagnostics.get("transcription") == "rk4" else lam[:-1]) / grams
    zeta_e, u_e, _ = eng.run(linear_price(lambda k, zz: lam_steps[k]), 1)
    sim = p.simulate(u_e[0], p.brake_W(u_e[0]))
    cost_e = (float(np.sum(sim.cost)) + float(p.functions()["terminal"](sim.zeta[-1]))) * grams
    err6 = abs(cost_e - col.cost_g) / max(1.0, abs(col.cost_g))
    eps = tab["eps"].to_numpy()[:-1]
    s_t = -lam[:-1] * eps * (p.model.fuel_lhv_Jpkg / 1000.0) / p.model.energy_J
    checks.append(_check("i-ECMS factor s(t) = -lambda eps Q_lhv / E (4.84)", True, err6, 1e-3,
                         f"ECMS with s(t) in [{np.min(s_t):.3f}, {np.max(s_t):.3f}] costs {cost_e:.3f} g vs {col.cost_g:.3f} g"))

    # 7. the three estimates agree where no bound is active
    lp = pm.table["lambda_g"].to_numpy()
    ld = dpp.table["lambda_g"].to_numpy()
    zd = dpp.table["zeta"].to_numpy()
    cells = 10 * (p.zeta_max - p.zeta_min) / (dpp.diagnostics.get("grid_soe", 601) - 1)
    k = np.arange(N + 1)
    away = (z > p.zeta_min + 1e-6) & (z < p.zeta_max - 1e-6)
    active = np.concatenate([at_limit | at_bound, [False]])
    away &= ~active & ~np.concatenate([[False], at_limit | at_bound])
    near_jump = np.zeros(N + 1, dtype=bool)
    for j in jumps:
        near_jump[max(0, j - 1):j + 3] = True
    m_pmp = away & ~near_jump
    m_dp = (dpp.table["lambda_resolved"].to_numpy() & (np.minimum(z, zd) > p.zeta_min + cells)
            & (np.maximum(z, zd) < p.zeta_max - cells) & ~near_jump)
    if p.formulation.final_soe == "fixed":
        m_dp &= k < 0.95 * N
    m_dp &= ~active
    # relative to |lambda|, floored at 5 % of its largest value (lambda passes near zero before a
    # forced fill of a small storage, where a relative error means nothing)
    den = np.maximum(np.abs(lam), 0.05 * scale)
    e_pmp = float(np.max(np.abs(lp[m_pmp] - lam[m_pmp]) / den[m_pmp])) if m_pmp.any() else 0.0
    e_dp = float(np.max(np.abs(ld[m_dp] - lam[m_dp]) / den[m_dp])) if m_dp.any() else 0.0
    checks.append(_check("PMP co-state within 2 % of collocation (no bound active)", m_pmp.any(), e_pmp, 0.02,
                         f"{int(m_pmp.sum())} nodes compared"))
    checks.append(_check("DP co-state within 2 % of collocation (no bound active)", m_dp.any(), e_dp, 0.02,
                         f"{int(m_dp.sum())} nodes compared (DP grid {dpp.diagnostics.get('grid_soe')})"))

    table = pd.DataFrame({
        "t_s": t, "zeta": z, "lambda_collocation_g": lam, "lambda_pmp_g": lp, "lambda_dp_g": ld,
        "dp_resolved": dpp.table["lambda_resolved"].to_numpy(),
        "s_iecms": np.concatenate([s_t, [np.nan]]),
        "dH_dP": np.concatenate([Hp * grams, [np.nan]]),
    })
    return CostateReport(table=table, checks=pd.DataFrame(checks), problem=p.name)
