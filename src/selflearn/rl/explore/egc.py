"""EGC, epsilon-greedy continuous (paper eq. 2): with probability eps_t *every* action component is drawn
uniformly from its own range [a_min, a_max] (here [-1, 1]), else the policy action mu(s). The epsilon
schedule is EG's. Continuous actions (DDPG)."""

from __future__ import annotations

import numpy as np

from selflearn.rl.explore.base import Exploration, linear
from selflearn.rl.explore.eg import EpsilonParams
from selflearn.rl.explore.registry import EXPLORATIONS


@EXPLORATIONS.register("egc", params=EpsilonParams, actions=("continuous",),
                       description="epsilon-greedy continuous: with prob. epsilon every component uniform in its range (ddpg)")
class EpsilonGreedyContinuous(Exploration):
    name = "egc"

    def __init__(self, action_dim: int, rng: np.random.Generator, start: float = 1.0, end: float = 0.05,
                 decay_steps: int = 5000, low: float = -1.0, high: float = 1.0):
        super().__init__(rng)
        self.action_dim, self.start, self.end, self.decay_steps = int(action_dim), start, end, int(decay_steps)
        self.low, self.high = low, high

    def level(self, t: int) -> float:
        return linear(t, self.start, self.end, self.decay_steps)

    def select(self, act, x, t):
        if self.rng.random() < self.level(t):          # paper eq. 2: random a in [a_min, a_max] per component
            return self.rng.uniform(self.low, self.high, size=self.action_dim).astype(np.float32)
        return act(x)                                   # else mu(s)
