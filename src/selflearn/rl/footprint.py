"""The memory a Part A run will allocate, estimated from its config and its env's spaces before anything
is allocated, so that a run that cannot fit (``--capacity 100000000000``, ``--hidden 200000,200000``,
``--n-bits 100000``) is one line instead of a MemoryError later.

The estimate counts the two big allocations, as float32 / int64 arrays:

* the replay memory: ``capacity x (2 obs + 2 goal + action + reward + done)`` values plus three int64
  bookkeeping arrays per slot, and two float64 priority trees of ``2 x capacity`` for the prioritized
  samplers (an upper bound for the rank-based one);
* the networks: each ``input -> hidden... -> output`` MLP's weights counted five times (the network, its
  target copy, the gradients and Adam's two moments), two MLPs (actor and critic) for an actor-critic
  method, plus one mini-batch of inputs for each.

It is an estimate to the right order of magnitude, not an exact byte count; the check refuses a run
planned above :data:`selflearn.core.limits.MEMORY_SHARE` of the memory this machine has available.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from selflearn.core.limits import check_memory

F32, I64, F64 = 4, 8, 8
NETWORK_COPIES = 5  # weights, target copy, gradients, Adam's first and second moments


def flat_size(space: spaces.Space) -> int:
    if isinstance(space, spaces.Dict):
        return sum(flat_size(s) for s in space.spaces.values())
    if isinstance(space, spaces.Discrete):
        return 1
    return int(np.prod(space.shape)) if space.shape else 1


def mlp_params(in_dim: int, out_dim: int, hidden: Sequence[int]) -> int:
    sizes = [int(in_dim), *[int(h) for h in hidden], int(out_dim)]
    return sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))


def replay_bytes(capacity: int, obs_dim: int, goal_dim: int, action_dim: int, prioritized: bool) -> int:
    per_slot = (2 * obs_dim + 2 * goal_dim + action_dim + 2) * F32 + 3 * I64
    trees = 2 * (2 * capacity) * F64 if prioritized else 0
    return int(capacity) * per_slot + trees


def network_bytes(input_dim: int, action_size: int, hidden: Sequence[int], actor_critic: bool, batch_size: int) -> int:
    if actor_critic:
        params = mlp_params(input_dim, action_size, hidden) + mlp_params(input_dim + action_size, 1, hidden)
    else:
        params = mlp_params(input_dim, action_size, hidden)
    activations = int(batch_size) * (input_dim + sum(int(h) for h in hidden) + action_size) * F32 * 4
    return NETWORK_COPIES * params * F32 + activations


def estimate_run_bytes(env: Any, capacity: int, hidden: Sequence[int], batch_size: int, actor_critic: bool,
                       prioritized: bool) -> dict[str, int]:
    """``{"replay": bytes, "networks": bytes}`` for a run on ``env`` (its method-side action space)."""
    obs_space = env.observation_space
    if isinstance(obs_space, spaces.Dict) and "desired_goal" in obs_space.spaces:
        obs_dim, goal_dim = flat_size(obs_space["observation"]), flat_size(obs_space["desired_goal"])
    else:
        obs_dim, goal_dim = flat_size(obs_space), 0
    act = env.action_space
    action_dim = 1 if isinstance(act, spaces.Discrete) else flat_size(act)
    action_size = int(act.n) if isinstance(act, spaces.Discrete) else flat_size(act)
    input_dim = obs_dim + goal_dim + 1  # + the goal-known flag of HERGD, at most
    return {"replay": replay_bytes(capacity, obs_dim, goal_dim, action_dim, prioritized),
            "networks": network_bytes(input_dim, action_size, hidden, actor_critic, batch_size)}


def check_run_fits(env: Any, capacity: int, hidden: Sequence[int], batch_size: int, actor_critic: bool,
                   prioritized: bool, available: int | None = None) -> dict[str, int]:
    """Refuse (one UserError) a run whose estimate does not fit; returns the estimate."""
    est = estimate_run_bytes(env, capacity, hidden, batch_size, actor_critic, prioritized)
    if est["replay"] >= est["networks"]:
        fix = (f"lower --capacity (now {capacity}) or use a smaller observation "
               f"({flat_size(env.observation_space)} values per step)")
        what = "the replay memory"
    else:
        fix = f"use narrower --hidden layers (now {','.join(str(int(h)) for h in hidden)})"
        what = "the networks"
    check_memory(est["replay"] + est["networks"], f"this run ({what} mostly)", fix, available=available)
    return est


__all__ = ["check_run_fits", "estimate_run_bytes", "mlp_params", "network_bytes", "replay_bytes"]
