"""The ECMS family on a general model: the Hamiltonian minimised causally with constant co-states.

ECMS (4.79)-(4.82) prices the storage's energy with an equivalence factor; on a general model
the factor of each storage state is its co-state ``lambda_i`` (cost units per unit of the
state: ``s = -lambda eps Q_lhv / E`` for an SOE, 4.84), held constant over the cycle. At every
step the controller minimises ``L + lambda^T f`` over the shared candidates of
:mod:`hevoc.ocp.candidates` (every discrete combination; the gridded controls refined by
nested finer grids between their grid neighbours), among those that keep every state within
its bounds over the step (a causal controller keeps its storage in range: when no candidate
does, it takes the one that violates least, and the Solution reports the violation). The final
state is not imposed (a causal strategy cannot); :func:`solve_iecms` takes the co-states from
PMP's ``lambda0`` on the same cycle (the seed's i-ECMS: one piece of knowledge of the future).

Where it is not defined: ECMS needs at least one storage state whose co-state it is given (or,
for i-ECMS, that PMP shoots); a state without a given co-state is priced at zero (it is ignored
by the controller, e.g. a pack temperature whose co-state moves in time), and the Solution's
diagnostics name those states.

Examples
--------
The first 300 s of UDDS with the whole cycle's charge-sustaining co-state (the whole cycle, where
it lands on the initial SOE and is the one-state i-ECMS to 1e-5: tests/integration/test_ocp_ecms.py):

>>> import hevoc
>>> from hevoc.ocp import from_problem
>>> udds_300s = hevoc.cycles.load("udds").head(300)
>>> ocp = from_problem(hevoc.load_problem("ecocar_phev", cycle=udds_300s, mode="cs"))
>>> sol = solve_ecms(ocp, costate_g={"zeta": -2385.6})
>>> round(sol.fuel_g, 1), sol.success
(291.6, True)
"""

from __future__ import annotations

import time

import numpy as np

from .._checks import finite, nearest
from ..errors import ParameterError, UnknownKeyError
from .candidates import step_candidates, unit_grid
from .solution import build_ocp_solution
from ..options import OcpECMSOptions, OcpIECMSOptions, takes

__all__ = ["solve_ecms", "solve_iecms"]

#: the refinement of a gridded control: SECTIONS nested grids of SECTION_POINTS between the
#: neighbours of the best candidate, each shrinking the bracket 16-fold (a coarse spacing of
#: 730 W on the EcoCAR becomes ~0.2 W)
SECTIONS = 3
SECTION_POINTS = 33


def _costates(ocp, costate_g) -> np.ndarray:
    names = ocp.state_names
    if not isinstance(costate_g, dict) or not costate_g:
        raise ParameterError(
            f"ECMS on model '{ocp.model.name}' needs the equivalence co-state of at least one storage state: "
            f"costate_g={{state: g per unit}} with states from {names} (e.g. PMP's lambda0; method 'iecms' takes it "
            "from PMP)")
    lam = np.zeros(len(names))
    for key, value in costate_g.items():
        if key not in names:
            raise UnknownKeyError(f"costate_g: unknown state '{key}'{nearest(key, names)}; states: {', '.join(names)}")
        v = finite(value, f"costate_g['{key}']")
        lam[names.index(key)] = v
    return lam


class _Controller:
    """The causal minimisation of ``cost + lambda^T (x_{k+1} - x_k)`` at one step and state."""

    def __init__(self, ocp, lam, points: int) -> None:
        self.ocp, self.lam, self.points = ocp, lam, points
        self.fn = ocp.functions
        self.combos = ocp.model.discrete_combinations().shape[0]

    def _score(self, k, x, positions):
        """Candidates at ``positions`` (in [0, 1] per gridded control), their score and bound violation."""
        ocp, fn = self.ocp, self.fn
        c = step_candidates(ocp, k, x[:, None], positions=positions)
        dx, cost, _ = fn.numpy("rk4_increment")(x[:, None, None], c.U, c.D, ocp.W[:, k:k + 1, None],
                                                np.array([[[ocp.h_s[k]]]]))
        dx = np.broadcast_to(dx, (fn.nx,) + c.feasible.shape)[:, 0]
        cost = np.broadcast_to(cost[0], c.feasible.shape)[0]
        xn = x[:, None] + dx
        over = np.maximum(0.0, np.maximum(xn - ocp.x_hi[:, k + 1:k + 2], ocp.x_lo[:, k + 1:k + 2] - xn))
        span = np.where(np.isfinite(ocp.x_hi[:, k + 1] - ocp.x_lo[:, k + 1]), ocp.x_hi[:, k + 1] - ocp.x_lo[:, k + 1], 1.0)
        viol = np.sum(over / span[:, None], axis=0)
        ok = c.feasible[0] & np.isfinite(cost) & np.all(np.isfinite(dx), axis=0)
        score = np.where(ok, cost + self.lam @ dx, np.inf)
        return c, score, np.where(ok, viol, np.inf)

    def _pick(self, score, viol):
        keep = viol <= 0.0
        pick = np.where(keep, score, np.inf) if keep.any() else np.where(viol == viol.min(), score, np.inf)
        return int(np.argmin(pick)), pick

    #: steps at which no candidate was admissible (the controller then took the first one)
    no_admissible = 0

    def __call__(self, k, x):
        ng = len(self.fn.gridded)
        grid = unit_grid(ng, self.points)
        c, score, viol = self._score(k, x, grid)
        j, pick = self._pick(score, viol)
        if not np.isfinite(pick[j]):
            self.no_admissible += 1
        G = grid.shape[1]
        if ng == 1 and G > 2 and np.isfinite(pick[j]):
            # nested grids between the neighbours of the best candidate (every discrete combination):
            # each shrinks the bracket by (SECTION_POINTS - 1) / 2, and a kink of H (a limit, the
            # start of braking) is found as well as a smooth minimum
            g = j % G
            a, b = grid[0, max(g - 1, 0)], grid[0, min(g + 1, G - 1)]
            for _ in range(SECTIONS):
                pts = np.linspace(a, b, SECTION_POINTS)
                c, score, viol = self._score(k, x, pts[None, :])
                j, pick = self._pick(score, viol)
                f = j % SECTION_POINTS
                a, b = pts[max(f - 1, 0)], pts[min(f + 1, SECTION_POINTS - 1)]
        return c.U[:, 0, j], c.D[:, 0, j]


