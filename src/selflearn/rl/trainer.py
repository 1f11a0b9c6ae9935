"""The one interaction loop for every method x memory x exploration combination (paper section 5.2).

    for each episode:
        obs = env.reset(); exploration.reset()
        for each step t:
            x = memory.policy_input(obs)                     # flat float32 network input (goal appended by HER)
            a = exploration.select(method.act, x, t)         # method.act is greedy, no autograd
            obs', r, terminated, truncated = env.step(a)
            memory.add(obs, a, r, obs', terminated)
            every train_freq steps once learning_starts is passed:
                batch = memory.sample(batch_size)
                td = method.update(batch)                    # per-sample loss x importance weights
                memory.update_priorities(batch.indices, td)
        memory.end_episode(); greedy evaluation every eval_every episodes; callback(event)

``train(config)`` returns a JSON-able result: greedy evaluation, episodes, env steps, seconds, the
per-episode metrics and the evaluation curve (built by ``run_result``). ``evaluate_greedy`` is the
reusable greedy test, seeded by ``eval_seed``. A run saves checkpoints (``save_dir``) and continues one
exactly (``resume_dir``): same config and seed, same numbers, interrupted or not.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from selflearn.core.errors import NonFiniteError, UserError
from selflearn.core.progress import progress as progress_bar
from selflearn.rl.build import Parts, build, episode_limit
from selflearn.rl.checkpoint import check_arrays, load_checkpoint, save_checkpoint
from selflearn.rl.checked_env import EnvContractError, find_checked
from selflearn.rl.config import DEFAULT_EVAL_MAX_STEPS, RunConfig
from selflearn.rl.interrupt import STOP_GRACE_SECONDS, TrainingInterrupted, stop_signals
from selflearn.rl.metrics_log import MetricsLog

BUDGET_KEYS = ("episodes", "steps")
CHECKPOINT_EVERY = 10  # with a save folder and no checkpoint_every: a checkpoint every 10 episodes ...
CHECKPOINT_SECONDS = 120.0  # ... or after 2 minutes of training since the last one, whichever comes first
EVAL_SEED_STRIDE = 1_000_003  # evaluation seed = seed * stride + tag: distinct per (seed, evaluation), a prime


def eval_seed(seed: int, tag: int) -> int:
    """The seed of a run's greedy evaluation ``tag`` (the episode it follows; -1 for the final one): it
    depends on (run seed, tag) alone, so an evaluation does not depend on earlier ones."""
    return (seed * EVAL_SEED_STRIDE + tag) % (2**31)


class GreedyPolicy:
    """The greedy policy of a run: env observation -> the memory's network input -> the method's greedy action."""

    def __init__(self, method: Any, memory: Any):
        self.method, self.memory = method, memory

    def act(self, obs: Any) -> Any:
        return self.method.act(self.memory.policy_input(obs))


class EvaluationStopped(Exception):
    """A greedy evaluation dropped because a stop (Ctrl-C, SIGTERM) was asked for and is overdue."""


def evaluate_greedy(agent: Any, env: gym.Env, episodes: int, max_steps: int | None = None,
                    seed: int | None = None, stop: Any = None) -> dict[str, Any]:
    """Run the greedy policy ``agent.act`` (a ``GreedyPolicy``, a ``selflearn.Agent``) for ``episodes``
    episodes (at most ``max_steps`` steps each, else until the env ends them but never more than
    ``DEFAULT_EVAL_MAX_STEPS``, so that an env whose episodes never end cannot hang it). Returns
    mean/std of the summed rewards, mean length, and the success rate when the env reports
    ``info["is_success"]`` (success = the flag was set at some step of the episode, e.g. bit-flip's target
    reached within ``max_steps`` = n flips; the bit-flip test env also ends the episode there).
    ``seed`` seeds the first reset, so an evaluation is reproducible on its own (None: unseeded). Bad
    arguments are a UserError (``check_greedy_args``). ``stop``: a ``StopRequest``; once it is overdue
    (a signal that an endless episode would hold back) the evaluation raises ``EvaluationStopped``."""
    episodes, max_steps, seed = check_greedy_args(episodes, max_steps, seed)
    cap = max_steps if max_steps is not None else DEFAULT_EVAL_MAX_STEPS
    returns, lengths, successes = [], [], []
    for i in range(episodes):
        obs, info = env.reset(seed=seed if i == 0 else None)
        total, n, success = 0.0, 0, info.get("is_success")
        while True:
            obs, reward, terminated, truncated, info = env.step(agent.act(obs))
            total += float(reward)
            n += 1
            flag = info.get("is_success")
            if flag is not None:
                success = bool(success) or bool(flag)
            if terminated or truncated or n >= cap:
                break
            if stop is not None and stop.requested is not None and stop.overdue():
                raise EvaluationStopped
        returns.append(total)
        lengths.append(n)
        successes.append(success)
    return greedy_summary(episodes, returns, lengths, successes)


def check_greedy_args(episodes: Any, max_steps: Any = None, seed: Any = None) -> tuple[int, int | None, int | None]:
    """``(episodes, max_steps, seed)`` of a greedy evaluation as ints: episodes a whole number >= 1, max_steps
    one >= 1 or None, seed one in 0..2**32-1 or None; a UserError naming the argument otherwise. Episodes
    and steps beyond any machine (``core.limits.MAX_ENV_STEPS``) are refused too."""
    from selflearn.core.limits import MAX_ENV_STEPS, check_seed, check_whole, limit_text

    episodes = check_whole(episodes, "episodes")
    if max_steps is not None:
        max_steps = check_whole(max_steps, "max_steps", hint=" (the most steps per episode) or None (until the env "
                                                             f"ends the episode, at most {DEFAULT_EVAL_MAX_STEPS})")
    per_episode = max_steps if max_steps is not None else DEFAULT_EVAL_MAX_STEPS
    if episodes * per_episode > MAX_ENV_STEPS:
        raise UserError(f"{episodes} greedy episodes of up to {per_episode} steps plan {episodes * per_episode} env "
                        f"steps, more than any machine can run: a test may take {limit_text()}; give fewer episodes"
                        f"{' or a smaller max_steps' if max_steps is not None else ''}")
    if seed is not None:
        seed = check_seed(int(seed) if isinstance(seed, np.integer) else seed, "seed")
    return episodes, max_steps, seed


def greedy_summary(episodes: int, returns: list, lengths: list, successes: list) -> dict[str, Any]:
    """A greedy evaluation's figures from its episodes' returns, lengths and successes (None: the env
    reports none): of ``evaluate_greedy`` and of every agent of a lockstep group."""
    has_success = all(s is not None for s in successes)
    return {
        "episodes": episodes,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "success_rate": float(np.mean([bool(s) for s in successes])) if has_success else None,
        "returns": [float(r) for r in returns],
    }


def _env_rng_state(env: gym.Env) -> dict[str, Any]:
    return env.unwrapped.np_random.bit_generator.state


def _set_env_rng_state(env: gym.Env, state: dict[str, Any]) -> None:
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    env.unwrapped.np_random = np.random.Generator(bit_generator)


def _check_resumable(saved: RunConfig, config: RunConfig) -> None:
    a = {k: v for k, v in saved.to_flat().items() if k not in BUDGET_KEYS}
    b = {k: v for k, v in config.to_flat().items() if k not in BUDGET_KEYS}
    diff = sorted(k for k in a if a[k] != b.get(k))
    if diff:
        raise UserError(f"the checkpoint was trained with another config ({', '.join(f'{k}={a[k]!r}' for k in diff[:4])}); "
                        f"resume with the same settings (only episodes/steps may change)")


class Trainer:
    """One run. ``train()`` below is the functional entry point; this class keeps the pieces for tests."""

    def __init__(self, config: RunConfig):
        torch.set_num_threads(1)
        self.config = config
        self.parts: Parts = build(config)
        self.env, self.eval_env = self.parts.env, self.parts.eval_env
        self.memory, self.method, self.exploration = self.parts.memory, self.parts.method, self.parts.exploration
        self.agent = GreedyPolicy(self.method, self.memory)
        self.episode = 0
        self.env_steps = 0
        self.updates = 0
        self.seconds = 0.0
        self.metrics: list[dict[str, Any]] = []
        self.eval_curve: list[dict[str, Any]] = []
        self.checkpoint: tuple[str, int] | None = None  # (folder, episode) of the last checkpoint saved or loaded
        self._cut_episode: tuple[int, int] | None = None  # (episode, steps) of one cut by an overdue stop
        self._dropped_evaluation: int | None = None  # the episode whose evaluation an overdue stop dropped

    # -- checkpoints ---------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> None:
        weights, method_meta = self.method.state_dict()
        state = {
            "episode": self.episode, "env_steps": self.env_steps, "updates": self.updates, "seconds": self.seconds,
            "metrics": self.metrics, "eval_curve": self.eval_curve, "method": method_meta,
            "exploration": self.exploration.state(), "env_rng": _env_rng_state(self.env),
            "memory_rng": self.memory.rng.bit_generator.state if hasattr(self.memory, "rng") else None,
        }
        save_checkpoint(directory, self.config, state, weights, self.memory.state_dict())
        self.checkpoint = (str(directory), self.episode)

    def load(self, directory: str | Path) -> None:
        ckpt = load_checkpoint(directory)
        _check_resumable(ckpt.config, self.config)
        s = ckpt.state
        check_arrays(directory, ckpt.weights, ckpt.memory, self.method.state_dict()[0], self.memory.state_dict(),
                     env_steps=s["env_steps"])  # names, shapes, dtypes, finite, counters: before anything loads
        try:
            self.method.load_state_dict(ckpt.weights, s["method"])
            self.memory.load_state_dict(ckpt.memory)
            self.exploration.load_state(s["exploration"])
            if not isinstance(s["env_rng"], dict):
                raise TypeError(f"env_rng is a {type(s['env_rng']).__name__}, not a generator state")
            name = s["env_rng"].get("bit_generator")
            kind = getattr(np.random, name, None) if isinstance(name, str) else None
            if not (isinstance(kind, type) and issubclass(kind, np.random.BitGenerator)):  # not any np.random name
                raise ValueError(f"env_rng names no numpy bit generator ({str(name)[:40]!r})")
            _set_env_rng_state(self.env, s["env_rng"])
            if s.get("memory_rng") is not None:
                self.memory.rng.bit_generator.state = s["memory_rng"]
            self.episode, self.env_steps, self.updates = int(s["episode"]), int(s["env_steps"]), int(s["updates"])
            self.seconds, self.metrics, self.eval_curve = float(s["seconds"]), list(s["metrics"]), list(s["eval_curve"])
        except (KeyError, RuntimeError, ValueError, TypeError, AttributeError, IndexError) as exc:
            raise UserError(f"corrupt checkpoint {str(directory)!r}: it does not match its config "
                            f"({type(exc).__name__}: {str(exc).splitlines()[0][:120]})") from None
        self.checkpoint = (str(directory), self.episode)
        checked = find_checked(self.env)
        if checked is not None:  # a broken rule is named at the run's own episode number
            checked.episodes_before = self.episode

    # -- evaluation ----------------------------------------------------------------------------------
    def evaluate(self, episodes: int | None = None, tag: int | None = None, stop: Any = None) -> dict[str, Any]:
        """Greedy test seeded by ``eval_seed(seed, tag)`` (tag: the episodes done), so that it does not depend
        on earlier evaluations; each episode at most ``eval_max_steps`` steps (None: the eval env's own limit,
        and ``DEFAULT_EVAL_MAX_STEPS`` for an env with none, whose episodes may never end). ``stop``: see
        ``evaluate_greedy``."""
        seed = eval_seed(self.config.seed, self.episode if tag is None else tag)
        cap = self.config.eval_max_steps or episode_limit(self.eval_env)
        return evaluate_greedy(self.agent, self.eval_env, episodes or self.config.eval_episodes, cap, seed=seed,
                               stop=stop)

    # -- the loop ------------------------------------------------------------------------------------
    def run(self, callback: Callable[[dict[str, Any]], Any] | None = None, save_dir: str | Path | None = None,
            checkpoint_every: int | None = 0, progress: bool = False, handle_signals: bool = False,
            require_updates: bool = False, log_metrics: bool = False) -> dict[str, Any]:
        """The loop. With ``save_dir``: a checkpoint every ``checkpoint_every`` episodes (0: only at the end;
        None: every ``CHECKPOINT_EVERY`` episodes or ``CHECKPOINT_SECONDS`` seconds, the CLI's default) and
        at the end; ``log_metrics``: ``metrics.csv`` beside it. ``handle_signals``: Ctrl-C / SIGTERM finish
        the episode, save it (with ``save_dir``) and raise ``TrainingInterrupted`` with a one-line message.
        ``require_updates``: refuse a run in which no update can happen in its budget (the command line's
        choice; a short run from Python may only act). A batch larger than the replay capacity, which no
        budget can ever fill, is refused always."""
        c = self.config
        if require_updates:
            self._check_can_update()
        if c.batch_size > c.capacity:
            raise UserError(f"batch_size {c.batch_size} is larger than the replay capacity {c.capacity}: no update "
                            f"could ever happen; choose batch_size <= {c.capacity} or a larger capacity")
        log = MetricsLog(save_dir) if save_dir is not None and log_metrics else None
        if log is not None:
            log.start(self.metrics)
        every_s = CHECKPOINT_SECONDS if checkpoint_every is None else None
        every = CHECKPOINT_EVERY if checkpoint_every is None else checkpoint_every
        last_save = time.monotonic()
        max_episodes = c.episodes if c.episodes is not None else math.inf
        max_steps = c.steps if c.steps is not None else math.inf
        stopped_early = False
        start, seconds_before = time.perf_counter(), self.seconds
        by_steps = c.steps is not None
        label = f"{c.method}+{c.memory}+{c.explore} on {c.env}"
        with progress_bar(label, total=int(c.steps if by_steps else c.episodes or 0),
                          completed=self.env_steps if by_steps else self.episode, enabled=progress) as bar, \
                stop_signals(handle_signals) as stop, (log if log is not None else nullcontext()):
            while self.episode < max_episodes and self.env_steps < max_steps and not stopped_early:
                try:
                    m = self._episode(max_steps, stop)
                except EnvContractError as exc:  # the env broke the protocol: say what the run keeps
                    raise type(exc)(f"{exc}; {self._kept()}") from None
                self.seconds = seconds_before + time.perf_counter() - start
                m["seconds"] = self.seconds
                self.metrics.append(m)
                self.episode += 1
                try:
                    ev = self._periodic_evaluation(stop)
                except EvaluationStopped:  # a signal the evaluation's endless episode held back: dropped
                    ev, self._dropped_evaluation = None, self.episode
                bar.update(self.env_steps if by_steps else self.episode, info=_progress_info(m, ev))
                if callback is not None and callback({**m, "eval": ev, "agent": self.agent, "trainer": self}) is True:
                    stopped_early = True
                if log is not None:
                    log.append(m)
                due = (every and self.episode % every == 0) or (every_s and time.monotonic() - last_save >= every_s)
                if save_dir is not None and due:
                    self.save(save_dir)
                    last_save = time.monotonic()
                if stop.requested is not None:
                    self._stop(stop, save_dir)
        self.seconds = seconds_before + time.perf_counter() - start
        if save_dir is not None:
            self.save(save_dir)
        final = self.evaluate(tag=-1)
        return self.result(final, stopped_early)

    def _stop(self, stop: Any, save_dir: str | Path | None) -> None:
        """A signal arrived: keep the last finished episode and stop with a one-line message (saying so when
        an episode that did not end within the grace was cut, or an evaluation dropped)."""
        held = ""
        if self._cut_episode is not None:
            episode, length = self._cut_episode
            held = (f" during episode {episode}, which had not ended {STOP_GRACE_SECONDS:g} s later (an env with no "
                    f"time limit? --max-episode-steps sets one) and was cut at step {length}")
        if self._dropped_evaluation is not None:
            held += (f"{',' if held else ''} during the greedy evaluation after episode {self._dropped_evaluation}, "
                     f"which had not ended {STOP_GRACE_SECONDS:g} s later and was dropped (--eval-max-steps caps its "
                     f"episodes)")
        if save_dir is None:
            raise TrainingInterrupted(f"interrupted by {stop.describe()} after episode {self.episode}{held}; nothing "
                                      f"was saved (train with --save DIR to keep a run)", stop.exit_code())
        self.save(save_dir)
        raise TrainingInterrupted(f"interrupted by {stop.describe()}{held}: checkpoint of episode {self.episode} saved "
                                  f"in {str(save_dir)!r}; continue with 'selflearn train --resume {save_dir}'",
                                  stop.exit_code())

    def _check_can_update(self) -> None:
        c = self.config
        if self.checkpoint is not None and c.episodes is not None and self.episode >= c.episodes:
            raise UserError(f"--episodes {c.episodes} must be more than the {self.episode} episodes already done in "
                            f"the checkpoint {self.checkpoint[0]!r}: nothing is left to train; pass --episodes "
                            f"{self.episode + 1} or more")
        if self.checkpoint is not None and c.steps is not None and self.env_steps >= c.steps:
            raise UserError(f"--steps {c.steps} must be more than the {self.env_steps} env steps already done in "
                            f"the checkpoint {self.checkpoint[0]!r}: nothing is left to train; pass --steps "
                            f"{self.env_steps + 1} or more")
        room = min(c.capacity, self.parts.total_steps)
        if c.batch_size > room:
            raise UserError(f"--batch-size {c.batch_size} is larger than the {room} transitions this run can ever hold "
                            f"(capacity {c.capacity}, at most {self.parts.total_steps} env steps): no update would "
                            f"happen; choose --batch-size <= {room} or a longer run")
        if c.learning_starts >= self.parts.total_steps:
            raise UserError(f"--learning-starts {c.learning_starts} is not below the run's at most "
                            f"{self.parts.total_steps} env steps: no update would happen; lower it or train longer")

    def _episode(self, max_steps: float, stop: Any = None) -> dict[str, Any]:
        """One training episode (the loop of the module docstring); returns its metrics. ``stop``: a
        ``StopRequest``; once it is overdue (a signal that the episode, which may never end, held back for
        ``STOP_GRACE_SECONDS``) the episode is cut at that step."""
        c = self.config
        env, memory, exploration = self.env, self.memory, self.exploration
        act, policy_input, add, sample = self.method.act, memory.policy_input, memory.add, memory.sample
        update, update_priorities = self.method.update, memory.update_priorities
        batch_size, learning_starts, train_freq, gradient_steps = c.batch_size, c.learning_starts, c.train_freq, c.gradient_steps
        t = self.env_steps
        own_checks = find_checked(env) is None  # a CheckedEnv has checked every reward and observation already
        obs, info = env.reset(seed=c.seed if self.episode == 0 else None)
        self._check_observation(obs, "after reset")  # once per episode: a few shape comparisons
        exploration.reset()
        ep_return, ep_len, td_sum, td_count = 0.0, 0, 0.0, 0
        success = info.get("is_success")
        while True:
            x = policy_input(obs)
            action = exploration.select(act, x, t)
            if not _finite(action):
                raise NonFiniteError(f"the learning diverged: {c.method.name}'s policy chose a non-finite action at "
                                     f"step {ep_len} of episode {self.episode} on {c.env.name!r}; {self._lower_lr()}; "
                                     f"{self._kept()}")
            next_obs, reward, terminated, truncated, info = env.step(action)
            if own_checks and not (math.isfinite(reward) and _finite(next_obs)):
                what = "reward" if not math.isfinite(reward) else "observation"
                raise NonFiniteError(f"the env {c.env.name!r} returned a non-finite {what} at step {ep_len} of episode "
                                     f"{self.episode}; the env, not the learning, needs fixing; {self._kept()}")
            try:
                add(obs, action, reward, next_obs, terminated, info)
            except ValueError:  # a transition that does not fit the storage: an observation off its space?
                self._check_observation(next_obs, f"at step {ep_len} of episode {self.episode}")
                raise
            obs = next_obs
            t += 1
            ep_return += reward
            ep_len += 1
            if info.get("is_success"):
                success = True
            elif success is None and "is_success" in info:
                success = False
            if t >= learning_starts and t % train_freq == 0 and len(memory) >= batch_size:
                for _ in range(gradient_steps):
                    batch = sample(batch_size)
                    td = update(batch)
                    td_total = float(td.sum())
                    if not math.isfinite(td_total):  # before a prioritized memory gets it
                        raise NonFiniteError(f"the learning diverged: non-finite TD error at step {ep_len - 1} of "
                                             f"episode {self.episode} ({c.method} on {c.env}); {self._lower_lr()}; "
                                             f"{self._kept()}")
                    update_priorities(batch.indices, td)
                    td_sum += td_total
                    td_count += td.shape[0]
            if terminated or truncated or t >= max_steps:
                break
            if stop is not None and stop.requested is not None and stop.overdue():
                self._cut_episode = (self.episode, ep_len)
                break
        memory.end_episode()
        self.updates += td_count // batch_size
        if not math.isfinite(td_sum) or not math.isfinite(ep_return):
            raise NonFiniteError(f"the learning diverged: non-finite TD error or return in episode {self.episode} "
                                 f"({c.method} on {c.env}); {self._lower_lr()}; {self._kept()}")
        self.env_steps = t
        return episode_row(self.episode, ep_return, ep_len, t, success, exploration.level(t), td_sum, td_count)

    def _check_observation(self, obs: Any, when: str) -> None:
        """Refuse an env observation whose shape is not its declared observation_space's (Box, and the Box parts
        of a Dict space): the replay memory and the networks are sized by the space."""
        space = self.env.observation_space
        problem = _observation_problem(space, obs)
        if problem is not None:
            raise UserError(f"the env {self.config.env.name!r} returned an observation {problem} {when}, but its "
                            f"observation_space is {space}; make the env return observations of its declared "
                            f"observation_space (or declare the space its observations have)")

    def _lower_lr(self) -> str:
        lr = self.config.to_flat().get("lr")
        return "start again with a smaller --lr" + (f" (this run's is {lr:g})" if isinstance(lr, float) else "")

    def _kept(self) -> str:
        """What a run that stops here keeps: its last checkpoint, if it has one."""
        if self.checkpoint is None:
            return "no checkpoint was saved yet"
        folder, episode = self.checkpoint
        return f"the last checkpoint, saved in {folder!r} after {episode} episode{'s' * (episode != 1)}, is kept"

    def _periodic_evaluation(self, stop: Any = None) -> dict[str, Any] | None:
        """The greedy evaluation every ``eval_every`` episodes (None when none is due), added to the curve."""
        every = self.config.eval_every
        if not every or self.episode % every:
            return None
        ev = self.evaluate(stop=stop)
        self.eval_curve.append(curve_row(self.episode, self.env_steps, ev))
        return ev

    def result(self, final: dict[str, Any], stopped_early: bool = False) -> dict[str, Any]:
        return run_result(self.config, final, episodes=self.episode, env_steps=self.env_steps, updates=self.updates,
                          seconds=self.seconds, stopped_early=stopped_early, episode_limit=episode_limit(self.env),
                          metrics=self.metrics, eval_curve=self.eval_curve)


def episode_row(episode: int, ep_return: float, length: int, env_steps: int, success: bool | None, explore: float,
                td_sum: float, td_count: int, seconds: float | None = None) -> dict[str, Any]:
    """One row of a result's ``metrics``: the episode's return, length, env steps at its end, success (None:
    the env reports none), exploration level, mean |TD| of its updates (None without one) and seconds."""
    return {"episode": episode, "return": float(ep_return), "length": int(length), "env_steps": env_steps,
            "success": success, "explore": explore, "td_abs_mean": td_sum / td_count if td_count else None,
            "seconds": seconds}


def curve_row(episode: int, env_steps: int, evaluation: dict[str, Any]) -> dict[str, Any]:
    """One row of a result's ``eval_curve``: a greedy evaluation after ``episode`` episodes, without its
    per-episode returns."""
    return {"episode": episode, "env_steps": env_steps, **{k: v for k, v in evaluation.items() if k != "returns"}}


def run_result(config: RunConfig, final: dict[str, Any], *, episodes: int, env_steps: int, updates: int,
               seconds: float, stopped_early: bool, episode_limit: int | None, metrics: list[dict[str, Any]],
               eval_curve: list[dict[str, Any]]) -> dict[str, Any]:
    """The JSON-able result of one run (``train``; every agent of a lockstep group): its config and
    component names, the final greedy evaluation ``final`` (its success rate and returns also at the top),
    the counters, the wall time, the per-episode metrics (``episode_row``) and the evaluation curve
    (``curve_row``)."""
    c = config
    return {
        "config": c.to_dict(),
        "env": c.env.name, "method": c.method.name, "memory": c.memory.name, "explore": c.explore.name,
        "success_rate": final["success_rate"],
        "mean_return": final["mean_return"],
        "std_return": final["std_return"],
        "final_eval": final,
        "episodes": episodes,
        "env_steps": env_steps,
        "updates": updates,
        "seconds": seconds,
        "steps_per_second": env_steps / seconds if seconds > 0 else None,
        "stopped_early": stopped_early,
        "episode_limit": episode_limit,
        "metrics": metrics,
        "eval_curve": eval_curve,
    }


def train(config: RunConfig, callback: Callable[[dict[str, Any]], Any] | None = None,
          save_dir: str | Path | None = None, resume_dir: str | Path | None = None,
          checkpoint_every: int | None = 0, progress: bool = False, handle_signals: bool = False,
          require_updates: bool = False, log_metrics: bool = False) -> dict[str, Any]:
    """Run one training run described by ``config``; see the module docstring.

    ``callback(event)`` is called after every episode with the episode's metrics plus ``eval`` (the
    greedy evaluation when one ran, else None), ``agent`` (for protocols' own greedy tests) and
    ``trainer``; returning True stops the run. ``save_dir`` gets a checkpoint every ``checkpoint_every``
    episodes and at the end; ``resume_dir`` continues a saved run (only episodes/steps may differ).
    """
    trainer = Trainer(config)
    if resume_dir is not None:
        trainer.load(resume_dir)
    return trainer.run(callback=callback, save_dir=save_dir, checkpoint_every=checkpoint_every, progress=progress,
                       handle_signals=handle_signals, require_updates=require_updates, log_metrics=log_metrics)


def train_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job (importable by name): a config dict in, a result dict out."""
    return train(RunConfig.from_dict(config))


def _finite(obs: Any) -> bool:
    """Whether an observation (array, number or dict of them) holds only finite values."""
    if isinstance(obs, dict):
        return all(_finite(v) for v in obs.values())
    if isinstance(obs, np.ndarray) and obs.dtype.kind in "fc":
        return bool(np.isfinite(obs).all())
    if isinstance(obs, (float, np.floating)):
        return math.isfinite(obs)
    return True


def _observation_problem(space: gym.Space, obs: Any, key: str = "") -> str | None:
    """What is wrong with ``obs`` for ``space`` ("of shape (5,)", "lacking 'goal'"), None when nothing is.
    Only shapes (Box) and keys (Dict) are compared: cheap enough for every reset."""
    if isinstance(space, gym.spaces.Box):
        shape = np.shape(obs)
        if shape == space.shape:
            return None
        return f"whose {key!r} has shape {shape}" if key else f"of shape {shape}"
    if isinstance(space, gym.spaces.Dict):
        if not isinstance(obs, dict):
            return f"of type {type(obs).__name__}, not a dict"
        for k, sub in space.spaces.items():
            if k not in obs:
                return f"lacking {k!r}"
            problem = _observation_problem(sub, obs[k], k)
            if problem is not None:
                return problem
    return None


def _progress_info(m: dict[str, Any], ev: dict[str, Any] | None) -> str:
    """The latest return (and greedy evaluation) beside the progress bar."""
    info = f"return {m['return']:.2f}"
    if ev is not None:
        info += f"  greedy {ev['mean_return']:.2f}" + (f" ({ev['success_rate']:.0%} success)" if ev["success_rate"] is not None else "")
    return info
