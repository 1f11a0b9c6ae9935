"""Hindsight replay: HER (Andrychowicz et al., NeurIPS 2017) and the ICAART paper's HERGD.

Both are relabelling *transforms* over any base sampler (uniform EXPR, PRANK or PPROP): the sampler
picks stored transitions (and importance weights), the memory then swaps the goal of a fraction
k / (k + 1) of the batch (k = 4: 80%) for a *virtual goal* and recomputes the reward. Priorities stay
per stored transition: ``update_priorities`` passes the TD errors of the (relabelled) samples straight
to the base sampler. Both memories store observation, achieved goal and desired goal separately and
relabel at sample time, so a goal discovered late (HERGD) reaches all old transitions.

Virtual goal strategies (HER paper, section 4.5), over transitions t of one stored episode [s, e):
    future:  t' uniform in [t, e)   (the default; at or after the transition itself)
    final:   t' = e - 1
    episode: t' uniform in [s, e)   (clipped to what the ring buffer still holds)
    random:  t' uniform over every transition the buffer holds (any episode)
and the virtual goal is the goal *achieved* after step t', i.e. ``next_obs["achieved_goal"]`` of t'. A
running (not yet ended) episode counts as ending at the newest transition.

**HER** (``HindsightMemory``, ``name = "her"``) needs the Gymnasium-Robotics goal-conditioned dict
observation (``observation``, ``achieved_goal``, ``desired_goal``) and the env's ``compute_reward
(achieved_goal, desired_goal, info)``, which recomputes the rewards of relabelled samples, in batch
(``info`` is passed as None). The network input is ``[observation, desired goal]``. Termination is
kept as stored (the HER paper's tasks never terminate); with ``terminate_on_success=True`` (set by
``build_memory`` for an env whose ``end_on_success`` is on), a relabelled sample terminates exactly
when it reaches its goal, i.e. when its recomputed reward equals the reward for reaching the goal.

**HERGD** (``GoalDiscoveryMemory``, ``name = "hergd"``), our reading of the ICAART paper (section 4.1,
with the virtual-goal rule of its section 2.2), for envs that do *not* hand the agent its goal:
  1. A goal is a state: the flattened observation. The goal *achieved* by a transition is its
     next observation. The env's reward is all the agent knows about the main goal.
  2. Discovery: the main goal is unknown until the agent, for the first time, gets a *rewarding* step,
     a reward above ``discovery_threshold`` (default 0: non-shaped bit-flip pays +1 only at the
     target, -1 elsewhere). The next observation of that step becomes the main goal, for good.
  3. Network input: ``[observation, goal slot, known flag]``. Before discovery the goal slot is all
     zeros and the flag 0 ("unknown"); from discovery on the slot holds the discovered goal and the
     flag is 1. This holds when acting (``policy_input``) and for the samples that keep their goal,
     whose reward stays the env's own; so after discovery every old transition is replayed with the
     discovered goal.
  4. Virtual goals are inserted as in HER (same strategies, same k / (k + 1) fraction, from the first
     episode on, before and after discovery), flag 1, and *rewarded with zero*: a sample that reaches
     its virtual goal g (every coordinate within ``goal_tolerance``, default 0: exact) gets reward
     max(r, 0), where r is the env's reward for that step (so reaching a virtual goal pays 0 instead
     of the env's -1, while the real target keeps its +1); a sample that misses g keeps the env's r.
     Termination stays as stored (an episode that really ended keeps ending there).
With a shaped reward every step is "rewarding", so the main goal is discovered at the first step;
the paper's discussion of HER/HERGD with shaped rewards (its section 5.3.1) is consistent with that.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from gymnasium import spaces

from pydantic import Field

from selflearn.core.errors import UserError
from selflearn.core.registry import ComponentParams
from selflearn.rl.memory.base import Batch, Sampler, Storage, UniformSampler, action_field, flat_dim, flatten_obs
from selflearn.rl.memory.registry import MEMORIES

STRATEGIES = ("future", "final", "episode", "random")
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


@dataclass
class HindsightBatch(Batch):
    """A ``Batch`` plus what relabelling did: which samples got a virtual goal, and the goal each used."""

    relabelled: np.ndarray  # (B,) bool
    goal: np.ndarray  # (B, goal_dim) float32: the goal in each sample's network input


def is_goal_space(observation_space: spaces.Space) -> bool:
    """A goal-conditioned observation space: a Dict holding observation, achieved_goal and desired_goal."""
    return isinstance(observation_space, spaces.Dict) and all(k in observation_space.spaces for k in GOAL_KEYS)


def _goal_shape_space(space: spaces.Space, what: str) -> spaces.Space:
    if not isinstance(space, (spaces.Box, spaces.MultiBinary, spaces.MultiDiscrete)):
        raise UserError(f"{what} space must be a Box, MultiBinary or MultiDiscrete for hindsight replay, got {space}")
    return space


class _Hindsight:
    """What HER and HERGD share: storage, base sampler, the relabel fraction and the virtual-goal draw."""

    name = "hindsight"

    def __init__(self, capacity: int, action_space: spaces.Space, goal_fields: dict, sampler: Sampler | None,
                 strategy: str, k: int, seed: int | None):
        """Stores the transition (flat state ``state_dim``, set by the subclass) plus the subclass's goal fields."""
        fields = {
            "obs": ((self.state_dim,), np.float32),
            "next_obs": ((self.state_dim,), np.float32),
            "action": action_field(action_space),
            "reward": ((), np.float32),
            "done": ((), np.float32),
            **goal_fields,
        }
        self.strategy = strategy
        self.k = int(k)
        self.relabel_fraction = self.k / (self.k + 1.0)  # k = 4: 80% of a batch gets a virtual goal
        self.sampler = sampler if sampler is not None else UniformSampler()
        self.rng = np.random.default_rng(seed)
        self.storage = Storage(capacity, fields)

    def __len__(self) -> int:
        return len(self.storage)

    def end_episode(self) -> None:
        self.storage.end_episode()

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        self.sampler.update_priorities(indices, td_errors)

    def _draw(self, batch_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sampled slots, their weights, the relabel mask and, for relabelled ones, the slot t' of the goal."""
        indices, weights = self.sampler.sample(len(self.storage), batch_size, self.rng)
        relabel = self.rng.random(batch_size) < self.relabel_fraction
        st = self.storage
        t = st.absolute[indices]
        end = st.episode_end[indices]
        end = np.where(end < 0, st.total_added, end)  # a running episode ends at the newest transition
        if self.strategy == "future":  # t' uniform in [t, e): at or after the transition
            source = t + (self.rng.random(batch_size) * (end - t)).astype(np.int64)
        elif self.strategy == "final":
            source = end - 1
        elif self.strategy == "episode":
            start = np.maximum(st.episode_start[indices], st.total_added - st.capacity)
            source = start + (self.rng.random(batch_size) * (end - start)).astype(np.int64)
        else:  # random: anywhere in the buffer
            source = self.rng.integers(max(0, st.total_added - st.capacity), st.total_added, size=batch_size)
        source = np.minimum(source, end - 1) if self.strategy != "random" else source  # guard float rounding
        return indices, weights, relabel, st.slot(source)

    def _store(self, **fields: Any) -> None:
        """Store one transition and tell the base sampler about its slot."""
        self.sampler.on_add(self.storage.add(**fields))

    def _inputs(self, indices: np.ndarray, next_state: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Network inputs of the samples and of their next states: ``[state, goal, ...]``, the goal the same in
        both (what follows the goal, HERGD's flag, is the caller's to fill)."""
        sd, gd = self.state_dim, goal.shape[1]
        obs = np.empty((indices.shape[0], self.input_dim), dtype=np.float32)
        next_obs = np.empty_like(obs)
        obs[:, :sd] = self.storage.data["obs"][indices]
        next_obs[:, :sd] = next_state
        obs[:, sd:sd + gd] = goal
        next_obs[:, sd:sd + gd] = goal
        return obs, next_obs

    def _state_extra(self) -> dict[str, np.ndarray]:
        return {}

    def _load_extra(self, state: dict[str, np.ndarray]) -> None:
        pass

    def state_dict(self) -> dict[str, np.ndarray]:
        state = {f"storage.{k}": v for k, v in self.storage.state_dict().items()}
        state.update({f"sampler.{k}": v for k, v in self.sampler.state_dict().items()})
        state.update({f"hindsight.{k}": v for k, v in self._state_extra().items()})
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.storage.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("storage.")})
        self.sampler.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("sampler.")})
        self._load_extra({k[10:]: v for k, v in state.items() if k.startswith("hindsight.")})


class HindsightMemory(_Hindsight):
    """HER over a base sampler, for goal-conditioned dict observations with ``compute_reward``.

    Defaults as in the HER paper: strategy "future", k = 4. The network input is
    ``[flatten(observation), flatten(desired_goal)]``.
    """

    name = "her"

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, capacity: int,
                 compute_reward: Callable[[np.ndarray, np.ndarray, Any], Any], sampler: Sampler | None = None,
                 strategy: str = "future", k: int = 4, seed: int | None = None, terminate_on_success: bool = False):
        self.observation_space = observation_space
        self.state_space = observation_space["observation"]
        self.goal_space = _goal_shape_space(observation_space["desired_goal"], "desired_goal")
        _goal_shape_space(observation_space["achieved_goal"], "achieved_goal")
        self.compute_reward = compute_reward
        self.terminate_on_success = bool(terminate_on_success)
        self.state_dim = flat_dim(self.state_space)
        self.goal_dim = flat_dim(self.goal_space)
        self.input_dim = self.state_dim + self.goal_dim
        super().__init__(capacity, action_space, {
            "desired_goal": ((self.goal_dim,), np.float32),
            "next_achieved_goal": ((self.goal_dim,), np.float32),
        }, sampler, strategy, k, seed)

    def _raw_goal(self, flat: np.ndarray) -> np.ndarray:
        """Batch of flat goals -> the env's own goal shape and dtype, for ``compute_reward``."""
        return flat.reshape((flat.shape[0], *self.goal_space.shape)).astype(self.goal_space.dtype, copy=False)

    def policy_input(self, obs: Any) -> np.ndarray:
        return np.concatenate([flatten_obs(self.state_space, obs["observation"]),
                               flatten_obs(self.goal_space, obs["desired_goal"])])

    def add(self, obs: Any, action: Any, reward: float, next_obs: Any, terminated: bool, info: dict | None = None) -> None:
        self._store(obs=flatten_obs(self.state_space, obs["observation"]),
                    next_obs=flatten_obs(self.state_space, next_obs["observation"]),
                    action=action, reward=reward, done=float(terminated),
                    desired_goal=flatten_obs(self.goal_space, obs["desired_goal"]),
                    next_achieved_goal=flatten_obs(self.goal_space, next_obs["achieved_goal"]))

    def sample(self, batch_size: int) -> HindsightBatch:
        indices, weights, relabel, source = self._draw(batch_size)
        data = self.storage.data
        goal = data["desired_goal"][indices]
        reward = data["reward"][indices]
        done = data["done"][indices]
        sub = np.flatnonzero(relabel)
        if sub.size:
            goal[sub] = data["next_achieved_goal"][source[sub]]  # the virtual goal: achieved after step t'
            achieved = self._raw_goal(data["next_achieved_goal"][indices[sub]])
            # r = compute_reward(achieved goal of s', virtual goal)          (HER, algorithm 1)
            new_reward = np.asarray(self.compute_reward(achieved, self._raw_goal(goal[sub]), None), dtype=np.float32)
            reward[sub] = new_reward.reshape(-1)
            if self.terminate_on_success:
                reached = np.asarray(self.compute_reward(achieved, achieved, None), dtype=np.float32).reshape(-1)
                done[sub] = (reward[sub] >= reached).astype(np.float32)
        obs, next_obs = self._inputs(indices, data["next_obs"][indices], goal)  # network input [state, goal]
        return HindsightBatch(obs=obs, action=data["action"][indices], reward=reward, next_obs=next_obs, done=done,
                              weights=weights, indices=indices, relabelled=relabel, goal=goal)


class GoalDiscoveryMemory(_Hindsight):
    """HERGD over a base sampler: HER whose main goal is discovered (see the module docstring)."""

    name = "hergd"

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, capacity: int,
                 sampler: Sampler | None = None, strategy: str = "future", k: int = 4, seed: int | None = None,
                 discovery_threshold: float = 0.0, goal_tolerance: float = 0.0):
        if goal_tolerance < 0:
            raise UserError(f"goal_tolerance must be >= 0, got {goal_tolerance}")
        self.observation_space = observation_space
        self.state_dim = flat_dim(observation_space)
        self.goal_dim = self.state_dim
        self.input_dim = 2 * self.state_dim + 1  # [observation, goal or zeros, known flag]
        self.discovery_threshold = float(discovery_threshold)
        self.goal_tolerance = float(goal_tolerance)
        self.goal = np.zeros(self.goal_dim, dtype=np.float32)  # "unknown" until discovered
        self.known = False
        self.discovered_at = -1  # absolute step of the discovering transition
        super().__init__(capacity, action_space, {}, sampler, strategy, k, seed)  # a goal is a state: none stored
        self._flag = np.zeros(1, dtype=np.float32)

    def policy_input(self, obs: Any) -> np.ndarray:
        self._flag[0] = float(self.known)
        return np.concatenate([flatten_obs(self.observation_space, obs), self.goal, self._flag])

    def add(self, obs: Any, action: Any, reward: float, next_obs: Any, terminated: bool, info: dict | None = None) -> None:
        next_flat = flatten_obs(self.observation_space, next_obs)
        if not self.known and float(reward) > self.discovery_threshold:
            self.goal = next_flat.copy()  # the first rewarding state becomes the main goal, for good
            self.known = True
            self.discovered_at = self.storage.total_added
        self._store(obs=flatten_obs(self.observation_space, obs), next_obs=next_flat, action=action, reward=reward,
                    done=float(terminated))

    def sample(self, batch_size: int) -> HindsightBatch:
        indices, weights, relabel, source = self._draw(batch_size)
        data = self.storage.data
        next_state = data["next_obs"][indices]
        reward = data["reward"][indices]
        goal = np.empty((batch_size, self.goal_dim), dtype=np.float32)
        goal[:] = self.goal  # the main goal, or zeros while it is unknown
        sub = np.flatnonzero(relabel)
        if sub.size:
            goal[sub] = data["next_obs"][source[sub]]  # virtual goal: the state reached after step t'
            # virtual goals are rewarded with zero: r' = max(r, 0) where s' reaches g, else the env's r
            reached = np.all(np.abs(next_state[sub] - goal[sub]) <= self.goal_tolerance, axis=1)
            reward[sub] = np.where(reached, np.maximum(reward[sub], 0.0), reward[sub])
        obs, next_obs = self._inputs(indices, next_state, goal)  # [state, goal or zeros, known flag]
        obs[:, -1] = np.where(relabel, 1.0, float(self.known))
        next_obs[:, -1] = obs[:, -1]
        return HindsightBatch(obs=obs, action=data["action"][indices], reward=reward, next_obs=next_obs,
                              done=data["done"][indices], weights=weights, indices=indices, relabelled=relabel, goal=goal)

    def _state_extra(self) -> dict[str, np.ndarray]:
        return {"goal": self.goal, "meta": np.array([float(self.known), self.discovered_at], dtype=np.float64)}

    def _load_extra(self, state: dict[str, np.ndarray]) -> None:
        self.goal = np.array(state["goal"], dtype=np.float32)
        self.known = bool(state["meta"][0])
        self.discovered_at = int(state["meta"][1])


__all__ = ["HindsightMemory", "GoalDiscoveryMemory", "HindsightBatch", "STRATEGIES", "is_goal_space"]


# -- the registry entries: HER and HERGD as relabelling transforms over any base sampler ------------------
class HindsightParams(ComponentParams):
    """HER paper defaults: the "future" strategy with k = 4 virtual goals per real one (80% relabelled)."""

    strategy: Literal["future", "final", "episode", "random"] = "future"
    k: int = Field(4, ge=0)
    flat_names: ClassVar[dict[str, str]] = {"strategy": "her_strategy", "k": "her_k"}


@MEMORIES.register("her", params=HindsightParams, role="transform", needs="goal",
                   description="hindsight replay over a base memory (--memory-base); goal-conditioned envs only "
                               "(dict observation + compute_reward)")
def her(env: Any, sampler: Sampler, *, capacity: int, seed: int | None, strategy: str = "future",
        k: int = 4) -> HindsightMemory:
    """HER over ``sampler`` for a goal-conditioned ``env``; a relabelled sample terminates at its goal when
    the env ends episodes on success."""
    return HindsightMemory(env.observation_space, env.action_space, capacity,
                           env.unwrapped.compute_reward, sampler=sampler, strategy=strategy, k=k, seed=seed,
                           terminate_on_success=bool(getattr(env.unwrapped, "end_on_success", False)))


@MEMORIES.register("hergd", params=HindsightParams, role="transform", needs="flat",
                   description="hindsight replay with goal discovery over a base memory; envs that do not give the goal")
def hergd(env: Any, sampler: Sampler, *, capacity: int, seed: int | None, strategy: str = "future",
          k: int = 4) -> GoalDiscoveryMemory:
    """HERGD over ``sampler`` for an env with a plain (flat) observation."""
    return GoalDiscoveryMemory(env.observation_space, env.action_space, capacity, sampler=sampler, strategy=strategy,
                               k=k, seed=seed)
