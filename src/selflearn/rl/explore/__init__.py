"""Exploration functions (paper sections 2 and 4), one file each: ``eg.py``, ``egc.py``, ``ou.py``,
``oua.py``; shared pieces in ``base.py``; the registry in ``registry.py`` (a new file here that registers
itself is found by name). Which exploration goes with which method is decided in ``selflearn.rl.rules``.

Validity (paper): EG needs discrete actions, so it goes with DQN and DDQN; EGC, OU and OUA perturb a
continuous action, so they go with DDPG.
"""

from selflearn.rl.explore.base import Exploration, OUProcess, linear, ou_trace
from selflearn.rl.explore.eg import EpsilonGreedy, EpsilonParams
from selflearn.rl.explore.egc import EpsilonGreedyContinuous
from selflearn.rl.explore.ou import OrnsteinUhlenbeck, OUParams
from selflearn.rl.explore.oua import OrnsteinUhlenbeckAnnealed, OUAParams
from selflearn.rl.explore.registry import EXPLORATIONS, valid_for

EXPLORATIONS.discover("selflearn.rl.explore")  # a new file here that registers itself is found by name

__all__ = ["EXPLORATIONS", "EpsilonGreedy", "EpsilonGreedyContinuous", "EpsilonParams", "Exploration", "OUAParams",
           "OUParams", "OUProcess", "OrnsteinUhlenbeck", "OrnsteinUhlenbeckAnnealed", "linear", "ou_trace", "valid_for"]
