"""Which components go together: every combination rule of Part A, checked here and nowhere else.

* method x exploration: the exploration's ``actions`` info must list the method's action kind (EG for
  the discrete DQN/DDQN; EGC, OU, OUA for the continuous DDPG);
* memory x env: a memory's ``needs`` info says what observation it takes: ``"flat"`` (Box, Discrete,
  MultiBinary, MultiDiscrete) or ``"goal"`` (the goal-conditioned dict of observation / achieved_goal /
  desired_goal with ``compute_reward``, e.g. bit-flip with ``goal_conditioned=True``). A relabelling
  transform's own ``needs`` decides for it; its base must have ``role="base"``.

Each refusal is one ``UserError`` line that says what would work. The action-space conversions (and
their one refusal, DQN on a multi-dimensional Box) live in ``selflearn.rl.build.adapt_actions``.
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces

from selflearn.core.errors import UserError, unknown
from selflearn.core.registry import Entry
from selflearn.rl.explore.registry import EXPLORATIONS, valid_for
from selflearn.rl.memory.hindsight import is_goal_space  # the dict of observation/achieved/desired goal
from selflearn.rl.memory.registry import MEMORIES, base_names
from selflearn.rl.methods.registry import METHODS


def is_goal_env(env: Any) -> bool:
    """A goal-conditioned env: the dict observation and a ``compute_reward`` to relabel with."""
    return is_goal_space(env.observation_space) and hasattr(env.unwrapped, "compute_reward")


def is_flat_space(space: spaces.Space) -> bool:
    return not isinstance(space, (spaces.Dict, spaces.Tuple))


def check_method_explore(method: str, explore: str) -> None:
    """Refuse an impossible method x exploration pair with the list of what would work."""
    explore_entry, kind = EXPLORATIONS.get(explore), METHODS.get(method).info.get("actions")
    if kind in explore_entry.info.get("actions", ()):
        return
    users = [m.name for m in METHODS.entries() if m.info.get("actions") in explore_entry.info.get("actions", ())]
    raise UserError(f"exploration {explore!r} does not work with method {method!r}: {method} takes "
                    f"--explore {' or '.join(valid_for(kind))}; {explore} goes with {', '.join(users) or 'no method'}")


def memory_entries(memory: str, base: str | None) -> tuple[Entry, Entry | None]:
    """(the memory's entry, its base's entry) for a transform; (the base's entry, None) for a base memory."""
    entry = MEMORIES.get(memory)
    if entry.info.get("role") != "transform":
        return entry, None
    base = base or "expr"
    base_entry = MEMORIES.get(base) if ":" in base or base in MEMORIES else None  # module:Name errors speak for themselves
    if base_entry is None or base_entry.info.get("role") != "base":
        raise unknown("base memory", base, base_names())
    return entry, base_entry


def _memory_fits(entry: Entry, env: Any) -> bool:
    return is_goal_env(env) if entry.info.get("needs") == "goal" else is_flat_space(env.observation_space)


def check_memory_env(memory: str, env: Any, env_name: str = "this env", goal_envs: str = "") -> None:
    """Refuse a memory whose ``needs`` the env's observation does not meet; ``goal_envs`` names the
    envs that can be made goal-conditioned (for the message)."""
    entry = MEMORIES.get(memory)
    if _memory_fits(entry, env):
        return
    fitting = [e.name for e in MEMORIES.entries() if e.info.get("role") in ("base", "transform") and _memory_fits(e, env)]
    space = type(env.observation_space).__name__
    if entry.info.get("needs") == "goal":
        works = (f"{goal_envs} or " if goal_envs else "") + ("a Gymnasium env whose observation is a Dict of "
                                                             "observation/achieved_goal/desired_goal with compute_reward")
        raise UserError(f"memory {memory!r} needs a goal-conditioned env; {env_name!r} has a {space} observation; "
                        f"envs that work: {works}; memories that work on {env_name!r}: {', '.join(fitting) or 'none'}")
    hint = "; this env is goal-conditioned: use memory 'her' (--memory her)" if is_goal_space(env.observation_space) else ""
    raise UserError(f"memory {memory!r} needs a flat observation (Box, Discrete, MultiBinary or MultiDiscrete), got "
                    f"{space}{hint}; memories that work on {env_name!r}: {', '.join(fitting) or 'none'}")


def needs_goal_env(memory: str) -> bool:
    """Whether the memory wants the goal-conditioned observation (an alias that can give it then does)."""
    return MEMORIES.get(memory).info.get("needs") == "goal"


__all__ = ["check_memory_env", "check_method_explore", "is_flat_space", "is_goal_env", "is_goal_space",
           "memory_entries", "needs_goal_env"]
