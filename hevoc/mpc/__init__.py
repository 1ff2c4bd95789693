"""Model predictive control (seed chapter 3, 3.11-3.12): receding-horizon collocation in closed loop.

- :mod:`~hevoc.mpc.horizon`: the NLP of one horizon, built once (:class:`HorizonNLP`), the
  collocation's interval equations with the horizon's signals as parameters;
- :mod:`~hevoc.mpc.predictors`: what a horizon knows of the future request (perfect, constant
  speed, decaying speed, a callable);
- :mod:`~hevoc.mpc.solve`: :func:`solve_mpc`, the loop (predict, solve warm-started, apply the
  first seconds to the plant :class:`hevoc.closed_loop.Plant`).
"""

from .horizon import HorizonData, HorizonNLP
from .predictors import PREDICTORS, make_predictor
from .solve import solve_mpc, solve_time_figures

__all__ = ["solve_mpc", "HorizonNLP", "HorizonData", "PREDICTORS", "make_predictor", "solve_time_figures"]
