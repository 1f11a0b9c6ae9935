"""Lockstep training: K independent agents of one method and network shape advance together.

The agents of a group differ in what does not change the shapes of their networks and memories: the
seed, the curriculum attempt, the reward (shaped or not), the exploration function and its settings,
the prioritized-replay exponents and the training budget. Every env step of the group is

    x      = memory.policy_input(obs)             (K, input_dim)   one array op for all agents
    a      = explore.select(t, greedy)            each agent's own exploration draws (its generator,
                                                  the calls it makes alone); greedy = method.act(x),
                                                  one stacked matmul per layer over the K weight sets,
                                                  only when some agent does not explore this step
    obs'   = env.step(a)                          one vectorised step (bit-flip, paper pendulum) or
                                                  the K Gymnasium envs one after the other
    memory.add(...)                               one write into the stacked ring buffers
    every train_freq steps after learning_starts:
        batch = memory.sample(B)                  every agent's batch in one call (per-agent draws)
        td    = method.update(batch)              one batched update: bmm over the K parameter sets,
                                                  fused Adam over the stack
        memory.update_priorities(batch, td)       one compiled call over the K sum-trees

An agent whose episode ends gets its metrics, its greedy tests (all due agents tested together, each
on its own eval env seeded by ``trainer.eval_seed``, one env step and one greedy pass per step for the
group, each agent's figures by ``trainer.greedy_summary``) and its callback, exactly as in
``trainer.Trainer.run``; an agent that finishes (its budget spent, or its callback returned True, e.g. a
solved curriculum attempt) leaves the group, which shrinks. Each agent's random generators
(env, memory, exploration) are those it has alone, drawn with the same calls in the same order, so an
agent's draws do not depend on the group it is in: with K = 1 its result equals ``trainer.train`` of its
config number for number, except the wall-clock fields; with K > 1 the batched kernels may round its
updates differently in the last bits (``tests/test_lockstep.py``: one update agrees to float tolerance,
and with exploration always on every episode is the one it has alone), and a rerun of the same group
gives the same numbers.

Time: the group's wall time is shared equally among the agents active at each moment (``seconds``
of each agent and of its metrics), so that training times of combinations stay comparable.

``train_group(configs, callback)`` returns one result per config, as ``trainer.train`` would (both are
built by ``trainer.run_result``). ``group_key(config)`` says which configs can share a group;
``partition(configs)`` splits a list.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from selflearn.core.errors import NonFiniteError, UserError
from selflearn.rl.build import build, episode_limit
from selflearn.rl.config import RunConfig
from selflearn.rl.lockstep.envs import make_vec_env
from selflearn.rl.lockstep.explore import StackedExploration
from selflearn.rl.lockstep.memory import StackedMemory
from selflearn.rl.lockstep.nets import stack_methods
from selflearn.rl.trainer import curve_row, episode_row, eval_seed, greedy_summary, run_result

# fields agents of one group may differ in (everything else must be equal)
FREE_FIELDS = ("seed", "reward", "target", "explore", "epsilon_start", "epsilon_end", "epsilon_decay_steps",
               "ou_theta", "ou_sigma", "ou_mu", "ou_dt", "oua_start", "oua_end", "oua_decay_steps", "alpha", "beta0",
               "episodes", "steps", "end_on_success")


def group_key(config: RunConfig) -> tuple:
    """Configs with equal keys can train in one lockstep group."""
    return tuple(sorted((k, str(v)) for k, v in config.to_flat().items() if k not in FREE_FIELDS))


def partition(configs: Sequence[RunConfig]) -> list[list[int]]:
    """Indices of ``configs`` grouped by ``group_key`` (first appearance order)."""
    groups: dict[tuple, list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault(group_key(c), []).append(i)
    return list(groups.values())


def _budget_steps(config: RunConfig) -> int | None:
    """The most env steps a run can take, when known without building its env (bit-flip, pendulum)."""
    if config.steps is not None:
        return int(config.steps)
    env = config.env.name
    limit = config.max_episode_steps or {"bitflip": 200, "pendulum": 300}.get(env)
    if env in ("bitflip", "pendulum") and config.episodes is not None:
        return int(config.episodes) * int(limit)
    return None


def _small_memory(config: RunConfig) -> RunConfig:
    budget = _budget_steps(config)
    if budget is None or budget >= config.capacity:
        return config
    return config.model_copy(update={"capacity": budget})  # a valid config with a smaller (>= 1) capacity


class _Agent:
    """The per-agent bookkeeping of ``Trainer``: counters, metrics, evaluation curve (the running episode's
    sums are the group's arrays, ``_EpisodeSums``)."""

    def __init__(self, index: int, config: RunConfig, parts):
        self.index, self.config, self.parts = index, config, parts
        self.exploration = parts.exploration
        self.episode = 0
        self.updates = 0
        self.seconds = 0.0
        self.metrics: list[dict[str, Any]] = []
        self.eval_curve: list[dict[str, Any]] = []
        self.max_episodes = config.episodes if config.episodes is not None else math.inf
        self.max_steps = config.steps if config.steps is not None else math.inf
        self.stopped_early = False


class _EpisodeSums:
    """The running episode of every slot of a vector env: its return (float64 sums, as the trainer's
    Python floats), its length, and its success by ``evaluate_greedy``'s rule: True once the reset or a
    step reported success, False when one reported the flag and none was true, None when the env never
    reported it (``info["is_success"]`` may be absent from a Gymnasium env)."""

    def __init__(self, k: int):
        self.total = np.zeros(k)
        self.length = np.zeros(k, dtype=np.int64)
        self.success = np.zeros(k, dtype=bool)      # a flag of the episode (the reset's included) was true
        self.flagged = np.zeros(k, dtype=bool)      # the env reported the flag at all

    def start(self, slot: int, reset_flag: Any) -> None:
        """A new episode in ``slot``; ``reset_flag`` is the reset's ``is_success`` (None: not reported)."""
        self.total[slot], self.length[slot] = 0.0, 0
        self.success[slot], self.flagged[slot] = bool(reset_flag), reset_flag is not None

    def step(self, reward: np.ndarray, flags: Any) -> None:
        """One env step of every slot: ``flags`` an array (the vector envs report it always) or a list
        with None where an env did not report it."""
        self.total += reward
        self.length += 1
        if isinstance(flags, np.ndarray):
            self.success |= flags
            self.flagged[:] = True
            return
        for i, flag in enumerate(flags):
            if flag is not None:
                self.flagged[i] = True
                self.success[i] |= bool(flag)

    def outcome(self, slot: int) -> bool | None:
        return bool(self.success[slot]) if self.flagged[slot] else None

    def keep(self, positions: list[int]) -> None:
        for name in ("total", "length", "success", "flagged"):
            setattr(self, name, getattr(self, name)[positions])


class LockstepGroup:
    """K agents (one ``RunConfig`` each, equal ``group_key``) trained in lockstep; see the module docstring."""

    def __init__(self, configs: Sequence[RunConfig]):
        torch.set_num_threads(1)
        if not configs:
            raise UserError("a lockstep group needs at least one run config")
        keys = {group_key(c) for c in configs}
        if len(keys) != 1:
            raise UserError("the runs of a lockstep group must share everything but seed, reward, exploration "
                            "and budget; use selflearn.rl.lockstep.group.partition to split them")
        self.configs = list(configs)
        # the single-agent parts (networks initialised as alone); their memories are only read for their
        # settings and generators, so they are built no larger than the stacked one (see below)
        parts = [build(_small_memory(c)) for c in self.configs]
        self.agents = [_Agent(i, c, p) for i, (c, p) in enumerate(zip(self.configs, parts))]
        first = self.configs[0]
        self.batch_size, self.learning_starts = first.batch_size, first.learning_starts
        self.train_freq, self.gradient_steps = first.train_freq, first.gradient_steps
        self.eval_episodes = first.eval_episodes
        self.method = stack_methods([p.method for p in parts])
        limits = [episode_limit(p.env) for p in parts]
        if all(l is not None for l in limits) or all(c.steps is not None for c in self.configs):
            budget = max(p.total_steps for p in parts)
            capacity = min(first.capacity, budget)  # a buffer that never wraps behaves alike for any larger size
        else:
            capacity = first.capacity
        self.memory = StackedMemory([p.memory for p in parts], capacity)
        self.explore = StackedExploration([p.exploration for p in parts],
                                          None if self.method.discrete else self.method.action_dim)
        self.env = make_vec_env([p.env for p in parts])
        self.eval_env = make_vec_env([p.eval_env for p in parts])
        self.t = 0
        self.results: list[dict[str, Any] | None] = [None] * len(self.configs)
        self.group_size = len(self.configs)

    # -- acting --------------------------------------------------------------------------------------
    def _greedy(self, env) -> np.ndarray:
        """Every agent's greedy action for the current observation of ``env`` (one stacked forward pass)."""
        state, _, desired = env.obs()
        return self.method.act(self.memory.policy_input(state, desired)[:, None, :])[:, 0]

    # -- greedy tests --------------------------------------------------------------------------------
    def _evaluate(self, positions: list[int], tags: list[int]) -> dict[int, dict[str, Any]]:
        """``trainer.evaluate_greedy`` for the agents at ``positions``, each on its eval env seeded by
        ``trainer.eval_seed(seed, tag)``, all at once: one greedy forward pass and one env step per step for
        the whole group (a ``LoopEnv`` steps only the slots still testing), the episode sums as arrays
        (``_EpisodeSums``); only an episode's end is handled agent by agent, and each agent's figures are
        ``trainer.greedy_summary``'s."""
        env, episodes = self.eval_env, self.eval_episodes
        sums = _EpisodeSums(len(self.agents))
        testing = np.zeros(len(self.agents), dtype=bool)
        runs: dict[int, tuple[list, list, list]] = {p: ([], [], []) for p in positions}  # returns, lengths, successes
        for p, tag in zip(positions, tags):
            env.reset(p, seed=eval_seed(self.agents[p].config.seed, tag))
            sums.start(p, env.reset_success(p))
            testing[p] = True
        while testing.any():
            greedy = self._greedy(env)
            reward, terminated, truncated, flags = env.step(greedy, testing)
            sums.step(reward, flags)
            for p in np.flatnonzero(testing & (terminated | truncated)).tolist():
                returns, lengths, successes = runs[p]
                returns.append(float(sums.total[p]))
                lengths.append(int(sums.length[p]))
                successes.append(sums.outcome(p))
                if len(returns) < episodes:
                    env.reset(p, seed=None)
                    sums.start(p, env.reset_success(p))
                else:
                    testing[p] = False
        return {p: greedy_summary(episodes, *runs[p]) for p in positions}

    # -- the loop ------------------------------------------------------------------------------------
    def run(self, callback: Callable[[dict[str, Any]], Any] | None = None) -> list[dict[str, Any]]:
        env, memory, method = self.env, self.memory, self.method
        self._init_arrays()
        for p, a in enumerate(self.agents):
            env.reset(p, seed=a.config.seed)
            a.exploration.reset()
            self.episodes.start(p, env.reset_success(p))
        clock = time.perf_counter()
        obs = None
        while self.agents:
            k = len(self.agents)
            if obs is None or self._reset_since_obs:
                obs, self._reset_since_obs = env.obs(), False
            state, achieved, desired = obs
            x = memory.policy_input(state, desired)
            action = self.explore.select(self.t, lambda: method.act(x[:, None, :])[:, 0])
            if action.dtype.kind == "f" and not np.isfinite(action).all():
                self._non_finite(action, "the learning diverged: {method}'s policy chose a non-finite action at "
                                 "step {step} of episode {episode} on {env} (seed {seed}); try a smaller lr")
            reward, terminated, truncated, success = env.step(action)
            obs = env.obs()                                 # s' now, and the next step's s unless a slot resets
            next_state, next_achieved, _ = obs
            if not np.isfinite(reward).all():
                self._non_finite(reward, "the env {env} returned a non-finite reward at step {step} of episode "
                                 "{episode} (seed {seed}); the env, not the learning, needs fixing")
            if next_state.dtype.kind == "f" and not np.isfinite(next_state).all():
                self._non_finite(next_state, "the env {env} returned a non-finite observation at step {step} of "
                                 "episode {episode} (seed {seed}); the env, not the learning, needs fixing")
            memory.add(state, action, reward, next_state, terminated, desired, next_achieved)  # done stored as 0./1.
            self.t += 1
            t = self.t
            self.episodes.step(reward, success)
            if t >= self.learning_starts and t % self.train_freq == 0 and len(memory) >= self.batch_size:
                for _ in range(self.gradient_steps):
                    b = memory.sample(self.batch_size)
                    td = method.update(b["obs"], b["action"], b["reward"], b["next_obs"], b["done"], b["weights"])
                    memory.update_priorities(b["indices"], td)
                    # a group of one sums its row as the single trainer does; more agents: one call for all rows
                    self.td_sum += float(td[0].sum()) if k == 1 else td.sum(axis=1)
                    self.td_count += td.shape[1]
            done = terminated | truncated
            if t >= self.first_budget_end:                  # an agent's step budget (``steps``) runs out
                done |= t >= self.max_steps
            if done.any():
                ended = np.flatnonzero(done).tolist()
                now = time.perf_counter()
                share = (now - clock) / k
                clock = now
                for a in self.agents:
                    a.seconds += share
                self._end_episodes(ended, callback)
                clock = time.perf_counter()   # tests and the shrink were booked to the agents they served
        return [r for r in self.results]  # type: ignore[return-value]

    def _non_finite(self, values: np.ndarray, message: str) -> None:
        """Raise NonFiniteError for the first agent whose row of ``values`` is not finite (the single
        trainer's per-step checks, for the whole group in one array test)."""
        p = int(np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))[0])
        a, c = self.agents[p], self.agents[p].config
        raise NonFiniteError(message.format(method=c.method.name, env=repr(c.env.name), seed=c.seed, episode=a.episode,
                                            step=int(self.episodes.length[p])))

    # -- per-agent episode sums, one array entry per active agent --------------------------------------
    def _init_arrays(self) -> None:
        k = len(self.agents)
        self.episodes = _EpisodeSums(k)
        self.td_sum = np.zeros(k)
        self.td_count = np.zeros(k, dtype=np.int64)
        self.max_steps = np.array([a.max_steps for a in self.agents], dtype=np.float64)
        self.first_budget_end = self.max_steps.min()
        self._reset_since_obs = True

    def _keep_arrays(self, keep: list[int]) -> None:
        self.episodes.keep(keep)
        for name in ("td_sum", "td_count", "max_steps"):
            setattr(self, name, getattr(self, name)[keep])
        self.first_budget_end = self.max_steps.min() if keep else math.inf

    def _end_episodes(self, ended: list[int], callback) -> None:
        memory = self.memory
        memory.end_episode(np.asarray(ended, dtype=np.int64))
        t = self.t
        due, tags = [], []
        for p in ended:
            a = self.agents[p]
            c = a.config
            td_sum, td_count, ep_return = float(self.td_sum[p]), int(self.td_count[p]), float(self.episodes.total[p])
            a.updates += td_count // self.batch_size
            if not math.isfinite(td_sum) or not math.isfinite(ep_return):
                raise NonFiniteError(f"non-finite TD error or return in episode {a.episode} ({c.method} on {c.env}, "
                                     f"seed {c.seed}); try a smaller lr")
            a.metrics.append(episode_row(a.episode, ep_return, self.episodes.length[p], t, self.episodes.outcome(p),
                                         a.exploration.level(t), td_sum, td_count, a.seconds))
            a.episode += 1
            if c.eval_every and a.episode % c.eval_every == 0:
                due.append(p)
                tags.append(a.episode)
        start = time.perf_counter()
        evals = self._evaluate(due, tags) if due else {}
        if due:
            share = (time.perf_counter() - start) / len(due)
            for p in due:
                self.agents[p].seconds += share
        finished = []
        for p in ended:
            a = self.agents[p]
            ev = evals.get(p)
            if ev is not None:
                a.eval_curve.append(curve_row(a.episode, t, ev))
            if callback is not None:
                event = {**a.metrics[-1], "eval": ev, "index": a.index, "config": a.config}
                if callback(event) is True:
                    a.stopped_early = True
            if a.stopped_early or a.episode >= a.max_episodes or t >= a.max_steps:
                finished.append(p)
            else:
                self.env.reset(p, seed=None)
                self._reset_since_obs = True
                a.exploration.reset()
                self.td_sum[p], self.td_count[p] = 0.0, 0
                self.episodes.start(p, self.env.reset_success(p))
        if finished:
            self._finish(finished)

    def _finish(self, positions: list[int]) -> None:
        """Final greedy tests (tag -1, as ``Trainer.run``), results, and the agents leave the group."""
        start = time.perf_counter()
        finals = self._evaluate(positions, [-1] * len(positions))
        share = (time.perf_counter() - start) / len(positions)
        for p in positions:
            a = self.agents[p]
            a.seconds += share
            self.method.write_back(p)
            self.results[a.index] = self._result(a, finals[p])
        keep = [p for p in range(len(self.agents)) if p not in set(positions)]
        self.agents = [self.agents[p] for p in keep]
        self._keep_arrays(keep)
        self._reset_since_obs = True
        if keep:
            self.method.keep(keep)
            self.explore.keep(keep)
            self.memory.keep(keep)
            self.env.keep(keep)
            self.eval_env.keep(keep)

    def _result(self, a: _Agent, final: dict[str, Any]) -> dict[str, Any]:
        """``trainer.run_result`` of the agent (the group's env steps are its own) plus the group size."""
        return {**run_result(a.config, final, episodes=a.episode, env_steps=self.t, updates=a.updates,
                             seconds=a.seconds, stopped_early=a.stopped_early, episode_limit=episode_limit(a.parts.env),
                             metrics=a.metrics, eval_curve=a.eval_curve),
                "lockstep_group": self.group_size}


def train_group(configs: Sequence[RunConfig], callback: Callable[[dict[str, Any]], Any] | None = None
                ) -> list[dict[str, Any]]:
    """Train every config, in lockstep groups of compatible configs (``partition``); one result per
    config, in order, as ``trainer.train(config)`` returns it (plus ``lockstep_group``, the group size).
    ``callback(event)`` hears every agent's episodes (``event["index"]`` is the config's position);
    returning True stops that agent."""
    configs = list(configs)
    results: list[dict[str, Any] | None] = [None] * len(configs)
    for members in partition(configs):
        def relay(event, members=members):
            if callback is None:
                return None
            return callback({**event, "index": members[event["index"]]})

        out = LockstepGroup([configs[i] for i in members]).run(relay if callback is not None else None)
        for i, r in zip(members, out):
            results[i] = r
    return results  # type: ignore[return-value]


__all__ = ["LockstepGroup", "train_group", "group_key", "partition", "FREE_FIELDS"]
