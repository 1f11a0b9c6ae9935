"""Q-learning methods by name: ``dqn``, ``ddqn`` (discrete actions) and ``ddpg`` (continuous actions).

Every method has ``act(x)`` (greedy, no autograd), ``update(batch) -> |TD errors|`` (per-sample loss
multiplied by ``batch.weights``), and ``state_dict()`` / ``load_state_dict()`` as tensors + JSON.
"""

from __future__ import annotations

from collections.abc import Sequence

from selflearn.errors import unknown
from selflearn.rl.methods.ddpg import DDPG
from selflearn.rl.methods.ddqn import DDQN
from selflearn.rl.methods.dqn import DQN

METHODS = ("dqn", "ddqn", "ddpg")
DISCRETE_METHODS = ("dqn", "ddqn")


def build_method(name: str, input_dim: int, action_size: int, hidden: Sequence[int] = (64, 64), lr: float = 1e-3,
                 gamma: float = 0.98, tau: float = 1e-3) -> DQN | DDQN | DDPG:
    """``action_size`` is the number of discrete actions (dqn, ddqn) or the action dimension (ddpg)."""
    classes = {"dqn": DQN, "ddqn": DDQN, "ddpg": DDPG}
    if name not in classes:
        raise unknown("method", name, METHODS)
    return classes[name](input_dim, action_size, hidden=hidden, lr=lr, gamma=gamma, tau=tau)


__all__ = ["DQN", "DDQN", "DDPG", "METHODS", "DISCRETE_METHODS", "build_method"]
