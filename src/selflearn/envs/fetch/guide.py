"""The random actions of object fetching and the domain's random guide for unguided POMCPOW (docs/fetching.md).

``sample_place`` is the reference's PLACE distribution (80 % on the shelf, 20 % in the goal square),
``sample_pick`` a PICK at a uniform point of an object's top face; ``policy_action`` is the random
policy of rollouts (PLACE when holding, else PICK on a present object). ``FetchGuide`` proposes the
new actions of a search node from what that node's observation shows.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from selflearn.envs.fetch.geometry import world_parts
from selflearn.envs.fetch.scene import (DYAW_HALF, FAIL_NONE, FALLEN, GOAL_C, GOAL_HALF, PICK, PLACE, PLACE_GOAL_SHARE,
                                        PLACE_SHELF, RUNNING, global_fields, objects, uniform_in)
from selflearn.plan.model import Rollout


def sample_place(rng: np.random.Generator) -> np.ndarray:
    """PLACE as the reference: 80 % uniform on the shelf (x 0.55 +- 0.15, y +- 0.25), 20 % in the goal
    square; delta yaw uniform in +-pi (the reference)."""
    if rng.random() < PLACE_GOAL_SHARE:
        x, y = GOAL_C[0] + GOAL_HALF * rng.uniform(-1, 1), GOAL_C[1] + GOAL_HALF * rng.uniform(-1, 1)
    else:
        x, y = uniform_in(rng, PLACE_SHELF, ())
    return np.array([PLACE, x, y, rng.uniform(-DYAW_HALF, DYAW_HALF)])


def sample_top_point(o_row: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """A uniform point on the top face of one object (row of FIELDS_PER_OBJECT fields), by area."""
    P = world_parts(o_row[None, None, :])
    parts = [k for k in range(2) if P["valid"][0, 0, k]]
    areas = np.array([4 * P["hx"][0, 0, k] * P["hy"][0, 0, k] for k in parts])
    k = parts[int(rng.choice(len(parts), p=areas / areas.sum()))] if len(parts) > 1 else parts[0]
    hx, hy = P["hx"][0, 0, k], P["hy"][0, 0, k]
    if P["cyl"][0, 0, k]:
        r, th = hx * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
        lx, ly = r * math.cos(th), r * math.sin(th)
    else:
        lx, ly = hx * rng.uniform(-1, 1), hy * rng.uniform(-1, 1)
    c, s = P["c"][0, 0, k], P["s"][0, 0, k]
    return float(P["cx"][0, 0, k] + c * lx - s * ly), float(P["cy"][0, 0, k] + s * lx + c * ly)


def sample_pick(s: np.ndarray, choices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """PICK at a uniform point of the top face of an object drawn uniformly from ``choices``."""
    O = objects(s)
    k = int(choices[int(rng.integers(len(choices)))])
    x, y = sample_top_point(O[k], rng)
    return np.array([PICK, x, y, 0.0])


def policy_action(s: np.ndarray, rng: np.random.Generator, visible: np.ndarray | None = None) -> np.ndarray:
    """The domain's random action in state s: PLACE as the reference when holding, else PICK on a top face
    of a present object (of ``visible`` ones when given and not empty)."""
    G = global_fields(s)
    if G[0] >= 0:
        return sample_place(rng)
    O = objects(s)
    present = np.flatnonzero(O[:, FALLEN] < 0.5)
    if visible is not None:
        vis = np.intersect1d(present, visible)
        if len(vis):
            present = vis
    if len(present) == 0:
        return np.array([PICK, 0.5, 0.0, 0.0])
    return sample_pick(s, present, rng)


class FetchGuide:
    """The domain's random guide for unguided POMCPOW (reference): a new action at node h is a PICK at a
    uniform point on the top face of an object visible in h's observation (the face's pose from a state
    of h's belief B(h), or, at the root, from ``observation_proposal`` of the root observation), or,
    when h's grasp flag says the hand holds an object, a PLACE as the reference (80 % shelf, 20 % goal).
    New nodes are valued by the model's random rollout."""

    def __init__(self, proposal_particles: int = 16):
        self.k = int(proposal_particles)

    def begin_step(self, tree: Any) -> None:
        pass

    def propose_action(self, node: Any, rng: np.random.Generator) -> np.ndarray:
        model = node.tree.model
        o = node.o
        r = model.image ** 2
        if o[2 * r] > 0.5:
            return sample_place(rng)
        seg = o[r:2 * r]
        visible = np.unique(seg[seg > 0]).astype(int) - 1
        if node.states:
            s = node.states[int(rng.integers(len(node.states)))]
        else:
            if "proposal" not in node.cache:
                node.cache["proposal"] = model.observation_proposal(o, self.k, rng)
            P = node.cache["proposal"]
            s = P[int(rng.integers(len(P)))]
        if global_fields(s)[1] != RUNNING or global_fields(s)[0] >= 0:
            s = s.copy()
            global_fields(s)[:] = (-1, RUNNING, FAIL_NONE)
        return policy_action(s, rng, visible if len(visible) else None)

    def value(self, node: Any, state: np.ndarray, rng: np.random.Generator) -> Rollout:
        return node.tree.model.rollout(state, node.steps_left, rng, node.tree.recording)
