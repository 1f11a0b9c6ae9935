"""Object fetching with known object classes (PGP, SPEC B.10): domain ``fetch-known``.

Cuboids whose sizes are fixed per class and known to the agent: the target (class 0) is a
6 x 6 x 12 cm box, every non-target (class 1) an 8 x 16 x 20 cm box. One target and two non-targets
by default, as the reference (``n_occluders`` for more). Only the poses are uncertain: the belief fits
the visible objects to the image and samples the hidden target where the image allows it. Scene,
actions, rewards, observation and likelihood: :mod:`selflearn.envs.fetch_common`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from selflearn.envs.fetch_common import BOX, HORIZON, IMAGE, FetchGuide, FetchModel, plot_episode, sample_scenes
from selflearn.errors import UserError
from selflearn.plan.registry import DOMAINS

TARGET_HALF = (0.03, 0.03, 0.06)
OCCLUDER_HALF = (0.04, 0.08, 0.10)

#: POMCPOW settings of the reference on object fetching (SPEC B.10): one simulation per particle
POMCPOW_DEFAULTS = {"c": 100.0, "k_a": 2.5, "alpha_a": 0.15, "k_o": 2.5, "alpha_o": 0.15, "sims": 100}


def known_shapes(n_objects: int):
    """``shapes_fn(rng, m) -> (m, n, 5)``: family and half extents of every object (fixed, known)."""
    row = np.zeros((n_objects, 5))
    row[:, 0] = BOX
    row[0, 1:4] = TARGET_HALF
    row[1:, 1:4] = OCCLUDER_HALF

    def shapes(rng: np.random.Generator, m: int) -> np.ndarray:
        return np.broadcast_to(row, (m, n_objects, 5)).copy()

    return shapes


@DOMAINS.register("fetch-known", description="fetch a hidden target from a shelf; object classes of known size",
                  pomcpow_defaults=POMCPOW_DEFAULTS)
class FetchKnownDomain:
    """Samples fetch-known problems: 1 target + ``n_occluders`` (2) boxes of known size, target hidden."""

    name = "fetch-known"
    pomcpow_defaults = POMCPOW_DEFAULTS

    def sample_problem(self, rng: np.random.Generator, n_occluders: int = 2, horizon: int = HORIZON,
                       image: int = IMAGE, world: str = "mujoco", **options: Any) -> tuple[FetchModel, np.ndarray]:
        if options:
            raise UserError(f"unknown fetch-known option(s) {sorted(options)}; valid: n_occluders, horizon, image, world")
        n = 1 + int(n_occluders)
        shapes = known_shapes(n)
        model = FetchModel(n, shapes, self.name, horizon, image, world)
        return model, sample_scenes(rng, shapes, n, 1)[0]

    def random_guide(self, params: Any = None) -> FetchGuide:
        """Unguided POMCPOW's guide on this domain (PICK on visible top faces, PLACE as the reference)."""
        return FetchGuide()

    def plot_episode(self, episode: Any, path: Any, title: str | None = None) -> Any:
        """The scene from the camera and from above at every step of an episode."""
        return plot_episode(episode, path, title)
