"""K replay memories of one kind, stored side by side and sampled in one call (``selflearn.rl.lockstep.group``).

Every agent of a lockstep group adds one transition per env step, so the K memories fill in step:
they share the ring-buffer slot of each new transition, and their fields are stored as ``(K, capacity,
...)`` arrays (one fancy-index gather samples every agent's batch). What stays per agent is exactly what
the single-agent memories keep per memory (``memory/base.py``, ``prioritized.py``, ``hindsight.py``):
the random generator (each agent draws its own batch with the same calls as alone), the episode bounds
(episodes of different agents may end at different steps), the priorities, and HERGD's discovered goal.

* EXPR: uniform indices per agent, importance weights one.
* PPROP: K sum-trees and min-trees as ``(K, 2 * offset)`` arrays; one compiled call inserts a new
  transition into every tree at the current maximum priority, one draws all K stratified batches
  (value j = (j + u_j) * total / B descends agent k's tree, weight (p_i / p_min)^-beta), one writes all
  K batches' priorities p_i = |delta_i| + eps (leaves p_i^alpha, parents recomputed from children).
* PRANK: the single-agent rank samplers, one per agent (their heaps are called agent by agent).
* HER, HERGD: the same relabelling as ``hindsight.py`` over the stacked storage, vectorised over
  agents ("future" strategy and the others; HERGD goal discovery per agent). HER's rewards of the
  relabelled samples: on bit-flip one call for all agents (``envs.bitflip.bitflip_reward``, the function
  behind ``BitFlipEnv.compute_reward``, over (K, B) goals, each agent's own reward mode), for any other
  goal env each agent's own ``compute_reward`` on its samples.

What stays a Python loop over the agents is each agent's own generator: every agent draws its batch
(and HER's relabel mask and virtual-goal times) with exactly the calls its memory makes alone, written
into preallocated rows; everything else (gathering the batches, relabelling, priorities) is one array
or compiled call for the group.

Memories are built with ``capacity = min(capacity, the group's step budget)``: a ring buffer that never
wraps and its sum-tree behave bitwise alike for any capacity at least the number of steps taken.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from selflearn.core.errors import NonFiniteError
from selflearn.envs.bitflip import BitFlipEnv, bitflip_reward
from selflearn.rl.memory.base import ReplayMemory, UniformSampler
from selflearn.rl.memory.hindsight import GoalDiscoveryMemory, HindsightMemory
from selflearn.rl.memory.prioritized import ProportionalSampler, RankSampler


# -- compiled kernels over K trees (the single-tree kernels of prioritized.py, one row per agent) -----------
@njit(cache=True)
def _k_insert(sum_trees, min_trees, rows, offset, index, values):  # pragma: no cover  (compiled)
    """Leaf ``index`` of tree ``rows[k]`` <- values[k] in both trees; parents recomputed from their children."""
    for k in range(rows.shape[0]):
        r = rows[k]
        pos = index + offset
        sum_trees[r, pos] = values[k]
        p = pos >> 1
        while p >= 1:
            sum_trees[r, p] = sum_trees[r, 2 * p] + sum_trees[r, 2 * p + 1]
            p >>= 1
        min_trees[r, pos] = values[k]
        p = pos >> 1
        while p >= 1:
            min_trees[r, p] = min(min_trees[r, 2 * p], min_trees[r, 2 * p + 1])
            p >>= 1


@njit(cache=True)
def _k_sample(sum_trees, min_trees, rows, offset, uniforms, betas, out_indices, out_weights):  # pragma: no cover
    """Every agent's stratified draw: value j = (j + u_j) * total / B descends its tree; w = (p_i / p_min)^-beta."""
    batch = uniforms.shape[1]
    for k in range(rows.shape[0]):
        r = rows[k]
        segment = sum_trees[r, 1] / batch
        for j in range(batch):
            v = (j + uniforms[k, j]) * segment
            pos = 1
            while pos < offset:
                left = 2 * pos
                mass = sum_trees[r, left]
                if (v < mass and mass > 0.0) or sum_trees[r, left + 1] <= 0.0:
                    pos = left
                else:
                    v -= mass
                    pos = left + 1
            out_indices[k, j] = pos - offset
        p_min = min_trees[r, 1]
        for j in range(batch):
            out_weights[k, j] = (sum_trees[r, offset + out_indices[k, j]] / p_min) ** (-betas[k])


