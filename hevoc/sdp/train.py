"""Training a stochastic-DP policy: the chain from training cycles, the policy by Howard's policy
iteration on (SOE grid x driving state).

The formulation: a stochastic shortest path to the trip's end
----------------------------------------------------------------
The trip ends at a random time: the chain's absorbing key-off state (:mod:`hevoc.sdp.markov`),
entered with the frequency the training trips end. The policy minimises the expected cost to that
end, the running cost of each step (the problem's own, fuel in g) plus a terminal cost at the end,

    V(z, w) = min_u [ c_w(z, u) + sum_w' T[w, w'] V(z + d_w(z, u), w') + T[w, end] phi(z + d_w(z, u)) ],

with ``d_w, c_w`` the problem's exact arcs of driving state ``w``'s representative step and
``phi(z) = -lambda_hat (z - zeta0) + kappa max(0, |z - zeta0| - band)``: the SOE left at the end is
worth what a unit of stored energy saves on a charge-sustaining trip (``lambda_hat``, the mean
``lambda0`` of the charge-sustaining optima of the training cycles: learned from them, not from
the test cycle), and a charge-sustaining terminal set ``|z - zeta0| <= band`` (``band`` 0.01; none
when the final SOE is free: then the SOE is priced linearly, as the problem's own terminal cost
does) outside which each unit of SOE costs ``kappa = BOUND_PENALTY |lambda_hat|`` more: the set is
a constraint, priced as the SOE window is. A soft set (``kappa = |lambda_hat|``) is not one: the
trip's end is one step in ~700 away, so the policy spends the band and more (UDDS, trained on
HWFET and US06: delta SOE -0.027; 3 and 10 |lambda_hat|: -0.009 and -0.008).

Why not a discounted infinite horizon: a discount factor has no physical meaning for the fuel of a
trip, and a discounted policy with a fuel cost alone uses up the storage (energy spent now is paid
for later, at a discount), so it needs an SOE penalty of its own whose weight is one more tuning.
The shortest path has the same Bellman operator with the chain's continuation probability in
place of the discount, but its terminal cost is the corrected fuel hevoc scores every method by,
and the charge-sustaining condition enters as a terminal set, as in the deterministic problem.

The SOE grid is ``grid_soe`` points on ``[zeta_min, zeta_max]`` (the value interpolated linearly
between them: an interpolated Markov decision process on the grid); a step leaving the window is
charged ``BOUND_PENALTY`` windows' worth of ``|lambda_hat|`` plus its excess priced at the same
rate, so the policy leaves the window only where no control keeps it. Policy iteration alternates
the greedy improvement over each driving state's candidate controls
(:func:`hevoc.candidates.control_candidates` of its representative step) with an exact policy
evaluation, one sparse linear solve (CasADi's CSparse); it stops when the policy no longer changes
(an action changes only for an improvement beyond ``1e-9`` of the cost scale).

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> pol = train_policy(p, ["hwfet", "us06"], bins=12, grid_soe=41, grid_control=41)
>>> pol.meta["train_cycles"], pol.genset_W.shape, pol.meta["policy_iterations"] < 30
(['hwfet', 'us06'], (41, 12), True)
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..candidates import control_candidates
from ..collocation.rows import sparse
from ..errors import ParameterError, SolverError
from .markov import DrivingChain
from .policy import SDPPolicy

__all__ = ["train_policy", "training_problems", "default_training_cycles", "BOUND_PENALTY", "EPA_CYCLES"]

#: the built-in cycles of the light-duty vehicles; by default an SDP of a problem on one of them is
#: trained on the others (the refuse truck's on its own five)
EPA_CYCLES = ("udds", "hwfet", "us06")
TRUCK_CYCLES = ("approach", "route1", "route2", "route3", "return")
#: a step that leaves the SOE window costs this many windows' worth of |lambda_hat| (plus its excess)
BOUND_PENALTY = 10.0
#: policy-iteration limit (it converges in a handful on the shipped problems)
MAX_POLICY_ITERATIONS = 1000


def default_training_cycles(problem) -> list[str]:
    """The built-in cycles other than the problem's own: the other EPA cycles for a light-duty
    vehicle, the other refuse cycles for a cycle of those (with shaft loads)."""
    own = set(str(problem.cycle.name).split("+"))
    pool = TRUCK_CYCLES if problem.cycle.has_shaft_loads or own & set(TRUCK_CYCLES) else EPA_CYCLES
    return [c for c in pool if c not in own]


def training_problems(problem, cycles) -> list:
    """One problem per training cycle (a name, CSV path or Cycle): ``problem``'s model, formulation,
    SOE window and initial SOE on that cycle (requests beyond the powertrain capped)."""
    from .. import cycles as _cycles
    from ..problem import Problem

    out = []
    for c in cycles:
        cyc = c if isinstance(c, _cycles.Cycle) else _cycles.load(c)
        out.append(Problem(problem.model, cyc, problem.formulation, zeta_min=problem.zeta_min,
                           zeta_max=problem.zeta_max, zeta_initial=problem.zeta_initial, cap_power=True,
                           soe_correction_eps=problem.soe_correction_eps, name=f"train-{cyc.name}"))
    return out


def _arcs(q, k, zs, M):
    """Candidates ``U`` (C,), SOE increments and costs (Z, C) and genset powers (C,) of step ``k``
    of problem ``q`` from the SOEs ``zs``; inadmissible or undefined arcs cost ``inf``."""
    U = control_candidates(q, M, k, k + 1)[0]
    brake = q.brake_W(U, k)
    bus = q.P_req_W[k] + brake
    Z = np.repeat(zs[:, None], U.size, axis=1)
    UU = np.broadcast_to(U, Z.shape)
    d, c, _ = q.numpy("arc_increment")(Z, UU, np.broadcast_to(bus, Z.shape), q.t_s[k], q.h_s[k],
                                       q.exogenous()[:, k][:, None, None])
    d = np.broadcast_to(np.asarray(d, float), Z.shape).copy()
    c = np.broadcast_to(np.asarray(c, float), Z.shape).copy()
    bad = ~(np.isfinite(d) & np.isfinite(c))
    if q.soe_dependent_bounds:
        lo, hi = q.numpy("power_bounds")(zs)
        bad |= (UU < np.asarray(lo)[:, None] - 1e-6) | (UU > np.asarray(hi)[:, None] + 1e-6)
    c[bad], d[bad] = np.inf, 0.0
    return U, d, c, bus - U


def _summed(rows, cols, values, n) -> ca.DM:
    """The n x n sparse DM of triplets with duplicate entries summed (``DM.triplet`` keeps one of
    them: an SOE step of zero puts the chain's stay-probability on the identity's diagonal)."""
    key = rows.astype(np.int64) * n + cols
    uniq, inv = np.unique(key, return_inverse=True)
    return sparse(uniq // n, uniq % n, np.bincount(inv, weights=values), (n, n))


def train_policy(problem, train_cycles=None, *, bins: int = 24, grid_soe: int = 121, grid_control: int = 201,
                 terminal_costate_g: float | None = None, band: float | None = None,
                 band_penalty: float | None = None) -> SDPPolicy:
    """Train a stochastic-DP policy for ``problem``'s powertrain and SOE window (module notes).

    Parameters
    ----------
    problem : hevoc.Problem
        Gives the model, formulation, SOE window and initial SOE (its own cycle is not used).
    train_cycles : sequence, optional
        Built-in names, CSV paths or Cycles; default :func:`default_training_cycles`.
    bins : int
        Power-request bins of the chain (fewer where the training requests repeat).
    grid_soe : int
        SOE grid points.
    grid_control : int
        Candidate controls per driving state.
    terminal_costate_g : float, optional
        ``lambda_hat`` in g per unit SOE (default: the mean charge-sustaining ``lambda0`` of the
        training cycles, by collocation).
    band : float, optional
        Half-width of the charge-sustaining terminal set (default 0.01 when the final SOE is fixed,
        none when it is free).
    band_penalty : float, optional
        ``kappa`` in multiples of ``|lambda_hat|`` (default :data:`BOUND_PENALTY`).

    Returns
    -------
    SDPPolicy
    """
    from ..mpc.solve import charge_sustaining_costate_g

    t0 = time.perf_counter()
    p = problem
    cycles = default_training_cycles(p) if train_cycles is None else list(train_cycles)
    if not cycles:
        raise ParameterError("no training cycle: give train_cycles (names, CSV paths or Cycles)")
    train = training_problems(p, cycles)
    names = [q.cycle.name for q in train]
    grams = p.formulation.grams_per_unit(p)
    if terminal_costate_g is None:
        lam_each = [charge_sustaining_costate_g(q) for q in train]
        lam_hat = float(np.mean(lam_each)) / grams
    else:
        lam_each, lam_hat = [], float(terminal_costate_g) / grams
    fixed = p.formulation.final_soe == "fixed"
    band = (0.01 if fixed else None) if band is None else float(band)
    kappa = (BOUND_PENALTY if band_penalty is None else float(band_penalty)) * abs(lam_hat) if band is not None else 0.0
    chain = DrivingChain.estimate(train, bins)
    W = chain.n_bins
    zs = np.linspace(p.zeta_min, p.zeta_max, int(grid_soe))
    Z = zs.size
    dz = zs[1] - zs[0]
    z0 = p.zeta_initial
    window = p.zeta_max - p.zeta_min

    def phi(z):
        out = -lam_hat * (z - z0)
        if band is not None:
            out = out + kappa * np.maximum(0.0, np.abs(z - z0) - band)
        return out

    # the arcs of every (driving state, SOE, candidate): fixed through the iterations
    arcs = [_arcs(train[i], k, zs, int(grid_control)) for i, k in chain.representative_step]
    C = max(a[0].size for a in arcs)
    cost = np.full((W, Z, C), np.inf)
    nxt = np.zeros((W, Z, C))
    gen = np.zeros((W, C))
    for w, (U, d, c, g) in enumerate(arcs):
        cost[w, :, :U.size], nxt[w, :, :U.size], gen[w, :U.size] = c, zs[:, None] + d, g
    excess = np.maximum(nxt - p.zeta_max, p.zeta_min - nxt)
    out = excess > 1e-12
    pen = BOUND_PENALTY * abs(lam_hat) * window
    cost = np.where(out, cost + pen + pen / window * excess, cost)
    nxt = np.clip(nxt, p.zeta_min, p.zeta_max)
    pos = (nxt - p.zeta_min) / dz
    j0 = np.minimum(np.floor(pos).astype(np.int64), Z - 2)
    a = pos - j0
    T = chain.transitions
    stay, end = T[:, :W], T[:, W]
    cost = cost + end[:, None, None] * phi(nxt)  # the terminal cost is part of the step's expected cost
    if not np.all(np.isfinite(np.min(cost, axis=2))):
        w, i = np.argwhere(~np.isfinite(np.min(cost, axis=2)))[0]
        raise SolverError(f"SDP: no admissible control at SOE {zs[i]:.4f} in driving state {w} "
                          f"(request {chain.representative_W[w] / 1e3:.1f} kW)", status="no_admissible_control")
    ww = np.arange(W)[:, None, None]
    V = np.repeat(phi(zs)[:, None], W, axis=1)  # the first greedy policy prices the SOE as at the trip's end
    pol = prev = None
    scale = max(1.0, float(np.nanmax(np.abs(np.where(np.isfinite(cost), cost, 0.0)))))
    rows = np.arange(Z)[None, :] * W + np.arange(W)[:, None]  # (W, Z): the unknown of (z_i, w)
    changes, drops = [], []
    it = 0
    for it in range(1, MAX_POLICY_ITERATIONS + 1):
        M = V @ stay.T  # M[i, w] = sum_w' T[w, w'] V[i, w']
        EV = (1 - a) * M[j0, ww] + a * M[j0 + 1, ww]
        Q = cost + EV
        best = np.argmin(Q, axis=2)
        if pol is not None:
            q_old = np.take_along_axis(Q, pol[..., None], 2)[..., 0]
            q_new = np.take_along_axis(Q, best[..., None], 2)[..., 0]
            best = np.where(q_new < q_old - 1e-9 * scale, best, pol)
            if np.array_equal(best, pol):
                break
        prev, pol = pol, best
        # exact evaluation: (I - P_pi) V = c_pi, P_pi from the interpolation weights and the chain
        jp = np.take_along_axis(j0, pol[..., None], 2)[..., 0]
        ap = np.take_along_axis(a, pol[..., None], 2)[..., 0]
        cp = np.take_along_axis(cost, pol[..., None], 2)[..., 0]
        # unknowns ordered SOE-major (row i W + w): the matrix is then banded (a step moves the SOE by
        # a few grid cells) and CSparse's LU keeps its fill small (measured: 0.06 s against 33 s with
        # the driving state major, 121 x 24 states)
        r = np.repeat(rows[:, :, None], W, axis=2)  # (W, Z, W')
        tw = np.broadcast_to(stay[:, None, :], (W, Z, W))
        col0 = jp[:, :, None] * W + np.arange(W)[None, None, :]
        n = W * Z
        A = _summed(np.concatenate([np.arange(n), r.ravel(), r.ravel()]),
                    np.concatenate([np.arange(n), col0.ravel(), (col0 + W).ravel()]),
                    np.concatenate([np.ones(n), -(tw * (1 - ap)[:, :, None]).ravel(), -(tw * ap[:, :, None]).ravel()]),
                    n)
        v = np.asarray(ca.solve(A, ca.DM(cp.T.ravel()), "csparse")).ravel()
        changes.append(int(np.count_nonzero(best != prev)) if prev is not None else W * Z)
        V_new = v.reshape(Z, W)
        drops.append(float(np.max(V - V_new)) * grams if prev is not None else np.inf)
        V = V_new
    else:
        raise SolverError(f"SDP: policy iteration did not settle in {MAX_POLICY_ITERATIONS} iterations",
                          status="policy_iteration_limit")
    genset = np.take_along_axis(np.broadcast_to(gen[:, None, :], (W, Z, C)), pol[..., None], 2)[..., 0].T
    meta = {
        "problem": p.name, "mode": p.mode, "train_cycles": names, "formulation": "stochastic shortest path to the "
        "trip's end (key-off), terminal cost: SOE priced at lambda_hat plus a charge-sustaining band",
        "terminal_costate_g": lam_hat * grams, "training_costates_g": [float(x) for x in lam_each],
        "band": band, "kappa_g": kappa * grams, "grid_soe": int(Z), "grid_control": int(grid_control),
        "bins": int(W), "step_s": chain.step_s, "zeta_initial": z0, "policy_iterations": it, "policy_changes": changes, "value_drops_g": drops[1:],
        "energy_J": float(p.model.energy_J), "train_s": time.perf_counter() - t0,
        "mean_trip_steps": float(chain.counts.sum() / max(chain.counts[:, -1].sum(), 1.0)),
    }
    return SDPPolicy(zs, chain.representative_W, genset, V, chain.edges_W, T, meta)
