"""What both object-fetching domains share: ``FetchDomain``, its registration and settings (docs/fetching.md).

A fetching domain differs from the other only in its name and its shape prior (``shapes(n_objects)``):
:mod:`.known` and :mod:`.unknown` each subclass ``FetchDomain`` under ``@fetch_domain(name,
description)``, which registers it in the planning domains with the registry info both share. This
module also chooses the world an episode executes in (``WORLD_FACTORIES``: MuJoCo by default, or the
analytic model itself) and hands its factory to the model.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.envs.fetch.camera import IMAGE
from selflearn.envs.fetch.draw import plot_episode
from selflearn.envs.fetch.guide import FetchGuide
from selflearn.envs.fetch.model import FetchModel
from selflearn.envs.fetch.mujoco_world import MujocoWorld
from selflearn.envs.fetch.scene import HORIZON
from selflearn.envs.fetch.start_scenes import sample_scenes
from selflearn.plan.registry import DOMAINS

#: POMCPOW settings of the reference on object fetching (PGP slides 2, 17, 20-22; docs/fetching.md)
POMCPOW_DEFAULTS = {"c": 100.0, "k_a": 2.5, "alpha_a": 0.15, "k_o": 2.5, "alpha_o": 0.15, "sims": 100}
#: the time target of the whole PGP pipeline on a fetch domain (collect, train, evaluate) on 2 CPU cores
PIPELINE_MINUTES = 90
#: where executed episodes run (the first is the default): the world factory the model receives
WORLD_FACTORIES: dict[str, Callable[[FetchModel, np.ndarray], Any] | None] = {"mujoco": MujocoWorld, "analytic": None}
WORLDS = tuple(WORLD_FACTORIES)


class FetchDomain:
    """Samples the problems of one fetching domain; a subclass sets ``shapes(n_objects)``, the sampler of
    object families and sizes (``shapes_fn(rng, m, only=None) -> (m, n, 5)``, or (m, 5) of object
    ``only``), and ``@fetch_domain`` sets its ``name``."""

    name = "fetch"

    @staticmethod
    def shapes(n_objects: int):  # pragma: no cover - every domain overrides it
        raise NotImplementedError

    def sample_problem(self, rng: np.random.Generator, n_occluders: int = 2, horizon: int = HORIZON,
                       image: int = IMAGE, world: str = "mujoco", **options) -> tuple[FetchModel, np.ndarray]:
        if options:
            raise UserError(f"unknown {self.name} option(s) {sorted(options)}; valid: n_occluders, horizon, image, world")
        if world not in WORLD_FACTORIES:
            raise UserError(f"unknown fetch world {world!r}; choose one of: {', '.join(WORLDS)}")
        n = 1 + int(n_occluders)
        shapes = self.shapes(n)
        model = FetchModel(n, shapes, self.name, horizon, image, WORLD_FACTORIES[world])
        return model, sample_scenes(rng, shapes, n, 1)[0]

    def random_guide(self, params=None) -> FetchGuide:
        """Unguided POMCPOW's guide on this domain (PICK on visible top faces, PLACE as the reference)."""
        return FetchGuide()

    def plot_episode(self, episode, path, title: str | None = None):
        """The scene from the camera and from above at every step of an episode."""
        return plot_episode(episode, path, title)


def fetch_domain(name: str, description: str) -> Callable[[type[FetchDomain]], type[FetchDomain]]:
    """Class decorator: name a ``FetchDomain`` subclass ``name`` and register it as that planning domain
    with the registry info every fetching domain shares: the reference's POMCPOW settings, the worlds,
    the pipeline's time target, the comparison at the top budget and the policy phase of training."""

    def register(cls: type[FetchDomain]) -> type[FetchDomain]:
        cls.name = name
        return DOMAINS.register(name, description=description, pomcpow_defaults=POMCPOW_DEFAULTS, worlds=WORLDS,
                                pipeline_minutes=PIPELINE_MINUTES, compare_at_top=True, policy_phase=True)(cls)

    return register
