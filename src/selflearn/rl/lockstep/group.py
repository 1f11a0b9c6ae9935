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
on its own eval env and seed, one vectorised env step and one greedy pass per step) and its callback,
exactly as in ``trainer.Trainer.run``; an agent that finishes (its budget spent, or its callback returned
True, e.g. a solved curriculum attempt) leaves the group, which shrinks. Each agent's random generators
(env, memory, exploration) are those it has alone, drawn with the same calls in the same order, so an
agent's draws do not depend on the group it is in: with K = 1 its result equals ``trainer.train`` of its
config number for number, except the wall-clock fields; with K > 1 the batched kernels may round its
updates differently in the last bits (``tests/test_lockstep.py``: one update agrees to float tolerance,
and with exploration always on every episode is the one it has alone), and a rerun of the same group
gives the same numbers.

Time: the group's wall time is shared equally among the agents active at each moment (``seconds``
of each agent and of its metrics), so that training times of combinations stay comparable.

``train_group(configs, callback)`` returns one result per config, as ``trainer.train`` would.
``group_key(config)`` says which configs can share a group; ``partition(configs)`` splits a list.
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
from selflearn.rl.trainer import greedy_summary
from selflearn.rl.lockstep.envs import LoopEnv, make_vec_env
from selflearn.rl.lockstep.explore import StackedExploration
from selflearn.rl.lockstep.memory import StackedMemory
from selflearn.rl.lockstep.nets import stack_methods
from selflearn.rl import trainer as _trainer

EVAL_SEED_STRIDE = getattr(_trainer, "EVAL_SEED_STRIDE", None) or getattr(_trainer, "EVAL_SEED_OFFSET")

# fields agents of one group may differ in (everything else must be equal)
FREE_FIELDS = ("seed", "reward", "target", "explore", "epsilon_start", "epsilon_end", "epsilon_decay_steps",
               "ou_theta", "ou_sigma", "ou_mu", "ou_dt", "oua_start", "oua_end", "oua_decay_steps", "alpha", "beta0",
               "episodes", "steps", "end_on_success")


def _flat(config: RunConfig) -> dict[str, Any]:
    return config.to_flat() if hasattr(config, "to_flat") else config.to_dict()


def _name(component: Any) -> str:
    return str(getattr(component, "name", component))


