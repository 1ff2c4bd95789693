"""``solve_sdp``: a stochastic-DP policy in closed loop on the continuous model.

At each step the controller measures the SOE and the step's power request, reads the genset power
off the policy (bilinear in the SOE grid and the driving states' requests,
:meth:`hevoc.sdp.policy.SDPPolicy.genset_W_at`), and the storage takes the rest through the plant
(:class:`hevoc.closed_loop.Plant`). The policy is trained on cycles other than the problem's own
(:func:`hevoc.sdp.train.train_policy`), or given (an :class:`~hevoc.sdp.policy.SDPPolicy` or the
path of one saved with :meth:`~hevoc.sdp.policy.SDPPolicy.save`).
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from ..closed_loop import Plant, closed_loop_solution
from ..errors import ParameterError
from ..options import SDPOptions, takes
from .policy import SDPPolicy
from .train import train_policy

__all__ = ["solve_sdp", "check_policy"]


def check_policy(problem, policy: SDPPolicy) -> None:
    """Refuse a policy trained for another SOE window, storage or step length."""
    p, m = problem, policy.meta
    z = policy.zeta_grid
    if abs(z[0] - p.zeta_min) > 1e-12 or abs(z[-1] - p.zeta_max) > 1e-12:
        raise ParameterError(f"the SDP policy was trained on the SOE window [{z[0]:g}, {z[-1]:g}]; this problem's is "
                             f"[{p.zeta_min:g}, {p.zeta_max:g}]")
    if "energy_J" in m and abs(m["energy_J"] - p.model.energy_J) > 1e-9 * p.model.energy_J:
        raise ParameterError(f"the SDP policy was trained for a storage of {m['energy_J']:g} J; this problem's holds "
                             f"{p.model.energy_J:g} J")
    h = np.asarray(p.h_s)
    if "step_s" in m and np.max(np.abs(h - m["step_s"])) > 1e-9 * m["step_s"]:
        raise ParameterError(f"the SDP policy's chain has steps of {m['step_s']:g} s; this cycle's steps are "
                             f"{h.min():g} to {h.max():g} s")


@takes(SDPOptions)
def solve_sdp(problem, *, train_cycles=None, policy=None, bins: int = 24, grid_soe: int = 121,
              grid_control: int = 201, terminal_costate_g: float | None = None, band: float | None = None,
              band_penalty: float | None = None):
    """Stochastic dynamic programming in closed loop (see the module notes and :mod:`hevoc.sdp.train`).

    Parameters
    ----------
    problem : hevoc.Problem
    train_cycles : sequence, optional
        Training cycles (built-in names, CSV paths or Cycles); default: the built-in cycles other
        than the problem's own (:func:`hevoc.sdp.train.default_training_cycles`).
    policy : SDPPolicy or path, optional
        A trained policy (then nothing is trained, and the training options must not be given).
    bins, grid_soe, grid_control, terminal_costate_g, band, band_penalty
        Training options (:func:`hevoc.sdp.train.train_policy`).

    Returns
    -------
    Solution
        ``method="sdp"``; ``lambda_g`` the policy's ``dV/dzeta`` at the visited states (g per unit
        SOE). Diagnostics: the training cycles, the chain's size, ``train_s``, ``policy_iterations``,
        ``bms_steps``; ``sol.policy`` is not stored (keep the one you pass, or train with
        :func:`hevoc.sdp.train_policy` and save it).
    """
    t0 = time.perf_counter()
    p = problem
    if policy is not None:
        if train_cycles is not None:
            raise ParameterError("give a trained policy or train_cycles to train one, not both")
        if isinstance(policy, (str, pathlib.Path)):
            policy = SDPPolicy.load(policy)
        if not isinstance(policy, SDPPolicy):
            raise ParameterError(f"policy must be an SDPPolicy or the path of a saved one, got {type(policy).__name__}")
        source = "given"
    else:
        policy = train_policy(p, train_cycles, bins=bins, grid_soe=grid_soe, grid_control=grid_control,
                              terminal_costate_g=terminal_costate_g, band=band, band_penalty=band_penalty)
        source = "trained"
    check_policy(p, policy)
    train_s = time.perf_counter() - t0
    own = set(str(p.cycle.name).split("+"))
    seen = sorted(own & set(policy.meta.get("train_cycles", [])))
    plant = Plant(p)
    N = p.n_steps
    zeta = np.empty(N + 1)
    P = np.empty(N)
    lam = np.full(N + 1, np.nan)
    zeta[0] = p.zeta_initial
    grams = p.formulation.grams_per_unit(p)
    for k in range(N):
        g = policy.genset_W_at(zeta[k], p.P_req_W[k])
        lam[k] = policy.costate_at(zeta[k], p.P_req_W[k]) * grams
        P[k], zeta[k + 1], _ = plant.step(k, zeta[k], p.P_bus_W[k] - g)
    lam[N] = policy.costate_at(zeta[N], p.P_req_W[N - 1]) * grams
    m = policy.meta
    extra = {"policy_source": source, "train_cycles": list(m.get("train_cycles", [])),
             "trained_on_test_cycle": bool(seen), "bins": m.get("bins"), "grid_soe": int(policy.zeta_grid.size),
             "grid_control": m.get("grid_control"), "terminal_costate_g": m.get("terminal_costate_g"),
             "band": m.get("band"), "policy_iterations": m.get("policy_iterations"), "train_s": train_s,
             "bms_steps": plant.bms_steps}
    return closed_loop_solution(p, "sdp", zeta, P, lam, t0, extra, transcription_s=train_s)
