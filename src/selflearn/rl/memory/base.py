"""Replay memory = storage + sampler (+ relabelling transforms), after TorchRL's replay buffers.

* ``Storage`` is a preallocated ring buffer of named numpy fields (oldest overwritten) that also knows
  where every stored transition's episode starts and ends (hindsight relabelling needs that).
* A ``Sampler`` picks indices and importance weights: uniform here, rank- and proportional-prioritized
  in ``prioritized.py``. It hears about new indices (``on_add``) and TD errors (``update_priorities``).
* A ``ReplayMemory`` ties them together and is the only thing the trainer talks to. It also owns the
  *network input*: ``policy_input(raw_obs)`` turns an env observation into the flat float32 vector a
  method sees. Plain memories flatten the observation; hindsight memories (``hindsight.py``) append the
  goal, which is why this lives here and not in the trainer.

The trainer's contract:
    x = memory.policy_input(obs)                          # act on x
    memory.add(obs, action, reward, next_obs, terminated, info)
    memory.end_episode()                                   # after the last step of an episode
    batch = memory.sample(batch_size)                      # Batch of numpy arrays
    td = method.update(batch); memory.update_priorities(batch.indices, td)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from selflearn.rl.memory.registry import MEMORIES


@dataclass
class Batch:
    """What a method's update consumes. ``weights`` are importance-sampling weights (ones if uniform)."""

    obs: np.ndarray  # (B, input_dim) float32
    action: np.ndarray  # (B,) int64 for discrete methods, (B, act_dim) float32 for continuous ones
    reward: np.ndarray  # (B,) float32
    next_obs: np.ndarray  # (B, input_dim) float32
    done: np.ndarray  # (B,) float32: 1 where the episode *terminated* (not truncated): no bootstrap
    weights: np.ndarray  # (B,) float32
    indices: np.ndarray  # (B,) int64 storage indices, for update_priorities