@njit(cache=True)
def _k_update(sum_trees, min_trees, rows, offset, capacity, indices, td_errors, eps, alphas, out_max):  # pragma: no cover
    """p_i = |delta_i| + eps, leaves p_i^alpha, per agent; out_max[k] = max p_i. Returns 0, -1 (bad index), -2 (not finite)."""
    for k in range(rows.shape[0]):
        for j in range(indices.shape[1]):
            if indices[k, j] < 0 or indices[k, j] >= capacity:
                return -1
            if not np.isfinite(td_errors[k, j]):
                return -2
    for k in range(rows.shape[0]):
        r = rows[k]
        largest = 0.0
        for j in range(indices.shape[1]):
            priority = abs(td_errors[k, j]) + eps[k]
            largest = max(largest, priority)
            scaled = priority ** alphas[k]
            pos = indices[k, j] + offset
            sum_trees[r, pos] = scaled
            min_trees[r, pos] = scaled
            pos >>= 1
            while pos >= 1:
                sum_trees[r, pos] = sum_trees[r, 2 * pos] + sum_trees[r, 2 * pos + 1]
                min_trees[r, pos] = min(min_trees[r, 2 * pos], min_trees[r, 2 * pos + 1])
                pos >>= 1
        out_max[k] = largest
    return 0


_ONES: dict[tuple[int, int], np.ndarray] = {}


def _ones(shape: tuple[int, int]) -> np.ndarray:
    """Importance weights of uniform sampling, one shared array per shape (nothing writes to it)."""
    w = _ONES.get(shape)
    if w is None:
        w = _ONES[shape] = np.ones(shape, dtype=np.float32)
    return w


# -- samplers over K agents ---------------------------------------------------------------------------
class _UniformK:
    """EXPR for K agents: ``rng.integers(0, size, B)`` per agent, weights one."""

    def __init__(self, singles: list[UniformSampler]):
        pass

    def on_add(self, index: int, rows: np.ndarray) -> None:
        pass

    def sample(self, size: int, batch_size: int, rngs: list[np.random.Generator], rows: np.ndarray):
        indices = np.empty((len(rngs), batch_size), dtype=np.int64)
        for i, rng in enumerate(rngs):            # agent i's own draw, as ``UniformSampler.sample``
            indices[i] = rng.integers(0, size, size=batch_size)
        return indices, _ones((len(rngs), batch_size))

    def update_priorities(self, indices: np.ndarray, td: np.ndarray, rows: np.ndarray) -> None:
        pass


class _ProportionalK:
    """PPROP for K agents: K sum-trees and min-trees, one compiled call per operation (module docstring)."""

    def __init__(self, singles: list[ProportionalSampler], capacity: int):
        first = singles[0]
        self.capacity = int(capacity)
        self.offset = 1 << (self.capacity - 1).bit_length()
        k = len(singles)
        self.sum_trees = np.zeros((k, 2 * self.offset), dtype=np.float64)
        self.min_trees = np.full((k, 2 * self.offset), np.inf, dtype=np.float64)
        self.alpha = np.array([s.alpha for s in singles], dtype=np.float64)
        self.beta0 = [s.beta0 for s in singles]
        self.total_steps = [s.total_steps for s in singles]
        self.eps = np.array([s.eps for s in singles], dtype=np.float64)
        self.max_priority = np.array([s.max_priority for s in singles], dtype=np.float64)
        self.steps = first.steps
        if any(s.steps != self.steps or s.sum_tree.total != 0.0 for s in singles):
            raise ValueError("lockstep memories start empty")

    def beta(self, row: int) -> float:
        """beta_t = beta0 + (1 - beta0) * min(1, t / total_steps), t counted in env steps (as ``_PrioritizedBase``)."""
        total = self.total_steps[row]
        if total is None:
            return self.beta0[row]
        return self.beta0[row] + (1.0 - self.beta0[row]) * min(1.0, self.steps / total)

    def on_add(self, index: int, rows: np.ndarray) -> None:
        # new transitions enter with the agent's current maximum priority
        _k_insert(self.sum_trees, self.min_trees, rows, self.offset, index, self.max_priority[rows] ** self.alpha[rows])
        self.steps += 1

    def sample(self, size: int, batch_size: int, rngs: list[np.random.Generator], rows: np.ndarray):
        uniforms = np.empty((len(rngs), batch_size))
        for i, rng in enumerate(rngs):
            rng.random(out=uniforms[i])              # the same draws as rng.random(batch_size)
        betas = np.array([self.beta(int(r)) for r in rows], dtype=np.float64)
        indices = np.empty(uniforms.shape, dtype=np.int64)
        weights = np.empty(uniforms.shape, dtype=np.float32)
        _k_sample(self.sum_trees, self.min_trees, rows, self.offset, uniforms, betas, indices, weights)
        return indices, weights

    def update_priorities(self, indices: np.ndarray, td: np.ndarray, rows: np.ndarray) -> None:
        largest = np.empty(rows.shape[0], dtype=np.float64)
        status = _k_update(self.sum_trees, self.min_trees, rows, self.offset, self.capacity,
                           np.ascontiguousarray(indices, dtype=np.int64), np.ascontiguousarray(td, dtype=np.float64),
                           self.eps[rows], self.alpha[rows], largest)
        if status == -1:
            raise IndexError(f"update_priorities: indices must lie in [0, {self.capacity})")
        if status == -2:
            raise NonFiniteError("TD errors handed to the prioritized replay are not finite; the run stops here")
        self.max_priority[rows] = np.maximum(self.max_priority[rows], largest)


