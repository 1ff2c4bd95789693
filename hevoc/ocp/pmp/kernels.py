"""The CasADi Functions of PMP on a general model, and its compiled rollout (numba).

:class:`PMPFunctions` derives, once per model, the *reduced* functions grid methods see: every
ruled control replaced by its rule (its own entry first set to its lower bound, as
:func:`hevoc.ocp.candidates.step_candidates` does), so the free arguments are the states ``x``,
the gridded controls ``ug``, the discrete controls ``d`` and the signals ``w``:

- ``bounds_g(x, d, w) -> [lo_g, hi_g]``: bounds of the gridded controls;
- ``ham(x, ug, d, w, lam) -> [H, feasible]``: ``H = L + lam^T f`` at the point, and the
  candidate feasibility of :mod:`hevoc.ocp.candidates` (ordered bounds, every control within
  them, every path constraint to ``PATH_TOL``) as 1/0;
- ``arc(x, ug, d, w, h) -> [dx, cost, fuel, feasible, u]``: one step of the model's RK4
  (:attr:`ModelFunctions.substeps` substeps, the step :meth:`OCP.simulate` takes) written for
  the increment (:attr:`ModelFunctions.rk4_increment`: ``x_next - x`` would lose the digits of ``x``, and the
  step Hamiltonian ``cost + lam^T dx`` with them), the cost and fuel, and the full control
  vector (ruled entries included);
- ``rate(x, ug, d, w, lam, act_lo, act_hi) -> lam_rate_neg``: ``-lambda'``, i.e.
  ``H_x + sum_i (act_lo_i dlo_i/dx + act_hi_i dhi_i/dx) H_u_i`` (``H`` the reduced Hamiltonian,
  derivatives through the rule; the second term is the multiplier ``|H_u|`` of a gridded control
  on a state-dependent bound, a mixed state-control constraint);
- ``costate_step(x0, x1, ug, d, w, h, lam0, act_lo, act_hi) -> lam1``: the trapezoidal rule
  ``lam1 = lam0 - h/2 (rate(x0, lam0) + rate(x1, lam1))`` over one step with its control held,
  solved exactly (the rate is affine in ``lam``: a small linear system, solved symbolically); on
  a step with a gridded control on a state-dependent bound, the step's own sensitivity
  ``lam0 = d/dx0 [cost + lam1^T (x0 + dx)]`` with the control ``B(x0)`` (see
  :meth:`PMPFunctions._costate_step`). Co-states of the *sink* states (see
  :func:`hevoc.ocp.pmp.analyse`) are identically zero.

:func:`compiled_rollout` translates these to scalar code (the translator of
:mod:`hevoc.numeric`) and compiles them with numba into one kernel that runs a batch of
co-states forward over the horizon (serially, or in parallel over the batch): at every step
the shared candidate grid (the unit positions of :mod:`hevoc.ocp.candidates` between the
bounds at the state) is scanned on ``ham`` (the continuous Hamiltonian at the step's start,
~1/5 the cost of a step), the best candidate of every discrete combination is refined on the
step's RK4 Hamiltonian ``cost + lam^T dx`` (the function the vectorised path minimises) by
golden-section search on each gridded control between its grid neighbours, then by parabolic
steps (``polish``: comparisons of a Hamiltonian flat to rounding stall a search at ~1e-2 W on
the EcoCAR; its differences over a stencil do not), a control within ``SNAP`` spacings of a
bound is put exactly on it (the grid's end point too), the best combination is kept, and the
co-state advances by ``costate_step`` (the active-bound flags: the control equal to its bound).
Kernels are kept on disk: the four generated functions by their source in ``hevoc.settings.cache_path``
(:func:`hevoc.numeric.compiled_scalar` with ``cache``: once per machine; most of the numba time of a
large model, ~90 s of CPU on the P2), the rollout around them by what it captures
(:mod:`hevoc._numba_cache`), and in the process by the compiled functions, so models built twice from
the same expressions compile once.
"""

from __future__ import annotations

import math
import weakref

import casadi as ca
import numpy as np

from ...numeric import array_function, compiled_scalar
from ..candidates import PATH_TOL

__all__ = ["PMPFunctions", "pmp_functions", "compiled_rollout", "reduced"]

