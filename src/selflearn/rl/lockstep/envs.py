"""One env step for K agents at once (``selflearn.rl.lockstep.group``).

* ``VecBitFlip``: the bit-flip env of ``envs/bitflip.py`` (paper 5.1.1) as arrays: K bit vectors, one
  ``xor`` flips every agent's chosen bit; the rewards are ``envs.bitflip.bitflip_reward`` over the K rows,
  success, termination and truncation as ``BitFlipEnv.step``.
* ``VecPendulum``: the paper pendulum of ``envs/pendulum.py`` as arrays. The physics is Gymnasium's
  ``PendulumEnv.step`` equations, written over arrays term by term in the same order and dtypes
  (the torque a float32, the state float64), so each slot follows the Gymnasium env bitwise:

      cost      = angle_normalize(th)^2 + 0.1 thdot^2 + 0.001 u^2
      thdot'    = clip(thdot + (3 g / (2 l) sin(th) + 3 / (m l^2) u) dt, -max_speed, max_speed)
      th'       = th + thdot' dt,      obs = (cos th', sin th', thdot')

  Rewards: shaped -cost, non-shaped +1 when the pole was upright within 1 degree before the step, else -1.
  The time limit (300 steps) truncates.
* ``LoopEnv``: any other Gymnasium env: the K agents' own envs stepped one after the other (what
  Gymnasium's ``SyncVectorEnv`` does), with observations flattened for the stacked memory.

Every slot keeps its own random generator, seeded like Gymnasium's ``Env.reset(seed=...)``; slots are
reset one by one (``reset(slot, seed)``), so a slot's draws are those of its single-agent env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.pendulum import angle_normalize
from gymnasium.utils import seeding

from selflearn.envs.bitflip import BitFlipEnv, bitflip_reward, table_target
from selflearn.envs.pendulum import UPRIGHT, PaperPendulumEnv
from selflearn.rl.build import ActionAdapter, torque_values
from selflearn.rl.memory.base import flatten_obs
from selflearn.rl.memory.hindsight import is_goal_space


def unwrap_chain(env: gym.Env) -> tuple[gym.Env, str | None, int | None]:
    """The innermost env, how ``rl.build.adapt_actions`` converts the method's action for it (None: no
    conversion; "index", "sections", "torques", "identity", or "other"), and a TimeLimit's step limit."""
    limit, e, outer_space = None, env, env.action_space
    adapted = False
    while isinstance(e, gym.Wrapper):
        if isinstance(e, ActionAdapter):
            adapted = True
        if isinstance(e, gym.wrappers.TimeLimit):
            limit = int(e._max_episode_steps)
        e = e.env
    inner = e.action_space
    kind = None
    if adapted:
        if isinstance(inner, gym.spaces.Discrete) and isinstance(outer_space, gym.spaces.Box):
            kind = "sections" if int(inner.start) == 0 else "other"
        elif isinstance(inner, gym.spaces.Box) and isinstance(outer_space, gym.spaces.Discrete):
            kind = "torques"
        elif (isinstance(inner, gym.spaces.Box) and isinstance(outer_space, gym.spaces.Box)
              and np.all(inner.low == -1.0) and np.all(inner.high == 1.0) and inner.shape == outer_space.shape):
            kind = "identity"
        else:
            kind = "other"
    return e, kind, limit


class _Slots:
    """What every vector env shares: one generator per slot, reset one by one."""

    def __init__(self, n: int):
        self.rngs: list[np.random.Generator | None] = [None] * n

    def _rng(self, slot: int, seed: int | None) -> np.random.Generator:
        if seed is not None or self.rngs[slot] is None:
            self.rngs[slot] = seeding.np_random(seed)[0]  # as gymnasium.Env.reset(seed=seed)
        return self.rngs[slot]


