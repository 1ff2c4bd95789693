"""The NLP of one MPC horizon, built once with the horizon's signals as parameters.

The horizon has a fixed number ``n`` of steps. Its equations are the collocation's own: the
interval Function of the problem's transcription (:meth:`hevoc.collocation.base.Transcription.interval_function`,
trapezoidal or rk4 on the cycle steps: ``(x_l, x_r, u_kW, P_bus_W, t, h, exo) -> (increment, cost,
storage-limit rows)``), mapped over the horizon, with the collocation's units and scalings (powers
in kW, the defect rows times ``D = E / (1 kW mean h)``, the objective divided by
:func:`hevoc.collocation.base.objective_scale`). What changes from one horizon to the next is an
input, never a new solver:

- parameters ``p``: per step the bus power (request + fixed brake part, W), start time, length and
  exogenous signals; the terminal data ``(lambda, zeta_ref, k_q, w_est, w_end)``;
- bounds (given at each call): the SOE at the horizon's start (``x_0``), each step's storage-power
  bounds (4.59), its friction-brake range, its genset limit; a fixed final SOE when the horizon
  holds the cycle's end and the problem fixes it.

Variables ``w = (x_0..x_n, u_0..u_{n-1} kW, b_0..b_{n-1} kW)``: the SOE at the nodes, the storage
power per step, the friction-brake power beyond the fixed part per step (bounded to 0 where the step
does not regenerate). Rows: the defects, the genset power ``P_bus/1 kW + b - u`` per step within its
limits (the collocation has these rows at the braking steps only and bounds ``u`` at the others:
the same constraints), the storage-limit rows of SOE-dependent limits. Objective::

    ( sum_j cost_j + w_est (lambda (x_n - zeta_ref) + k_q/2 (x_n - zeta_ref)^2) + w_end phi(x_n) ) / J_scale

``phi`` the problem's terminal cost: ``w_end = 1, w_est = 0`` when the horizon holds the cycle's end,
the reverse otherwise (the co-state estimate prices the SOE left at the horizon's end, as the
cost-to-go ``V(x) ~ V(zeta_ref) + lambda (x - zeta_ref)`` would; the quadratic term steers to the
reference). A horizon shorter than ``n`` (the cycle's end near) is padded with steps of zero length
whose powers are fixed at zero (Ipopt removes fixed variables), so the same solver serves it.

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> nlp = HorizonNLP(p, 30)
>>> nlp.transcription, nlp.n_variables, nlp.n_rows
('trapezoidal', 91, 60)
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .._threads import single_threaded_blas
from ..collocation.base import objective_scale
from ..collocation.ipopt import IPOPT_DEFAULTS, ipopt_settings
from ..collocation.rows import KW
from ..collocation.start import WARM_START_OPTIONS
from ..collocation.transcriptions import make_transcription
from ..errors import ParameterError
from ..guess import constant_power_guess
from ..problem import EXOGENOUS

__all__ = ["HorizonNLP", "HorizonData", "PlanResult"]

#: the transcriptions a horizon can be written in (states at the nodes, one interval per cycle step)
HORIZON_TRANSCRIPTIONS = ("auto", "trapezoidal", "rk4")
#: terminal parameters after the per-step ones: lambda, zeta_ref, k_q, w_est, w_end
_N_TERMINAL = 5


class HorizonData:
    """What one horizon knows of the future, per step (``n_active`` steps, then padding).

    Attributes
    ----------
    n_active : int
        Steps of the horizon inside the prediction (the rest is padding).
    P_bus_W, P_lo_W, P_hi_W, brake_max_W, P_gen_max_W, t_s, h_s : ndarray (n_active,)
        Bus power (request + fixed brake part), storage-power bounds, extra brake range, genset
        limit, start time and length of each step.
    exo : ndarray (len(EXOGENOUS), n_active)
        The exogenous signals of each step.
    P_req_W : ndarray (n_active,)
        The predicted power request.
    speed_end_mps : float
        The (predicted) speed at the horizon's last node.
    holds_end : bool
        The horizon ends at the cycle's end (a perfect preview reaching it).
    """

    def __init__(self, steps, sl: slice, holds_end: bool, speed_end_mps: float) -> None:
        self.P_bus_W = np.asarray(steps.P_bus_W[sl], dtype=float)
        self.n_active = int(self.P_bus_W.size)
        self.P_req_W = np.asarray(steps.P_req_W[sl], dtype=float)
        self.P_lo_W = np.asarray(steps.P_lo_W[sl], dtype=float)
        self.P_hi_W = np.asarray(steps.P_hi_W[sl], dtype=float)
        self.brake_max_W = np.asarray(steps.brake_max_W[sl], dtype=float)
        self.P_gen_max_W = np.asarray(steps.P_gen_max_W[sl], dtype=float)
        self.t_s = np.asarray(steps.t_s[:-1][sl], dtype=float)
        self.h_s = np.asarray(steps.h_s[sl], dtype=float)
        self.exo = np.asarray(steps.exogenous()[:, sl], dtype=float)
        self.holds_end = bool(holds_end)
        self.speed_end_mps = float(speed_end_mps)


class PlanResult:
    """One horizon's solution: per step the storage power ``P_W`` and brake beyond the fixed part
    ``b_W``, the SOE ``zeta`` per node, the co-state of the first interval ``lambda0`` (cost units,
    from its defect multiplier as in collocation), the solver's ``success``, ``status``,
    ``iterations``, wall and CPU time (``wall_s``, ``cpu_s``), the NLP point (for the next warm
    start) and the bus power it planned for (``P_bus_W``, n steps, zero on the padding)."""

    def __init__(self, **kw) -> None:
        self.__dict__.update(kw)


class HorizonNLP:
    """The horizon NLP of ``problem`` over ``n`` steps (see the module notes).

    Parameters
    ----------
    problem : hevoc.Problem
    n : int
        Steps per horizon, >= 1.
    transcription : {"auto", "trapezoidal", "rk4"}
        As :func:`hevoc.solve_collocation`'s (``auto``: trapezoidal when the rates do not depend on
        the SOE, rk4 otherwise); Radau is not offered (its states inside the steps would change
        the warm start's shift).
    tol, max_iter : float, int
        Ipopt's tolerance and iteration limit.
    ipopt_options : dict, optional
        Further Ipopt options.

    Attributes
    ----------
    transcription : str
    n, n_variables, n_rows, m_path : int
        Steps, NLP variables, rows, storage-limit rows per step.
    scale : float
        The objective's scale (cost units per NLP unit).
    D : float
        The defect rows' scale.
    """

    def __init__(self, problem, n: int, transcription: str = "auto", tol: float = 1e-8, max_iter: int = 200,
                 ipopt_options: dict | None = None) -> None:
        if transcription not in HORIZON_TRANSCRIPTIONS:
            raise ParameterError(f"unknown horizon transcription {transcription!r}; valid: "
                                 f"{', '.join(HORIZON_TRANSCRIPTIONS)} (an MPC horizon keeps its states at the "
                                 "nodes: no radau)")
        t0 = time.perf_counter()
        p = self.problem = problem
        n = self.n = int(n)
        tr = make_transcription(problem, transcription)
        self.transcription = tr.name
        self.D = tr.D
        self.scale = objective_scale(problem, constant_power_guess(problem)[0])
        f_int = tr.interval_function()
        self.m_path = m = int(f_int.numel_out(2))
        ne = len(EXOGENOUS)
        X, U, B = ca.SX.sym("x", n + 1), ca.SX.sym("u_kW", n), ca.SX.sym("b_kW", n)
        bus, t, h = ca.SX.sym("P_bus_W", n), ca.SX.sym("t_s", n), ca.SX.sym("h_s", n)
        exo = ca.SX.sym("exo", ne * n)
        lam, zref, kq, w_est, w_end = (ca.SX.sym(s) for s in ("lam", "zeta_ref", "k_q", "w_est", "w_end"))
        inc, cost, path = f_int.map(n)(X[:-1].T, X[1:].T, U.T, (bus + KW * B).T, t.T, h.T,
                                       ca.reshape(exo, ne, n))
        xn = X[-1]
        term = w_est * (lam * (xn - zref) + 0.5 * kq * (xn - zref) ** 2) + w_end * p.functions()["terminal"](xn)
        J = (ca.sum2(cost) + term) / self.scale
        g = [self.D * (X[1:] - X[:-1] - inc.T), bus / KW + B - U]
        if m:
            g.append(ca.reshape(path, m * n, 1))
        self.n_variables = 3 * n + 1
        self.n_rows = 2 * n + m * n
        par = ca.vertcat(bus, t, h, exo, lam, zref, kq, w_est, w_end)
        nlp = {"x": ca.vertcat(X, U, B), "p": par, "f": J, "g": ca.vertcat(*g)}
        base = ipopt_settings(IPOPT_DEFAULTS, tol, max_iter, False, ipopt_options)
        common = {"print_time": False, "error_on_fail": False}
        try:
            self._cold = ca.nlpsol("hevoc_mpc_cold", "ipopt", nlp, {"ipopt": base, **common})
            self._warm = ca.nlpsol("hevoc_mpc_warm", "ipopt", nlp, {"ipopt": dict(base, **WARM_START_OPTIONS), **common})
        except RuntimeError as exc:
            raise ParameterError(f"Ipopt rejected the options {ipopt_options!r}: {exc}") from None
        self.blas_threads = single_threaded_blas()
        self.build_s = time.perf_counter() - t0

    # -- one horizon --------------------------------------------------------------------------
    def arguments(self, zeta0: float, data: HorizonData, lam: float, zeta_ref: float, k_q: float):
        """``(p, lbx, ubx, lbg, ubg)`` of a horizon from the SOE ``zeta0`` at its start, its data and
        the terminal estimate (``lam`` and ``k_q`` in cost units per unit SOE, and per unit SOE squared)."""
        p, n, m, a = self.problem, self.n, self.m_path, data.n_active
        ne = len(EXOGENOUS)

        def pad(values, fill=0.0):
            out = np.full(n, fill, dtype=float)
            out[:a] = values
            return out

        exo = np.zeros((ne, n))
        exo[:, :a] = data.exo
        t_pad = pad(data.t_s, float(data.t_s[-1] + data.h_s[-1]) if a else 0.0)
        w_est, w_end = (0.0, 1.0) if data.holds_end else (1.0, 0.0)
        par = np.concatenate([pad(data.P_bus_W), t_pad, pad(data.h_s), exo.T.ravel(),
                              [lam, zeta_ref, k_q, w_est, w_end]])
        lbx = np.concatenate([np.full(n + 1, p.zeta_min), pad(data.P_lo_W / KW), np.zeros(n)])
        ubx = np.concatenate([np.full(n + 1, p.zeta_max), pad(data.P_hi_W / KW), pad(data.brake_max_W / KW)])
        lbx[0] = ubx[0] = zeta0
        if data.holds_end and p.formulation.final_soe == "fixed":
            lbx[n] = ubx[n] = p.zeta_initial
        gmin = p.model.genset.power_min_W / KW
        lbg = np.concatenate([np.zeros(n), pad(np.full(a, gmin), -np.inf), np.zeros(m * n)])
        ubg = np.concatenate([np.zeros(n), pad(data.P_gen_max_W / KW, np.inf), np.full(m * n, np.inf)])
        return par, lbx, ubx, lbg, ubg

    def cold_point(self, zeta0: float, data: HorizonData) -> np.ndarray:
        """A starting point without an earlier plan: the SOE constant, the storage idle (clipped into
        each step's bounds), no extra braking."""
        n, a = self.n, data.n_active
        u = np.zeros(n)
        u[:a] = np.clip(0.0, data.P_lo_W, data.P_hi_W) / KW
        return np.concatenate([np.full(n + 1, zeta0), u, np.zeros(n)])

    def shifted(self, plan: "PlanResult", steps: int):
        """The NLP point of ``plan`` moved ``steps`` steps on (the tail repeats the last step; the
        padding's powers at zero): ``(x0, lam_x0, lam_g0)`` for a warm start."""
        n, m, s = self.n, self.m_path, int(steps)

        def move(v, width=1):
            v = v.reshape(-1, width)
            out = np.concatenate([v[s:], np.repeat(v[-1:], min(s, v.shape[0]), axis=0)])[: v.shape[0]]
            return out.ravel()

        def blocks(v):  # the states, storage powers and brakes of a vector over the variables, each moved
            return np.concatenate([move(v[:n + 1]), move(v[n + 1:2 * n + 1]), move(v[2 * n + 1:])])

        lg = plan.lam_g
        x0, lam_x0 = blocks(plan.w), blocks(plan.lam_x)
        lam_g0 = np.concatenate([move(lg[:n]), move(lg[n:2 * n]), move(lg[2 * n:], m) if m else np.zeros(0)])
        return x0, lam_x0, lam_g0

    def solve(self, zeta0: float, data: HorizonData, lam: float, zeta_ref: float, k_q: float,
              start: tuple | None = None) -> PlanResult:
        """Solve one horizon from ``zeta0``; ``start``: ``(x0, lam_x0, lam_g0)`` of a warm start
        (:meth:`shifted`), else a cold start (:meth:`cold_point`)."""
        par, lbx, ubx, lbg, ubg = self.arguments(zeta0, data, lam, zeta_ref, k_q)
        n = self.n
        if start is None:
            solver, args = self._cold, {"x0": self.cold_point(zeta0, data)}
        else:
            x0, lam_x0, lam_g0 = start
            x0 = np.clip(x0, lbx, ubx)
            solver, args = self._warm, {"x0": x0, "lam_x0": lam_x0, "lam_g0": lam_g0}
        w0, c0 = time.perf_counter(), time.process_time()
        res = solver(p=par, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **args)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        stats = solver.stats()
        w = np.asarray(res["x"]).ravel()
        lam_g = np.asarray(res["lam_g"]).ravel()
        return PlanResult(
            P_W=w[n + 1:2 * n + 1] * KW, b_W=w[2 * n + 1:] * KW, zeta=w[:n + 1],
            lambda0=float(-lam_g[0] * self.D * self.scale), success=bool(stats.get("success", False)),
            status=str(stats.get("return_status", "unknown")), iterations=int(stats.get("iter_count", 0)),
            wall_s=wall, cpu_s=cpu, w=w, lam_x=np.asarray(res["lam_x"]).ravel(), lam_g=lam_g,
            n_active=data.n_active, P_bus_W=par[:n].copy(),
        )
