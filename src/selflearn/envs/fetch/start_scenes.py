"""Start scenes of object fetching: the reference's rejection sampler (docs/fetching.md).

Target pose uniform in ``TARGET_REGION``, the others in ``OCCLUDER_REGION``, yaw uniform in +-pi/2;
a scene is rejected when two objects are within ``MIN_GAP`` (1 cm) or any pixel of the target is
visible. The true start state of a problem and the prior belief b0 both come from here.
"""

from __future__ import annotations

import numpy as np

from selflearn.core.errors import UserError
from selflearn.envs.fetch.camera import IMAGE, render
from selflearn.envs.fetch.geometry import objects_meet, world_parts
from selflearn.envs.fetch.scene import (FAM, MIN_GAP, OCCLUDER_REGION, P4, TARGET_REGION, YAW_HALF, X, Y, YAW,
                                        global_fields, objects, state_dim, uniform_in)


def pairwise_clear(O: np.ndarray, margin: float = MIN_GAP) -> np.ndarray:
    """(B,) True where no two objects of a scene are closer than ``margin``."""
    P = world_parts(O)
    n = O.shape[1]
    ok = np.ones(len(O), dtype=bool)
    for i in range(n):
        for j in range(i + 1, n):
            Pi = {k: v[:, i] for k, v in P.items()}
            Pj = {k: v[:, j] for k, v in P.items()}
            ok &= ~objects_meet(Pi, Pj, margin=margin)
    return ok


def target_hidden(S: np.ndarray, size: int = IMAGE) -> np.ndarray:
    """(B,) True where no pixel of the target (object 0) is visible."""
    _, seg = render(S, size)
    return ~(seg == 1).any(1)


def sample_scenes(rng: np.random.Generator, shapes_fn, n_objects: int, count: int, hidden: bool = True,
                  max_rounds: int = 500) -> np.ndarray:
    """``count`` start states by rejection (reference): target pose uniform in ``TARGET_REGION``, the
    others in ``OCCLUDER_REGION``, yaw uniform in +-pi/2; rejected if two objects are within 1 cm or
    (``hidden``) any target pixel is visible. ``shapes_fn(rng, m) -> (m, n, 5)`` draws family, p1..p4."""
    out: list[np.ndarray] = []
    got = 0
    batch = max(64, 2 * count)
    for _ in range(max_rounds):
        S = np.zeros((batch, state_dim(n_objects)))
        O = objects(S)
        O[:, :, FAM:P4 + 1] = shapes_fn(rng, batch)
        O[:, 0, X], O[:, 0, Y] = uniform_in(rng, TARGET_REGION, batch)
        O[:, 1:, X], O[:, 1:, Y] = uniform_in(rng, OCCLUDER_REGION, (batch, n_objects - 1))
        O[:, :, YAW] = rng.uniform(-YAW_HALF, YAW_HALF, (batch, n_objects))
        global_fields(S)[:, 0] = -1
        keep = pairwise_clear(O)
        if hidden and keep.any():
            keep[keep] = target_hidden(S[keep])
        if keep.any():
            out.append(S[keep])
            got += int(keep.sum())
        if got >= count:
            return np.concatenate(out)[:count]
    raise UserError(f"could not sample {count} fetch scenes with a hidden target in {max_rounds} rounds; "
                    "use fewer or smaller occluders")