class _PerAgentK:
    """Any other sampler (PRANK): the single-agent samplers, called agent by agent."""

    def __init__(self, singles: list):
        self.singles = list(singles)

    def on_add(self, index: int, rows: np.ndarray) -> None:
        for r in rows:
            self.singles[r].on_add(index)

    def sample(self, size: int, batch_size: int, rngs: list[np.random.Generator], rows: np.ndarray):
        draws = [self.singles[r].sample(size, batch_size, rng) for r, rng in zip(rows, rngs)]
        return np.stack([d[0] for d in draws]), np.stack([d[1] for d in draws])

    def update_priorities(self, indices: np.ndarray, td: np.ndarray, rows: np.ndarray) -> None:
        for i, r in enumerate(rows):
            self.singles[r].update_priorities(indices[i], td[i])


def _sampler_k(samplers: list, capacity: int):
    kinds = {type(s) for s in samplers}
    if len(kinds) != 1:
        raise ValueError("a lockstep group holds memories of one kind")
    kind = kinds.pop()
    if kind is UniformSampler:
        return _UniformK(samplers)
    if kind is ProportionalSampler:
        return _ProportionalK(samplers, capacity)
    if kind is RankSampler:
        return _PerAgentK(samplers)
    raise ValueError(f"no lockstep form of sampler {kind.__name__}")


