"""A tiny Gymnasium env that turns non-finite at its 4th step, as a broken simulator would: its observation
(``what="observation"``) or its reward (``what="reward"``) is NaN there; and ``Hostile``, one env per way of
breaking the Gymnasium protocol (registered on import, as ``nan_envs:Hostile<Kind>-v0``)."""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import numpy as np


class NanAtStepFour(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, what: str = "observation"):
        self.what = what
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        nan = self.t == 4
        obs = np.full(2, np.nan if nan and self.what == "observation" else 0.1 * self.t, np.float32)
        reward = float("nan") if nan and self.what == "reward" else 0.0
        return obs, reward, False, self.t >= 20, {}


# -- envs that break the Gymnasium protocol in one way each (``tests/test_user_env_hostile.py``), named on the
# command line as ``nan_envs:Hostile<Kind>-v0``: importing this module registers them.
class Hostile(gym.Env):
    """A small env with a 2-value Box observation and two actions that breaks one rule of the protocol:

    ``raise-on-reset``, ``raise-on-step`` (at its 2nd step), ``info-none`` (reset's info is None),
    ``step-info-none``, ``string-reward``, ``nan-reward`` / ``inf-reward`` / ``nan-observation`` (at the 2nd
    step), ``wrong-shape`` (the 2nd step returns 3 values), ``reset-wrong-shape``, ``four-values`` (the old gym
    step API), ``bad-terminated`` (terminated is the string "no"); ``endless`` never ends an episode (and
    touches the file named by $HOSTILE_MARK at the 100th step of an episode, so that a test knows it is
    inside one); ``lenient`` bends nothing that matters (a numpy float32 reward, a list observation, integer
    0/1 flags) and ``ok`` breaks nothing; both end after 10 steps."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, kind: str = "ok"):
        self.kind = kind
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        if self.kind == "raise-on-reset":
            raise RuntimeError("the simulator is not connected")
        obs = np.zeros(3 if self.kind == "reset-wrong-shape" else 2, np.float32)
        return obs, (None if self.kind == "info-none" else {})

    def step(self, action):
        self.t += 1
        at = self.t == 2
        if self.kind == "raise-on-step" and at:
            raise ValueError("joint limit exceeded")
        if self.kind == "endless" and self.t == 100 and os.environ.get("HOSTILE_MARK"):
            Path(os.environ["HOSTILE_MARK"]).touch()
        obs = np.full(3 if self.kind == "wrong-shape" and at else 2, 0.01 * (self.t % 50), np.float32)
        if self.kind == "nan-observation" and at:
            obs[1] = np.nan
        reward: object = float(action) * 0.1
        if self.kind == "string-reward":
            reward = "1.0"
        elif self.kind == "nan-reward" and at:
            reward = float("nan")
        elif self.kind == "inf-reward" and at:
            reward = float("inf")
        info = None if self.kind == "step-info-none" else {}
        done = self.kind != "endless" and self.t >= 10
        if self.kind == "four-values":
            return obs, reward, done, info
        if self.kind == "bad-terminated":
            return obs, reward, "no", done, info
        if self.kind == "lenient":
            return [float(v) for v in obs], np.float32(reward), 0, int(done), info
        return obs, reward, False, done, info


HOSTILE_KINDS = ("raise-on-reset", "raise-on-step", "info-none", "step-info-none", "string-reward", "nan-reward",
                 "inf-reward", "nan-observation", "wrong-shape", "reset-wrong-shape", "four-values", "bad-terminated",
                 "endless", "lenient", "ok")


def hostile_id(kind: str) -> str:
    """``nan_envs:Hostile<Kind>-v0``, the id a user would write for it."""
    return "nan_envs:Hostile" + "".join(part.title() for part in kind.split("-")) + "-v0"


for _kind in HOSTILE_KINDS:
    if hostile_id(_kind).split(":")[1] not in gym.registry:
        gym.register(hostile_id(_kind).split(":")[1], entry_point=Hostile, kwargs={"kind": _kind})