GOLDEN = 0.5 * (5.0**0.5 - 1.0)
#: a refined gridded control within this fraction of a grid spacing of a bound is put on it
SNAP = 1e-6
#: parabolic steps after the golden-section search (from within ~1e-2 W: one reaches rounding)
POLISH_STEPS = 2
#: half-width of the parabola's stencil, in grid spacings
POLISH_STEP = 1e-2
#: relative rounding of H within which a polished point counts as no worse than the searched one
ROUNDING = 1e-14


def _tol(v):
    return PATH_TOL * ca.fmax(1.0, ca.fabs(v))


def _feasibility(fn, r) -> ca.SX:
    """1 where a candidate is feasible as :func:`~hevoc.ocp.candidates.step_candidates` decides:
    ordered bounds, every control (ruled ones too) within them and every path constraint, each to
    ``PATH_TOL`` of its scale; 0 elsewhere."""
    lo, hi, u, g = r.lo, r.hi, r.u, r.g
    feas = ca.SX(1.0)
    for i in range(fn.nu):
        feas = ca.logic_and(feas, lo[i] <= hi[i] + _tol(hi[i]))
        feas = ca.logic_and(feas, ca.logic_and(u[i] >= lo[i] - _tol(lo[i]), u[i] <= hi[i] + _tol(hi[i])))
    for j in range(g.numel()):
        glo, ghi = float(fn.path_lower[j]), float(fn.path_upper[j])
        if math.isfinite(glo):
            feas = ca.logic_and(feas, g[j] >= glo - PATH_TOL * max(1.0, abs(glo)))
        if math.isfinite(ghi):
            feas = ca.logic_and(feas, g[j] <= ghi + PATH_TOL * max(1.0, abs(ghi)))
    return feas


