"""The ``scaled`` env alias: a Gymnasium env with its observations shifted and scaled and (while training)
its rewards scaled, the adaptations ``selflearn auto`` derives from its probe (``partA.auto.adapt``).

    RunConfig(env="scaled", scaled_env="CartPole-v1", obs_shift=[0, 0, 0, 0], obs_scale=[1, 0.6, 1, 0.9],
              reward_scale=1.0, ...)

* observation: ``(obs - obs_shift) / obs_scale`` per dimension of a flat ``Box`` (the space's bounds
  transformed the same way; an infinite bound stays infinite). None: unchanged.
* reward: ``reward_scale * reward`` in training episodes only. The greedy evaluation (``evaluation=True``)
  gets the env's own reward, so every return selflearn reports (evaluations, ``selflearn play``) is in the
  env's units; only the training curve (the trainer's episode metrics) is in scaled units.

A saved agent's config names the scaled env, but the agent faces its user with the inner env's own
observations: ``Agent.predict``, ``Agent.evaluate``, ``selflearn play`` and an exported ONNX graph take the
inner env's raw observation and apply ``(obs - obs_shift) / obs_scale`` themselves (``raw_interface``),
so a robot or a user's own copy of the env feeds what it observes. The inner env is made by ``gym.make`` (this layer sits below ``rl``, whose ``CheckedEnv``
holds a user env to the Gymnasium protocol); ``selflearn auto`` has probed the same id through
``CheckedEnv`` before it names it here.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import register, registry
from pydantic import Field

from selflearn.core.registry import ComponentParams
from selflearn.envs.registry import ENVS, EnvSpec

GYM_ID = "selflearn/Scaled-v0"


class ScaledOptions(ComponentParams):
    """The inner env and its scaling (see the module docstring)."""

    flat_names = {"inner": "scaled_env"}
    inner: str = Field("CartPole-v1", min_length=1, description="the Gymnasium id of the env to scale")
    obs_shift: list[float] | None = None
    obs_scale: list[float] | None = None
    reward_scale: float = Field(1.0, gt=0.0)


class ScaledEnv(gym.Wrapper):
    """``inner`` (a Gymnasium id) with affine observations and scaled rewards; forwards ``compute_reward``
    (scaled too) for goal-conditioned envs."""

    def __init__(self, inner: str, obs_shift: list[float] | None = None, obs_scale: list[float] | None = None,
                 reward_scale: float = 1.0, limit: int | None = None, **extra: Any):
        env = gym.make(inner, disable_env_checker=True, **({"max_episode_steps": limit} if limit is not None else {}),
                       **extra)
        super().__init__(env)
        self.reward_scale = float(reward_scale)
        self._affine = None
        if obs_shift is not None or obs_scale is not None:
            space = self.env.observation_space
            if not isinstance(space, spaces.Box) or space.shape is None or len(space.shape) != 1:
                raise ValueError(f"observation scaling needs a flat Box observation, {inner!r} has {space}")
            n = space.shape[0]
            shift = np.zeros(n) if obs_shift is None else np.asarray(obs_shift, np.float64)
            scale = np.ones(n) if obs_scale is None else np.asarray(obs_scale, np.float64)
            if shift.shape != (n,) or scale.shape != (n,) or not np.all(scale > 0):
                raise ValueError(f"obs_shift and obs_scale need {n} values (scales > 0) for {inner!r}")
            with np.errstate(invalid="ignore", over="ignore"):
                low = (np.asarray(space.low, np.float64) - shift) / scale
                high = (np.asarray(space.high, np.float64) - shift) / scale
            self.observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), (n,), np.float32)
            self._affine = (shift, scale)

    @property
    def affine(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(obs_shift, obs_scale) as float64 arrays, or None when observations are not scaled."""
        return self._affine

    def _obs(self, obs: Any) -> Any:
        return obs if self._affine is None else scale_observation(obs, self._affine)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return self._obs(obs), info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.reward_scale != 1.0:
            reward = float(reward) * self.reward_scale
        return self._obs(obs), reward, terminated, truncated, info

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None):
        r = self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)
        return r * self.reward_scale if self.reward_scale != 1.0 else r


def raw_interface(env: Any) -> tuple[Any, tuple[np.ndarray, np.ndarray] | None] | None:
    """For an env that is or wraps a ``ScaledEnv``: (the inner env as the user has it, with its own
    observations and rewards, and the scaling's (shift, scale) or None); None for any other env."""
    e = env
    while e is not None:
        if isinstance(e, ScaledEnv):
            return e.env, e.affine
        e = getattr(e, "env", None)
    return None


def scale_observation(obs: Any, affine: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``(obs - shift) / scale`` as float32: what ``ScaledEnv`` gives its agent for the inner env's ``obs``."""
    shift, scale = affine
    return ((np.asarray(obs, np.float64) - shift) / scale).astype(np.float32)


if GYM_ID not in registry:
    register(id=GYM_ID, entry_point="selflearn.envs.scaled:ScaledEnv")


@ENVS.register("scaled", params=ScaledOptions,
               description="a Gymnasium env with scaled observations and training rewards (selflearn auto's "
                           "adaptations): scaled_env, obs_shift, obs_scale, reward_scale")
def scaled_alias(options: ScaledOptions, *, max_episode_steps: int | None, eval_max_steps: int | None,
                 goal_conditioned: bool, evaluation: bool) -> EnvSpec:
    """The inner env's own limit unless ``max_episode_steps`` (or, for the greedy test, ``eval_max_steps``)
    is given; the reward scaled in training only."""
    limit = (eval_max_steps if evaluation else None) or max_episode_steps
    kwargs = dict(inner=options.inner, obs_shift=options.obs_shift, obs_scale=options.obs_scale,
                  reward_scale=1.0 if evaluation else options.reward_scale)
    return EnvSpec(GYM_ID, kwargs, limit=limit, limit_kwarg="limit")
