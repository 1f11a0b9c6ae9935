"""The random actions of object fetching and the domain's random guide for unguided POMCPOW (docs/fetching.md).

The reference's action samplers, each drawn against one state s (a particle of the node's belief, or
the rollout's own state):

* ``sample_pick(s, rng)``: PICK at a uniform point of the top face of an object drawn uniformly among
  the objects present in s (on a support, not fallen, not held; the hidden target included, where s
  puts it), the point retried until no other object covers it from above (and, drawn by
  ``FetchGuide``, until it lies on the same object in ``PICK_SUPPORT`` further particles: beyond the
  reference);
* ``sample_feasible_place(s, rng)``: the reference's PLACE distribution (``place_candidates``: 80 %
  uniform on the shelf, 20 % at the goal centre; delta yaw uniform in +-pi) retried until the placement
  is feasible in s (at most ``PLACE_TRIES``, as the reference retries its motion planner), by the
  analytic transition's PLACE rule (``place_feasible``, the same test as :func:`.transition.transition`).

``policy_action`` is the random policy of rollouts (the same samplers on the rollout's state);
``FetchGuide`` proposes the new actions of a search node from a particle of that node's belief (at the
root: the belief the planner hands the tree, ``tree.belief``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from selflearn.envs.fetch import fast
from selflearn.envs.fetch.geometry import half_width, objects_meet, point_on_top, world_parts
from selflearn.envs.fetch.scene import (DYAW_HALF, FAIL_NONE, FALLEN, FIELDS_PER_OBJECT, GOAL_C, GOAL_HALF, P3, PICK,
                                        PLACE, PLACE_GOAL_SHARE, PLACE_SHELF, RUNNING, SHELF_X1, SHELF_Y, X, Y, YAW,
                                        base_z, global_fields, objects, wrap)
from selflearn.plan.model import Rollout

#: PLACE candidates tried per sampled placement until one is feasible (the reference retries its motion
#: planner at most 10 times); after that many infeasible ones the last candidate is returned
PLACE_TRIES = 10
#: PICK points tried per sampled pick until one is not covered from above by another object
PICK_TRIES = 10
#: PICK points keep this far (metres) inside the top face's edges (a face narrower than twice it: its
#: centre line or centre). The belief knows a visible object's far edges, which the camera does not see,
#: to a centimetre or so, and a point on the rim is then infeasible in the true scene although feasible in
#: every particle; chosen on validation seeds 10000-10049 (docs/fetching.md)
PICK_MARGIN = 0.015
#: where a goal placement goes: False = the goal centre (the reference), True = uniform in the goal square
PLACE_GOAL_UNIFORM = False
#: PICK points robust to the shape belief (0: the reference's one-particle rule): a point drawn on
#: object k of one particle is retried (``PICK_TRIES``) until it also lies, uncovered, on object k's top
#: face in this many further particles of the node's belief (else the point on it in the most of them).
#: Chosen on validation seeds 10000-10099 among 0, 3, 6 and 10 (benchmarks/fetch_settings.py
#: --pick-support 3,6,10; docs/fetching.md): 3, 6 and 10 within noise of each other and ahead of 0, 3
#: the cheapest
PICK_SUPPORT = 3


# ---- PLACE -----------------------------------------------------------------------------------------
def place_candidates(rng: np.random.Generator, m: int = 1, goal_uniform: bool = PLACE_GOAL_UNIFORM) -> np.ndarray:
    """m PLACE actions (m, 4) of the reference's distribution, ignoring the state: 80 % uniform on the
    shelf (x 0.55 +- 0.15, y +- 0.25), 20 % at the goal centre (uniform in the goal square with
    ``goal_uniform``); delta yaw uniform in +-pi (the reference)."""
    u = rng.random((m, 4))
    (xc, xh), (yc, yh) = PLACE_SHELF
    goal = u[:, 0] < PLACE_GOAL_SHARE
    x, y = xc + xh * (2 * u[:, 1] - 1), yc + yh * (2 * u[:, 2] - 1)
    if goal_uniform:
        gx, gy = GOAL_C[0] + GOAL_HALF * (2 * u[:, 1] - 1), GOAL_C[1] + GOAL_HALF * (2 * u[:, 2] - 1)
    else:
        gx, gy = np.full(m, GOAL_C[0]), np.full(m, GOAL_C[1])
    A = np.empty((m, 4))
    A[:, 0] = PLACE
    A[:, 1] = np.where(goal, gx, x)
    A[:, 2] = np.where(goal, gy, y)
    A[:, 3] = DYAW_HALF * (2 * u[:, 3] - 1)
    return A


def sample_place(rng: np.random.Generator, goal_uniform: bool = PLACE_GOAL_UNIFORM) -> np.ndarray:
    """One state-free PLACE of the reference's distribution (``place_candidates``)."""
    return place_candidates(rng, 1, goal_uniform)[0]


