"""selflearn: agents that learn from their own experience.

Part A (``selflearn.rl``): Q-learning methods x replay memories x exploration functions, after
"Evaluation of Reinforcement Learning Methods for a Self-learning System" (ICAART 2020).
Part B (``selflearn.plan``, ``selflearn.pgp``): POMCPOW and preference-guided POMCPOW (CoRL 2023).
"""

__version__ = "0.1.0"

from selflearn import envs as _envs  # noqa: F401  (registers the selflearn/ Gymnasium ids)
from selflearn.agent import Agent  # noqa: E402,F401  (the public agent API; imports torch only on use)
from selflearn.plan.registry import DOMAINS as _DOMAINS, PLANNERS as _PLANNERS  # noqa: E402

# the root may name every layer: the shipped domains and planners are found from the public API too
# (scanned lazily, on the first lookup of a name not registered yet; pomcpow alone never imports torch)
_DOMAINS.discover("selflearn.envs")
_PLANNERS.discover("selflearn.pgp")
