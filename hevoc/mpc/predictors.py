"""Predictors of the future power request: what an MPC horizon knows of the cycle ahead.

At node ``k`` a controller has measured the trace so far and the current step (its request is the
driver's demand now, as every causal strategy of hevoc takes it, ECMS included); a predictor gives
the speed at the horizon's later nodes, and the horizon's steps follow from it by the problem's
own discretisation (:func:`hevoc.problem.discretise`: the road load (4.55), the motor limits, the
friction-brake split and the control bounds (4.59) of each step), with the grade, the shaft loads
and the mass of the current step held. Predicted requests beyond what the powertrain can serve are
capped (a prediction cannot make the problem infeasible).

``perfect``
    The true cycle over the horizon (clipped at the cycle's end, which it then knows: the horizon
    ends with the problem's own terminal condition).
``constant``
    Constant speed: the speed at the end of the current step, held.
``decay``
    Exponentially decaying speed, ``v(t) = v_{k+1} exp(-(t - t_{k+1}) / decay_s)`` (the vehicle
    coasts to a stop: a common MPC model of an unknown future).
a callable
    ``f(time_s, speed_mps, horizon_time_s) -> speed_mps``: from the measured history (times and
    speeds up to the end of the current step) the speeds at the horizon's nodes (the first two, the
    current step's, are replaced by the measured ones). It must use the history only.

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> pred = make_predictor(p, "constant")
>>> data = pred.horizon(100, 30)
>>> data.n_active, data.holds_end, round(data.speed_end_mps, 3) == round(float(p.cycle.speed_mps[101]), 3)
(30, False, True)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..cycles import Cycle
from ..errors import ParameterError
from ..problem import discretise
from .horizon import HorizonData

__all__ = ["PREDICTORS", "make_predictor", "Perfect", "SpeedPredictor"]

#: the built-in predictors
PREDICTORS = ("perfect", "constant", "decay")


class Perfect:
    """The true cycle over the horizon (see the module notes)."""

    name = "perfect"

    def __init__(self, problem) -> None:
        self.problem = problem

    def horizon(self, k: int, n: int) -> HorizonData:
        """The horizon of ``n`` steps from node ``k`` (fewer at the cycle's end)."""
        p = self.problem
        end = min(k + n, p.n_steps)
        return HorizonData(p.steps, slice(k, end), holds_end=end == p.n_steps,
                           speed_end_mps=float(p.cycle.speed_mps[end]))


class SpeedPredictor:
    """A predicted speed trace over the horizon, discretised as the problem's own (module notes).

    Parameters
    ----------
    problem : hevoc.Problem
    speeds : callable
        ``speeds(k, horizon_time_s) -> speed_mps`` at the horizon's nodes.
    name : str
    """

    def __init__(self, problem, speeds, name: str) -> None:
        self.problem = problem
        self.name = name
        self._speeds = speeds
        self._spec = dataclasses.replace(problem.spec, cap_power=True)
        cyc = problem.cycle
        h = problem.h_s
        # node times of the horizon beyond the cycle's end continue with its last step
        self._t_ext = lambda k, n: np.concatenate(
            [cyc.time_s[k:k + n + 1], cyc.time_s[-1] + h[-1] * np.arange(1, max(0, k + n + 1 - cyc.time_s.size) + 1)])

    def horizon(self, k: int, n: int) -> HorizonData:
        """The predicted horizon of ``n`` steps from node ``k``."""
        p = self.problem
        cyc = p.cycle
        t = self._t_ext(k, n)
        v = np.asarray(self._speeds(k, t), dtype=float).ravel()
        if v.shape != t.shape or not np.all(np.isfinite(v)):
            raise ParameterError(f"the predictor returned {v.shape[0]} speeds for the {t.size} nodes of the horizon at "
                                 f"t = {t[0]:g} s (one finite speed per node, m/s)")
        v = np.maximum(v, 0.0)
        v[:2] = cyc.speed_mps[k:k + 2]  # the current step is measured
        held = {}
        for label in ("grade_rad", "P_pto_W", "P_acc_W", "mass_kg"):
            sig = getattr(cyc, label)
            if sig is not None:
                held[label] = np.concatenate([sig[k:k + 2], np.full(t.size - 2, sig[k + 1])])
        pred = Cycle(name=f"{cyc.name}@{t[0]:g}s", time_s=t, speed_mps=v, **held)
        steps = discretise(dataclasses.replace(self._spec, cycle=pred))
        return HorizonData(steps, slice(0, n), holds_end=False, speed_end_mps=float(v[-1]))


def make_predictor(problem, predictor, decay_s: float = 20.0):
    """The predictor ``predictor`` (a name of :data:`PREDICTORS` or a callable, module notes) of
    ``problem``; ``decay_s`` the time constant of ``"decay"``."""
    cyc = problem.cycle
    if callable(predictor):
        def speeds(k, t):
            return predictor(cyc.time_s[:k + 2], cyc.speed_mps[:k + 2], t)

        return SpeedPredictor(problem, speeds, getattr(predictor, "__name__", "callable"))
    if predictor == "perfect":
        return Perfect(problem)
    if predictor == "constant":
        return SpeedPredictor(problem, lambda k, t: np.full(t.size, cyc.speed_mps[k + 1]), "constant")
    if predictor == "decay":
        def decay(k, t):
            return cyc.speed_mps[k + 1] * np.exp(-np.maximum(t - t[1], 0.0) / decay_s)

        return SpeedPredictor(problem, decay, "decay")
    from .._checks import nearest

    raise ParameterError(f"unknown predictor {predictor!r}{nearest(str(predictor), PREDICTORS)}; valid: "
                         f"{', '.join(PREDICTORS)} or a callable")
