"""Q-learning methods by name: ``dqn``, ``ddqn`` (discrete actions) and ``ddpg`` (continuous actions).

Every method has ``act(x)`` (greedy, no autograd), ``update(batch) -> |TD errors|`` (per-sample loss
multiplied by ``batch.weights``), and ``state_dict()`` / ``load_state_dict()`` as tensors + JSON. Each
registers itself in ``METHODS`` (``registry.py``); a new file in this package is found by name.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from selflearn.rl.methods.dqn import DQN  # noqa: I001  (import order = registry order = the paper's order)
from selflearn.rl.methods.ddqn import DDQN
from selflearn.rl.methods.ddpg import DDPG
from selflearn.rl.methods.registry import METHODS, MethodParams, method_actions

METHODS.discover("selflearn.rl.methods")  # a new file here that registers itself is found by name


def build_method(name: str, input_dim: int, action_size: int, hidden: Sequence[int] = (64, 64), lr: float = 1e-3,
                 gamma: float = 0.98, tau: float = 1e-3, backward: str = "manual") -> Any:
    """``action_size`` is the number of discrete actions (dqn, ddqn) or the action dimension (ddpg)."""
    entry = METHODS.get(name)
    params = entry.make_params(dict(hidden=hidden, lr=lr, gamma=gamma, tau=tau, backward=backward))
    return entry.obj(input_dim, action_size, **params.model_dump())


__all__ = ["DQN", "DDQN", "DDPG", "METHODS", "MethodParams", "build_method", "method_actions"]
