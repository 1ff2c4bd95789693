"""An independent plain-numpy evaluation of the P2 model and of DynaProg's algorithm.

Written from ``../shared/p2/MODEL.md`` and ``data.json`` only, with no hevoc code (no CasADi, no
hevoc lookups): MATLAB ``griddedInterpolant`` semantics by explicit cell search, every equation
in the order MODEL.md states it. It serves as the brute-force check of hevoc's model
(``hevoc.ocp.parallel``) and of its DP figure:

- :func:`stage` evaluates one stage for arrays of (SOC, gear, split) at a speed and acceleration
  (MODEL.md sections 2-9): fuel g/s, next SOC, infeasibility;
- :func:`rollout` re-evaluates a control trajectory from an initial SOC;
- :func:`dynaprog` is DynaProg's own recursion on the data's grids (section 10): backward
  pass with the rift terminal penalty, infeasible cost 1e6 *replacing* the sum, linear
  interpolation of the cost-to-go, forward value-based pass at the actual SOC, ties to the first
  control in column-major order over (gear, split).

Usage: ``python tools/p2_reference.py [path/to/data.json]`` prints DynaProg's optimum on UDDS.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np

EPS = 2.0 ** -52
MY_INF = 1e6
DEFAULT_DATA = pathlib.Path(__file__).resolve().parent.parent / "hevoc" / "data" / "p2" / "data.json"


def load(path=None) -> dict:
    return json.loads(pathlib.Path(path or DEFAULT_DATA).read_text())


def _cell(bp, x):
    """Cell index (end cells beyond the ends) and local coordinate, MATLAB style."""
    bp = np.asarray(bp, dtype=float)
    i = np.clip(np.searchsorted(bp, x, side="right") - 1, 0, bp.size - 2)
    t = (x - bp[i]) / (bp[i + 1] - bp[i])
    return i, t


def interp1(bp, v, x):
    """Linear interpolation, linear extrapolation."""
    v = np.asarray(v, dtype=float)
    i, t = _cell(bp, np.asarray(x, dtype=float))
    return (1 - t) * v[i] + t * v[i + 1]


def interp2(bx, by, V, x, y, clamp=False):
    """Bilinear interpolation, linear extrapolation (``clamp``: nearest extrapolation)."""
    V = np.asarray(V, dtype=float)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if clamp:
        x = np.clip(x, bx[0], bx[-1])
        y = np.clip(y, by[0], by[-1])
    i, tx = _cell(bx, x)
    j, ty = _cell(by, y)
    return ((1 - tx) * ((1 - ty) * V[i, j] + ty * V[i, j + 1])
            + tx * ((1 - ty) * V[i + 1, j] + ty * V[i + 1, j + 1]))


class P2:
    """The model of MODEL.md on the data ``d`` (a parsed data.json)."""

    def __init__(self, d: dict):
        self.d = d
        veh = d["vehicle"]
        self.m, self.g = veh["mass_kg"], veh["gravity_mps2"]
        self.c0, self.c1, self.Ca = veh["first_rrc"], veh["second_rrc_s_per_m"], veh["aero_coeff_N_per_mps2"]
        self.rw, self.T_axle = veh["wheel_radius_m"], veh["axle_loss_Nm"]
        fd = d["final_drive"]
        self.i_fd, self.L_fd = fd["ratio"], fd["loss_Nm"]
        gb = d["gearbox"]
        self.ratios = np.array(gb["ratios_including_final_drive"])
        self.J_gb = gb["inertia_kg_m2"]
        em_ = gb["efficiency_map"]
        self.gb_w, self.gb_T = np.array(em_["speed_axis_rad_s"]), np.array(em_["torque_axis_Nm"])
        self.gb_eta = np.array(em_["values"])  # (26, 50, 5)
        e = d["engine"]
        self.e_w, self.e_T = np.array(e["speed_breakpoints_rad_s"]), np.array(e["torque_breakpoints_Nm"])
        self.e_fuel = np.array(e["fuel_map_g_per_s"])
        self.e_tmax = np.array(e["max_torque_Nm"])
        self.J_eng = e["inertia_kg_m2"]
        self.e_wlo, self.e_whi = e["speed_feasible_range_when_fueled_rad_s"]
        self.rho = d["torque_coupler"]["ratio_em_to_shaft"]
        m = d["electric_machine"]
        self.m_w, self.m_T = np.array(m["speed_breakpoints_rad_s"]), np.array(m["torque_breakpoints_Nm"])
        self.m_eff = np.array(m["efficiency_map"])
        self.m_tmax, self.m_tmin = np.array(m["max_torque_Nm"]), np.array(m["min_torque_Nm"])
        self.J_em = m["inertia_kg_m2"]
        pe = d["power_electronics"]
        self.eta_inv, self.P_acc = pe["inverter_efficiency"], pe["accessory_load_W"]
        b = d["battery"]
        self.soc_bp = np.array(b["soc_breakpoints"])
        self.ocv, self.Rdis, self.Rchg = (np.array(b[k]) for k in ("ocv_V_pack", "R_discharge_ohm_pack",
                                                                      "R_charge_ohm_pack"))
        self.Imin_tab, self.Pmax_tab = np.array(b["min_current_A"]), np.array(b["max_discharge_power_W"])
        self.Q_Ah, self.eta_c = b["capacity_Ah"], b["coulombic_efficiency"]

    def drive(self, gear, u2, v, a):
        """Sections 2-8 up to the battery power: the SOC-independent part. ``gear`` 1-based."""
        gear = np.asarray(gear)
        u2 = np.asarray(u2, dtype=float)
        w_wh = v / self.rw
        alpha_wh = a / self.rw
        moving = float(w_wh != 0)
        F = moving * (self.m * self.g * (self.c0 + self.c1 * v) + self.Ca * v ** 2 + self.m * a)
        T_wh = F * self.rw + self.T_axle * moving
        w_fd = self.i_fd * w_wh
        alpha_fd = self.i_fd * alpha_wh
        T_fd = T_wh / self.i_fd + self.L_fd * (T_wh > 0) - self.L_fd * (T_wh <= 0)
        ig = self.ratios[gear - 1]
        w_s = ig * w_fd
        alpha_s = ig * alpha_fd
        eta = np.empty(np.shape(gear))
        for g in range(1, self.ratios.size + 1):
            sel = gear == g
            if np.any(sel):
                eta[sel] = interp2(self.gb_w, self.gb_T, self.gb_eta[:, :, g - 1], w_fd, T_fd)
        eta = np.clip(eta, EPS, 1.0)
        if T_fd > 0:
            loss = np.where(eta > EPS, (1 - eta) * T_fd / (eta * ig), T_fd * ig)
        else:
            loss = (1 - eta) * T_fd / ig
        T_s = T_fd / ig + loss + self.J_gb * alpha_s
        T_req = self.J_eng * alpha_s * (u2 != 1) + self.J_em * alpha_s + T_s
        T_eng = (w_s > 0) * (T_req > 0) * (1 - u2) * T_req
        T_em_s = (w_s > 0) * u2 * T_req
        infeasible = (T_req < 0) & (T_em_s > 0)
        w_em = self.rho * w_s
        T_em = T_em_s / self.rho
        w_eng = w_s
        mdot = interp2(self.e_w, self.e_T, self.e_fuel, w_eng, T_eng, clamp=True)
        mdot = np.where(T_eng == 0, 0.0, mdot)
        T_max_eng = interp1(self.e_w, self.e_tmax, w_eng)
        infeasible |= (T_eng > T_max_eng) | ((T_eng > 0) & (w_eng < self.e_wlo)) | ((T_eng > 0) & (w_eng > self.e_whi))
        eta_em = (w_s != 0) * interp2(self.m_w, self.m_T, self.m_eff, w_em, T_em) + (w_s == 0)
        eta_em = np.where(np.isnan(eta_em), 1.0, eta_em)
        P_em = (T_em < 0) * w_em * T_em * eta_em + (T_em >= 0) * w_em * T_em / eta_em
        T_max_em = interp1(self.m_w, self.m_tmax, w_em)
        T_min_em = interp1(self.m_w, self.m_tmin, w_em)
        infeasible |= ((T_em < 0) & (T_em < T_min_em)) | ((T_em >= 0) & (T_em > T_max_em))
        P_dc = P_em + self.P_acc
        P_b = np.where(P_dc > 0, P_dc / self.eta_inv, P_dc * self.eta_inv)
        return mdot, P_b, infeasible

    def battery(self, soc, P_b, dt=1.0):
        """Section 8: next SOC and the battery's infeasibility."""
        eta_c = np.where(P_b > 0, 1.0, self.eta_c)
        R = np.where(P_b > 0, interp1(self.soc_bp, self.Rdis, soc), interp1(self.soc_bp, self.Rchg, soc))
        V = interp1(self.soc_bp, self.ocv, soc)
        disc = V ** 2 - 4 * R * P_b
        root = np.sqrt(np.where(disc >= 0, disc, 0.0))  # the real part of MATLAB's complex sqrt
        I = eta_c * (V - root) / (2 * R)
        I_min = interp1(self.soc_bp, self.Imin_tab, soc)
        P_max = interp1(self.soc_bp, self.Pmax_tab, soc)
        infeasible = ((P_b <= 0) & (I < I_min)) | ((P_b > 0) & (P_b > P_max))
        return soc - I * dt / (self.Q_Ah * 3600), infeasible

    def stage(self, soc, gear, u2, v, a, dt=1.0):
        """One stage: ``(fuel_g, soc_next, infeasible)`` (arrays broadcast), grid bounds excluded."""
        mdot, P_b, bad = self.drive(gear, u2, v, a)
        soc_next, bad_b = self.battery(soc, P_b, dt)
        return mdot * dt, soc_next, bad | bad_b


