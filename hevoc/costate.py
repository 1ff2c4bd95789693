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

import casadi as ca
import numpy as np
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
        """The three estimates against time (the co-state figure of the comparison)."""
        import matplotlib.pyplot as plt

        if ax is None:
            fig, ax = plt.subplots(figsize=(9, 4), constrained_layout=True)
        t = self.table["t_s"]
        for col, style in (("lambda_collocation_g", "-"), ("lambda_pmp_g", "--"), ("lambda_dp_g", ":")):
            if col in self.table:
                y = self.table[col].where(self.table["dp_resolved"]) if col == "lambda_dp_g" else self.table[col]
                ax.plot(t, y, style, label=col.replace("lambda_", "").replace("_g", ""))
        ax.set_xlabel("time (s)")
        ax.set_ylabel("co-state lambda (g)")
        ax.set_title(f"Co-state estimates, {self.problem}")
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(True, alpha=0.3)
        ax.legend()
        return ax.figure

    def save(self, folder) -> dict:
        folder = pathlib.Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        paths = {
            "costate_table": folder / "costate_table.csv",
            "costate_checks": folder / "costate_checks.csv",
            "costate_report": folder / "costate_report.md",
        }
        self.table.to_csv(paths["costate_table"], index=False, float_format="%.10g")
        self.checks.to_csv(paths["costate_checks"], index=False)
        paths["costate_report"].write_text(self.to_markdown())
        return paths


def _check(name, applicable, error, tol, detail):
    return {"check": name, "applicable": bool(applicable), "passed": bool(applicable and error <= tol),
            "error": float(error) if applicable else float("nan"), "tolerance": float(tol), "detail": detail}


def _jumps(lam, threshold):
    return np.flatnonzero(np.abs(np.diff(lam)) > threshold)


def costate_report(problem, collocation=None, pmp=None, dp=None) -> CostateReport:
    """Compare the co-state estimates of collocation, PMP and DP on ``problem`` and check the theory.

    Solutions not given are computed (collocation trapezoidal, PMP, DP at their defaults).
    """
    from .ecms import _Causal
    from .pmp import _Model
    from .solve import solve

    p = problem
    col = collocation if collocation is not None else solve(p)
    pm = pmp if pmp is not None else solve(p, method="pmp")
    if dp is None:
        # the general (SOE-dependent) DP path evaluates every grid state: use a lighter grid there
        dp_grid = {} if _Model.is_separable(p) else {"grid_soe": 201, "grid_control": 61}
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
    jumps = _jumps(lam, 1e-2 * scale)  # jumps of 1 % of lambda or more; smooth variation is check 2
    checks = []

    # 1. constant co-state
    constant = _Model.costate_is_constant(p)
    arcs = np.split(lam, jumps + 1)
    spread = max(float(np.ptp(a) / max(1e-12, np.max(np.abs(a)))) for a in arcs if a.size)
    checks.append(_check("lambda constant when d eps/d zeta = 0", constant, spread, 1e-6,
                         f"{len(arcs)} arc(s) between bound contacts; relative spread within an arc"))

    # 2. lambda' = -dH/dzeta along the collocation solution (midpoint rule, away from jumps)
    hx = p.numpy("hamiltonian_x")
    zm = 0.5 * (z[:-1] + z[1:])
    lm = 0.5 * (lam[:-1] + lam[1:]) / grams
    dHdz = hx(zm, u, bus, 0.5 * (t[:-1] + t[1:]), p.exogenous(), lm)[0] * grams
    resid = (lam[1:] - lam[:-1]) / p.h_s + dHdz
    keep = np.ones(N, dtype=bool)
    keep[jumps] = False
    for j in jumps:
        keep[max(0, j - 1):j + 2] = False
    # scale: the larger of |dH/dzeta| and the rate that would move lambda by its own size over the trip
    ref = max(float(np.max(np.abs(dHdz[keep]))) if keep.any() else 0.0, scale / p.cycle.duration_s)
    err2 = float(np.max(np.abs(resid[keep])) / ref) if keep.any() else 0.0
    checks.append(_check("lambda' = -dH/dzeta along the collocation solution", True, err2, 1e-2,
                         f"max |dlambda/dt + dH/dzeta| over {ref:.3g} g/s (max |dH/dzeta|, or |lambda| / duration), midpoint rule"))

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
    pmp_touch = list(pm.scalars.get("touch_steps", []))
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

    # 5. dH/dP = 0 at interior controls
    hu = p.numpy("hamiltonian_u")
    Hp, _ = hu(z[:-1], u, bus, t[:-1], p.exogenous(), lam[:-1] / grams)
    Lp, _ = hu(z[:-1], u, bus, t[:-1], p.exogenous(), np.zeros(N))
    interior = (u > p.P_lo_W + 1.0) & (u < p.P_hi_nobrake_W - 1.0)
    interior[jumps] = False
    err5 = float(np.max(np.abs(Hp[interior]) / np.maximum(np.abs(Lp[interior]), 1e-30))) if interior.any() else 0.0
    checks.append(_check("dH/dP = 0 at interior controls", interior.any(), err5, 1e-5,
                         f"{int(interior.sum())} interior steps; |dH/dP| relative to |dL/dP|"))

    # 6. i-ECMS with s(t) = -lambda eps Q / E from the collocation co-state
    eng = _Causal(p, 201)
    lam_steps = lam[:-1] / grams
    zeta_e, u_e, _ = eng.run(lambda k, zz, U, d: lam_steps[k] * d, 1)
    sim = p.simulate(u_e[0])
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
    cells = 10 * (p.zeta_max - p.zeta_min) / (dpp.scalars.get("grid_soe", 601) - 1)
    k = np.arange(N + 1)
    away = (z > p.zeta_min + 1e-6) & (z < p.zeta_max - 1e-6)
    near_jump = np.zeros(N + 1, dtype=bool)
    for j in jumps:
        near_jump[max(0, j - 1):j + 3] = True
    m_pmp = away & ~near_jump
    m_dp = (dpp.table["lambda_resolved"].to_numpy() & (np.minimum(z, zd) > p.zeta_min + cells)
            & (np.maximum(z, zd) < p.zeta_max - cells) & ~near_jump)
    if p.formulation.final_soe == "fixed":
        m_dp &= k < 0.95 * N
    e_pmp = float(np.max(np.abs(lp[m_pmp] - lam[m_pmp]) / np.abs(lam[m_pmp]))) if m_pmp.any() else 0.0
    e_dp = float(np.max(np.abs(ld[m_dp] - lam[m_dp]) / np.abs(lam[m_dp]))) if m_dp.any() else 0.0
    checks.append(_check("PMP co-state within 2 % of collocation (no bound active)", m_pmp.any(), e_pmp, 0.02,
                         f"{int(m_pmp.sum())} nodes compared"))
    checks.append(_check("DP co-state within 2 % of collocation (no bound active)", m_dp.any(), e_dp, 0.02,
                         f"{int(m_dp.sum())} nodes compared (DP grid {dpp.scalars.get('grid_soe')})"))

    table = pd.DataFrame({
        "t_s": t, "zeta": z, "lambda_collocation_g": lam, "lambda_pmp_g": lp, "lambda_dp_g": ld,
        "dp_resolved": dpp.table["lambda_resolved"].to_numpy(),
        "s_iecms": np.concatenate([s_t, [np.nan]]),
        "dH_dP": np.concatenate([Hp * grams, [np.nan]]),
    })
    return CostateReport(table=table, checks=pd.DataFrame(checks), problem=p.name)
