"""EG, epsilon-greedy (paper section 2): a uniform random action with probability eps_t, else the greedy
one; eps_t = max(eps_end, eps_start - t * (eps_start - eps_end) / decay_steps), a fixed decrement per
step. Discrete actions only (DQN, DDQN)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from selflearn.core.registry import ComponentParams
from selflearn.rl.explore.base import Exploration, linear
from selflearn.rl.explore.registry import EXPLORATIONS


class EpsilonParams(ComponentParams):
    """epsilon from 1.0 down to 0.05 over 5000 env steps (runs set the decay to their whole budget)."""

    start: float = Field(1.0, ge=0, le=1)
    end: float = Field(0.05, ge=0, le=1)
    decay_steps: int = Field(5000, ge=0)
    flat_names: ClassVar[dict[str, str]] = {"start": "epsilon_start", "end": "epsilon_end",
                                            "decay_steps": "epsilon_decay_steps"}


@EXPLORATIONS.register("eg", params=EpsilonParams, actions=("discrete",),
                       description="epsilon-greedy, epsilon decreased by a fixed step each env step (dqn, ddqn)")
class EpsilonGreedy(Exploration):
    name = "eg"

    def __init__(self, n_actions: int, rng: np.random.Generator, start: float = 1.0, end: float = 0.05,
                 decay_steps: int = 5000):
        super().__init__(rng)
        self.n_actions, self.start, self.end, self.decay_steps = int(n_actions), start, end, int(decay_steps)

    def level(self, t: int) -> float:
        return linear(t, self.start, self.end, self.decay_steps)

    def select(self, act, x, t):
        if self.rng.random() < self.level(t):          # explore with probability eps_t
            return int(self.rng.integers(self.n_actions))
        return act(x)                                   # else argmax_a Q(s, a)
