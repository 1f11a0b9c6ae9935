"""Bit-flip (paper section 5.1.1; Andrychowicz et al. 2017).

The state is a bit vector of length n that starts at all zeros; action k flips bit k. The episode asks
for a target vector, taken either from a fixed, seeded look-up table per n (the paper, ``target="table"``)
or drawn per episode (the HER paper, ``target="random"``).

Rewards (paper), ``bitflip_reward``, the one definition that the env's ``step`` and ``compute_reward``,
the lockstep vector env and the lockstep hindsight relabelling all call:
    non-shaped: r = +1 if s' == target else -1
    shaped:     r = (number of bits of s' equal to the target) / (n - 1)      (for n = 1 we divide by 1)

Training episodes last ``max_steps`` = 200 flips (paper); ``end_on_success`` ends them at the target
instead. With ``goal_conditioned=True`` the observation is the Gymnasium-Robotics dict
(``observation``, ``achieved_goal``, ``desired_goal``) and ``compute_reward`` recomputes rewards for
relabelled goals, as hindsight replay needs.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydantic import Field

from selflearn.envs.registry import ENVS, EnvSpec
from selflearn.core.errors import UserError
from selflearn.core.registry import ComponentParams

REWARDS = ("non-shaped", "shaped")
TARGETS = ("table", "random")
TABLE_SEED = 20200222  # the look-up table is fixed for every n: same targets on every machine


def bitflip_reward(achieved: Any, desired: Any, shaped: Any, divisor: Any) -> Any:
    """The bit-flip reward of bit vectors ``achieved`` against ``desired`` (0/1 along the last axis, any
    leading axes), float64: shaped, the bits equal to ``desired`` / ``divisor``; non-shaped, +1 where every
    bit is equal, else -1. ``shaped`` (a bool) and ``divisor`` may be arrays that broadcast against the
    leading axes (one reward mode per lockstep agent)."""
    equal = np.asarray(achieved) == np.asarray(desired)
    shaped = np.asarray(shaped)
    if shaped.all():
        return equal.sum(axis=-1) / divisor
    reached = np.where(equal.all(axis=-1), 1.0, -1.0)
    if not shaped.any():
        return reached
    return np.where(shaped, equal.sum(axis=-1) / divisor, reached)


def table_target(n_bits: int, seed: int = TABLE_SEED) -> np.ndarray:
    """The paper's fixed target for length n: seeded per n, never all zeros (that would be the start)."""
    rng = np.random.default_rng([seed, n_bits])
    while True:
        target = rng.integers(0, 2, size=n_bits, dtype=np.int8)
        if target.any():
            return target


class BitFlipEnv(gym.Env):
    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        n_bits: int = 8,
        target: str = "table",
        reward: str = "non-shaped",
        goal_conditioned: bool = False,
        max_steps: int = 200,
        end_on_success: bool = False,
        render_mode: str | None = None,
    ):
        if not isinstance(n_bits, (int, np.integer)) or n_bits < 1:
            raise UserError(f"n_bits must be a positive integer, got {n_bits!r}")
        if target not in TARGETS:
            raise UserError(f"unknown bit-flip target {target!r}; choose one of: {', '.join(TARGETS)}")
        if reward not in REWARDS:
            raise UserError(f"unknown reward {reward!r}; choose one of: {', '.join(REWARDS)}")
        if max_steps < 1:
            raise UserError(f"max_steps must be >= 1, got {max_steps}")
        self.n_bits = int(n_bits)
        self.target_mode = target
        self.reward_mode = reward
        self.goal_conditioned = goal_conditioned
        self.max_steps = int(max_steps)
        self.end_on_success = end_on_success
        self.render_mode = render_mode
        self.shaping_divisor = float(max(self.n_bits - 1, 1))  # the shaped reward's n - 1 (1 for n = 1)

        bits = spaces.MultiBinary(self.n_bits)
        if goal_conditioned:
            self.observation_space = spaces.Dict(
                {"observation": bits, "achieved_goal": spaces.MultiBinary(self.n_bits),
                 "desired_goal": spaces.MultiBinary(self.n_bits)}
            )
        else:
            self.observation_space = bits
        self.action_space = spaces.Discrete(self.n_bits)
        self.state = np.zeros(self.n_bits, dtype=np.int8)
        self.goal = table_target(self.n_bits)
        self.steps = 0

    # -- the reward function, shared by step() and hindsight relabelling ---------------------------
    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray | float:
        """``bitflip_reward`` in this env's reward mode: a float for one goal, float32 for a batch."""
        reward = bitflip_reward(achieved_goal, desired_goal, self.reward_mode == "shaped", self.shaping_divisor)
        return reward.astype(np.float32) if reward.ndim else float(reward)

    def is_success(self, achieved_goal: Any, desired_goal: Any) -> bool:
        return bool(np.array_equal(achieved_goal, desired_goal))

    def _obs(self):
        if self.goal_conditioned:
            return {"observation": self.state.copy(), "achieved_goal": self.state.copy(),
                    "desired_goal": self.goal.copy()}
        return self.state.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = np.zeros(self.n_bits, dtype=np.int8)
        if self.target_mode == "random":
            while True:  # a target equal to the all-zero start would be solved by doing nothing
                self.goal = self.np_random.integers(0, 2, size=self.n_bits, dtype=np.int8)
                if self.goal.any():
                    break
        else:
            self.goal = table_target(self.n_bits)
        self.steps = 0
        return self._obs(), {"is_success": False}

    def step(self, action):
        action = int(action)
        if not 0 <= action < self.n_bits:
            raise ValueError(f"action {action} outside Discrete({self.n_bits})")
        self.state[action] ^= 1
        self.steps += 1
        success = self.is_success(self.state, self.goal)
        reward = float(self.compute_reward(self.state, self.goal))
        terminated = bool(success and self.end_on_success)
        truncated = bool(self.steps >= self.max_steps and not terminated)
        return self._obs(), reward, terminated, truncated, {"is_success": success}

    def render(self):
        return "".join(map(str, self.state)) + " -> " + "".join(map(str, self.goal))


# -- the ``bitflip`` alias: the paper's options and protocol limits ---------------------------------------
class BitFlipOptions(ComponentParams):
    """Bit-flip options of a run (paper section 5.1.1): shaped reward, n = 8, the look-up-table target."""

    reward: Literal["shaped", "non-shaped"] = "shaped"
    n_bits: int = Field(8, ge=1)
    target: Literal["table", "random"] = "table"
    end_on_success: bool = False


TRAIN_FLIPS = 200  # paper 5.1.1: an episode is 200 flips


@ENVS.register("bitflip", params=BitFlipOptions, goal_option=True, states="discrete", default_explore={"ddpg": "egc"},
               description="n bits from zeros to a target; Discrete(n) actions; 200 flips per episode "
                           "(goal-conditioned automatically for --memory her)")
def bitflip_alias(options: BitFlipOptions, *, max_episode_steps: int | None, eval_max_steps: int | None,
                  goal_conditioned: bool, evaluation: bool) -> EnvSpec:
    """Training: ``max_episode_steps`` (200) flips. The greedy test: the target within ``eval_max_steps``
    (n) flips, ending on success."""
    if evaluation:
        limit, end = eval_max_steps or options.n_bits, True
    else:
        limit, end = max_episode_steps or TRAIN_FLIPS, options.end_on_success
    return EnvSpec("selflearn/BitFlip-v0", dict(n_bits=options.n_bits, target=options.target, reward=options.reward,
                                                 goal_conditioned=goal_conditioned, end_on_success=end),
                   limit=limit, limit_kwarg="max_steps")
