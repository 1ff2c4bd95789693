"""Stochastic dynamic programming (seed chapter 3, 3.4): a Markov chain of the driving, a policy over
(SOE x driving state), run in closed loop on cycles it was not trained on.

- :mod:`~hevoc.sdp.markov`: :class:`DrivingChain`, the power-request chain with the trip's end;
- :mod:`~hevoc.sdp.train`: :func:`train_policy`, the stochastic shortest path to the trip's end
  by policy iteration (the formulation and why, in its notes);
- :mod:`~hevoc.sdp.policy`: :class:`SDPPolicy`, the policy and its chain, saved and reloaded as
  ``.npz``;
- :mod:`~hevoc.sdp.solve`: :func:`solve_sdp`, the closed loop.
"""

from .markov import DrivingChain
from .policy import SDPPolicy
from .solve import solve_sdp
from .train import default_training_cycles, train_policy

__all__ = ["solve_sdp", "train_policy", "SDPPolicy", "DrivingChain", "default_training_cycles"]