def _bitflip_rewards(memories: list) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(shaped, divisor, terminate on success) per agent when every HER memory rewards with
    ``BitFlipEnv.compute_reward`` on MultiBinary goals, else None."""
    envs = [getattr(m.compute_reward, "__self__", None) for m in memories]
    if not all(type(e) is BitFlipEnv and getattr(m.compute_reward, "__func__", None) is BitFlipEnv.compute_reward
               and m.goal_space.shape == (e.n_bits,) for e, m in zip(envs, memories)):
        return None
    return (np.array([e.reward_mode == "shaped" for e in envs]), np.array([e.shaping_divisor for e in envs]),
            np.array([m.terminate_on_success for m in memories]))


# -- the stacked memory --------------------------------------------------------------------------------
class StackedMemory:
    """The K memories of a group (all of one kind: expr / prank / pprop, or her / hergd over one base).

    ``rows`` are the storage rows of the agents still in the group (an agent that finishes leaves its
    row unused); every call takes and returns arrays over the active rows, in their order."""

    def __init__(self, memories: list, capacity: int):
        kinds = {type(m) for m in memories}
        if len(kinds) != 1:
            raise ValueError("a lockstep group holds memories of one kind")
        self.kind = kinds.pop()
        first = memories[0]
        if self.kind not in (ReplayMemory, HindsightMemory, GoalDiscoveryMemory):
            raise ValueError(f"no lockstep form of memory {self.kind.__name__}")
        if any(len(m) for m in memories):
            raise ValueError("lockstep memories start empty")
        self.capacity = int(capacity)
        self.input_dim = first.input_dim
        self.rngs = [m.rng for m in memories]
        self.sampler = _sampler_k([m.sampler for m in memories], self.capacity)
        k = len(memories)
        fields = {name: (arr.shape[1:], arr.dtype) for name, arr in first.storage.data.items()}
        self.data = {name: np.zeros((k, self.capacity, *shape), dtype=dtype) for name, (shape, dtype) in fields.items()}
        self.absolute = np.full(self.capacity, -1, dtype=np.int64)          # shared: all agents add in step
        self.episode_end = np.full((k, self.capacity), -1, dtype=np.int64)
        self.episode_start = np.full((k, self.capacity), -1, dtype=np.int64)
        self.current_episode_start = np.zeros(k, dtype=np.int64)
        self.total_added = 0
        self.rows = np.arange(k, dtype=np.int64)
        self._active = slice(None)      # ``rows`` as a basic index while every row is active (no copy on writes)
        self.singles = list(memories)
        if self.kind is HindsightMemory:
            self.state_dim, self.goal_dim = first.state_dim, first.goal_dim
            self.relabel_fraction, self.strategy = first.relabel_fraction, first.strategy
            if any((m.strategy, m.k) != (first.strategy, first.k) for m in memories):
                raise ValueError("lockstep HER memories must share the strategy and k")
            self._bitflip = _bitflip_rewards(memories)
        elif self.kind is GoalDiscoveryMemory:
            self.state_dim, self.goal_dim = first.state_dim, first.goal_dim
            self.relabel_fraction, self.strategy = first.relabel_fraction, first.strategy
            if any((m.strategy, m.k, m.discovery_threshold, m.goal_tolerance) !=
                   (first.strategy, first.k, first.discovery_threshold, first.goal_tolerance) for m in memories):
                raise ValueError("lockstep HERGD memories must share the strategy, k, threshold and tolerance")
            self.threshold, self.tolerance = first.discovery_threshold, first.goal_tolerance
            self.goal = np.zeros((k, self.goal_dim), dtype=np.float32)
            self.known = np.zeros(k, dtype=bool)

    def __len__(self) -> int:
        return min(self.total_added, self.capacity)

    def keep(self, positions: list[int]) -> None:
        """Keep the agents at these positions of the active list (the others finished)."""
        self.rows = self.rows[positions]
        self._active = self.rows
        self.rngs = [self.rngs[i] for i in positions]

    # -- network input -----------------------------------------------------------------------------
    def policy_input(self, state: np.ndarray, desired: np.ndarray | None = None) -> np.ndarray:
        """Flat float32 inputs (K, input_dim) from flat states (and desired goals for HER)."""
        if self.kind is HindsightMemory:
            return np.concatenate([state, desired], axis=1)
        if self.kind is GoalDiscoveryMemory:
            r = self.rows
            return np.concatenate([state, self.goal[r], self.known[r].astype(np.float32)[:, None]], axis=1)
        return state

    # -- adding --------------------------------------------------------------------------------------
    def add(self, state, action, reward, next_state, terminated, desired=None, next_achieved=None) -> None:
        """One transition per active agent (flat float32 states; reward float64 as the env gave it)."""
        index = self.total_added % self.capacity
        r, d = self._active, self.data
        if self.kind is ReplayMemory:
            d["obs"][r, index] = state
            d["next_obs"][r, index] = next_state
        else:
            if self.kind is GoalDiscoveryMemory:
                new = ~self.known[r] & (np.asarray(reward, dtype=np.float64) > self.threshold)
                if new.any():  # the first rewarding state becomes the main goal, for good
                    hit = self.rows[new]
                    self.goal[hit] = next_state[new]
                    self.known[hit] = True
            d["obs"][r, index] = state
            d["next_obs"][r, index] = next_state
            if self.kind is HindsightMemory:
                d["desired_goal"][r, index] = desired
                d["next_achieved_goal"][r, index] = next_achieved
        d["action"][r, index] = action
        d["reward"][r, index] = reward
        d["done"][r, index] = terminated
        self.absolute[index] = self.total_added
        self.episode_start[r, index] = self.current_episode_start[r]
        self.episode_end[r, index] = -1
        self.total_added += 1
        self.sampler.on_add(index, self.rows)

    def end_episode(self, positions: np.ndarray) -> None:
        """Close the running episode of the agents at ``positions``: its slots learn where it ends."""
        end = self.total_added
        for p in np.atleast_1d(positions):
            row = self.rows[p]
            start = int(self.current_episode_start[row])
            first_alive = max(start, end - self.capacity)
            if end > first_alive:
                self.episode_end[row, np.arange(first_alive, end) % self.capacity] = end
            self.current_episode_start[row] = end

    # -- sampling ------------------------------------------------------------------------------------
    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """Every active agent's batch: a dict of arrays with a leading agent axis (obs, action, reward,
        next_obs, done, weights, indices) exactly as each agent's own memory would sample it."""
        if self.kind is ReplayMemory:
            indices, weights = self.sampler.sample(len(self), batch_size, self.rngs, self.rows)
            g = self._gather(indices)
            return dict(obs=g["obs"], action=g["action"], reward=g["reward"], next_obs=g["next_obs"], done=g["done"],
                        weights=weights, indices=indices)
        if self.kind is HindsightMemory:
            return self._sample_her(batch_size)
        return self._sample_hergd(batch_size)

    def _flat_index(self, indices: np.ndarray) -> np.ndarray:
        return (self.rows[:, None] * self.capacity + indices).reshape(-1)

    def _take(self, name: str, flat_index: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Field ``name`` at (row, slot) pairs given as flat indices, one ``np.take`` for every agent."""
        arr = self.data[name]
        return arr.reshape(-1, *arr.shape[2:]).take(flat_index, axis=0).reshape(*shape, *arr.shape[2:])

    def _gather(self, indices: np.ndarray, names=None) -> dict[str, np.ndarray]:
        fi = self._flat_index(indices)
        return {name: self._take(name, fi, indices.shape) for name in self.data if names is None or name in names}

    def _uniforms(self, batch_size: int) -> np.ndarray:
        """``rng.random(batch_size)`` of every active agent's generator, as rows."""
        out = np.empty((len(self.rngs), batch_size))
        for i, rng in enumerate(self.rngs):
            rng.random(out=out[i])
        return out

    def _draw(self, batch_size: int):
        """``_Hindsight._draw`` for every agent: slots, weights, relabel mask, the slot t' of each virtual goal."""
        indices, weights = self.sampler.sample(len(self), batch_size, self.rngs, self.rows)
        relabel = self._uniforms(batch_size) < self.relabel_fraction
        r = self.rows[:, None]
        t = self.absolute[indices]
        end = self.episode_end[r, indices]
        end = np.where(end < 0, self.total_added, end)  # a running episode ends at the newest transition
        if self.strategy == "future":  # t' uniform in [t, e)
            source = t + (self._uniforms(batch_size) * (end - t)).astype(np.int64)
        elif self.strategy == "final":
            source = end - 1
        elif self.strategy == "episode":
            start = np.maximum(self.episode_start[r, indices], self.total_added - self.capacity)
            source = start + (self._uniforms(batch_size) * (end - start)).astype(np.int64)
        else:  # random
            lo = max(0, self.total_added - self.capacity)
            source = np.stack([rng.integers(lo, self.total_added, size=batch_size) for rng in self.rngs])
        if self.strategy != "random":
            source = np.minimum(source, end - 1)
        return indices, weights, relabel, source % self.capacity

    def _sample_her(self, batch_size: int) -> dict[str, np.ndarray]:
        indices, weights, relabel, source = self._draw(batch_size)
        r = self.rows[:, None]
        d = self.data
        goal = d["desired_goal"][r, indices]
        reward = d["reward"][r, indices]
        done = d["done"][r, indices]
        virtual = d["next_achieved_goal"][r, source]
        goal = np.where(relabel[:, :, None], virtual, goal)     # the virtual goal: achieved after step t'
        achieved = d["next_achieved_goal"][r, indices]
        if self._bitflip is not None:
            reward, done = self._bitflip_relabel(relabel, achieved, goal, reward, done)
        else:
            self._relabel_one_by_one(relabel, achieved, goal, reward, done)
        obs, next_obs = self._inputs(indices, d["next_obs"][r, indices], goal)  # network input [state, goal]
        return dict(obs=obs, action=d["action"][r, indices], reward=reward, next_obs=next_obs, done=done,
                    weights=weights, indices=indices)

    def _inputs(self, indices: np.ndarray, next_state: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_Hindsight._inputs`` for every agent: the network inputs of the samples and of their next states,
        ``[state, goal, ...]`` with the same goal in both (what follows the goal, HERGD's flag, is the
        caller's to fill)."""
        sd, gd = self.state_dim, goal.shape[2]
        obs = np.empty((*indices.shape, self.input_dim), dtype=np.float32)
        next_obs = np.empty_like(obs)
        obs[:, :, :sd] = self.data["obs"][self.rows[:, None], indices]
        next_obs[:, :, :sd] = next_state
        obs[:, :, sd:sd + gd] = goal
        next_obs[:, :, sd:sd + gd] = goal
        return obs, next_obs

    def _bitflip_relabel(self, relabel, achieved, goal, reward, done):
        """HER's r = compute_reward(achieved goal of s', virtual goal) for every agent at once, when every
        agent's ``compute_reward`` is ``BitFlipEnv.compute_reward``: ``envs.bitflip.bitflip_reward`` over the
        (K, B) goals in each agent's reward mode, as float32; a relabelled sample of an env that ends on
        success terminates when its reward is the goal's reward, compute_reward(achieved, achieved)."""
        shaped, divisor, terminate = (a[self.rows][:, None] for a in self._bitflip)
        reward = np.where(relabel, bitflip_reward(achieved, goal, shaped, divisor).astype(np.float32), reward)
        if terminate.any():
            at_goal = bitflip_reward(achieved, achieved, shaped, divisor).astype(np.float32)
            done = np.where(relabel & terminate, (reward >= at_goal).astype(np.float32), done)
        return reward, done

    def _relabel_one_by_one(self, relabel, achieved, goal, reward, done) -> None:
        """Any other goal env: each agent's own ``compute_reward`` on its relabelled samples (in place)."""
        for i, row in enumerate(self.rows):
            sub = np.flatnonzero(relabel[i])
            if not sub.size:
                continue
            single = self.singles[row]
            ach = single._raw_goal(achieved[i, sub])
            # r = compute_reward(achieved goal of s', virtual goal)          (HER, algorithm 1)
            new_reward = np.asarray(single.compute_reward(ach, single._raw_goal(goal[i, sub]), None), dtype=np.float32)
            reward[i, sub] = new_reward.reshape(-1)
            if single.terminate_on_success:
                reached = np.asarray(single.compute_reward(ach, ach, None), dtype=np.float32).reshape(-1)
                done[i, sub] = (reward[i, sub] >= reached).astype(np.float32)

    def _sample_hergd(self, batch_size: int) -> dict[str, np.ndarray]:
        indices, weights, relabel, source = self._draw(batch_size)
        r = self.rows[:, None]
        d = self.data
        next_state = d["next_obs"][r, indices]
        reward = d["reward"][r, indices]
        main = np.broadcast_to(self.goal[self.rows][:, None, :], next_state.shape)   # the main goal, or zeros
        virtual = d["next_obs"][r, source]                  # virtual goal: the state reached after step t'
        goal = np.where(relabel[:, :, None], virtual, main).astype(np.float32)
        # virtual goals are rewarded with zero: r' = max(r, 0) where s' reaches g, else the env's r
        reached = np.all(np.abs(next_state - goal) <= self.tolerance, axis=2)
        reward = np.where(relabel & reached, np.maximum(reward, np.float32(0.0)), reward)
        obs, next_obs = self._inputs(indices, next_state, goal)  # [state, goal or zeros, known flag]
        obs[:, :, -1] = np.where(relabel, 1.0, self.known[self.rows].astype(np.float32)[:, None])
        next_obs[:, :, -1] = obs[:, :, -1]
        return dict(obs=obs, action=d["action"][r, indices], reward=reward, next_obs=next_obs,
                    done=d["done"][r, indices], weights=weights, indices=indices)

    def update_priorities(self, indices: np.ndarray, td: np.ndarray) -> None:
        self.sampler.update_priorities(indices, td, self.rows)


__all__ = ["StackedMemory"]