class VecBitFlip(_Slots):
    """K bit-flip envs (``BitFlipEnv``) as arrays; ``action_kind`` is how the method's action reaches the
    env: ``"index"`` (DQN, DDQN) or ``"sections"`` (DDPG: [-1, 1] split into n sections, paper 5.1.1)."""

    def __init__(self, envs: list[BitFlipEnv], action_kind: str):
        super().__init__(len(envs))
        first = envs[0]
        if any((e.n_bits, e.goal_conditioned) != (first.n_bits, first.goal_conditioned) for e in envs):
            raise ValueError("lockstep bit-flip envs must share n and the observation kind")
        self.n = first.n_bits
        self.goal_conditioned = first.goal_conditioned
        self.action_kind = action_kind
        self.random_target = np.array([e.target_mode == "random" for e in envs])
        self.shaped = np.array([e.reward_mode == "shaped" for e in envs])
        self.max_steps = np.array([e.max_steps for e in envs], dtype=np.int64)
        self.end_on_success = np.array([e.end_on_success for e in envs])
        self.divisor = first.shaping_divisor
        k = len(envs)
        self.state = np.zeros((k, self.n), dtype=np.int8)
        self.goal = np.tile(table_target(self.n), (k, 1))
        self.steps = np.zeros(k, dtype=np.int64)
        self.rows = np.arange(k)

    def keep(self, positions: list[int]) -> None:
        for name in ("random_target", "shaped", "max_steps", "end_on_success", "state", "goal", "steps"):
            setattr(self, name, getattr(self, name)[positions])
        self.rngs = [self.rngs[i] for i in positions]
        self.rows = np.arange(len(positions))

    def reset(self, slot: int, seed: int | None = None) -> None:
        rng = self._rng(slot, seed)
        self.state[slot] = 0
        if self.random_target[slot]:
            while True:  # as BitFlipEnv.reset: a target equal to the all-zero start is drawn again
                goal = rng.integers(0, 2, size=self.n, dtype=np.int8)
                if goal.any():
                    break
            self.goal[slot] = goal
        else:
            self.goal[slot] = table_target(self.n)
        self.steps[slot] = 0

    def reset_success(self, slot: int) -> bool:
        return False  # BitFlipEnv.reset's info: {"is_success": False}

    def obs(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Flat float32 (state, achieved goal, desired goal); the goals only when goal-conditioned."""
        s = self.state.astype(np.float32)
        if self.goal_conditioned:
            return s, s, self.goal.astype(np.float32)
        return s, None, None

    def to_env_action(self, action: np.ndarray) -> np.ndarray:
        if self.action_kind == "sections":  # section k of [-1, 1] (from the left) means action k
            v = np.asarray(action, dtype=np.float32).reshape(len(self.state), -1)[:, 0].astype(np.float64)
            return np.clip(((v + 1.0) * 0.5 * self.n).astype(np.int64), 0, self.n - 1)
        return np.asarray(action, dtype=np.int64)

    def step(self, action: np.ndarray, active=None):
        a = self.to_env_action(action)
        self.state[self.rows, a] ^= 1
        self.steps += 1
        success = (self.state == self.goal).all(axis=1)
        reward = bitflip_reward(self.state, self.goal, self.shaped, self.divisor)   # each agent's reward mode
        terminated = success & self.end_on_success
        truncated = (self.steps >= self.max_steps) & ~terminated
        return reward, terminated, truncated, success


class VecPendulum(_Slots):
    """K paper pendulums (``PaperPendulumEnv`` under a ``TimeLimit``) as arrays (module docstring).
    ``action_kind``: ``"torques"`` (DQN, DDQN: 21 torques) or ``"identity"`` (DDPG, torque in [-1, 1])."""

    def __init__(self, envs: list[PaperPendulumEnv], limits: list[int], action_kind: str):
        super().__init__(len(envs))
        first = envs[0]
        for name in ("g", "m", "l", "dt", "max_speed", "max_torque"):
            if any(getattr(e, name) != getattr(first, name) for e in envs):
                raise ValueError(f"lockstep pendulums must share {name}")
        self.g, self.m, self.l, self.dt = first.g, first.m, first.l, first.dt
        self.max_speed, self.max_torque = first.max_speed, first.max_torque
        self.action_kind = action_kind
        self.table = torque_values(-self.max_torque, self.max_torque)
        self.shaped = np.array([e.reward_mode == "shaped" for e in envs])
        self.limit = np.array(limits, dtype=np.int64)
        k = len(envs)
        self.state = np.zeros((k, 2), dtype=np.float64)
        self.steps = np.zeros(k, dtype=np.int64)

    def keep(self, positions: list[int]) -> None:
        for name in ("shaped", "limit", "state", "steps"):
            setattr(self, name, getattr(self, name)[positions])
        self.rngs = [self.rngs[i] for i in positions]

    def reset(self, slot: int, seed: int | None = None) -> None:
        rng = self._rng(slot, seed)
        high = np.array([np.pi, 1.0])                    # Gymnasium's DEFAULT_X, DEFAULT_Y
        self.state[slot] = rng.uniform(low=-high, high=high)
        self.steps[slot] = 0

    def reset_success(self, slot: int) -> None:
        return None  # Gymnasium's pendulum reset gives no is_success; every step does

    def obs(self):
        th, thdot = self.state[:, 0], self.state[:, 1]
        return np.stack([np.cos(th), np.sin(th), thdot], axis=1).astype(np.float32), None, None

    def step(self, action: np.ndarray, active=None):
        if self.action_kind == "torques":
            u = self.table[np.asarray(action, dtype=np.int64)]
        else:
            u = np.asarray(action, dtype=np.float32).reshape(len(self.state), -1)[:, 0]
        th, thdot = self.state[:, 0], self.state[:, 1]
        g, m, l, dt = self.g, self.m, self.l, self.dt
        u = np.clip(u, -self.max_torque, self.max_torque)
        angle = angle_normalize(th)
        upright = np.abs(angle) <= UPRIGHT                   # the state the action is applied in
        costs = angle**2 + 0.1 * thdot**2 + 0.001 * (u**2)
        newthdot = thdot + (3 * g / (2 * l) * np.sin(th) + 3.0 / (m * l**2) * u) * dt
        newthdot = np.clip(newthdot, -self.max_speed, self.max_speed)
        newth = th + newthdot * dt
        self.state = np.stack([newth, newthdot], axis=1)
        self.steps += 1
        reward = np.where(self.shaped, -costs, np.where(upright, 1.0, -1.0))
        truncated = self.steps >= self.limit
        return reward, np.zeros(len(self.state), dtype=bool), truncated, upright


class LoopEnv:
    """Any Gymnasium env: the K agents' own (action-adapted) envs, stepped one after the other."""

    def __init__(self, envs: list[gym.Env]):
        self.envs = list(envs)
        space = envs[0].observation_space
        self.goal_conditioned = is_goal_space(space)
        self.space = space
        self._obs: list[Any] = [space.sample() for _ in envs]  # placeholders until a slot is reset (never acted on)
        self._info: list[dict] = [{} for _ in envs]

    def keep(self, positions: list[int]) -> None:
        self.envs = [self.envs[i] for i in positions]
        self._obs = [self._obs[i] for i in positions]
        self._info = [self._info[i] for i in positions]

    def reset(self, slot: int, seed: int | None = None) -> None:
        self._obs[slot], self._info[slot] = self.envs[slot].reset(seed=seed)

    def reset_success(self, slot: int):
        return self._info[slot].get("is_success")

    def _flat(self, obs_list):
        if self.goal_conditioned:
            s = self.space
            return (np.stack([flatten_obs(s["observation"], o["observation"]) for o in obs_list]),
                    np.stack([flatten_obs(s["achieved_goal"], o["achieved_goal"]) for o in obs_list]),
                    np.stack([flatten_obs(s["desired_goal"], o["desired_goal"]) for o in obs_list]))
        return np.stack([flatten_obs(self.space, o) for o in obs_list]), None, None

    def obs(self):
        return self._flat(self._obs)

    def step(self, action: np.ndarray, active: np.ndarray | None = None):
        """Step every env, or only the slots where the mask ``active`` is True (the vector envs step all)."""
        k = len(self.envs)
        reward = np.zeros(k)
        terminated = np.zeros(k, dtype=bool)
        truncated = np.zeros(k, dtype=bool)
        success: list[Any] = [None] * k
        for i in (range(k) if active is None else np.flatnonzero(active).tolist()):
            env = self.envs[i]
            a = action[i]
            a = int(a) if np.ndim(a) == 0 and np.issubdtype(np.asarray(a).dtype, np.integer) else a
            self._obs[i], r, terminated[i], truncated[i], self._info[i] = env.step(a)
            reward[i] = float(r)
            success[i] = self._info[i].get("is_success")
        return reward, terminated, truncated, success


def make_vec_env(envs: list[gym.Env]):
    """The vector form of K single-agent envs built by ``rl.build.make_env`` (same config but seed and reward)."""
    inner = [unwrap_chain(e) for e in envs]
    bases = [i[0] for i in inner]
    kinds = {i[1] for i in inner}
    if len(kinds) != 1:
        return LoopEnv(envs)
    kind = kinds.pop()
    if all(type(b) is BitFlipEnv for b in bases) and kind in (None, "sections"):
        return VecBitFlip(bases, "sections" if kind else "index")
    if all(type(b) is PaperPendulumEnv for b in bases) and kind in ("torques", "identity"):
        limits = [i[2] for i in inner]
        if all(l is not None for l in limits):
            return VecPendulum(bases, limits, kind)
    return LoopEnv(envs)


__all__ = ["VecBitFlip", "VecPendulum", "LoopEnv", "make_vec_env"]
