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

Bad input is one ``UserError`` saying what is wrong and what would be right: ``predict`` takes exactly one
observation of the agent's observation space (checked with a few array comparisons per call, see
``selflearn.rl.observation_checks``), ``evaluate`` an env and whole numbers, ``save`` never writes over another run.

Importing this module is light (numpy only): torch and the trainer load on first use.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.rl.observation_checks import observation_checker, shown


class Agent:
    """A trained Part A agent: its ``RunConfig``, networks and memory (which owns the network input)."""

    def __init__(self, trainer: Any, result: dict[str, Any] | None = None):
        self._trainer = trainer
        self.result = result  # the training result (``selflearn.rl.trainer.train``'s dict), None after load
        env = trainer.env
        self._convert = env.action if hasattr(env, "_convert") else None  # build.ActionAdapter: the paper's conversion
        from selflearn.envs.scaled import raw_interface, scale_observation

        base = _unwrap_adapter(env)
        # a ``scaled`` env (selflearn auto's adaptations) faces the user as its inner env: raw observations in,
        # scaled here as the agent was trained (envs/scaled.py)
        raw = raw_interface(base)
        self._obs_affine = raw[1] if raw is not None else None
        self._scale_observation = scale_observation
        self._base_env_spaces = ((raw[0] if raw is not None else base).observation_space, base.action_space)
        self._check_observation = observation_checker(self._base_env_spaces[0])
        self._own_checkpoints: dict[str, str] = {}  # resolved folder -> checkpoint id this agent saved there or loaded

    # -- construction --------------------------------------------------------------------------------
    @classmethod
    def train(cls, config: Any = None, *, save: str | Path | None = None, progress: bool = False,
              **kwargs: Any) -> "Agent":
        """Train a new agent. ``config`` is a ``RunConfig``, a dict of its keys or a TOML path; keyword
        arguments are ``RunConfig`` keys and override it (``Agent.train(env="pendulum", method="ddpg",
        episodes=50)``). ``save`` also writes the checkpoint there; a new run never writes over a saved one,
        so a ``save`` folder that already holds a checkpoint is refused (UserError), like ``selflearn train
        --save``: load it, continue it with ``selflearn train --resume``, or give another folder."""
        from selflearn.rl.trainer import Trainer

        from selflearn.core.fileio import PART_A, as_path, check_output, claim_output
        from selflearn.rl.checkpoint import is_checkpoint

        run_config = make_config(config, **kwargs)
        if save is None:
            trainer = Trainer(run_config)
            return cls(trainer, trainer.run(progress=progress))
        save = as_path(save, "save folder")
        check_output(save, "save folder", PART_A, fix=_another_run(save))   # before the env is built
        trainer = Trainer(run_config)
        # held alone while it trains; a run that fails before its first checkpoint leaves no folder behind
        with claim_output(save, "save folder", PART_A, fix=_another_run(save), keep_if=is_checkpoint):
            result = trainer.run(save_dir=save, progress=progress)
        agent = cls(trainer, result)
        agent._remember_checkpoint(save)
        return agent

    @classmethod
    def load(cls, directory: str | Path) -> "Agent":
        """Load an agent saved by ``Agent.save``, ``selflearn train --save`` or ``selflearn auto --save``.
        ``directory`` is a folder path (str or pathlib.Path); anything else, a missing folder or a folder
        of another kind (a PGP model) is one UserError saying so."""
        from selflearn.core.fileio import check_input, shown
        from selflearn.rl.checkpoint import read_config, refuse_other_outputs
        from selflearn.rl.trainer import Trainer

        directory = check_input(directory, "agent folder", "pass a folder written by Agent.save or selflearn "
                                                           "train/auto --save", want="folder")
        refuse_other_outputs(directory, "agent folder")
        if not (directory / "config.json").is_file():
            raise UserError(f"{shown(directory)} is not a saved agent (no config.json); pass a folder written by "
                            f"Agent.save or selflearn train/auto --save")
        trainer = Trainer(read_config(directory))
        trainer.load(directory)
        agent = cls(trainer)
        agent._remember_checkpoint(directory)
        return agent

    def save(self, directory: str | Path) -> Path:
        """Write the agent (safetensors + JSON, the same checkpoint ``selflearn train --resume`` continues)
        into the folder ``directory`` (a str or pathlib.Path; created if missing), following the rule of
        every selflearn output (``core.fileio.claim_output``): a saved run is never overwritten by another,
        so a folder that already holds a checkpoint is refused (UserError) unless it still holds the very
        checkpoint this agent was loaded from or saved there itself, which is then rewritten in place (the
        same run, so nothing is lost); a folder of another kind (a PGP model), a path that is a file, or
        a folder another process is writing is refused too. A symbolic link is written through."""
        from selflearn.core.fileio import PART_A, as_path, claim_output
        from selflearn.rl.checkpoint import is_checkpoint

        directory = as_path(directory, "agent folder")

        def own() -> bool:
            cid = _checkpoint_id(directory)
            return cid is not None and self._own_checkpoints.get(_folder_key(directory)) == cid

        with claim_output(directory, "agent folder", PART_A, own=own, fix=_another_run(directory),
                          keep_if=is_checkpoint):
            self._trainer.save(directory)
        self._remember_checkpoint(directory)
        return directory

    def _remember_checkpoint(self, directory: Path) -> None:
        """Note the checkpoint now in ``directory`` as this agent's own (``save`` may rewrite it)."""
        cid = _checkpoint_id(directory)
        if cid is not None:
            self._own_checkpoints[_folder_key(directory)] = cid

    # -- use -----------------------------------------------------------------------------------------
    @property
    def config(self):
        """The agent's ``RunConfig``."""
        return self._trainer.config

    @property
    def observation_scaling(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(obs_shift, obs_scale) that ``predict`` applies to a raw observation (a ``scaled`` env), else None."""
        return self._obs_affine

    @property
    def scaled(self) -> bool:
        """Whether the agent was trained on a ``scaled`` env (``selflearn auto``'s adapted observations or
        rewards): it then takes its inner Gymnasium env's raw observations."""
        return str(self.config.env) == "scaled"

    @property
    def env_name(self) -> str:
        """The env the agent faces its user with: the config's env, or for a ``scaled`` env its inner
        Gymnasium id (the one whose observations ``predict`` takes)."""
        env = self.config.env
        return env.params.inner if self.scaled else str(env)

    @property
    def observation_space(self):
        return self._base_env_spaces[0]

    @property
    def action_space(self):
        return self._base_env_spaces[1]

    def network_input(self, obs: Any) -> np.ndarray:
        """The flat float32 vector the network sees for ``obs`` (goal input included). ``obs`` must be one
        observation of ``observation_space`` (see ``predict``); anything else is a UserError."""
        self._check_observation(obs, "observation")
        if self._obs_affine is not None:        # (obs - obs_shift) / obs_scale, as the scaled env gave it in training
            obs = self._scale_observation(obs, self._obs_affine)
        return self._trainer.memory.policy_input(obs)

    def predict_raw(self, obs: Any) -> Any:
        """The method's greedy action before conversion: an int (DQN/DDQN) or a vector in [-1, 1]^d (DDPG)."""
        return self._trainer.method.act(self.network_input(obs))

    def predict(self, obs: Any) -> Any:
        """Greedy action for one observation (a numpy array, or the goal dict of a goal-conditioned env),
        in the env's own action space: a numpy int64 for Discrete, a numpy array for Box.

        ``obs`` must be one observation of ``observation_space``, not a batch: an array (or list) of its
        exact shape, numeric, finite, inside its bounds (Box: each finite bound, any finite float32 where
        unbounded; MultiBinary: 0/1 only; Discrete: one integer in its range); for a goal-conditioned agent
        a dict with ``observation`` and ``desired_goal`` (``achieved_goal`` may be left out: the policy does
        not read it). Anything else is one UserError naming what is wrong, rather than a numpy error or a
        silently wrong action."""
        a = self.predict_raw(obs)
        if self._convert is not None:
            a = self._convert(a)
        if isinstance(a, (int, np.integer)):
            return np.int64(a)
        return np.array(a, dtype=getattr(self.action_space, "dtype", np.float32))  # a copy: tables stay intact

    def act(self, obs: Any) -> Any:
        """``predict`` under the name ``trainer.evaluate_greedy`` calls."""
        return self.predict(obs)

    def evaluate(self, env: Any = None, episodes: int = 10, seed: int | None = 0,
                 max_steps: int | None = None) -> dict[str, Any]:
        """Greedy test on ``env`` (None: the agent's own test env; a Gymnasium id or name such as
        ``"pendulum"``; or an env instance with the agent's spaces): mean/std return, mean length,
        success rate (None when the env reports no ``is_success``), per-episode returns. ``episodes`` is a
        whole number >= 1, ``seed`` one in 0..2**32-1 (None: an unseeded first reset), ``max_steps`` a
        whole number >= 1 or None (the env ends the episodes, after at most ``DEFAULT_EVAL_MAX_STEPS`` =
        10000 steps); anything else is a UserError. An env that is not one of selflearn's own is held to the
        Gymnasium protocol at every reset and step (``selflearn.rl.checked_env``): a broken rule is one
        UserError naming the env, the rule and the step."""
        from selflearn.rl.checked_env import checked
        from selflearn.rl.trainer import check_greedy_args, evaluate_greedy

        episodes, max_steps, seed = check_greedy_args(episodes, max_steps, seed)
        env = self.make_env(env) if env is None or isinstance(env, str) else env
        self.check_env(env)
        return evaluate_greedy(self, checked(env, role="evaluation"), episodes, max_steps, seed=seed)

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
            from selflearn.envs.scaled import raw_interface

            env = make_base_env(config, evaluation=True)
            raw = raw_interface(env)
            return env if raw is None else raw[0]   # a scaled env: its inner env, whose observations predict takes
        if name == "scaled":
            name = config.env.params.inner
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
        """Refuse something that is not an env, or an env whose spaces differ from the ones the agent was
        trained on (one line)."""
        own = self.env_name
        _check_env_like(env, own)
        obs_space, act_space = self.observation_space, self.action_space
        if not _same_space(env.observation_space, obs_space) or not _same_space(env.action_space, act_space):
            raise UserError(f"the env's spaces ({env.observation_space}, {env.action_space}) differ from the agent's "
                            f"({obs_space}, {act_space}); use the env it was trained on ({own!r})")

    def __repr__(self) -> str:
        c = self.config
        scaled = " (scaled)" if self.scaled else ""
        return f"Agent({c.method}+{c.memory}+{c.explore} on {self.env_name}{scaled})"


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


def _check_env_like(env: Any, own: str) -> None:
    """Refuse an ``env`` argument that is not an env instance (a number, a dict, ``gym.make`` itself, a class)."""
    missing = [name for name in ("reset", "step", "observation_space", "action_space") if not hasattr(env, name)]
    if isinstance(env, type) or missing:
        what = f"the class {env.__name__} (pass an instance)" if isinstance(env, type) else shown(env)
        raise UserError(f"env must be None (the agent's own test env), a Gymnasium id or name such as {own!r}, or "
                        f"an env instance with reset/step and the agent's spaces; got {what}")


# -- saving: never over another run --------------------------------------------------------------------
def _folder_key(directory: Path) -> str:
    return str(Path(directory).resolve())


def _checkpoint_id(directory: Path) -> str | None:
    """The id of the checkpoint in ``directory`` (from its state.json), None when there is none readable."""
    from selflearn.rl.checkpoint import checkpoint_id

    return checkpoint_id(directory)


def _another_run(directory: Path) -> str:
    """What follows "save folder 'd' already holds a checkpoint at episode N" (``core.fileio.check_output``)."""
    return (f" of another run, which saving here would replace; give another folder (or delete this one to start "
            f"again), or use that run with Agent.load({str(directory)!r}) / continue it with 'selflearn train "
            f"--resume {directory}'")


def _same_space(a: Any, b: Any) -> bool:
    try:
        return a == b
    except Exception:  # noqa: BLE001 - exotic spaces without equality
        return type(a) is type(b) and getattr(a, "shape", None) == getattr(b, "shape", None)


__all__ = ["Agent", "make_config"]