class PMPFunctions:
    """Reduced CasADi Functions of PMP on a model (see the module docstring).

    Parameters
    ----------
    fn : ModelFunctions
    sinks : sequence of bool
        Per state: its co-state is identically zero (nothing but sink states' rates depends on it,
        and its final value is free and unpriced).
    """

    def __init__(self, fn, sinks) -> None:
        self.fn = fn
        self.sinks = np.asarray(sinks, dtype=bool)
        x, d, w = fn.x, fn.d, fn.w
        r = reduced(fn)
        ug = r.ug
        self.ng = ng = ug.numel()
        lam, h = ca.SX.sym("lam", fn.nx), ca.SX.sym("h")
        act_lo, act_hi = ca.SX.sym("act_lo", ng), ca.SX.sym("act_hi", ng)
        feas = _feasibility(fn, r)
        H = r.L + ca.dot(lam, r.f)
        lo_g = ca.densify(r.lo[fn.gridded]) if ng else ca.SX(0, 1)
        hi_g = ca.densify(r.hi[fn.gridded]) if ng else ca.SX(0, 1)
        dx, cost, fuel = fn.rk4_increment(x, r.u, d, w, h)
        self.bounds_g = ca.Function("pmp_bounds_g", [x, d, w], [lo_g, hi_g], ["x", "d", "w"], ["lo_g", "hi_g"])
        self.ham = ca.Function("pmp_ham", [x, ug, d, w, lam], [ca.cse(H), feas], ["x", "ug", "d", "w", "lam"],
                               ["H", "feasible"])
        self.arc = ca.Function("pmp_arc", [x, ug, d, w, h],
                               [ca.cse(ca.densify(dx)), ca.cse(cost), ca.cse(fuel), feas, ca.densify(r.u)],
                               ["x", "ug", "d", "w", "h"], ["dx", "cost", "fuel", "feasible", "u"])
        keep = ca.DM((~self.sinks).astype(float))
        rate = ca.gradient(H, x)
        if ng:
            Hu = ca.gradient(H, ug)
            rate = rate + ca.mtimes(ca.jacobian(lo_g, x).T, act_lo * Hu) + ca.mtimes(ca.jacobian(hi_g, x).T, act_hi * Hu)
        rate = ca.substitute(ca.densify(rate * keep), lam, lam * keep)
        self.rate = ca.Function("pmp_rate", [x, ug, d, w, lam, act_lo, act_hi], [rate],
                                ["x", "ug", "d", "w", "lam", "act_lo", "act_hi"], ["rate"])
        self.costate_step = self._costate_step(keep, lam, h, ug, act_lo, act_hi, lo_g, hi_g, dx, cost)
        self._numpy: dict = {}
        self._rollout: dict = {}

    def _costate_step(self, keep, lam, h, ug, act_lo, act_hi, lo_g, hi_g, dx, cost) -> ca.Function:
        """One step of the co-state with the step's control held, solved for ``lam1`` (both rules
        are affine in ``lam1``: a small linear system, solved symbolically).

        Off state-dependent bounds, the trapezoidal rule ``lam1 = lam0 - h/2 (rate(x0, lam0) +
        rate(x1, lam1))``. On a step where a gridded control sits on a bound ``B(x)`` that depends
        on the state (an ``act_lo``/``act_hi`` flag whose bound has a non-zero ``dB/dx``), the step's
        own sensitivity: the held control is ``B(x0)``, and
        ``lam0 = d/dx0 [cost + lam1^T (x0 + dx)]`` with ``u = B(x0)`` (the RK4 step, the mixed term
        ``dB/dx^T dS/du`` included). The trapezoidal rule evaluates ``H_x`` and ``H_u dB/dx`` at the
        ends of a held step whose control leaves the moving bound; where they change fast with the
        control (a current limit near the pack's maximum power: the current's slope in power is
        ``1/(V - 2 R I)``, 1/33 V at 150 A on the EcoCAR) the two large terms are each off and no
        longer cancel as on the bound (US06 cd: lambda_T(0) 0.2 % off the sensitivity ``dJ*/dT0``)."""
        fn = self.fn
        x, d, w = fn.x, fn.d, fn.w
        x1 = ca.SX.sym("x1", fn.nx)
        r0 = self.rate(x, ug, d, w, lam, act_lo, act_hi)
        r1 = self.rate(x1, ug, d, w, lam, act_lo, act_hi)
        a1 = ca.substitute(r1, lam, ca.DM.zeros(fn.nx))
        M1 = ca.jacobian(r1, lam)
        rhs = lam * keep - h / 2 * (r0 + a1)
        A = ca.DM.eye(fn.nx) + h / 2 * M1
        lam1 = ca.solve(A, rhs) if fn.nx > 1 else rhs / A
        if self.ng and ca.depends_on(ca.vertcat(lo_g, hi_g), x):
            J_lo, J_hi = ca.jacobian(lo_g, x), ca.jacobian(hi_g, x)
            on_state_bound = ca.dot(act_lo, ca.sum2(J_lo**2)) + ca.dot(act_hi, ca.sum2(J_hi**2)) > 0
            # the control as a function of x0: on its bound where flagged (there ug == B(x0))
            u_x = ug + act_lo * (lo_g - ug) + act_hi * (hi_g - ug)
            S = ca.substitute(cost + ca.dot(lam * keep, x + ca.densify(dx)), ug, u_x)
            g = ca.densify(ca.gradient(S, x)) * keep + lam * (1 - keep)  # = lam0 (sinks: lam1 = 0)
            a = ca.substitute(g, lam, ca.DM.zeros(fn.nx))
            M = ca.jacobian(g, lam)
            exact = ca.solve(M, lam * keep - a) if fn.nx > 1 else (lam * keep - a) / M
            lam1 = ca.if_else(on_state_bound, exact, lam1)
        return ca.Function("pmp_costate_step", [x, x1, ug, d, w, h, lam, act_lo, act_hi],
                           [ca.densify(ca.cse(lam1 * keep))],
                           ["x0", "x1", "ug", "d", "w", "h", "lam0", "act_lo", "act_hi"], ["lam1"])

    def numpy(self, name: str):
        """Function ``name`` evaluated by numpy on whole arrays (:func:`hevoc.numeric.array_function`)."""
        if name not in self._numpy:
            self._numpy[name] = array_function(getattr(self, name))
        return self._numpy[name]

    def scalar_functions(self):
        """The Functions with every output split into scalars, for :func:`hevoc.numeric.scalar_source`."""
        def split(f, name):
            ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
            outs = f(*ins)
            outs = outs if isinstance(outs, (list, tuple)) else [outs]
            flat = [o[j] for o in outs for j in range(o.numel())]
            return ca.Function(name, ins, [ca.densify(v) for v in flat] or [ca.SX(0.0)])

        return (split(self.bounds_g, "pmp_bounds_g_s"), split(self.ham, "pmp_ham_s"),
                split(self.arc, "pmp_arc_s"), split(self.costate_step, "pmp_costate_step_s"))


