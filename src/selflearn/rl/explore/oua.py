"""OUA, OU annealed (paper eq. 3): the OU output multiplied by f(t), a factor that decreases linearly from
``start`` (1) to ``end`` (0) over ``decay_steps`` env steps. Continuous actions (DDPG)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from selflearn.rl.explore.base import linear
from selflearn.rl.explore.ou import OrnsteinUhlenbeck, OUParams
from selflearn.rl.explore.registry import EXPLORATIONS


# Same shape as eg.py's EpsilonParams, but a noise factor is not a probability (no upper bound of 1) and sits
# on top of OU's parameters, so the two schedules keep their own fields.
class OUAParams(OUParams):
    """OU's parameters plus the factor f(t): 1 -> 0 over 10000 env steps (runs set it to their budget)."""

    start: float = Field(1.0, ge=0)
    end: float = Field(0.0, ge=0)
    decay_steps: int = Field(10_000, ge=0)
    flat_names: ClassVar[dict[str, str]] = {**OUParams.flat_names, "start": "oua_start", "end": "oua_end",
                                            "decay_steps": "oua_decay_steps"}


@EXPLORATIONS.register("oua", params=OUAParams, actions=("continuous",),
                       description="Ornstein-Uhlenbeck noise scaled by a linearly decreasing factor (ddpg)")
class OrnsteinUhlenbeckAnnealed(OrnsteinUhlenbeck):
    name = "oua"

    def __init__(self, action_dim: int, rng: np.random.Generator, theta: float = 0.15, sigma: float = 0.3,
                 mu: float = 0.0, dt: float = 1.0, start: float = 1.0, end: float = 0.0, decay_steps: int = 10000):
        super().__init__(action_dim, rng, theta, sigma, mu, dt)
        self.start, self.end, self.decay_steps = start, end, int(decay_steps)

    def factor(self, t: int) -> float:
        return linear(t, self.start, self.end, self.decay_steps)   # f(t): linear decrease (paper eq. 3)