def place_feasible(s: np.ndarray, A: np.ndarray) -> np.ndarray:
    """(m,) whether each PLACE of A (m, 4) is feasible in state s, whose hand holds an object: the PLACE
    rule of :func:`.transition.transition`, computed alone (its footprint at (x, y, yaw + dyaw) meets
    no present object and not the back plate). False everywhere when s's hand is empty."""
    A = np.asarray(A, dtype=float).reshape(-1, 4)
    h = int(global_fields(s)[0])
    if h < 0:
        return np.zeros(len(A), dtype=bool)
    O = objects(np.asarray(s, dtype=float))
    n = len(O)
    present = (O[:, FALLEN] < 0.5) & (np.arange(n) != h)
    parts = world_parts(O[None])                                                    # (1, n, 2)
    newyaw = wrap(O[h, YAW] + A[:, 3])
    Oh = np.broadcast_to(O[h], (len(A), FIELDS_PER_OBJECT))[:, None, :]
    Ph = world_parts(Oh, A[:, 1:2], A[:, 2:3], newyaw[:, None])                     # (m, 1, 2)
    overlap = (objects_meet(Ph, parts) & present).any(1)
    back = (np.max(np.where(Ph["valid"], Ph["cx"] + half_width(Ph, np.ones(1), np.zeros(1))[..., 0], -np.inf),
                   axis=(-1, -2)) > SHELF_X1) & (np.abs(A[:, 2]) <= SHELF_Y)
    return ~(overlap | back)


def sample_feasible_place(s: np.ndarray | None, rng: np.random.Generator, tries: int = PLACE_TRIES,
                          goal_uniform: bool = PLACE_GOAL_UNIFORM) -> np.ndarray:
    """The reference's PLACE retried until feasible in s (``place_feasible``), at most ``tries``
    candidates (drawn in one batch and tested in one call; the first feasible one is returned, else the
    last). Without a state that holds an object (s None, or its hand empty), the first candidate."""
    A = place_candidates(rng, tries, goal_uniform)
    if s is None or global_fields(s)[0] < 0:
        return A[0]
    ok = np.flatnonzero(fast.place_feasible(s, A))      # place_feasible, compiled (the same answers)
    return A[ok[0]] if len(ok) else A[-1]


# ---- PICK ------------------------------------------------------------------------------------------
def _top_point(P: dict[str, np.ndarray], k: int, rng: np.random.Generator) -> tuple[float, float]:
    """A uniform point (by area) on the top face of object k of world parts P (arrays (n, 2)), at least
    ``PICK_MARGIN`` inside its edges (each part's face shrunk by it)."""
    valid = P["valid"][k]
    if valid[1]:
        areas = 4 * P["hx"][k] * P["hy"][k]
        j = int(rng.choice(2, p=areas / areas.sum()))
    else:
        j = 0
    hx, hy = max(P["hx"][k, j] - PICK_MARGIN, 0.0), max(P["hy"][k, j] - PICK_MARGIN, 0.0)   # the face less its rim
    if P["cyl"][k, j]:
        r, th = hx * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
        lx, ly = r * math.cos(th), r * math.sin(th)
    else:
        lx, ly = hx * rng.uniform(-1, 1), hy * rng.uniform(-1, 1)
    c, s = P["c"][k, j], P["s"][k, j]
    return float(P["cx"][k, j] + c * lx - s * ly), float(P["cy"][k, j] + s * lx + c * ly)