def stage_inputs(d: dict, speed_mps=None):
    """The data's convention: the speed at each stage's start, forward-difference acceleration,
    the last 0."""
    v = np.asarray(d["drive_cycle"]["speed_mps"] if speed_mps is None else speed_mps, dtype=float)
    return v, np.append(np.diff(v), 0.0)


def rollout(model: P2, soc0, gears, splits, v, a):
    """Fuel per stage, SOC trajectory and infeasible stages of a control trajectory."""
    n = len(v)
    soc = np.empty(n + 1)
    soc[0] = soc0
    fuel = np.empty(n)
    bad = np.zeros(n, dtype=bool)
    for k in range(n):
        f, s, b = model.stage(np.array([soc[k]]), np.array([int(gears[k])]), np.array([float(splits[k])]), v[k], a[k])
        fuel[k], soc[k + 1], bad[k] = f[0], s[0], b[0]
    return fuel, soc, bad


def dynaprog(model: P2, v, a, soc_grid, soc0=0.6, window=(0.599, 0.601), splits=None):
    """DynaProg's recursion (MODEL.md section 10). Returns ``dict(fuel_g, soc, gear, split, V0)``."""
    N = len(v)
    grid = np.asarray(soc_grid, dtype=float)
    u2 = np.asarray(model.d["optimal_control_problem"]["controls"]["u2_torque_split"]["grid"]
                    if splits is None else splits, dtype=float)
    ng = model.ratios.size
    # column-major over (gear, split): gear fastest
    G = np.tile(np.arange(1, ng + 1), u2.size)
    U = np.repeat(u2, ng)
    VN = np.where((grid >= window[0]) & (grid <= window[1]), 0.0, MY_INF)
    Vs = [None] * (N + 1)
    Vs[N] = VN
    drive = [model.drive(G, U, v[k], a[k]) for k in range(N)]

    def scores(k, soc):
        mdot, P_b, bad = drive[k]
        soc_next, bad_b = model.battery(soc[:, None], P_b[None, :])
        bad = bad[None, :] | bad_b | (soc_next > grid[-1]) | (soc_next < grid[0])
        cost = mdot[None, :] + np.interp(soc_next, grid, Vs[k + 1])
        return np.where(bad, MY_INF, cost), mdot, soc_next

    for k in range(N - 1, -1, -1):
        c, _, _ = scores(k, grid)
        Vs[k] = c.min(axis=1)
    soc = np.empty(N + 1)
    soc[0] = soc0
    gears, spl, fuel = np.empty(N, dtype=int), np.empty(N), np.empty(N)
    for k in range(N):
        c, mdot, soc_next = scores(k, np.array([soc[k]]))
        j = int(np.argmin(c[0]))
        gears[k], spl[k], fuel[k], soc[k + 1] = G[j], U[j], mdot[j], soc_next[0, j]
    return {"fuel_g": float(fuel.sum()), "fuel_per_stage_g": fuel, "soc": soc, "gear": gears, "split": spl,
            "V0": float(np.interp(soc0, grid, Vs[0]))}


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    d = load(argv[0] if argv else None)
    model = P2(d)
    v, a = stage_inputs(d)
    ocp = d["optimal_control_problem"]
    t0 = time.perf_counter()
    r = dynaprog(model, v, a, ocp["soc_grid"]["values"], ocp["soc_initial"], ocp["soc_final_window"])
    print(f"DynaProg recursion (plain numpy) on UDDS: fuel {r['fuel_g']:.6f} g, final SOC {r['soc'][-1]:.6f}, "
          f"V0 {r['V0']:.6f} g, {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
