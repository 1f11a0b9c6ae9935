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


# -- the goal-conditioned pendulum (``pendulum-goal``): HER on the pendulum, as the paper's Figure 8 ----------
class GoalPendulumEnv(PaperPendulumEnv):
    """The paper's pendulum with the goal-conditioned dict observation that hindsight replay (HER) needs.

    ``observation`` is the pendulum's (cos theta, sin theta, theta dot); ``achieved_goal`` the pole's
    direction (cos theta, sin theta) after the step; ``desired_goal`` upright, (1, 0). ``compute_reward``
    is the one reward of a step (so relabelled goals get the rewards a real goal would): non-shaped +1 when
    the achieved direction is within 1 degree of the desired one, else -1 (the paper's non-shaped reward,
    on the state after the action rather than before it); shaped -(angle between them)^2 (the paper ran HER
    with the non-shaped reward only). Physics, torque limit, episode length and start: the paper's pendulum.
    """

    GOAL = np.array([1.0, 0.0], dtype=np.float32)

    def __init__(self, reward: str = "non-shaped", max_torque: float = 1.0, render_mode: str | None = None, g: float = 10.0):
        super().__init__(reward=reward, max_torque=max_torque, render_mode=render_mode, g=g)
        box = self.observation_space
        goal = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": goal, "desired_goal": goal})

    def _goal_obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        obs = np.asarray(obs, dtype=np.float32)
        return {"observation": obs, "achieved_goal": obs[:2].copy(), "desired_goal": self.GOAL.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        a, d = np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64)
        angle = np.abs(np.arctan2(a[..., 1] * d[..., 0] - a[..., 0] * d[..., 1], a[..., 0] * d[..., 0] + a[..., 1] * d[..., 1]))
        r = -(angle ** 2) if self.reward_mode == "shaped" else np.where(angle <= UPRIGHT, 1.0, -1.0)
        return float(r) if np.ndim(r) == 0 else r.astype(np.float32)

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        return self._goal_obs(obs), info

    def step(self, u):
        obs, _, terminated, truncated, info = super().step(u)
        goal_obs = self._goal_obs(obs)
        reward = self.compute_reward(goal_obs["achieved_goal"], goal_obs["desired_goal"])
        info["is_success"] = bool(reward == 1.0) if self.reward_mode != "shaped" else info["is_success"]
        return goal_obs, float(reward), terminated, truncated, info


GOAL_ID = "selflearn/PendulumGoal-v0"


def _register_goal_id() -> None:
    from gymnasium.envs.registration import register, registry

    if GOAL_ID not in registry:
        register(id=GOAL_ID, entry_point="selflearn.envs.pendulum:GoalPendulumEnv", max_episode_steps=EPISODE_STEPS)


_register_goal_id()


@ENVS.register("pendulum-goal", params=PendulumOptions, goal_option=True, states="continuous",
               description="the paper's pendulum with a goal-conditioned observation (upright as the goal) for "
                           "--memory her; non-shaped reward +1 within 1 degree of upright")
def pendulum_goal_alias(options: PendulumOptions, *, max_episode_steps: int | None, eval_max_steps: int | None,
                        goal_conditioned: bool, evaluation: bool) -> EnvSpec:
    """The goal-conditioned pendulum (always the dict observation: only hindsight replay uses this alias)."""
    limit = (eval_max_steps if evaluation else None) or max_episode_steps or EPISODE_STEPS
    return EnvSpec(GOAL_ID, dict(reward=options.reward), limit=limit)
