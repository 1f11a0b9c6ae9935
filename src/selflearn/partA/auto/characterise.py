"""Characterise an unknown environment the way the ICAART 2020 paper's lookup table needs it (Table 1):
action space continuous or discrete, state space continuous or discrete, reward shaped or non-shaped,
plus whether the env is goal-conditioned (which makes HER and HERGD's goal input available).

Every decision comes with its evidence (``Characterisation.evidence``), and the parts that cannot be
read off the spaces are decided by *probing*: random-action episodes with a seeded generator.

* Action space: ``Discrete`` -> discrete (DQN/DDQN directly, DDPG through n sections of [-1, 1]);
  a bounded ``Box`` -> continuous (DDPG directly; DQN/DDQN through 21 values if it is 1-D).
  ``MultiDiscrete``, ``MultiBinary``, ``Tuple``, ``Dict`` and unbounded boxes are refused: no method
  here acts in them.
* State space (for a goal-conditioned env: its ``observation`` part): ``Discrete``, ``MultiBinary``,
  ``MultiDiscrete`` and integer-dtype boxes are discrete; a float ``Box`` is discrete when every probed
  observation is integer-valued, else continuous. ``Tuple`` and other ``Dict`` observations are refused.
* Goal-conditioned: a ``Dict`` observation with ``observation``, ``achieved_goal``, ``desired_goal``
  and a ``compute_reward`` method (the Gymnasium-Robotics convention).
* Reward, from the probe: how many distinct reward values, how often the reward changes from one step
  to the next, and the share of steps paid the most common value. **Non-shaped** when it takes at most
  two values (the paper's +1 at the goal / -1 elsewhere, a constant survival bonus) or when at least
  95% of the steps get the same value (it pays only at rare events such as the goal); **shaped**
  otherwise (a graded signal, e.g. the pendulum's -(theta^2 + 0.1 thetadot^2 + 0.001 u^2)).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from selflearn.core.errors import UserError

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
PROBE_EPISODES = 10
PROBE_MAX_STEPS = 3000      # total env steps of the probe
PROBE_EPISODE_STEPS = 500   # at most this many steps per probe episode
RARE_SHARE = 0.95           # >= this share of steps at one reward value: the reward pays only at rare events


@dataclass
class Characterisation:
    """What ``characterise`` found; ``cell`` is the lookup-table key (action, state, reward)."""

    action_space: str                  # "discrete" | "continuous"
    state_space: str                   # "discrete" | "continuous"
    reward: str                        # "shaped" | "non-shaped"
    goal_conditioned: bool
    action_dim: int                    # Discrete: n actions; Box: dimensions
    episode_limit: int | None          # the env's time limit, if it has one
    probe: dict[str, Any] = field(default_factory=dict)
    evidence: list[str] = field(default_factory=list)

    @property
    def cell(self) -> tuple[str, str, str]:
        return (self.action_space, self.state_space, self.reward)

    @property
    def memories_available(self) -> tuple[str, ...]:
        """Memories that can be built on this env: HER needs the goal dict, the others a flat observation."""
        return ("her",) if self.goal_conditioned else ("expr", "prank", "pprop", "hergd")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cell"] = list(self.cell)
        d["memories_available"] = list(self.memories_available)
        return d


def is_goal_conditioned(env: Any) -> bool:
    space = env.observation_space
    return (isinstance(space, spaces.Dict) and all(k in space.spaces for k in GOAL_KEYS)
            and callable(_attr(env, "compute_reward")))


def _attr(env: Any, name: str) -> Any:
    try:
        return env.get_wrapper_attr(name)
    except AttributeError:
        return getattr(env.unwrapped, name, None)


def action_kind(space: spaces.Space) -> tuple[str, int, str]:
    """(kind, size, evidence) of an action space; UserError for one no method acts in."""
    if isinstance(space, spaces.Discrete):
        return "discrete", int(space.n), f"action space {space}: discrete, {int(space.n)} actions"
    if isinstance(space, spaces.Box):
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise UserError(f"action space {space} has infinite bounds; the methods need a Discrete or a bounded Box "
                            f"action space (give the env finite action bounds)")
        dim = int(np.prod(space.shape))
        how = "DDPG directly; DQN/DDQN through 21 values" if dim == 1 else "DDPG only (DQN/DDQN need 1-D)"
        return "continuous", dim, f"action space {space}: continuous, {dim} dimension(s) ({how})"
    raise UserError(f"action space {type(space).__name__} ({space}) is not supported: dqn/ddqn act in Discrete, ddpg in "
                    f"a bounded Box; wrap the env so that its actions are one of these")


def _state_space(env: Any, goal: bool) -> spaces.Space:
    space = env.observation_space
    if goal:
        return space["observation"]
    if isinstance(space, (spaces.Dict, spaces.Tuple)):
        raise UserError(f"observation space {type(space).__name__} is not supported: the memories need a flat observation "
                        f"(Box, Discrete, MultiBinary, MultiDiscrete) or a goal dict with keys {', '.join(GOAL_KEYS)} "
                        f"and compute_reward")
    if not isinstance(space, (spaces.Box, spaces.Discrete, spaces.MultiBinary, spaces.MultiDiscrete)):
        raise UserError(f"observation space {type(space).__name__} is not supported: use Box, Discrete, MultiBinary, "
                        f"MultiDiscrete or a goal dict")
    return space


def probe(env: Any, seed: int = 0, episodes: int = PROBE_EPISODES, max_steps: int = PROBE_MAX_STEPS,
          episode_steps: int = PROBE_EPISODE_STEPS) -> dict[str, Any]:
    """Random-action episodes (actions drawn with ``seed``): the rewards and observations they saw."""
    env.action_space.seed(seed)
    rewards: list[np.ndarray] = []
    observations: list[np.ndarray] = []
    lengths, successes, ends_rewarded, unended = [], 0, 0, 0
    total = 0
    goal = isinstance(env.observation_space, spaces.Dict) and "observation" in env.observation_space.spaces
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        ep: list[float] = []
        while True:
            observations.append(np.asarray(obs["observation"] if goal else obs, dtype=np.float64).ravel())
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            ep.append(float(reward))
            total += 1
            if info.get("is_success"):
                successes += 1
            if terminated or truncated or len(ep) >= episode_steps or total >= max_steps:
                unended += not (terminated or truncated)
                break
        observations.append(np.asarray(obs["observation"] if goal else obs, dtype=np.float64).ravel())
        rewards.append(np.asarray(ep))
        lengths.append(len(ep))
        if total >= max_steps:
            break
    r = np.concatenate(rewards)
    values, counts = np.unique(np.round(r, 9), return_counts=True)
    changes = sum(int(np.count_nonzero(np.diff(e) != 0)) for e in rewards)
    pairs = sum(max(len(e) - 1, 0) for e in rewards)
    obs_all = np.concatenate(observations)
    finite = obs_all[np.isfinite(obs_all)]
    per_dim: dict[str, Any] = {}
    if len({o.size for o in observations}) == 1:   # per-dimension statistics (what ``adapt`` scales by)
        rows = np.stack(observations)
        with np.errstate(invalid="ignore", over="ignore"):
            per_dim = {name: [float(v) if np.isfinite(v) else None for v in values] for name, values in
                       (("obs_mean", rows.mean(axis=0)), ("obs_std", rows.std(axis=0)), ("obs_min", rows.min(axis=0)),
                        ("obs_max", rows.max(axis=0)))}
    return {
        "episodes": len(rewards), "steps": int(r.size), "mean_length": float(np.mean(lengths)),
        "distinct_rewards": int(values.size),
        "reward_values": [float(v) for v in values[:6]],
        "most_common_reward": float(values[counts.argmax()]),
        "most_common_share": float(counts.max() / r.size),
        "change_rate": float(changes / pairs) if pairs else 0.0,
        "reward_min": float(r.min()), "reward_max": float(r.max()), "reward_mean": float(r.mean()),
        "reward_rms": float(np.sqrt(np.mean(r * r))),
        "success_steps": successes,
        "unended_episodes": unended,   # probe episodes the env had not ended when the probe stopped them
        "integer_observations": bool(finite.size and np.all(finite == np.round(finite))),
        "observations": int(len(observations)),
        **per_dim,
    }


def characterise(env: Any, seed: int = 0, episode_limit: int | None = None, **probe_kwargs: Any) -> Characterisation:
    """Characterise ``env`` (a Gymnasium env instance); see the module docstring for the rules."""
    evidence: list[str] = []
    kind, size, text = action_kind(env.action_space)
    evidence.append(text)
    goal = is_goal_conditioned(env)
    if isinstance(env.observation_space, spaces.Dict) and not goal:
        keys = ", ".join(env.observation_space.spaces)
        raise UserError(f"Dict observation with keys {keys} is not supported: a goal-conditioned env needs keys "
                        f"{', '.join(GOAL_KEYS)} and compute_reward; otherwise give a flat observation")
    if goal:
        evidence.append("goal-conditioned: Dict observation with observation/achieved_goal/desired_goal and "
                        "compute_reward -> HER available (the desired goal is a network input; HERGD's goal discovery "
                        "is for envs that do not give the goal)")
    state = _state_space(env, goal)
    found = probe(env, seed=seed, **probe_kwargs)
    if isinstance(state, spaces.Box) and not goal and state.shape is not None and len(state.shape) == 1:
        # the Box's bounds per dimension, None where unbounded (the summary stays strict JSON)
        found["obs_low"] = [float(v) if np.isfinite(v) else None for v in np.asarray(state.low, np.float64)]
        found["obs_high"] = [float(v) if np.isfinite(v) else None for v in np.asarray(state.high, np.float64)]
    where = "its observation part " if goal else ""
    if isinstance(state, (spaces.Discrete, spaces.MultiBinary, spaces.MultiDiscrete)):
        state_kind = "discrete"
        evidence.append(f"state space {where}{state}: discrete ({type(state).__name__})")
    elif np.issubdtype(state.dtype, np.integer):
        state_kind = "discrete"
        evidence.append(f"state space {where}{state}: discrete (integer dtype {state.dtype})")
    elif found["integer_observations"]:
        state_kind = "discrete"
        evidence.append(f"state space {where}{state}: discrete (every one of {found['observations']} probed "
                        f"observations is integer-valued)")
    else:
        state_kind = "continuous"
        evidence.append(f"state space {where}{state}: continuous (probed observations are not all integers)")
    rare = found["most_common_share"] >= RARE_SHARE
    if found["distinct_rewards"] <= 2 or rare:
        reward = "non-shaped"
        why = (f"at most two reward values" if found["distinct_rewards"] <= 2 else
               f"{100 * found['most_common_share']:.1f}% of steps pay {found['most_common_reward']:g}: it pays only at rare events")
    else:
        reward = "shaped"
        why = "a graded signal"
    shown = ", ".join(f"{v:g}" for v in found["reward_values"]) + (", ..." if found["distinct_rewards"] > 6 else "")
    evidence.append(f"reward {reward} ({why}): probe of {found['episodes']} random episodes, {found['steps']} steps: "
                    f"{found['distinct_rewards']} distinct values ({shown}), changes on {100 * found['change_rate']:.1f}% "
                    f"of steps, {100 * found['most_common_share']:.1f}% of steps at {found['most_common_reward']:g}, "
                    f"range [{found['reward_min']:g}, {found['reward_max']:g}]")
    if episode_limit is not None:
        evidence.append(f"episode limit {episode_limit} steps")
    elif found["unended_episodes"] == found["episodes"]:
        evidence.append(f"no episode limit, and no probe episode ended by itself (the probe stops each at "
                        f"{PROBE_EPISODE_STEPS} steps): its episodes may never end; a greedy evaluation stops each at "
                        f"eval_max_steps (default 10000), and selflearn train --max-episode-steps N sets a limit")
    else:
        evidence.append(f"no episode limit: the env ends its episodes itself (probe mean length "
                        f"{found['mean_length']:.0f} steps)")
    return Characterisation(action_space=kind, state_space=state_kind, reward=reward, goal_conditioned=goal,
                            action_dim=size, episode_limit=episode_limit, probe=found, evidence=evidence)


__all__ = ["Characterisation", "characterise", "probe", "action_kind", "is_goal_conditioned"]
