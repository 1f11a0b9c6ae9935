"""Build a run's parts from its ``RunConfig``: env (+ the paper's action conversion), memory, method,
exploration. The one registry every protocol goes through; impossible combinations are refused here
with the list of what would work.

Action conversions (paper 5.1.1 and 5.1.2), as a thin ``gym.ActionWrapper`` so that the trainer, the
memory and the method see only the *method's* action space:

* DQN / DDQN on a 1-D ``Box``: ``Discrete(21)``, 21 evenly spaced values from low to high (on the
  paper's pendulum: torques -1.0, -0.9, ..., 1.0). A multi-dimensional Box is refused.
* DDPG on ``Discrete(n)``: one value v in [-1, 1], split into n equal sections (section k -> action k).
* DDPG on a ``Box``: the actor's [-1, 1]^d rescaled to [low, high] (nothing to do when already [-1, 1]).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from selflearn.envs.bitflip import BitFlipEnv
from selflearn.envs.pendulum import PaperPendulumEnv
from selflearn.errors import UserError
from selflearn.rl.config import RunConfig
from selflearn.rl.explore import Exploration, build_exploration
from selflearn.rl.memory import build_memory
from selflearn.rl.methods import DISCRETE_METHODS, build_method

N_TORQUES = 21  # paper 5.1.2: "21 nodes ... starting from -1.0, with a step size of 0.1, to 1.0"
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
GOAL_ENVS_HINT = ("bitflip (built goal-conditioned automatically) or a Gymnasium env whose observation is a Dict "
                  "of observation/achieved_goal/desired_goal with compute_reward")


def is_goal_space(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Dict) and all(k in space.spaces for k in GOAL_KEYS)


class ActionAdapter(gym.ActionWrapper):
    """Maps the method's action to the env's action (see the module docstring). Forwards
    ``compute_reward`` of goal-conditioned envs, which hindsight relabelling needs."""

    def __init__(self, env: gym.Env, action_space: spaces.Space, convert, kind: str):
        super().__init__(env)
        self.action_space = action_space
        self._convert = convert
        self.kind = kind

    def action(self, action: Any) -> Any:
        return self._convert(action)

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None):
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)


def torque_values(low: float, high: float, n: int = N_TORQUES) -> np.ndarray:
    return np.linspace(low, high, n, dtype=np.float32)


def section_index(v: float, n: int) -> int:
    """Paper 5.1.1: [-1, 1] split into n equal sections; section k (from the left) means action k."""
    return min(max(int((float(v) + 1.0) * 0.5 * n), 0), n - 1)


def adapt_actions(env: gym.Env, method: str) -> gym.Env:
    space = env.action_space
    discrete_method = method in DISCRETE_METHODS
    if isinstance(space, spaces.Discrete):
        n, start = int(space.n), int(space.start)
        if discrete_method:
            if start == 0:
                return env
            return ActionAdapter(env, spaces.Discrete(n), lambda a: int(a) + start, "offset")
        return ActionAdapter(env, spaces.Box(-1.0, 1.0, (1,), np.float32),
                             lambda v: start + section_index(np.asarray(v).reshape(-1)[0], n), "sections")
    if isinstance(space, spaces.Box):
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise UserError(f"action space {space} has infinite bounds; dqn, ddqn and ddpg need a bounded Box or Discrete")
        if discrete_method:
            if int(np.prod(space.shape)) != 1:
                raise UserError(f"method {method!r} needs a Discrete or 1-D Box action space, the env has {space}; "
                                f"use --method ddpg for multi-dimensional actions")
            values = torque_values(float(low.reshape(-1)[0]), float(high.reshape(-1)[0]))
            table = [v.reshape(space.shape).astype(space.dtype) for v in values]  # preallocated, never mutated
            return ActionAdapter(env, spaces.Discrete(N_TORQUES), lambda i: table[int(i)], "torques")
        flat = spaces.Box(-1.0, 1.0, (int(np.prod(space.shape)),), np.float32)
        if np.all(low == -1.0) and np.all(high == 1.0) and space.shape == flat.shape:
            return ActionAdapter(env, flat, lambda a: a, "identity")
        half, mid, shape, dtype = (high - low) / 2, (high + low) / 2, space.shape, space.dtype
        return ActionAdapter(env, flat, lambda a: (mid + half * np.asarray(a).reshape(shape)).astype(dtype), "rescale")
    raise UserError(f"action space {space} is not supported; use an env with a Discrete or Box action space")


def make_base_env(config: RunConfig, evaluation: bool = False) -> gym.Env:
    """The env itself (no action conversion). ``evaluation=True`` gives the greedy-test version: for
    bit-flip the target must be reached within ``eval_max_steps`` (default n) flips, ending on success."""
    goal = config.memory == "her"  # HER gives the goal to the network; HERGD discovers it (plain observation)
    if config.env == "bitflip":
        if evaluation:
            max_steps, end = config.eval_max_steps or config.n_bits, True
        else:
            max_steps, end = config.max_episode_steps or 200, config.end_on_success
        return BitFlipEnv(n_bits=config.n_bits, target=config.target, reward=config.reward, goal_conditioned=goal,
                          max_steps=max_steps, end_on_success=end)
    if config.env == "pendulum":
        limit = (config.eval_max_steps if evaluation else None) or config.max_episode_steps or 300
        return TimeLimit(PaperPendulumEnv(reward=config.reward), max_episode_steps=limit)
    kwargs: dict[str, Any] = {}
    limit = (config.eval_max_steps if evaluation else None) or config.max_episode_steps
    if limit is not None:
        kwargs["max_episode_steps"] = limit
    try:
        return gym.make(config.env, **kwargs)
    except (gym.error.Error, ImportError, TypeError, AttributeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"unknown environment {config.env!r} ({first}); use bitflip, pendulum or a Gymnasium id "
                        f"such as CartPole-v1 or Pendulum-v1 (module:Id-v0 imports the module first)") from None


def make_env(config: RunConfig, evaluation: bool = False) -> gym.Env:
    env = make_base_env(config, evaluation)
    if config.memory == "her" and not is_goal_space(env.observation_space):
        raise UserError(f"memory {config.memory!r} needs a goal-conditioned env; {config.env!r} has observation space "
                        f"{type(env.observation_space).__name__}; envs that work: {GOAL_ENVS_HINT}")
    return adapt_actions(env, config.method)


def episode_limit(env: gym.Env) -> int | None:
    e: Any = env
    while e is not None:
        if isinstance(e, TimeLimit):
            return int(e._max_episode_steps)
        if isinstance(e, BitFlipEnv):
            return e.max_steps
        e = getattr(e, "env", None)
    return None


def action_size(space: spaces.Space) -> int:
    return int(space.n) if isinstance(space, spaces.Discrete) else int(np.prod(space.shape))


@dataclass
class Parts:
    """Everything one run needs, built from its config."""

    config: RunConfig
    env: gym.Env
    eval_env: gym.Env
    memory: Any
    method: Any
    exploration: Exploration
    total_steps: int


def build(config: RunConfig) -> Parts:
    env = make_env(config)
    eval_env = make_env(config, evaluation=True)
    limit = episode_limit(env) or 1000
    total_steps = config.steps if config.steps is not None else int(config.episodes or 1) * limit
    memory = build_memory(config.memory, env, config.capacity, base=config.memory_base, seed=config.seed,
                          alpha=config.alpha, beta0=config.beta0, her_strategy=config.her_strategy,
                          her_k=config.her_k, total_steps=total_steps)
    if getattr(memory, "requires_goal_env", False) and not is_goal_space(env.observation_space):
        raise UserError(f"memory {config.memory!r} needs a goal-conditioned env; envs that work: {GOAL_ENVS_HINT}")
    torch.manual_seed(config.seed)  # network initialisation
    method = build_method(config.method, memory.input_dim, action_size(env.action_space), hidden=config.hidden,
                          lr=config.lr, gamma=config.gamma, tau=config.tau)
    exploration = build_exploration(config.explore, config.method, action_size(env.action_space),
                                    np.random.default_rng([config.seed, 1]),
                                    **{k: v for k, v in config.to_dict().items() if k.startswith(("epsilon_", "ou"))})
    return Parts(config, env, eval_env, memory, method, exploration, total_steps)