@takes(OcpECMSOptions)
def solve_ecms(ocp, *, costate_g: dict | None = None, control_points: int = 101):
    """ECMS on a general OCP with constant equivalence co-states (see the module docstring).

    Parameters
    ----------
    ocp : OCP
    costate_g : dict
        ``{state: co-state}`` in cost units per unit of the state (negative for a storage whose
        energy is worth fuel); unnamed states are priced at zero. None: on a one-state problem
        with a final target (fixed or a window), the constant that lands on it, shot as PMP's
        ``lambda0`` in PMP's compiled rollout with the co-state held
        (:func:`hevoc.ocp.pmp.constant.solve_ecms_shot`); otherwise an error that says so.
    control_points : int
        Grid values per gridded control before the refinement (>= 2).

    Returns
    -------
    Solution
        ``method="ecms"``; the co-state columns hold the constant co-states used.
    """
    t0 = time.perf_counter()
    if costate_g is None and _has_target(ocp):
        from .pmp.constant import solve_ecms_shot

        return solve_ecms_shot(ocp, control_points=control_points)
    lam = _costates(ocp, costate_g)
    return _rollout(ocp, lam, int(control_points), "ecms", t0, {"costate_g": dict(costate_g)})


def _has_target(ocp) -> bool:
    """One storage state with a final target (a fixed value or a window) and a co-state to tune:
    ECMS then shoots its constant co-state onto it (:mod:`hevoc.ocp.pmp.constant`)."""
    return ocp.functions.nx == 1 and ocp.final_kind[ocp.state_names[0]] in ("fixed", "window")


@takes(OcpIECMSOptions)
def solve_iecms(ocp, *, costate_g: dict | None = None, control_points: int = 101):
    """i-ECMS (4.84) on a general OCP: ECMS with the co-states of PMP's ``lambda0`` on the same
    cycle (computed when ``costate_g`` is not given; states PMP finds to be sinks get zero)."""
    t0 = time.perf_counter()
    if costate_g is None:
        from .pmp import solve_pmp

        costate_g = dict(solve_pmp(ocp).lambda0)
    lam = _costates(ocp, costate_g)
    return _rollout(ocp, lam, int(control_points), "iecms", t0, {"costate_g": dict(costate_g)})


def _rollout(ocp, lam, points, method, t0, diagnostics):
    fn = ocp.functions
    n = ocp.n_steps
    ctrl = _Controller(ocp, lam, points)
    X = np.zeros((fn.nx, n + 1))
    U = np.zeros((fn.nu, n))
    D = np.zeros((fn.nd, n))
    X[:, 0] = ocp.x0
    for k in range(n):
        U[:, k], D[:, k] = ctrl(k, X[:, k])
        dx, _, _ = fn.numpy("rk4_increment")(X[:, k:k + 1], U[:, k:k + 1], D[:, k:k + 1], ocp.W[:, k:k + 1],
                                             ocp.h_s[k:k + 1][None])
        X[:, k + 1] = X[:, k] + dx[:, 0]
    Lam = np.repeat(lam[:, None], n + 1, axis=1)
    unpriced = [k for i, k in enumerate(ocp.state_names) if lam[i] == 0.0 and not ocp.sinks[i]]
    diagnostics = dict(diagnostics, unpriced_states=unpriced, control_points=points,
                       no_admissible_steps=ctrl.no_admissible)
    status = "causal rollout" + (f"; no admissible control at {ctrl.no_admissible} step(s)" if ctrl.no_admissible else "")
    return build_ocp_solution(ocp, method, X, U, D, Lam, status=status, success=not ctrl.no_admissible, iterations=0,
                              solve_s=time.perf_counter() - t0, diagnostics=diagnostics)
