"""Point reach: a small goal-conditioned env with continuous states and actions (Gymnasium-Robotics
convention), for trying ``selflearn auto`` on a goal-conditioned problem selflearn was not tuned on.

A point in the square [-1, 1]^2 moves by ``step`` (0.1) * action per step (action in [-1, 1]^2), clipped to the
square. Each episode draws a start and a goal uniformly in the square (at least 0.3 apart). Sparse
reward as in the HER paper's tasks: r = 0 when the point is within ``tolerance`` (0.1) of the goal, else -1;
``info["is_success"]`` says the same. 50 steps per episode, never terminating early.

Registered as ``selflearn/PointReach-v0`` when this module is imported, so
``--env selflearn.envs.reach:selflearn/PointReach-v0`` works wherever a Gymnasium id does.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import register, registry

STEP = 0.1
TOLERANCE = 0.1
MIN_START_DISTANCE = 0.3
EPISODE_STEPS = 50


class PointReachEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, step: float = STEP, tolerance: float = TOLERANCE):
        self.step_size, self.tolerance = float(step), float(tolerance)
        box = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.position = np.zeros(2, np.float32)
        self.goal = np.zeros(2, np.float32)

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> Any:
        """0 within ``tolerance`` of the goal, else -1 (vectorised over leading axes, for HER)."""
        d = np.linalg.norm(np.asarray(achieved_goal, np.float64) - np.asarray(desired_goal, np.float64), axis=-1)
        r = np.where(d <= self.tolerance, 0.0, -1.0).astype(np.float32)
        return r if r.ndim else float(r)

    def _obs(self) -> dict[str, np.ndarray]:
        return {"observation": self.position.copy(), "achieved_goal": self.position.copy(), "desired_goal": self.goal.copy()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        while True:
            self.position = self.np_random.uniform(-1, 1, 2).astype(np.float32)
            self.goal = self.np_random.uniform(-1, 1, 2).astype(np.float32)
            if np.linalg.norm(self.position - self.goal) >= MIN_START_DISTANCE:
                break
        return self._obs(), {"is_success": False}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float32).reshape(2), -1.0, 1.0)
        self.position = np.clip(self.position + self.step_size * a, -1.0, 1.0).astype(np.float32)
        reward = float(self.compute_reward(self.position, self.goal))
        return self._obs(), reward, False, False, {"is_success": reward == 0.0}


if "selflearn/PointReach-v0" not in registry:
    register(id="selflearn/PointReach-v0", entry_point="selflearn.envs.reach:PointReachEnv",
             max_episode_steps=EPISODE_STEPS)
