"""The memory registry: base samplers and relabelling transforms, after TorchRL's replay buffers.

Two roles, said by each entry's info ``role``:

* ``role="base"``: a *sampler* (EXPR uniform, PRANK, PPROP, or a user's own), built as
  ``obj(capacity=..., total_steps=..., **params)``; it has ``on_add(index)``, ``sample(size, batch_size,
  rng) -> (indices, weights)``, ``update_priorities(indices, td)``, ``state_dict()`` and
  ``load_state_dict(state)``. Used alone it becomes ``ReplayMemory(storage + sampler)``.
* ``role="transform"``: a relabelling memory over a base sampler (HER, HERGD), built as
  ``obj(env, sampler, capacity=..., seed=..., **params)``; it is a whole memory (``policy_input``,
  ``add``, ``end_episode``, ``sample``, ``update_priorities``, ``state_dict``...).

``needs`` says what observation a memory is valid for: ``"flat"`` (Box, Discrete, MultiBinary or
MultiDiscrete) or ``"goal"`` (the goal-conditioned dict observation with ``compute_reward``); the run
builder checks it, once, in ``selflearn.rl.rules``.
"""

from __future__ import annotations

from typing import Any

from selflearn.core.registry import Registry, class_with

SAMPLER_METHODS = ("on_add", "sample", "update_priorities", "state_dict", "load_state_dict")
TRANSFORM_METHODS = ("policy_input", "add", "end_episode", "sample", "update_priorities", "state_dict", "load_state_dict")
MEMORIES: Registry[Any] = Registry(
    "memory",  # discovers its package: rl/memory/__init__.py
    contract=class_with(*SAMPLER_METHODS, by_role={"transform": TRANSFORM_METHODS}),
    what=f"a sampler class ({', '.join(SAMPLER_METHODS)}) or, with registry_info role 'transform', a relabelling "
         f"memory class ({', '.join(TRANSFORM_METHODS)})")


def base_names() -> list[str]:
    return MEMORIES.names(role="base")


def transform_names() -> list[str]:
    return MEMORIES.names(role="transform")


__all__ = ["MEMORIES", "base_names", "transform_names"]
