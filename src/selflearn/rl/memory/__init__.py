"""Replay memories by name: ``expr`` (uniform), ``prank``, ``pprop`` (prioritized), ``her``, ``hergd``.

``build_memory`` is the one place that turns a name into a memory; the hindsight ones wrap a base
sampler (``base`` in {expr, prank, pprop}), e.g. the paper's HERGD(PPROP) is ``build_memory("hergd",
env, capacity, base="pprop")``.

Where each is valid:
    expr, prank, pprop   any env with a Box, Discrete, MultiBinary or MultiDiscrete observation
    her                  goal-conditioned envs: dict observation (observation, achieved_goal,
                         desired_goal) and ``compute_reward``, e.g. ``selflearn/BitFlip-v0`` with
                         ``goal_conditioned=True``
    hergd                envs that do *not* give the goal (a plain observation), e.g. the paper's bit-flip

Prioritized parameters: ``alpha`` (0.6), ``beta0`` (0.4); beta anneals linearly from beta0 to 1 over
``total_steps`` **env steps** (transitions added), and stays at beta0 when ``total_steps`` is None.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from selflearn.errors import UserError, unknown
from selflearn.rl.memory.base import Batch, ReplayMemory, Storage, UniformSampler
from selflearn.rl.memory.hindsight import (STRATEGIES, GoalDiscoveryMemory, HindsightBatch, HindsightMemory,
                                           is_goal_env)
from selflearn.rl.memory.prioritized import ProportionalSampler, RankSampler, SumTree

BASE_MEMORIES = ("expr", "prank", "pprop")
HINDSIGHT_MEMORIES = ("her", "hergd")
MEMORIES = BASE_MEMORIES + HINDSIGHT_MEMORIES

# one line each, for ``selflearn list``: where the memory is valid
MEMORY_INFO = {
    "expr": "uniform experience replay; any env",
    "prank": "prioritized replay, rank-based (1/rank of |TD error|); any env",
    "pprop": "prioritized replay, proportional (|TD error| + eps, sum-tree); any env",
    "her": "hindsight replay over a base memory (--memory-base); goal-conditioned envs only (dict observation + compute_reward)",
    "hergd": "hindsight replay with goal discovery over a base memory; envs that do not give the goal",
}

# ``requires_goal_env`` of the class each name builds (base memories are plain ReplayMemory)
MEMORY_CLASSES = {"expr": ReplayMemory, "prank": ReplayMemory, "pprop": ReplayMemory,
                  "her": HindsightMemory, "hergd": GoalDiscoveryMemory}


def make_sampler(name: str, capacity: int, alpha: float = 0.6, beta0: float = 0.4, total_steps: int | None = None,
                 **ignored: Any):
    """The sampler of a base memory: uniform (expr), rank-based (prank) or proportional (pprop)."""
    if name == "expr":
        return UniformSampler()
    if name == "prank":
        return RankSampler(capacity, alpha=alpha, beta0=beta0, total_steps=total_steps)
    if name == "pprop":
        return ProportionalSampler(capacity, alpha=alpha, beta0=beta0, total_steps=total_steps)
    raise unknown("base memory", name, BASE_MEMORIES)


def memory_valid_for(name: str, env: gym.Env) -> bool:
    """Whether ``name`` can be built for ``env`` (what the CLI and grid use to refuse early)."""
    goal_env = is_goal_env(env.observation_space) and hasattr(env.unwrapped, "compute_reward")
    if name == "her":
        return goal_env
    if name == "hergd":
        return not is_goal_env(env.observation_space)
    return not isinstance(env.observation_space, (gym.spaces.Dict, gym.spaces.Tuple))


def build_memory(name: str, env: gym.Env, capacity: int, base: str = "expr", seed: int | None = None,
                 alpha: float = 0.6, beta0: float = 0.4, her_strategy: str = "future", her_k: int = 4,
                 total_steps: int | None = None, **ignored: Any):
    """Build memory ``name`` (over ``base`` for her/hergd) for ``env``; bad names or combinations -> UserError."""
    if name not in MEMORIES:
        raise unknown("memory", name, MEMORIES)
    if base not in BASE_MEMORIES:
        raise unknown("base memory", base, BASE_MEMORIES)
    if name in HINDSIGHT_MEMORIES and her_strategy not in STRATEGIES:
        raise unknown("HER strategy", her_strategy, STRATEGIES)
    obs_space = env.observation_space
    sampler_name = name if name in BASE_MEMORIES else base
    sampler = make_sampler(sampler_name, capacity, alpha=alpha, beta0=beta0, total_steps=total_steps)
    if name in BASE_MEMORIES:
        if isinstance(obs_space, (gym.spaces.Dict, gym.spaces.Tuple)):
            hint = "; for a goal-conditioned env use --memory her" if is_goal_env(obs_space) else ""
            raise UserError(f"memory {name!r} needs a flat observation (Box, Discrete, MultiBinary or MultiDiscrete), "
                            f"got {type(obs_space).__name__}{hint}")
        return ReplayMemory(obs_space, env.action_space, capacity, sampler=sampler, seed=seed)
    if name == "her":
        compute_reward = getattr(env.unwrapped, "compute_reward", None)
        if not is_goal_env(obs_space) or compute_reward is None:
            raise UserError("memory 'her' needs a goal-conditioned env (dict observation with observation, achieved_goal, "
                            "desired_goal, and compute_reward), e.g. selflearn/BitFlip-v0 with goal_conditioned=True; "
                            "on this env use hergd, expr, prank or pprop")
        return HindsightMemory(obs_space, env.action_space, capacity, compute_reward, sampler=sampler,
                               strategy=her_strategy, k=her_k, seed=seed,
                               terminate_on_success=bool(getattr(env.unwrapped, "end_on_success", False)))
    return GoalDiscoveryMemory(obs_space, env.action_space, capacity, sampler=sampler, strategy=her_strategy,
                               k=her_k, seed=seed)


__all__ = ["Batch", "HindsightBatch", "ReplayMemory", "Storage", "UniformSampler", "SumTree", "ProportionalSampler",
           "RankSampler", "HindsightMemory", "GoalDiscoveryMemory", "build_memory", "make_sampler", "memory_valid_for",
           "MEMORIES", "BASE_MEMORIES", "HINDSIGHT_MEMORIES", "MEMORY_INFO", "MEMORY_CLASSES"]