class Storage:
    """Ring buffer of named fields, each preallocated as ``(capacity, *shape)``.

    Episode bookkeeping: ``episode_start[i]`` is the absolute (never wrapped) step counter at which the
    episode of slot i began, ``episode_end[i]`` the absolute counter one past its last step (or -1 while
    the episode is still running). ``absolute[i]`` is slot i's own absolute counter.
    """

    def __init__(self, capacity: int, fields: dict[str, tuple[tuple[int, ...], Any]]):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.data = {name: np.zeros((self.capacity, *shape), dtype=dtype) for name, (shape, dtype) in fields.items()}
        self.absolute = np.full(self.capacity, -1, dtype=np.int64)
        self.episode_start = np.full(self.capacity, -1, dtype=np.int64)
        self.episode_end = np.full(self.capacity, -1, dtype=np.int64)
        self.total_added = 0  # absolute counter of the next transition
        self.current_episode_start = 0

    def __len__(self) -> int:
        return min(self.total_added, self.capacity)

    def slot(self, absolute: np.ndarray | int) -> np.ndarray | int:
        return absolute % self.capacity

    def add(self, **values: Any) -> int:
        index = self.total_added % self.capacity
        for name, value in values.items():
            self.data[name][index] = value
        self.absolute[index] = self.total_added
        self.episode_start[index] = self.current_episode_start
        self.episode_end[index] = -1
        self.total_added += 1
        return index

    def end_episode(self) -> None:
        """Close the running episode: every slot of it learns where it ends."""
        start, end = self.current_episode_start, self.total_added
        first_alive = max(start, end - self.capacity)
        if end > first_alive:
            self.episode_end[np.arange(first_alive, end) % self.capacity] = end
        self.current_episode_start = end

    def get(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        return {name: array[indices] for name, array in self.data.items()}

    def state_dict(self) -> dict[str, np.ndarray]:
        state = {f"field.{k}": v for k, v in self.data.items()}
        state.update(absolute=self.absolute, episode_start=self.episode_start, episode_end=self.episode_end,
                     counters=np.array([self.total_added, self.current_episode_start], dtype=np.int64))
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for k in self.data:
            self.data[k][...] = state[f"field.{k}"]
        self.absolute[...] = state["absolute"]
        self.episode_start[...] = state["episode_start"]
        self.episode_end[...] = state["episode_end"]
        self.total_added, self.current_episode_start = (int(x) for x in state["counters"])


class Sampler(Protocol):
    def on_add(self, index: int) -> None: ...
    def sample(self, size: int, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(indices, importance_weights)`` over the first ``size`` slots."""
        ...
    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None: ...
    def state_dict(self) -> dict[str, np.ndarray]: ...
    def load_state_dict(self, state: dict[str, np.ndarray]) -> None: ...


@MEMORIES.register("expr", role="base", needs="flat",
                   description="uniform experience replay; any env with a flat observation")
class UniformSampler:
    """EXPR: every stored transition equally likely; importance weights are all one."""

    def __init__(self, capacity: int | None = None, total_steps: int | None = None):
        """Takes the arguments every base sampler is built with, and needs none of them."""

    def on_add(self, index: int) -> None:
        pass

    def sample(self, size: int, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        return rng.integers(0, size, size=batch_size), np.ones(batch_size, dtype=np.float32)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        pass

    def state_dict(self) -> dict[str, np.ndarray]:
        return {}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        pass


def flat_dim(space: spaces.Space) -> int:
    """Length of the float vector a network sees for ``space`` (Discrete is one-hot)."""
    return int(spaces.flatdim(space))


def flatten_obs(space: spaces.Space, obs: Any) -> np.ndarray:
    return np.asarray(spaces.flatten(space, obs), dtype=np.float32)


def action_field(action_space: spaces.Space) -> tuple[tuple[int, ...], Any]:
    if isinstance(action_space, spaces.Discrete):
        return (), np.int64
    return tuple(action_space.shape), np.float32


class ReplayMemory:
    """A replay memory over flat observations: storage + sampler. ``UniformSampler`` makes it EXPR."""

    name = "expr"

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, capacity: int,
                 sampler: Sampler | None = None, seed: int | None = None):
        self.observation_space = observation_space
        self.input_dim = flat_dim(observation_space)
        self.sampler = sampler if sampler is not None else UniformSampler()
        self.rng = np.random.default_rng(seed)
        self.storage = Storage(capacity, {
            "obs": ((self.input_dim,), np.float32),
            "action": action_field(action_space),
            "reward": ((), np.float32),
            "next_obs": ((self.input_dim,), np.float32),
            "done": ((), np.float32),
        })

    def __len__(self) -> int:
        return len(self.storage)

    def policy_input(self, obs: Any) -> np.ndarray:
        return flatten_obs(self.observation_space, obs)

    def add(self, obs: Any, action: Any, reward: float, next_obs: Any, terminated: bool, info: dict | None = None) -> None:
        index = self.storage.add(obs=self.policy_input(obs), action=action, reward=reward,
                                 next_obs=self.policy_input(next_obs), done=float(terminated))
        self.sampler.on_add(index)

    def end_episode(self) -> None:
        self.storage.end_episode()

    def sample(self, batch_size: int) -> Batch:
        indices, weights = self.sampler.sample(len(self.storage), batch_size, self.rng)
        d = self.storage.get(indices)
        return Batch(obs=d["obs"], action=d["action"], reward=d["reward"], next_obs=d["next_obs"],
                     done=d["done"], weights=weights, indices=indices)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        self.sampler.update_priorities(indices, td_errors)

    def state_dict(self) -> dict[str, np.ndarray]:
        state = {f"storage.{k}": v for k, v in self.storage.state_dict().items()}
        state.update({f"sampler.{k}": v for k, v in self.sampler.state_dict().items()})
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.storage.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("storage.")})
        self.sampler.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("sampler.")})