def reduced(fn):
    """The model's expressions as grid methods see them, in ``x, ug, d, w``: each ruled control
    replaced by its rule, evaluated with the ruled entries at their lower bounds (as
    :func:`~hevoc.ocp.candidates.step_candidates` does). Fields ``ug`` (the gridded controls'
    symbol), ``lo``, ``hi`` (all controls' bounds), ``u`` (all controls), ``f``, ``L``, ``fuel``, ``g``."""
    import types

    ug = ca.SX.sym("ug", len(fn.gridded))
    lo, hi = fn.control_bounds(fn.x, fn.d, fn.w)
    entries = [ug[fn.gridded.index(i)] if i in fn.gridded else lo[i] for i in range(fn.nu)]
    u_in = ca.vertcat(*entries) if entries else ca.SX(0, 1)
    u = fn.rules(fn.x, u_in, fn.d, fn.w)
    L, fuel, _ = fn.running(fn.x, u, fn.d, fn.w)
    return types.SimpleNamespace(ug=ug, lo=lo, hi=hi, u=u, f=fn.rates(fn.x, u, fn.d, fn.w), L=L, fuel=fuel,
                                 g=fn.path(fn.x, u, fn.d, fn.w))


_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def pmp_functions(fn, sinks) -> PMPFunctions:
    """The :class:`PMPFunctions` of the model of ``fn`` with these sink states, built once per model."""
    per_model = _CACHE.setdefault(fn.model, {})
    key = tuple(bool(s) for s in sinks)
    if key not in per_model:
        per_model[key] = PMPFunctions(fn, sinks)
    return per_model[key]


def compiled_rollout(pf: PMPFunctions, parallel: bool = False):
    """The numba rollout kernel of ``pf`` (compiled on first use: ~5 s serial, ~8 s with
    ``parallel``, where the batch runs on numba's threads; kept on ``pf``).

    ``rollout(par, x0, W, h, grid, combos, points, iters, out_x, out_u, out_d, out_l, out_fail,
    out_cost, out_fuel)``: ``par`` ``(B, nx)`` initial co-states, ``x0`` ``(nx,)``, ``W``
    ``(n, nw)`` signals per step, ``h`` ``(n,)``, ``grid`` ``(G, ng)`` unit positions of the
    candidates, ``combos`` ``(nc, nd)`` the discrete combinations, ``points`` ``(ng,)`` grid
    points per gridded control (the spacing is ``(hi - lo) / (points - 1)``), ``iters`` the
    golden-section iterations; outputs ``(B, n + 1, nx)``, ``(B, n, nu)``, ``(B, n, nd)``,
    ``(B, n + 1, nx)``; ``out_fail[b]`` the first step without a feasible candidate (``n`` if
    none; the outputs are NaN from there), ``out_cost``/``out_fuel`` the sums over the steps.
    """
    parallel = bool(parallel)
    if parallel not in pf._rollout:
        fn = pf.fn
        # each generated function's machine code kept on disk by its source (compiled once per
        # machine: most of the kernel's numba time on a large model) and in the process by its
        # Function (equal models give the same compiled functions)
        compiled = tuple(compiled_scalar(f, scalar_inputs=scalar, cache=True)
                         for f, scalar in zip(pf.scalar_functions(), [(), (), (4,), (5,)]))
        key = (compiled, fn.nx, pf.ng, fn.nu, fn.nd, parallel)
        if key not in _KERNELS:
            _KERNELS[key] = _make_rollout(*compiled, fn.nx, pf.ng, fn.nu, fn.nd, parallel)
        pf._rollout[parallel] = _KERNELS[key]
    return pf._rollout[parallel]


#: compiled kernels by their generated source: models built twice with the same expressions (two
#: ``load_problem`` calls) compile once per process
_KERNELS: dict = {}


