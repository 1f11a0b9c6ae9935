"""Object fetching with known object classes (PGP slides 2, 17, 20-22; docs/fetching.md): domain ``fetch-known``.

Cuboids whose sizes are fixed per class and known to the agent: the target (class 0) is a
6 x 6 x 12 cm box, every non-target (class 1) an 8 x 16 x 20 cm box. One target and two non-targets
by default, as the reference (``n_occluders`` for more). Only the poses are uncertain: the belief fits
the visible objects to the image and samples the hidden target where the image allows it. Scene,
actions, rewards, observation and likelihood: the modules of :mod:`selflearn.envs.fetch`.
"""

from __future__ import annotations

import numpy as np

from selflearn.envs.fetch.domain import FetchDomain, fetch_domain
from selflearn.envs.fetch.scene import BOX

TARGET_HALF = (0.03, 0.03, 0.06)
OCCLUDER_HALF = (0.04, 0.08, 0.10)


def known_shapes(n_objects: int):
    """``shapes_fn(rng, m, only=None) -> (m, n, 5)``: family and half extents of every object (fixed,
    known); (m, 5) of object ``only`` alone when it is given."""
    row = np.zeros((n_objects, 5))
    row[:, 0] = BOX
    row[0, 1:4] = TARGET_HALF
    row[1:, 1:4] = OCCLUDER_HALF

    def shapes(rng: np.random.Generator, m: int, only: int | None = None) -> np.ndarray:
        if only is not None:
            return np.broadcast_to(row[only], (m, 5)).copy()
        return np.broadcast_to(row, (m, n_objects, 5)).copy()

    return shapes


@fetch_domain("fetch-known", "fetch a hidden target from a shelf; object classes of known size")
class FetchKnownDomain(FetchDomain):
    """Samples fetch-known problems: 1 target + ``n_occluders`` (2) boxes of known size, target hidden."""

    shapes = staticmethod(known_shapes)