def sample_top_point(o_row: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """A uniform point on the top face of one object (row of FIELDS_PER_OBJECT fields), by area."""
    return _top_point(world_parts(np.asarray(o_row, dtype=float)[None]), 0, rng)


def present_objects(s: np.ndarray) -> np.ndarray:
    """Indices of the objects on a support in s (not fallen, not held): those a PICK can reach."""
    O = objects(s)
    keep = O[:, FALLEN] < 0.5
    h = int(global_fields(s)[0])
    if h >= 0:
        keep[h] = False
    return np.flatnonzero(keep)


def covered(s: np.ndarray, k: int, x: float, y: float, P: dict[str, np.ndarray] | None = None) -> bool:
    """Whether another present object's top face holds (x, y) at or above object k's top (that object
    then covers the point from above; in a valid state footprints do not overlap, so never). P: the
    world parts of s's objects (arrays (n, 2)) when the caller has them."""
    O = objects(s)
    P = world_parts(O) if P is None else P
    on = point_on_top(P, np.array([x]), np.array([y]))
    others = np.zeros(len(O), dtype=bool)
    others[present_objects(s)] = True
    others[k] = False
    on &= others
    if not on.any():
        return False
    top = base_z(O[:, X], O[:, Y]) + 2 * O[:, P3]
    return bool((on & (top >= top[k])).any())


def _on_uncovered_top(o: np.ndarray, k: int, x: float, y: float) -> bool:
    """Whether (x, y) lies on object k's top face in state o, k present there and not covered from above."""
    if k not in present_objects(o):
        return False
    P = world_parts(objects(o)[k:k + 1])
    return bool(point_on_top(P, np.array([x]), np.array([y]))[0]) and not fast.covered(o, k, x, y)


def sample_pick(s: np.ndarray, rng: np.random.Generator, choices: np.ndarray | None = None,
                support: tuple[np.ndarray, ...] | list[np.ndarray] = ()) -> np.ndarray:
    """PICK at a uniform point of the top face of an object drawn uniformly from ``choices`` (default:
    every object present in s, the hidden target included), the point retried (at most ``PICK_TRIES``)
    until no other object covers it from above (and, with ``support`` states, until it lies uncovered
    on the same object's top face in each of them: ``PICK_SUPPORT``; when no point is, the uncovered
    point on it in the most of them, the first of equals). When every point is covered: the last one."""
    choices = present_objects(s) if choices is None else np.asarray(choices, dtype=int)
    if len(choices) == 0:
        return np.array([PICK, 0.5, 0.0, 0.0])
    k = int(choices[int(rng.integers(len(choices)))])
    P = world_parts(objects(s))
    best, best_count = None, -1
    for _ in range(PICK_TRIES):
        x, y = _top_point(P, k, rng)
        if fast.covered(s, k, x, y):                       # covered: compiled (the same answers)
            continue
        count = sum(_on_uncovered_top(o, k, x, y) for o in support)
        if count > best_count:
            best, best_count = (x, y), count
        if count == len(support):
            break
    x, y = best if best is not None else (x, y)           # every point covered: the last, as before
    return np.array([PICK, x, y, 0.0])


# ---- the rollout policy and the guide --------------------------------------------------------------
def policy_action(s: np.ndarray, rng: np.random.Generator, visible: np.ndarray | None = None) -> np.ndarray:
    """The domain's random action in state s: when holding, a PLACE retried until feasible in s
    (``sample_feasible_place``), else a PICK on the top face of an object present in s (of ``visible``
    ones when given and not empty)."""
    if global_fields(s)[0] >= 0:
        return sample_feasible_place(s, rng)
    present = present_objects(s)
    if visible is not None:
        vis = np.intersect1d(present, visible)
        if len(vis):
            present = vis
    return sample_pick(s, rng, present)


def _running(s: np.ndarray, holding: bool) -> np.ndarray:
    """s with status running (a belief may hold terminal states), its hand emptied unless ``holding``."""
    G = global_fields(s)
    if G[1] == RUNNING and (holding or G[0] < 0):
        return s
    s = s.copy()
    G = global_fields(s)
    G[1:] = (RUNNING, FAIL_NONE)
    if not holding:
        G[0] = -1
    return s


class FetchGuide:
    """The domain's random guide for unguided POMCPOW (the reference's samplers): a new action at node h
    draws one particle s of h's belief B(h) by weight (at the root: of the belief the planner hands the
    tree, ``tree.belief``; without one, of ``observation_proposal`` of the root image) and proposes, as
    h's grasp flag says, a PICK on the top face of an object present in s (``sample_pick``: the hidden
    target too, where s puts it) or a PLACE retried until feasible in s (``sample_feasible_place``).
    New nodes are valued by the model's random rollout (``policy_action``)."""

    def __init__(self, proposal_particles: int = 16):
        self.k = int(proposal_particles)

    def begin_step(self, tree: Any) -> None:
        pass

    def particle(self, node: Any, rng: np.random.Generator) -> np.ndarray:
        """One state of node h's belief, drawn by weight: B(h) below the root, the tree's belief at it
        (the proposal of the root image when the tree has none)."""
        if node.states:
            sample = getattr(node, "sample", None)
            if sample is not None:
                return sample(rng)[0]
            return node.states[int(rng.integers(len(node.states)))]
        belief = getattr(node.tree, "belief", None)
        if belief is not None:
            return belief.sample_many(1, rng)[0]
        if "proposal" not in node.cache:
            node.cache["proposal"] = node.tree.model.observation_proposal(node.o, self.k, rng)
        P = node.cache["proposal"]
        return P[int(rng.integers(len(P)))]

    def propose_action(self, node: Any, rng: np.random.Generator) -> np.ndarray:
        r = node.tree.model.image ** 2
        holding = bool(node.o[2 * r] > 0.5)
        s = _running(self.particle(node, rng), holding)
        if holding:
            return sample_feasible_place(s, rng)
        support = [self.particle(node, rng) for _ in range(PICK_SUPPORT)]
        return sample_pick(s, rng, support=support)

    def value(self, node: Any, state: np.ndarray, rng: np.random.Generator) -> Rollout:
        return node.tree.model.rollout(state, node.steps_left, rng, node.tree.recording)
