"""The Gymnasium protocol, checked where selflearn meets an env it did not write: ``CheckedEnv``.

Every env that is not one of selflearn's own aliases (``bitflip``, ``pendulum``) - a Gymnasium id, a
user's ``module:Id`` - is wrapped in :class:`CheckedEnv` by ``rl.build.make_base_env``, so ``train``,
``auto`` (its probe), the Python ``Agent`` (training and ``evaluate``) and the lockstep groups all hold it
to the same rules, at every reset and step:

* ``reset`` and ``step`` must not raise: an exception becomes one line naming the env, the exception, the
  file and line it came from, and where (reset or step k of episode n);
* ``reset`` returns ``(observation, info)``, ``step`` five values ``(observation, reward, terminated,
  truncated, info)`` (the old four-value gym API is named as such);
* ``info`` is a dict (``{}`` when there is nothing to report), never None;
* the reward is one real number (int, float, a numpy scalar, a one-element array), never a string, and
  finite: NaN and infinities are refused;
* ``terminated`` and ``truncated`` are booleans (or the integers 0 / 1);
* the observation is one of the declared ``observation_space``: for a Box a numeric array of its shape
  with finite values (its bounds are not enforced: Gymnasium itself only warns about them), for Discrete
  one integer in range, for MultiBinary / MultiDiscrete an integer array of the shape, for a Dict the
  space's keys, each checked so; other spaces by their own ``contains``.

The env's ``observation_space`` and ``action_space`` must be Gymnasium spaces (checked when wrapped). A
broken rule raises :class:`EnvContractError` (a ``UserError``: exit status 2) whose one line reads
``the env 'ID' returned ... at step 3 of episode 0 (seed 0); the env, not the learning, needs fixing:
RULE``; a non-finite reward or observation raises :class:`NonFiniteEnvError`, which is also a
``NonFiniteError`` for callers that catch those. Steps are counted from 0 within an episode, episodes
from 0 within the run (``episodes_before`` moves the count on after a resume).

Cost: the success path of a step is a few type tests, ``math.isfinite`` of the reward and, for a Box,
one shape comparison and one ``np.isfinite(obs).all()`` on the raw array; the messages are built only
when a rule is broken.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from selflearn.core.errors import NonFiniteError, UserError

__all__ = ["CheckedEnv", "EnvContractError", "NonFiniteEnvError", "checked", "find_checked", "is_selflearn_env"]

FIX = "the env, not the learning, needs fixing"
STEP_VALUES = "(observation, reward, terminated, truncated, info)"


class EnvContractError(UserError):
    """An env broke the Gymnasium protocol (see the module docstring): one line, exit status 2."""


class NonFiniteEnvError(EnvContractError, NonFiniteError):
    """An env returned a NaN or infinite reward or observation: a broken contract (exit status 2) that is
    also a ``NonFiniteError``."""


def _short(x: Any, n: int = 40) -> str:
    text = repr(x)
    text = text if len(text) <= n else text[:n] + "..."
    return f"{text} (a {type(x).__name__})"


def _origin(exc: BaseException) -> str:
    """The file and line the exception was raised at (its innermost frame), as ``file.py line N``."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return ""
    last = frames[-1]
    return f" (at {last.filename.rsplit('/', 1)[-1]} line {last.lineno})"


