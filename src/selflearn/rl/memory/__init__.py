"""Replay memories by name (``registry.py``): base samplers ``expr`` (uniform), ``prank``, ``pprop``
(prioritized), and relabelling transforms ``her``, ``hergd`` over any base; a new file here that
registers itself is found by name.

``build_memory`` turns names into a memory; the hindsight ones wrap a base sampler, e.g. the paper's
HERGD(PPROP) is ``build_memory("hergd", env, capacity, base="pprop")``. Where each is valid is each
entry's ``needs`` info, checked in ``selflearn.rl.rules``:
    expr, prank, pprop   any env with a Box, Discrete, MultiBinary or MultiDiscrete observation
    her                  goal-conditioned envs: dict observation (observation, achieved_goal,
                         desired_goal) and ``compute_reward``, e.g. ``selflearn/BitFlip-v0`` with
                         ``goal_conditioned=True``
    hergd                envs that do *not* give the goal (a plain observation), e.g. the paper's bit-flip

Prioritized parameters: ``alpha`` (0.6), ``beta0`` (0.4); beta anneals linearly from beta0 to 1 over
``total_steps`` **env steps** (transitions added), and stays at beta0 when ``total_steps`` is None.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from selflearn.core.registry import ComponentParams
from selflearn.rl.memory.base import Batch, ReplayMemory, Storage, UniformSampler
from selflearn.rl.memory.prioritized import PrioritizedParams, ProportionalSampler, RankSampler, SumTree
from selflearn.rl.memory.hindsight import (GoalDiscoveryMemory, HindsightBatch, HindsightMemory,  # noqa: I001 (order = registry order)
                                           HindsightParams)
from selflearn.rl.memory.registry import MEMORIES, base_names, transform_names

MEMORIES.discover("selflearn.rl.memory")  # a new file here that registers itself is found by name


def assemble_memory(env: gym.Env, memory: str, memory_params: ComponentParams, base: str | None,
                    base_params: ComponentParams | None, capacity: int, seed: int | None,
                    total_steps: int | None) -> Any:
    """The memory from validated parts: a base sampler (in a ``ReplayMemory``) or a transform over one.
    Combination rules are the caller's (``selflearn.rl.rules``)."""
    from selflearn.rl.rules import memory_entries

    entry, base_entry = memory_entries(memory, base)
    sampler_entry, sampler_params = (entry, memory_params) if base_entry is None else (base_entry, base_params)
    sampler = sampler_entry.obj(capacity=capacity, total_steps=total_steps,
                                **sampler_entry.make_params(sampler_params).model_dump())
    if base_entry is None:
        return ReplayMemory(env.observation_space, env.action_space, capacity, sampler=sampler, seed=seed)
    return entry.obj(env, sampler, capacity=capacity, seed=seed, **entry.make_params(memory_params).model_dump())


def build_memory(name: str, env: gym.Env, capacity: int, base: str = "expr", seed: int | None = None,
                 total_steps: int | None = None, **flat: Any) -> Any:
    """Build memory ``name`` (over ``base`` for her/hergd) for ``env`` from flat keys (``alpha``, ``beta0``,
    ``her_strategy``, ``her_k``); bad names, values or combinations -> one-line UserError."""
    from selflearn.rl.rules import check_memory_env, memory_entries

    from selflearn.core.errors import UserError

    entry, base_entry = memory_entries(name, base)
    if not hasattr(env, "observation_space") or not hasattr(env, "action_space"):
        raise UserError(f"build_memory needs the env (a gymnasium.Env, for its spaces), got {type(env).__name__}")
    check_memory_env(name, env)
    taken = {*entry.params.flat_keys(), *(base_entry.params.flat_keys() if base_entry is not None else ())}
    unknown = sorted(set(flat) - taken)
    if unknown:   # a typo (alpah=0.6) would otherwise change nothing, silently
        what = name if base_entry is None else f"{name} over {base}"
        raise UserError(f"memory {what} takes no {', '.join(unknown)}; its keys: {', '.join(sorted(taken)) or 'none'}")
    from selflearn.core.limits import check_whole

    capacity = check_whole(capacity, "capacity")
    if total_steps is not None:
        total_steps = check_whole(total_steps, "total_steps")
    if seed is not None:
        from selflearn.core.limits import check_seed

        check_seed(seed, "seed")
    memory_params = _from_flat(entry, flat)
    base_params = _from_flat(base_entry, flat) if base_entry is not None else None
    try:
        return assemble_memory(env, name, memory_params, base, base_params, capacity, seed, total_steps)
    except MemoryError:
        raise UserError(f"a replay memory of {capacity} transitions does not fit in this machine's memory; "
                        f"lower capacity") from None


def _from_flat(entry: Any, flat: Mapping[str, Any]) -> ComponentParams:
    keys = entry.params.flat_keys()
    return entry.make_params({keys[k]: v for k, v in flat.items() if k in keys})


__all__ = ["Batch", "HindsightBatch", "ReplayMemory", "Storage", "UniformSampler", "SumTree", "ProportionalSampler",
           "RankSampler", "HindsightMemory", "GoalDiscoveryMemory", "HindsightParams", "PrioritizedParams", "MEMORIES",
           "assemble_memory", "base_names", "build_memory", "transform_names"]