def group_key(config: RunConfig) -> tuple:
    """Configs with equal keys can train in one lockstep group."""
    d = _flat(config)
    return tuple(sorted((k, str(v)) for k, v in d.items() if k not in FREE_FIELDS))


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
    env = _name(config.env)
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
    """The per-agent bookkeeping of ``Trainer``: counters, episode sums, metrics, curve."""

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
        self.success: bool | None = None  # what the env's reset said (``info["is_success"]``)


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
        self.discrete = self.method.discrete
        self.t = 0
        self.results: list[dict[str, Any] | None] = [None] * len(self.configs)
        self.group_size = len(self.configs)

    # -- acting --------------------------------------------------------------------------------------
    def _greedy(self, env) -> np.ndarray:
        state, _, desired = env.obs()
        x = self.memory.policy_input(state, desired)
        return x, self.method.act(x[:, None, :])[:, 0]

    # -- greedy tests --------------------------------------------------------------------------------
    def _evaluate(self, positions: list[int], tags: list[int]) -> dict[int, dict[str, Any]]:
        """``trainer.evaluate_greedy`` for the agents at ``positions``, all at once on their eval envs: one
        greedy forward pass and one env step per step for the whole group, the per-agent sums as arrays
        (float64, as the trainer's Python floats); only an episode's end is handled agent by agent."""
        env, episodes = self.eval_env, self.eval_episodes
        if isinstance(env, LoopEnv):
            return self._evaluate_loop(positions, tags)
        k = len(self.agents)
        total, length = np.zeros(k), np.zeros(k, dtype=np.int64)
        success = np.zeros(k, dtype=bool)       # the vector envs report a success flag at every step
        finished = np.zeros(k, dtype=np.int64)
        active = np.zeros(k, dtype=bool)
        runs: dict[int, tuple[list, list, list]] = {p: ([], [], []) for p in positions}  # returns, lengths, successes
        for p, tag in zip(positions, tags):
            env.reset(p, seed=(self.agents[p].config.seed * EVAL_SEED_STRIDE + tag) % (2**31))
            success[p] = bool(env.reset_success(p))
            active[p] = True
        while active.any():
            _, greedy = self._greedy(env)
            reward, terminated, truncated, flag = env.step(greedy)
            total += reward
            length += 1
            success |= flag
            for p in np.flatnonzero(active & (terminated | truncated)).tolist():
                returns, lengths, successes = runs[p]
                returns.append(float(total[p]))
                lengths.append(int(length[p]))
                successes.append(bool(success[p]))
                finished[p] += 1
                if finished[p] < episodes:
                    env.reset(p, seed=None)
                    total[p], length[p], success[p] = 0.0, 0, bool(env.reset_success(p))
                else:
                    active[p] = False
        return {p: self._summary(episodes, *runs[p]) for p in positions}

    @staticmethod
    def _summary(episodes: int, returns: list, lengths: list, successes: list) -> dict[str, Any]:
        return greedy_summary(episodes, returns, lengths, successes)

    def _evaluate_loop(self, positions: list[int], tags: list[int]) -> dict[int, dict[str, Any]]:
        """``_evaluate`` on Gymnasium envs stepped one by one (only the active slots; the success flag may be
        absent)."""
        env, episodes = self.eval_env, self.eval_episodes
        acc = {p: dict(returns=[], lengths=[], successes=[], total=0.0, n=0, success=None, done=0) for p in positions}
        for p, tag in zip(positions, tags):
            seed = (self.agents[p].config.seed * EVAL_SEED_STRIDE + tag) % (2**31)
            env.reset(p, seed=seed)
            acc[p]["success"] = env.reset_success(p)
        active = list(positions)
        while active:
            _, greedy = self._greedy(env)
            reward, terminated, truncated, success = env.step(greedy, active)
            still = []
            for p in active:
                a = acc[p]
                a["total"] += float(reward[p])
                a["n"] += 1
                flag = success[p]
                if flag is not None:
                    a["success"] = bool(a["success"]) or bool(flag)
                if terminated[p] or truncated[p]:
                    a["returns"].append(a["total"])
                    a["lengths"].append(a["n"])
                    a["successes"].append(a["success"])
                    a["done"] += 1
                    if a["done"] < episodes:
                        env.reset(p, seed=None)
                        a["total"], a["n"] = 0.0, 0
                        a["success"] = env.reset_success(p)
                        still.append(p)
                else:
                    still.append(p)
            active = still
        return {p: self._summary(episodes, acc[p]["returns"], acc[p]["lengths"], acc[p]["successes"])
                for p in positions}

    # -- the loop ------------------------------------------------------------------------------------
    def run(self, callback: Callable[[dict[str, Any]], Any] | None = None) -> list[dict[str, Any]]:
        env, memory, method = self.env, self.memory, self.method
        for p, a in enumerate(self.agents):
            env.reset(p, seed=a.config.seed)
            a.exploration.reset()
            a.success = env.reset_success(p)
        self._init_arrays()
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
            self.ep_return += reward                        # float64 sums, as the trainer's python floats
            self.ep_len += 1
            if isinstance(success, np.ndarray):
                self.any_success |= success
                self.any_flag[:] = True
            else:                                           # Gymnasium envs: info["is_success"] may be absent
                self.any_success |= np.array([bool(f) for f in success])
                self.any_flag |= np.array([f is not None for f in success])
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
        raise NonFiniteError(message.format(method=_name(c.method), env=repr(_name(c.env)), seed=c.seed, episode=a.episode,
                                            step=int(self.ep_len[p])))

    # -- per-agent episode sums, one array entry per active agent --------------------------------------
    def _init_arrays(self) -> None:
        k = len(self.agents)
        self.ep_return = np.zeros(k)
        self.ep_len = np.zeros(k, dtype=np.int64)
        self.td_sum = np.zeros(k)
        self.td_count = np.zeros(k, dtype=np.int64)
        self.any_success = np.zeros(k, dtype=bool)
        self.any_flag = np.zeros(k, dtype=bool)
        self.max_steps = np.array([a.max_steps for a in self.agents], dtype=np.float64)
        self.first_budget_end = self.max_steps.min()
        self._reset_since_obs = True

    def _episode_success(self, p: int) -> bool | None:
        """``Trainer``'s rule: True once a step reported success, False once any flag (or the reset's) was seen."""
        a = self.agents[p]
        if a.success or self.any_success[p]:
            return True
        return False if (a.success is not None or self.any_flag[p]) else None

    def _new_episode(self, p: int) -> None:
        for arr in (self.ep_return, self.ep_len, self.td_sum, self.td_count, self.any_success, self.any_flag):
            arr[p] = 0

    def _keep_arrays(self, keep: list[int]) -> None:
        for name in ("ep_return", "ep_len", "td_sum", "td_count", "any_success", "any_flag", "max_steps"):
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
            td_sum, td_count, ep_return = float(self.td_sum[p]), int(self.td_count[p]), float(self.ep_return[p])
            a.updates += td_count // self.batch_size
            if not math.isfinite(td_sum) or not math.isfinite(ep_return):
                raise NonFiniteError(f"non-finite TD error or return in episode {a.episode} ({c.method} on {c.env}, "
                                     f"seed {c.seed}); try a smaller lr")
            a.metrics.append({"episode": a.episode, "return": ep_return, "length": int(self.ep_len[p]), "env_steps": t,
                              "success": self._episode_success(p), "explore": a.exploration.level(t),
                              "td_abs_mean": td_sum / td_count if td_count else None, "seconds": a.seconds})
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
                a.eval_curve.append({"episode": a.episode, "env_steps": t, **{k: v for k, v in ev.items() if k != "returns"}})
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
                self._new_episode(p)
                a.success = self.env.reset_success(p)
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
        c = a.config
        return {
            "config": c.to_dict(),
            "env": _name(c.env), "method": _name(c.method), "memory": _name(c.memory), "explore": _name(c.explore),
            "success_rate": final["success_rate"],
            "mean_return": final["mean_return"],
            "std_return": final["std_return"],
            "final_eval": final,
            "episodes": a.episode,
            "env_steps": self.t,
            "updates": a.updates,
            "seconds": a.seconds,
            "steps_per_second": self.t / a.seconds if a.seconds > 0 else None,
            "stopped_early": a.stopped_early,
            "episode_limit": episode_limit(a.parts.env),
            "metrics": a.metrics,
            "eval_curve": a.eval_curve,
            "lockstep_group": self.group_size,
        }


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
