"""The public agent API: train, save, load and use a Part A agent the way Stable-Baselines3 users expect.

    from selflearn import Agent

    agent = Agent.train(env="CartPole-v1", method="ddqn", steps=20_000, gamma=0.99, tau=0.005)
    agent.save("runs/cartpole")
    agent = Agent.load("runs/cartpole")
    action = agent.predict(obs)                    # greedy; numpy in, the env's own action out
    stats = agent.evaluate("CartPole-v1", episodes=20)

``predict`` runs the whole greedy policy of the run: the memory's network input (the observation
flattened; for HER the desired goal appended; for HERGD the discovered goal and its "known" flag), the
method's greedy action (argmax Q for DQN/DDQN, the actor's mu(x) in [-1, 1]^d for DDPG) and the
paper's action conversion back to the env's action space (21 torques for DQN/DDQN on a 1-D Box, n
sections of [-1, 1] for DDPG on Discrete(n), [-1, 1]^d rescaled to a Box's bounds).

Importing this module is light (numpy only): torch and the trainer load on first use.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from selflearn.errors import UserError


class Agent:
    """A trained Part A agent: its ``RunConfig``, networks and memory (which owns the network input)."""

    def __init__(self, trainer: Any, result: dict[str, Any] | None = None):
        self._trainer = trainer
        self.result = result  # the training result (``selflearn.rl.trainer.train``'s dict), None after load
        env = trainer.env
        self._convert = env.action if hasattr(env, "_convert") else None  # build.ActionAdapter: the paper's conversion
        self._base_env_spaces = (_unwrap_adapter(env).observation_space, _unwrap_adapter(env).action_space)

    # -- construction --------------------------------------------------------------------------------
    @classmethod
    def train(cls, config: Any = None, *, save: str | Path | None = None, progress: bool = False,
              **kwargs: Any) -> "Agent":
        """Train a new agent. ``config`` is a ``RunConfig``, a dict of its keys or a TOML path; keyword
        arguments are ``RunConfig`` keys and override it (``Agent.train(env="pendulum", method="ddpg",
        episodes=50)``). ``save`` also writes the checkpoint there."""
        from selflearn.rl.trainer import Trainer

        run_config = make_config(config, **kwargs)
        trainer = Trainer(run_config)
        result = trainer.run(save_dir=save, progress=progress)
        return cls(trainer, result)

    @classmethod
    def load(cls, directory: str | Path) -> "Agent":
        """Load an agent saved by ``Agent.save``, ``selflearn train --save`` or ``selflearn auto --save``."""
        from selflearn.rl.checkpoint import read_config
        from selflearn.rl.trainer import Trainer

        directory = Path(directory)
        if not directory.is_dir():
            from selflearn.fileio import not_there

            raise UserError(f"agent folder {str(directory)!r} {not_there(directory, 'folder')}; pass a folder written "
                            f"by Agent.save or selflearn train/auto --save")
        if not (directory / "config.json").is_file():
            raise UserError(f"{str(directory)!r} is not a saved agent (no config.json); pass a folder written by "
                            f"Agent.save or selflearn train/auto --save")
        trainer = Trainer(read_config(directory))
        trainer.load(directory)
        return cls(trainer)

    def save(self, directory: str | Path) -> Path:
        """Write the agent (safetensors + JSON, the same checkpoint ``selflearn train --resume`` continues)."""
        self._trainer.save(directory)
        return Path(directory)

    # -- use -----------------------------------------------------------------------------------------
    @property
    def config(self):
        """The agent's ``RunConfig``."""
        return self._trainer.config

    @property
    def observation_space(self):
        return self._base_env_spaces[0]

    @property
    def action_space(self):
        return self._base_env_spaces[1]

    def network_input(self, obs: Any) -> np.ndarray:
        """The flat float32 vector the network sees for ``obs`` (goal input included)."""
        return self._trainer.memory.policy_input(obs)

    def predict_raw(self, obs: Any) -> Any:
        """The method's greedy action before conversion: an int (DQN/DDQN) or a vector in [-1, 1]^d (DDPG)."""
        return self._trainer.method.act(self.network_input(obs))

    def predict(self, obs: Any) -> Any:
        """Greedy action for one observation (a numpy array, or the goal dict of a goal-conditioned env),
        in the env's own action space: a numpy int64 for Discrete, a numpy array for Box."""
        a = self.predict_raw(obs)
        if self._convert is not None:
            a = self._convert(a)
        if isinstance(a, (int, np.integer)):
            return np.int64(a)
        return np.array(a, dtype=getattr(self.action_space, "dtype", np.float32))  # a copy: tables stay intact

    def act(self, obs: Any) -> Any:
        """``predict`` under the name ``trainer.evaluate_greedy`` calls."""
        return self.predict(obs)

    def evaluate(self, env: Any = None, episodes: int = 10, seed: int = 0, max_steps: int | None = None) -> dict[str, Any]:
        """Greedy test on ``env`` (None: the agent's own test env; a Gymnasium id or name such as
        ``"pendulum"``; or an env instance with the agent's spaces): mean/std return, mean length,
        success rate (None when the env reports no ``is_success``), per-episode returns."""
        from selflearn.rl.trainer import evaluate_greedy

        if episodes < 1:
            raise UserError(f"episodes must be >= 1, got {episodes}")
        env = self.make_env(env) if env is None or isinstance(env, str) else env
        self.check_env(env)
        return evaluate_greedy(self, env, episodes, max_steps, seed=seed)

    # -- envs ----------------------------------------------------------------------------------------
    def make_env(self, env_id: str | None = None, render_mode: str | None = None):
        """The agent's greedy-test env (or ``env_id`` with the agent's other settings), without the
        action conversion (``predict`` does it). ``render_mode="rgb_array"`` for frames."""
        import gymnasium as gym

        from selflearn.rl.build import make_base_env

        same = env_id is None or env_id == str(self.config.env)
        config = self.config if same else self.config.replace(env=env_id)
        name = str(config.env)  # the env's name (a component spec prints as its name)
        if render_mode is None:
            return make_base_env(config, evaluation=True)
        if name == "pendulum":
            from gymnasium.wrappers import TimeLimit

            from selflearn.envs.pendulum import PaperPendulumEnv

            limit = config.eval_max_steps or config.max_episode_steps or 300
            return TimeLimit(PaperPendulumEnv(reward=config.reward, render_mode=render_mode), max_episode_steps=limit)
        if name == "bitflip":
            from selflearn.envs.bitflip import BitFlipEnv

            return BitFlipEnv(n_bits=config.n_bits, target=config.target, reward=config.reward,
                              goal_conditioned=config.memory == "her", max_steps=config.eval_max_steps or config.n_bits,
                              end_on_success=True, render_mode="ansi")
        kwargs: dict[str, Any] = {"render_mode": render_mode}
        if config.eval_max_steps or config.max_episode_steps:
            kwargs["max_episode_steps"] = config.eval_max_steps or config.max_episode_steps
        try:
            return gym.make(name, **kwargs)
        except (gym.error.Error, ImportError, TypeError, AttributeError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise UserError(f"cannot make env {name!r} with render_mode={render_mode!r} ({first})") from None

    def check_env(self, env: Any) -> None:
        """Refuse an env whose spaces differ from the ones the agent was trained on (one line)."""
        obs_space, act_space = self.observation_space, self.action_space
        if not _same_space(env.observation_space, obs_space) or not _same_space(env.action_space, act_space):
            raise UserError(f"the env's spaces ({env.observation_space}, {env.action_space}) differ from the agent's "
                            f"({obs_space}, {act_space}); use the env it was trained on ({str(self.config.env)!r})")

    def __repr__(self) -> str:
        c = self.config
        return f"Agent({c.method}+{c.memory}+{c.explore} on {c.env})"


def make_config(config: Any = None, **kwargs: Any):
    """A ``RunConfig`` from a RunConfig, a dict, a TOML path or None, with keyword overrides."""
    from selflearn.rl.config import RunConfig

    if config is None:
        base: dict[str, Any] = {}
    elif isinstance(config, RunConfig):
        base = config.to_dict()
    elif isinstance(config, dict):
        base = dict(config)
    elif isinstance(config, (str, Path)):
        base = RunConfig.from_toml(config).to_dict()
    else:
        raise UserError(f"config must be a RunConfig, a dict of run keys or a TOML path, got {type(config).__name__}")
    if "method" in kwargs and "explore" not in kwargs and base.get("method") != kwargs["method"]:
        base.pop("explore", None)  # the new method gets its own default exploration
    if ("episodes" in kwargs or "steps" in kwargs) and not ("episodes" in kwargs and "steps" in kwargs):
        base.pop("episodes", None)
        base.pop("steps", None)
    return RunConfig.from_dict({**base, **kwargs})


def _unwrap_adapter(env: Any) -> Any:
    """The env below build's ``ActionAdapter`` (the one with the env's own action space)."""
    return env.env if hasattr(env, "_convert") else env


def _same_space(a: Any, b: Any) -> bool:
    try:
        return a == b
    except Exception:  # noqa: BLE001 - exotic spaces without equality
        return type(a) is type(b) and getattr(a, "shape", None) == getattr(b, "shape", None)


__all__ = ["Agent", "make_config"]
