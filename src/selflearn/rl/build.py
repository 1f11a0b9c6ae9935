"""Build a run's parts from its ``RunConfig``: env (+ the paper's action conversion), memory, method,
exploration, each from its registry; the combination rules (``selflearn.rl.rules``) are checked here,
once, when the run is built, with the list of what would work.

Action conversions (paper 5.1.1 and 5.1.2), as a thin ``gym.ActionWrapper`` so that the trainer, the
memory and the method see only the *method's* action space (the method's ``actions`` info):

* a discrete method (DQN / DDQN) on a 1-D ``Box``: ``Discrete(21)``, 21 evenly spaced values from low to
  high (on the paper's pendulum: torques -1.0, -0.9, ..., 1.0). A multi-dimensional Box is refused.
* a continuous method (DDPG) on ``Discrete(n)``: one value v in [-1, 1], split into n equal sections
  (section k -> action k).
* a continuous method on a ``Box``: the actor's [-1, 1]^d rescaled to [low, high] (nothing to do when
  already [-1, 1]).
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from selflearn.envs.bitflip import BitFlipEnv
from selflearn.envs.registry import ENVS
from selflearn.core.errors import UserError
from selflearn.core.limits import MAX_ENV_STEPS, limit_text
from selflearn.rl.checked_env import CheckedEnv, EnvContractError
from selflearn.rl.config import RunConfig, is_alias
from selflearn.rl.footprint import check_run_fits
from selflearn.rl.explore import EXPLORATIONS, Exploration
from selflearn.rl.memory import assemble_memory
from selflearn.rl.methods import METHODS, method_actions
from selflearn.rl.rules import check_memory_env, check_method_explore, is_goal_space, needs_goal_env

N_TORQUES = 21  # paper 5.1.2: "21 nodes ... starting from -1.0, with a step size of 0.1, to 1.0"
EXPLORATION_STREAM = 1  # the exploration's generator is seeded by [seed, 1]: apart from the env's and the memory's

__all__ = ["ActionAdapter", "N_TORQUES", "Parts", "action_size", "adapt_actions", "build", "episode_limit",
           "is_goal_space", "make_base_env", "make_env", "section_index", "torque_values"]


class ActionAdapter(gym.ActionWrapper):
    """Maps the method's action to the env's action (see the module docstring). Forwards
    ``compute_reward`` of goal-conditioned envs, which hindsight relabelling needs."""

    def __init__(self, env: gym.Env, action_space: spaces.Space, convert):
        super().__init__(env)
        self.action_space = action_space
        self._convert = convert

    def action(self, action: Any) -> Any:
        return self._convert(action)

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None):
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)


def torque_values(low: float, high: float, n: int = N_TORQUES) -> np.ndarray:
    return np.linspace(low, high, n, dtype=np.float32)


def section_index(v: float, n: int) -> int:
    """Paper 5.1.1: [-1, 1] split into n equal sections; section k (from the left) means action k."""
    return min(max(int((float(v) + 1.0) * 0.5 * n), 0), n - 1)


def adapt_actions(env: gym.Env, method: str) -> gym.Env:
    space = env.action_space
    discrete_method = method_actions(method) == "discrete"
    if isinstance(space, spaces.Discrete):
        n, start = int(space.n), int(space.start)
        if discrete_method:
            return env if start == 0 else ActionAdapter(env, spaces.Discrete(n), lambda a: int(a) + start)
        return ActionAdapter(env, spaces.Box(-1.0, 1.0, (1,), np.float32),
                             lambda v: start + section_index(np.asarray(v).reshape(-1)[0], n))
    if isinstance(space, spaces.Box):
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise UserError(f"action space {space} has infinite bounds; dqn, ddqn and ddpg need a bounded Box or Discrete")
        if discrete_method:
            if int(np.prod(space.shape)) != 1:
                continuous = ", ".join(m.name for m in METHODS.entries() if m.info.get("actions") == "continuous")
                raise UserError(f"method {method!r} needs a Discrete or 1-D Box action space, the env has {space}; "
                                f"use --method {continuous} for multi-dimensional actions")
            values = torque_values(float(low.reshape(-1)[0]), float(high.reshape(-1)[0]))
            table = [v.reshape(space.shape).astype(space.dtype) for v in values]  # preallocated, never mutated
            return ActionAdapter(env, spaces.Discrete(N_TORQUES), lambda i: table[int(i)])
        flat = spaces.Box(-1.0, 1.0, (int(np.prod(space.shape)),), np.float32)
        if np.all(low == -1.0) and np.all(high == 1.0) and space.shape == flat.shape:
            return ActionAdapter(env, flat, lambda a: a)
        half, mid, shape, dtype = (high - low) / 2, (high + low) / 2, space.shape, space.dtype
        return ActionAdapter(env, flat, lambda a: (mid + half * np.asarray(a).reshape(shape)).astype(dtype))
    raise UserError(f"action space {space} is not supported; use an env with a Discrete or Box action space")


def _import_env_module(env_id: str) -> None:
    """Import the module of a ``module:Id`` env id first, so that a module that is missing, has a syntax
    error or raises while it is imported is one line naming it (Gymnasium would let these escape as a
    traceback, or call a missing dependency of the module an unknown env)."""
    module = env_id.split(":", 1)[0].strip()
    if not module or env_id.count(":") != 1:
        raise UserError(f"environment {env_id!r} must look like module:Id-v0 (one ':' between the module to import "
                        f"and the id it registers)")
    import importlib

    try:
        importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == module or module.startswith(exc.name + ".")):
            return  # the module itself is not there: _gym_make says "unknown environment"
        raise UserError(f"module {module!r} of environment {env_id!r} needs the package {exc.name!r}, which is not "
                        f"installed; pip install {exc.name}, or remove that import") from None
    except SyntaxError as exc:
        where = f"{Path(exc.filename).name if exc.filename else module} line {exc.lineno}"
        raise UserError(f"module {module!r} of environment {env_id!r} has a syntax error at {where} ({exc.msg}); fix "
                        f"that line of the module") from None
    except Exception as exc:  # noqa: BLE001 - whatever a user's module raises at import is named, in one line
        first = str(exc).splitlines()[0][:200] if str(exc) else ""
        frames = traceback.extract_tb(exc.__traceback__)
        at = f" (at {Path(frames[-1].filename).name} line {frames[-1].lineno})" if frames else ""
        raise UserError(f"importing module {module!r} of environment {env_id!r} raised {type(exc).__name__}"
                        f"{': ' + first if first else ''}{at}; fix the module so that it imports") from None


def _gym_make(env_id: str, user: bool = False, **kwargs: Any) -> gym.Env:
    """``gym.make`` with its failures as one line. ``user``: an env selflearn did not write (any id that
    is not an alias), whose own exceptions while it is built are named, not shown as a traceback."""
    if user and ":" in env_id:
        _import_env_module(env_id)
    try:
        return gym.make(env_id, **kwargs)
    except (gym.error.DependencyNotInstalled, ModuleNotFoundError) as exc:
        if env_id in gym.registry:   # a registered env whose own dependency is missing, not an unknown id
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            fix = f"pip install {exc.name}" if isinstance(exc, ModuleNotFoundError) and exc.name else "install it"
            raise UserError(f"environment {env_id!r} needs a package that is not installed ({first}); {fix}, or "
                            f"choose another env") from None
        raise UserError(f"unknown environment {env_id!r} ({exc}); use {', '.join(ENVS.names())} or a Gymnasium id "
                        f"such as CartPole-v1 or Pendulum-v1 (module:Id-v0 imports the module first)") from None
    except (gym.error.Error, ImportError, TypeError, AttributeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"unknown environment {env_id!r} ({first}); use {', '.join(ENVS.names())} or a Gymnasium id "
                        f"such as CartPole-v1 or Pendulum-v1 (module:Id-v0 imports the module first)") from None
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - the user's env constructor failed
        if not user:
            raise
        first = str(exc).splitlines()[0][:200] if str(exc) else ""
        frames = traceback.extract_tb(exc.__traceback__)
        at = f" (at {Path(frames[-1].filename).name} line {frames[-1].lineno})" if frames else ""
        raise EnvContractError(f"the env {env_id!r} raised {type(exc).__name__}{': ' + first if first else ''}{at} "
                               f"while it was made; the env, not the learning, needs fixing: its constructor must "
                               f"not raise") from None


def make_base_env(config: RunConfig, evaluation: bool = False, role: str | None = None, **extra: Any) -> gym.Env:
    """The env itself (no action conversion), from its alias or its Gymnasium id. ``evaluation=True`` gives
    the greedy-test version (for bit-flip: the target within ``eval_max_steps``, default n, flips, ending
    on success). An alias that can be goal-conditioned is, when the memory needs it (HER); HERGD
    discovers its goal and gets the plain observation. ``extra`` goes to ``gym.make`` (``render_mode``).

    An env that is not an alias (a Gymnasium id, a user's ``module:Id``) is wrapped in a ``CheckedEnv``,
    which holds every reset and step to the Gymnasium protocol (``selflearn.rl.checked_env``; Gymnasium's
    own passive checker, which warns, is replaced by it); ``role`` names its episodes in messages
    ("evaluation" by default for ``evaluation=True``, "probe" for ``auto``'s)."""
    if not is_alias(config.env.name):
        limit = (config.eval_max_steps if evaluation else None) or config.max_episode_steps
        env = _gym_make(config.env.name, user=True, disable_env_checker=True,
                        **({"max_episode_steps": limit} if limit is not None else {}), **extra)
        return CheckedEnv(env, config.env.name, seed=config.seed,
                          role=role if role is not None else ("evaluation" if evaluation else ""))
    entry = ENVS.get(config.env.name)
    goal = bool(entry.info.get("goal_option")) and needs_goal_env(config.memory.name)
    spec = entry.obj(config.env.params, max_episode_steps=config.max_episode_steps,
                     eval_max_steps=config.eval_max_steps, goal_conditioned=goal, evaluation=evaluation)
    kwargs = dict(spec.kwargs)
    if spec.limit is not None:
        kwargs[spec.limit_kwarg or "max_episode_steps"] = spec.limit
    return _gym_make(spec.gym_id, disable_env_checker=True, **kwargs, **extra)


def make_env(config: RunConfig, evaluation: bool = False) -> gym.Env:
    """The env with the method's action conversion; the memory x env rule is checked here."""
    env = make_base_env(config, evaluation)
    goal_envs = ", ".join(e.name for e in ENVS.entries() if e.info.get("goal_option"))
    check_memory_env(config.memory.name, env, config.env.name, goal_envs)
    return adapt_actions(env, config.method.name)


def episode_limit(env: gym.Env) -> int | None:
    e: Any = env
    while e is not None:
        if isinstance(e, TimeLimit):
            return int(e._max_episode_steps)
        if isinstance(e, BitFlipEnv):
            return e.max_steps
        e = getattr(e, "env", None)
    return None


def action_size(space: spaces.Space) -> int:
    return int(space.n) if isinstance(space, spaces.Discrete) else int(np.prod(space.shape))


@dataclass
class Parts:
    """Everything one run needs, built from its config."""

    config: RunConfig
    env: gym.Env
    eval_env: gym.Env
    memory: Any
    method: Any
    exploration: Exploration
    total_steps: int


def build(config: RunConfig) -> Parts:
    """Env, eval env, memory, method and exploration of a run, every combination rule checked."""
    check_method_explore(config.method.name, config.explore.name)
    env = make_env(config)
    eval_env = make_env(config, evaluation=True)
    limit = episode_limit(env) or 1000
    total_steps = config.steps if config.steps is not None else int(config.episodes or 1) * limit
    if total_steps > MAX_ENV_STEPS:  # episodes x their limit: refused before the memory plans with it
        known = "" if episode_limit(env) else " (assumed: the env has no time limit)"
        raise UserError(f"{config.episodes} episodes of up to {limit} steps{known} plan {total_steps} env steps, more "
                        f"than any machine can run: a run may take {limit_text()}; give fewer episodes, or a budget "
                        f"of env steps")
    memory = config.memory
    base = memory.base
    hidden = getattr(config.method.params, "hidden", None) or (64, 64)
    check_run_fits(env, config.capacity, hidden, config.batch_size,  # refuse what cannot fit before allocating it
                   actor_critic=method_actions(config.method.name) == "continuous",
                   prioritized=any(m in ("prank", "pprop") for m in (memory.name, base.name if base else "")))
    replay = assemble_memory(env, memory.name, memory.params, base.name if base else None,
                             base.params if base else None, config.capacity, config.seed, total_steps)
    torch.manual_seed(config.seed)  # network initialisation
    size = action_size(env.action_space)
    method = METHODS.get(config.method.name).obj(replay.input_dim, size, **config.method.params.model_dump())
    rng = np.random.default_rng([config.seed, EXPLORATION_STREAM])
    exploration = EXPLORATIONS.get(config.explore.name).obj(size, rng, **config.explore.params.model_dump())
    return Parts(config, env, eval_env, replay, method, exploration, total_steps)
