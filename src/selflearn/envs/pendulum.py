"""The paper's pendulum (section 5.1.2): Gymnasium's pendulum physics with the torque limited to [-1, 1].

Only the torque limit, the episode length (300 steps) and the reward change; the physics is Gymnasium's
``PendulumEnv.step`` itself. The start angle and velocity are random (Gymnasium's reset).

Rewards, both computed on the state the action was applied in (as Gymnasium does):
    shaped:     r = -(theta^2 + 0.1 * thetadot^2 + 0.001 * u^2)          (Gymnasium's; range [-16.27, 0])
    non-shaped: r = +1 if |theta| <= 1 degree (pole upright) else -1
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.pendulum import PendulumEnv, angle_normalize

from selflearn.envs.registry import ENVS, EnvSpec
from selflearn.core.errors import UserError
from selflearn.core.registry import ComponentParams

UPRIGHT = np.deg2rad(1.0)


class PaperPendulumEnv(PendulumEnv):
    def __init__(self, reward: str = "shaped", max_torque: float = 1.0, render_mode: str | None = None, g: float = 10.0):
        if reward not in ("shaped", "non-shaped"):
            raise UserError(f"unknown reward {reward!r}; choose one of: non-shaped, shaped")
        super().__init__(render_mode=render_mode, g=g)
        self.reward_mode = reward
        self.max_torque = float(max_torque)
        self.action_space = spaces.Box(low=-self.max_torque, high=self.max_torque, shape=(1,), dtype=np.float32)

    def step(self, u):
        theta_before = float(self.state[0])
        obs, shaped_reward, terminated, truncated, info = super().step(u)
        upright = abs(angle_normalize(theta_before)) <= UPRIGHT
        info["is_success"] = bool(upright)
        if self.reward_mode == "shaped":
            return obs, float(shaped_reward), terminated, truncated, info
        return obs, 1.0 if upright else -1.0, terminated, truncated, info


# -- the ``pendulum`` alias ---------------------------------------------------------------------------------
class PendulumOptions(ComponentParams):
    """Pendulum options of a run (paper section 5.1.2): the shaped (Gymnasium) reward by default."""

    reward: Literal["shaped", "non-shaped"] = "shaped"


EPISODE_STEPS = 300  # paper 5.1.2: 300 steps per episode


@ENVS.register("pendulum", params=PendulumOptions, states="continuous",
               description="Gymnasium pendulum, torque in [-1, 1], 300 steps, random start")
def pendulum_alias(options: PendulumOptions, *, max_episode_steps: int | None, eval_max_steps: int | None,
                   goal_conditioned: bool, evaluation: bool) -> EnvSpec:
    """Episodes of ``max_episode_steps`` (300) steps; the greedy test's ``eval_max_steps`` if given."""
    limit = (eval_max_steps if evaluation else None) or max_episode_steps or EPISODE_STEPS
    return EnvSpec("selflearn/Pendulum-v0", dict(reward=options.reward), limit=limit)
