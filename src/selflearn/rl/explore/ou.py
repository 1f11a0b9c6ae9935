"""OU, Ornstein-Uhlenbeck noise (paper eq. 1, Lillicrap et al. 2015), discretised with step dt:

    x_{t+1} = x_t + theta * (mu - x_t) * dt + sigma * sqrt(dt) * N(0, 1),   x_0 = 0 (every episode)

and the action is clip(mu(s) + x_t, -1, 1). Defaults theta = 0.15, sigma = 0.3, mu = 0, dt = 1.
Continuous actions (DDPG)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from selflearn.core.registry import ComponentParams
from selflearn.rl.explore.base import Exploration, OUProcess
from selflearn.rl.explore.registry import EXPLORATIONS


class OUParams(ComponentParams):
    """theta = 0.15, sigma = 0.3, mu = 0, dt = 1 (Lillicrap et al. 2015; the ICAART paper)."""

    theta: float = Field(0.15, ge=0)
    sigma: float = Field(0.3, ge=0)
    mu: float = 0.0
    dt: float = Field(1.0, gt=0)
    flat_names: ClassVar[dict[str, str]] = {"theta": "ou_theta", "sigma": "ou_sigma", "mu": "ou_mu", "dt": "ou_dt"}


@EXPLORATIONS.register("ou", params=OUParams, actions=("continuous",),
                       description="Ornstein-Uhlenbeck noise added to the action (ddpg)")
class OrnsteinUhlenbeck(Exploration):
    name = "ou"

    def __init__(self, action_dim: int, rng: np.random.Generator, theta: float = 0.15, sigma: float = 0.3,
                 mu: float = 0.0, dt: float = 1.0):
        super().__init__(rng)
        self.process = OUProcess(action_dim, theta, sigma, mu, dt, rng)

    def reset(self) -> None:
        self.process.reset()                            # x_0 = 0 at every episode start

    def factor(self, t: int) -> float:
        return 1.0

    def level(self, t: int) -> float:
        return self.factor(t)

    def select(self, act, x, t):
        noise = self.process.sample() * self.factor(t)  # OUA: f(t) * OU_t
        return np.clip(act(x) + noise, -1.0, 1.0).astype(np.float32)

    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "x": self.process.x.tolist()}

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        self.process.x = np.asarray(state["x"], dtype=np.float64)
