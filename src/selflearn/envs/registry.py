"""The environment-alias registry: short names (``bitflip``, ``pendulum``) for Gymnasium ids, with the
options the paper's protocols set (``n_bits``, ``reward``, ``target``) and how they map to the env's
keyword arguments.

An alias is registered by the module that defines the env::

    @ENVS.register("bitflip", params=BitFlipOptions, goal_option=True)
    def bitflip_alias(options, limit, goal_conditioned, evaluation) -> EnvSpec: ...

Its object returns an ``EnvSpec``: the Gymnasium id, the keyword arguments for ``gym.make`` and the
episode limit (applied by ``gym.make``'s ``max_episode_steps`` unless the env takes it itself). The
entry's info says ``goal_option`` (the alias can hand out the goal-conditioned dict observation that
HER needs), ``states`` ("discrete" or "continuous", the paper's state-space axis of its lookup table)
and ``default_explore`` (per method, e.g. EGC for DDPG on bit-flip). Any name that
is not an alias is a Gymnasium id (``module:Id-v0`` imports the module first), built with no options.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from selflearn.core.registry import Registry


@dataclass(frozen=True)
class EnvSpec:
    """What ``gym.make`` gets for one alias: the id, its keyword arguments, and the episode limit
    (``limit_kwarg``: the env's own keyword for it, or None for Gymnasium's ``max_episode_steps``)."""

    gym_id: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    limit: int | None = None
    limit_kwarg: str | None = None


ENVS: Registry[Any] = Registry("environment")  # discovers selflearn.envs: envs/__init__.py

__all__ = ["ENVS", "EnvSpec"]
