"""A tiny Gymnasium env that turns non-finite at its 4th step, as a broken simulator would: its observation
(``what="observation"``) or its reward (``what="reward"``) is NaN there."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class NanAtStepFour(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, what: str = "observation"):
        self.what = what
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        nan = self.t == 4
        obs = np.full(2, np.nan if nan and self.what == "observation" else 0.1 * self.t, np.float32)
        reward = float("nan") if nan and self.what == "reward" else 0.0
        return obs, reward, False, self.t >= 20, {}
