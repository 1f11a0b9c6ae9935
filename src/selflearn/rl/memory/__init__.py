"""Replay memories by name: ``expr`` (uniform), ``prank``, ``pprop`` (prioritized), ``her``, ``hergd``.

``build_memory`` is the one place that turns a name into a memory; the hindsight ones wrap a base
sampler (``base`` in {expr, prank, pprop}), e.g. the paper's HERGD(PPROP) is ``build_memory("hergd",
base="pprop", ...)``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from selflearn.errors import UserError, unknown
from selflearn.rl.memory.base import Batch, ReplayMemory, Storage, UniformSampler

BASE_MEMORIES = ("expr",)
HINDSIGHT_MEMORIES: tuple[str, ...] = ()
MEMORIES = BASE_MEMORIES + HINDSIGHT_MEMORIES


def make_sampler(name: str, capacity: int, **params: Any):
    if name == "expr":
        return UniformSampler()
    raise unknown("memory", name, BASE_MEMORIES)


def build_memory(name: str, env: gym.Env, capacity: int, base: str = "expr", seed: int | None = None,
                 **params: Any) -> ReplayMemory:
    if name not in MEMORIES:
        raise unknown("memory", name, MEMORIES)
    if name in BASE_MEMORIES:
        return ReplayMemory(env.observation_space, env.action_space, capacity,
                            sampler=make_sampler(name, capacity, **params), seed=seed)
    raise UserError(f"memory {name!r} is not built yet")  # pragma: no cover


__all__ = ["Batch", "ReplayMemory", "Storage", "UniformSampler", "build_memory", "MEMORIES", "BASE_MEMORIES",
           "HINDSIGHT_MEMORIES", "make_sampler"]