# -- observations: None when valid, else what is wrong (a few array tests on the success path) --------------
def observation_problem(space: spaces.Space) -> Callable[[Any], str | None]:
    """``problem(obs)``: None for an observation of ``space`` (see the module docstring), else a phrase."""
    if isinstance(space, spaces.Box):
        shape = tuple(space.shape)

        def box(obs: Any) -> str | None:
            if type(obs) is np.ndarray and obs.shape == shape and obs.dtype.kind == "f":  # the usual case
                return None if np.isfinite(obs).all() else "non-finite"
            if isinstance(obs, (str, bytes, Mapping)) or obs is None:
                return f"{_short(obs)}, not an array"
            try:
                a = np.asarray(obs)
            except (ValueError, TypeError):
                return f"{_short(obs)}, not an array"
            if a.dtype.kind not in "biuf":
                return f"an array of dtype {a.dtype}, not of numbers"
            if a.shape != shape:
                return f"of shape {a.shape}"
            if a.dtype.kind == "f" and not np.isfinite(a).all():
                return "non-finite"
            return None
        return box
    if isinstance(space, spaces.Discrete):
        start, end = int(space.start), int(space.start) + int(space.n)

        def discrete(obs: Any) -> str | None:
            if isinstance(obs, np.ndarray) and obs.shape in ((), (1,)) and obs.dtype.kind in "iu":
                obs = obs.reshape(-1)[0]
            if not isinstance(obs, (int, np.integer)) or isinstance(obs, (bool, np.bool_)):
                return f"{_short(obs)}, not one integer"
            return None if start <= obs < end else f"{int(obs)}, outside {start}..{end - 1}"
        return discrete
    if isinstance(space, (spaces.MultiBinary, spaces.MultiDiscrete)):
        shape = tuple(space.shape)

        def multi(obs: Any) -> str | None:
            try:
                a = obs if isinstance(obs, np.ndarray) else np.asarray(obs)
            except (ValueError, TypeError):
                return f"{_short(obs)}, not an array"
            if a.dtype.kind not in "biu":
                return f"an array of dtype {a.dtype}, not of integers"
            return None if a.shape == shape else f"of shape {a.shape}"
        return multi
    if isinstance(space, spaces.Dict):
        subs = {key: observation_problem(sub) for key, sub in space.spaces.items()}

        def mapping(obs: Any) -> str | None:
            if not isinstance(obs, Mapping):
                return f"{_short(obs)}, not a dict"
            for key, sub in subs.items():
                if key not in obs:
                    return f"lacking {key!r}"
                problem = sub(obs[key])
                if problem is not None:
                    return "non-finite" if problem == "non-finite" else f"whose {key!r} is {problem}"
            return None
        return mapping

    def other(obs: Any) -> str | None:
        try:
            return None if space.contains(obs) else f"{_short(obs)}, outside it"
        except Exception:  # noqa: BLE001 - a malformed value may make contains itself fail
            return f"{_short(obs)}, outside it"
    return other


def _bool_like(x: Any) -> bool:
    if x is True or x is False or isinstance(x, np.bool_):
        return True
    return isinstance(x, (int, np.integer)) and x in (0, 1)


def is_selflearn_env(env: Any) -> bool:
    """Whether ``env`` is one of selflearn's own envs (bit-flip, the paper's pendulum), which need no checks."""
    return type(getattr(env, "unwrapped", env)).__module__.startswith("selflearn.envs.")


def find_checked(env: Any) -> "CheckedEnv | None":
    """The ``CheckedEnv`` in ``env``'s wrapper chain, if any."""
    e = env
    while e is not None:
        if isinstance(e, CheckedEnv):
            return e
        e = getattr(e, "env", None)
    return None


def checked(env: Any, name: str | None = None, seed: int | None = None, role: str = "") -> Any:
    """``env`` held to the protocol: wrapped in a ``CheckedEnv`` unless it is one already (somewhere in
    its chain) or is one of selflearn's own envs. An object that only looks like an env (reset, step and
    spaces, not a ``gymnasium.Env``) cannot be wrapped and is returned as it is."""
    if find_checked(env) is not None or is_selflearn_env(env) or not isinstance(env, gym.Env):
        return env
    if name is None:
        spec = getattr(env, "spec", None)
        name = getattr(spec, "id", None) or type(getattr(env, "unwrapped", env)).__name__
    return CheckedEnv(env, name, seed=seed, role=role)