def _make_rollout(bounds_g, ham, arc, costate_step, nx, ng, nu, nd, parallel):
    from ..._numba_cache import njit, prange

    loop = prange if parallel else range

    inf = math.inf
    i_cost, i_fuel, i_feas, i_u = nx, nx + 1, nx + 2, nx + 3

    @njit
    def step_h(x, ug, dv, w, hj, lam):
        r = arc(x, ug, dv, w, hj)
        if r[i_feas] < 0.5:
            return inf
        H = r[i_cost]
        for i in range(nx):
            H += lam[i] * r[i]
        if not math.isfinite(H):
            return inf
        return H

    @njit
    def golden(x, ug, i, a, c_, dv, w, hj, lam, iters):
        """Minimise step_h over ug[i] in [a, c_] (ug's other entries held); leaves ug[i] at the
        midpoint of the last bracket and returns the value there."""
        x1 = c_ - GOLDEN * (c_ - a)
        x2 = a + GOLDEN * (c_ - a)
        ug[i] = x1
        f1 = step_h(x, ug, dv, w, hj, lam)
        ug[i] = x2
        f2 = step_h(x, ug, dv, w, hj, lam)
        for _ in range(iters):
            if f1 < f2:
                c_ = x2
                x2 = x1
                f2 = f1
                x1 = c_ - GOLDEN * (c_ - a)
                ug[i] = x1
                f1 = step_h(x, ug, dv, w, hj, lam)
            else:
                a = x1
                x1 = x2
                f1 = f2
                x2 = a + GOLDEN * (c_ - a)
                ug[i] = x2
                f2 = step_h(x, ug, dv, w, hj, lam)
        ug[i] = 0.5 * (a + c_)
        return step_h(x, ug, dv, w, hj, lam), a, c_

    @njit
    def polish(x, ug, i, a, c_, sp, dv, w, hj, lam, H0):
        """Parabolic steps from the golden-section point: the vertex of the parabola through H at
        ``u - delta, u, u + delta`` (``delta = POLISH_STEP`` spacings), within ``[a, c_]``, kept if H
        is no worse there to rounding. Comparisons of H stall where H is flat to rounding (~1e-2 W
        on the EcoCAR); differences over ``delta`` do not (the vertex to ~1e-7 W), which makes the
        shooting residuals smooth in the co-state. Returns H at the point kept."""
        v = ug[i]
        d = POLISH_STEP * sp
        for _ in range(POLISH_STEPS):
            u0 = ug[i]
            ug[i] = u0 - d
            fm = step_h(x, ug, dv, w, hj, lam)
            ug[i] = u0 + d
            fp = step_h(x, ug, dv, w, hj, lam)
            ug[i] = u0
            f0 = step_h(x, ug, dv, w, hj, lam)
            curv = fp - 2.0 * f0 + fm
            if not (curv > 0.0 and math.isfinite(curv)):
                break
            new = u0 - 0.5 * d * (fp - fm) / curv
            if not a <= new <= c_:
                break
            ug[i] = new
        if ug[i] == v:
            return H0
        H1 = step_h(x, ug, dv, w, hj, lam)
        if H1 <= H0 + ROUNDING * (abs(H0) + 1e-300):
            return H1
        ug[i] = v
        return H0

    @njit(parallel=parallel, cache=True)  # found again by the next process (closure cells by fingerprint)
    def rollout(par, x0, W, h, grid, combos, points, iters, out_x, out_u, out_d, out_l, out_fail, out_cost,
                out_fuel):
        B = par.shape[0]
        n = W.shape[0]
        G = grid.shape[0]
        nc = combos.shape[0]
        for b in loop(B):
            x = x0.copy()
            lam = par[b].copy()
            ug = np.empty(ng)
            cu = np.empty(ng)
            best_u = np.empty(ng)
            lo = np.empty(ng)
            hi = np.empty(ng)
            best_lo = np.empty(ng)
            best_hi = np.empty(ng)
            act_lo = np.zeros(ng)
            act_hi = np.zeros(ng)
            xn = np.empty(nx)
            out_fail[b] = n
            cost = 0.0
            fuel = 0.0
            for i in range(nx):
                out_x[b, 0, i] = x[i]
                out_l[b, 0, i] = lam[i]
            for j in range(n):
                w = W[j]
                best_H = inf
                best_c = -1
                for c in range(nc):
                    dv = combos[c]
                    bd = bounds_g(x, dv, w)
                    for i in range(ng):
                        lo[i] = bd[i]
                        hi[i] = bd[ng + i]
                    grid_H = inf
                    grid_m = -1
                    # bounds that pin every gridded control to one value (the P2's split at 1 with
                    # the engine off) make every grid point that value: its first stands for them
                    # (the others evaluate the same point; a tie keeps the first)
                    Gc = G
                    for i in range(ng):
                        if hi[i] != lo[i]:
                            break
                    else:
                        Gc = min(G, 1)
                    for m in range(Gc):
                        for i in range(ng):
                            ug[i] = lo[i] + grid[m, i] * (hi[i] - lo[i])
                        r = ham(x, ug, dv, w, lam)
                        if r[1] > 0.5 and math.isfinite(r[0]) and r[0] < grid_H:
                            grid_H = r[0]
                            grid_m = m
                    if grid_m < 0:
                        continue
                    for i in range(ng):
                        # the grid's ends exactly on the bounds: lo + 1 (hi - lo) may miss hi by an ulp,
                        # and a control left there (no refined point is better) would not count as on
                        # its bound (act_hi), dropping the mixed term of the co-state's rate
                        g = grid[grid_m, i]
                        cu[i] = hi[i] if g == 1.0 else lo[i] + g * (hi[i] - lo[i])
                        ug[i] = cu[i]
                    Hc = step_h(x, cu, dv, w, h[j], lam)
                    for i in range(ng):
                        sp = (hi[i] - lo[i]) / max(points[i] - 1, 1)
                        a = max(lo[i], cu[i] - sp)
                        c_ = min(hi[i], cu[i] + sp)
                        if not c_ > a:
                            continue
                        for q in range(ng):
                            ug[q] = cu[q]
                        Hr, _, _ = golden(x, ug, i, a, c_, dv, w, h[j], lam, iters)
                        if Hr < Hc:
                            Hc = Hr
                            ui = ug[i]
                            near = abs(ui - lo[i]) <= SNAP * sp or abs(ui - hi[i]) <= SNAP * sp
                            if near:
                                # on the bound only where H is no worse there: a model may jump at
                                # its bound (the P2's engine inertia, dropped at split == 1 exactly)
                                ug[i] = lo[i] if abs(ui - lo[i]) <= SNAP * sp else hi[i]
                                Hb = step_h(x, ug, dv, w, h[j], lam)
                                if Hb <= Hr + ROUNDING * (abs(Hr) + 1e-300):
                                    ui = ug[i]
                                    Hc = Hb
                                else:
                                    ug[i] = ui
                            else:
                                Hc = polish(x, ug, i, a, c_, sp, dv, w, h[j], lam, Hc)
                                ui = ug[i]
                            cu[i] = ui
                    # every control within SNAP spacings of a bound on it, whichever point was kept
                    # (the active-bound flags below compare exactly)
                    for i in range(ng):
                        sp = (hi[i] - lo[i]) / max(points[i] - 1, 1)
                        ui = cu[i]
                        if cu[i] != lo[i] and abs(cu[i] - lo[i]) <= SNAP * sp:
                            cu[i] = lo[i]
                        elif cu[i] != hi[i] and abs(cu[i] - hi[i]) <= SNAP * sp:
                            cu[i] = hi[i]
                        if cu[i] != ui:  # kept on the bound only where H is no worse there
                            Hb = step_h(x, cu, dv, w, h[j], lam)
                            if Hb <= Hc + ROUNDING * (abs(Hc) + 1e-300):
                                Hc = Hb
                            else:
                                cu[i] = ui
                    if Hc < best_H:
                        best_H = Hc
                        best_c = c
                        for i in range(ng):
                            best_u[i] = cu[i]
                            best_lo[i] = lo[i]
                            best_hi[i] = hi[i]
                if best_c < 0:
                    out_fail[b] = j
                    for k in range(j, n):
                        for i in range(nx):
                            out_x[b, k + 1, i] = math.nan
                            out_l[b, k + 1, i] = math.nan
                        for i in range(nu):
                            out_u[b, k, i] = math.nan
                        for i in range(nd):
                            out_d[b, k, i] = math.nan
                    break
                dv = combos[best_c]
                r = arc(x, best_u, dv, w, h[j])
                for i in range(nx):
                    xn[i] = x[i] + r[i]
                cost += r[i_cost]
                fuel += r[i_fuel]
                for i in range(nu):
                    out_u[b, j, i] = r[i_u + i]
                for i in range(nd):
                    out_d[b, j, i] = dv[i]
                for i in range(ng):
                    act_lo[i] = 1.0 if (best_u[i] == best_lo[i] and best_lo[i] != best_hi[i]) else 0.0
                    act_hi[i] = 1.0 if (best_u[i] == best_hi[i] and best_lo[i] != best_hi[i]) else 0.0
                ln = costate_step(x, xn, best_u, dv, w, h[j], lam, act_lo, act_hi)
                for i in range(nx):
                    lam[i] = ln[i]
                    x[i] = xn[i]
                    out_x[b, j + 1, i] = x[i]
                    out_l[b, j + 1, i] = lam[i]
            out_cost[b] = cost
            out_fuel[b] = fuel

    return rollout