class CheckedEnv(gym.Wrapper):
    """``env`` with every reset and step checked against the Gymnasium protocol (the module docstring).
    ``name`` is how messages name the env (its id as the user wrote it), ``seed`` the run's seed, ``role``
    a word before "episode" ("evaluation", "probe"; "" for training)."""

    def __init__(self, env: gym.Env, name: str, seed: int | None = None, role: str = ""):
        self._name, self._seed, self._role = name, seed, role
        for attr in ("observation_space", "action_space"):
            try:
                space = getattr(env, attr)
            except Exception as exc:  # noqa: BLE001 - a property of the user's that raises
                raise EnvContractError(f"the env {name!r} has no usable {attr} ({type(exc).__name__}: "
                                       f"{str(exc).splitlines()[0] if str(exc) else ''}); {FIX}: a Gymnasium env "
                                       f"declares {attr} as a gymnasium.spaces.Space") from None
            if not isinstance(space, spaces.Space):
                raise EnvContractError(f"the env {name!r} declares {attr} {_short(space)}; {FIX}: a Gymnasium env "
                                       f"declares it as a gymnasium.spaces.Space such as Box or Discrete")
        super().__init__(env)
        self._problem = observation_problem(env.observation_space)
        self.episodes_before = 0  # episodes of the run before this process (a resumed run)
        self._episode = -1
        self._t = 0

    # -- where, in words -----------------------------------------------------------------------------
    def _where(self, step: bool) -> str:
        episode = f"{self._role + ' ' if self._role else ''}episode {self.episodes_before + max(self._episode, 0)}"
        seed = f" (seed {self._seed})" if self._seed is not None else ""
        return (f"at step {self._t} of {episode}" if step else f"after reset of {episode}") + seed

    def _broke(self, what: str, step: bool, rule: str, kind: type[EnvContractError] = EnvContractError) -> None:
        raise kind(f"the env {self._name!r} {what} {self._where(step)}; {FIX}: {rule}")

    def _raised(self, exc: Exception, step: bool) -> None:
        first = str(exc).splitlines()[0][:200] if str(exc) else ""
        where = self._where(step).replace("after reset of", "in reset of").replace("at step", "in step")
        raise EnvContractError(f"the env {self._name!r} raised {type(exc).__name__}"
                               f"{': ' + first if first else ''}{_origin(exc)} {where}; {FIX}: reset and step "
                               f"must not raise (fix the error in the env's code)") from None

    def _check_observation(self, obs: Any, step: bool) -> None:
        problem = self._problem(obs)
        if problem is None:
            return
        space = self.env.observation_space
        if problem == "non-finite":
            self._broke("returned a non-finite observation", step, f"every observation must hold finite numbers "
                        f"(its observation_space is {space})", NonFiniteEnvError)
        self._broke(f"returned an observation {problem}", step, f"observations must be of its declared "
                    f"observation_space {space} (make the env return such observations, or declare the space its "
                    f"observations have)")

    # -- the protocol ----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        self._episode += 1
        self._t = 0
        try:
            out = self.env.reset(seed=seed, options=options)
        except UserError:
            raise
        except Exception as exc:  # noqa: BLE001 - whatever the user's env raises is named, in one line
            self._raised(exc, step=False)
        if type(out) is not tuple or len(out) != 2:
            n = f"{len(out)} values" if isinstance(out, (tuple, list)) else _short(out)
            self._broke(f"returned {n} from reset", False, "reset returns two values, (observation, info) (the old "
                        "gym API returned the observation alone)")
        obs, info = out
        if type(info) is not dict and not isinstance(info, Mapping):
            self._broke(f"returned info {_short(info)}", False, "reset returns (observation, info) with info a dict "
                        "(return {} when there is nothing to report)")
        self._check_observation(obs, step=False)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, Any, Any, dict]:
        try:
            out = self.env.step(action)
        except UserError:
            raise
        except Exception as exc:  # noqa: BLE001
            self._raised(exc, step=True)
        if type(out) is not tuple or len(out) != 5:
            if isinstance(out, (tuple, list)) and len(out) == 4:
                self._broke("returned 4 values from step (the old gym API: observation, reward, done, info)", True,
                            f"Gymnasium's step returns five values {STEP_VALUES}")
            if not (isinstance(out, list) and len(out) == 5):
                n = f"{len(out)} values" if isinstance(out, (tuple, list)) else _short(out)
                self._broke(f"returned {n} from step", True, f"step returns five values {STEP_VALUES}")
        obs, reward, terminated, truncated, info = out
        kind = type(reward)
        if kind is not float:
            reward = self._reward(reward)
        if not math.isfinite(reward):
            self._broke("returned a non-finite reward", True, f"every step's reward must be a finite number, got "
                        f"{reward}", NonFiniteEnvError)
        if not (terminated is False or terminated is True) and not _bool_like(terminated):
            self._broke(f"returned terminated {_short(terminated)}", True, f"terminated and truncated are booleans "
                        f"(the fourth and fifth of {STEP_VALUES})")
        if not (truncated is False or truncated is True) and not _bool_like(truncated):
            self._broke(f"returned truncated {_short(truncated)}", True, f"terminated and truncated are booleans "
                        f"(the fourth and fifth of {STEP_VALUES})")
        if type(info) is not dict and not isinstance(info, Mapping):
            self._broke(f"returned info {_short(info)}", True, f"step returns {STEP_VALUES} with info a dict "
                        "(return {} when there is nothing to report)")
        self._check_observation(obs, step=True)
        self._t += 1
        return obs, reward, terminated, truncated, info

    def _reward(self, reward: Any) -> float:
        """A reward that is not a Python float, as one: ints and numpy scalars (and one-element arrays) are
        numbers; anything else (a string, None, a bool, a longer array) breaks the protocol."""
        if isinstance(reward, (int, float, np.integer, np.floating)) and not isinstance(reward, (bool, np.bool_)):
            return float(reward)
        if isinstance(reward, np.ndarray) and reward.size == 1 and reward.dtype.kind in "iuf":
            return float(reward.reshape(-1)[0])
        shown = (f"an array of shape {reward.shape}" if isinstance(reward, np.ndarray) else _short(reward))
        self._broke(f"returned the reward {shown}", True, "the reward is one real number (a float), e.g. "
                    "float(value)")
        raise AssertionError  # pragma: no cover - _broke raises
