"""The random actions of object fetching and the domain's random guide for unguided POMCPOW (docs/fetching.md).

The reference's action samplers, each drawn against one state s (a particle of the node's belief, or
the rollout's own state):

* ``sample_pick(s, rng)``: PICK at a uniform point of the top face of an object drawn uniformly among
  the objects present in s (on a support, not fallen, not held; the hidden target included, where s
  puts it), the point retried until no other object covers it from above (and, drawn by
  ``FetchGuide``, until it lies on the same object in every particle of the node's belief,
  ``PICK_BELIEF_SHARE``, else the point on it in the largest share of the belief: beyond the reference);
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
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from selflearn.envs.fetch import fast
from selflearn.envs.fetch.camera import EYE
from selflearn.envs.fetch.geometry import half_width, objects_meet, point_on_top, world_parts
from selflearn.envs.fetch.scene import (DYAW_HALF, FAIL_NONE, FAM, FALLEN, FIELDS_PER_OBJECT, GOAL_C, GOAL_HALF, P3, PICK,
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
#: the cheapest. Used where ``PICK_BELIEF_SHARE`` is None (since round three it is not, by default)
PICK_SUPPORT = 3
#: PICK points near the object's front as the camera sees it (0: anywhere on the top face): a point drawn
#: on object k is moved along the horizontal line from the camera through it to at most this far (metres)
#: behind k's front there (``toward_front``). The camera looks at the objects' sides from below
#: their tops, so the image fixes an object's front and silhouette while its depth behind them (and,
#: with unknown shapes, its family) is inferred: a point just behind the seen front lies on the object
#: under every shape the image allows
PICK_FRONT = 0.0
#: PICK points robust to every shape family the belief holds (None: off): besides the ``PICK_SUPPORT``
#: particles drawn by weight, a point on object k must also lie on k in one particle of each other family
#: that holds at least this share of the belief's weight for k (drawn by weight among that family's
#: particles). With unknown shapes an L-shape seen from its outer corner looks like a box or a cylinder,
#: and a point in its hidden notch is then feasible in most particles and infeasible in the world
PICK_FAMILY_SHARE: float | None = None
#: PICK points weighed against the whole belief (None: off, ``PICK_SUPPORT`` instead): a tried point on
#: object k is kept at once where the particles of the node's belief that hold it on k's top face carry at
#: least this share of the weight; otherwise the tried point with the largest such share
#: (``belief_share``). Where ``PICK_SUPPORT``'s few particles agree by chance, the whole belief still
#: weighs the shape families and poses it holds against each other. 1 (a point on the object in every
#: particle, else the most-supported of ``PICK_TRIES``): chosen on validation seeds 10000-10099 against
#: ``PICK_SUPPORT = 3`` and 0.9 (``benchmarks/fetch_settings.py --pick-belief-share 0.9,1``, docs/fetching.md)
PICK_BELIEF_SHARE: float | None = 1.0
#: PLACE candidates weighed against the whole belief (None: off, the reference's retry against one
#: particle): of the ``PLACE_TRIES`` candidates, the first feasible in particles holding at least this
#: share of the node's belief, else the one feasible in the largest share (``place_shares``)
PLACE_BELIEF_SHARE: float | None = None
#: how many states ``FetchGuide.belief_arrays`` draws from a root belief that offers only ``sample_many``
BELIEF_DRAWS = 100


def rules() -> dict[str, Any]:
    """The samplers' settings as they are now (the constants above): part of every fetch episode's store
    key (``FetchDomain.rules``), so that changing one makes a store's episodes run again."""
    return {"pick_margin": PICK_MARGIN, "pick_support": PICK_SUPPORT, "pick_front": PICK_FRONT,
            "pick_family_share": PICK_FAMILY_SHARE, "pick_belief_share": PICK_BELIEF_SHARE,
            "pick_tries": PICK_TRIES, "place_tries": PLACE_TRIES, "place_goal_uniform": PLACE_GOAL_UNIFORM,
            "place_belief_share": PLACE_BELIEF_SHARE}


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


def place_shares(belief: tuple[np.ndarray, np.ndarray], A: np.ndarray) -> np.ndarray:
    """(m,) the share of the weight of ``belief`` (states (m', sdim), weights (m',)) in which each PLACE
    of A (m, 4) is feasible (``place_feasible``; a state whose hand is empty holds none)."""
    states, weights = belief
    share = np.zeros(len(A))
    for state, w in zip(states, weights):
        if global_fields(state)[0] >= 0:
            share += w * fast.place_feasible(state, A)
    return share / float(np.sum(weights))


def sample_feasible_place(s: np.ndarray | None, rng: np.random.Generator, tries: int = PLACE_TRIES,
                          goal_uniform: bool = PLACE_GOAL_UNIFORM,
                          belief: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The reference's PLACE retried until feasible in s (``place_feasible``), at most ``tries``
    candidates (drawn in one batch and tested in one call; the first feasible one is returned, else the
    last). With ``belief`` (states, weights) and ``PLACE_BELIEF_SHARE`` set: the first candidate feasible
    in that share of the belief, else the one feasible in the largest share (the first of equals).
    Without a state that holds an object (s None, or its hand empty), the first candidate."""
    A = place_candidates(rng, tries, goal_uniform)
    if s is None or global_fields(s)[0] < 0:
        return A[0]
    if belief is not None and PLACE_BELIEF_SHARE is not None:
        share = place_shares(belief, A)
        reached = np.flatnonzero(share >= PLACE_BELIEF_SHARE - 1e-12)
        return A[reached[0]] if len(reached) else A[int(np.argmax(share))]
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


def _part_interval(P: dict[str, np.ndarray], k: int, j: int, x: float, y: float, ux: float,
                   uy: float) -> tuple[float, float] | None:
    """The interval of t on which (x, y) + t (ux, uy) lies on part j of object k's top face (world parts P,
    arrays (n, 2)), or None where the line misses it: slabs for a box, a quadratic for a cylinder."""
    c, s = P["c"][k, j], P["s"][k, j]
    dx, dy = x - P["cx"][k, j], y - P["cy"][k, j]
    qx, qy = dx * c + dy * s, -dx * s + dy * c              # the point and the direction in the part's frame
    vx, vy = ux * c + uy * s, -ux * s + uy * c
    hx, hy = P["hx"][k, j], P["hy"][k, j]
    if P["cyl"][k, j]:
        b, cc = qx * vx + qy * vy, qx * qx + qy * qy - hx * hx       # |q + t v|^2 = r^2, |v| = 1
        disc = b * b - cc
        if disc < 0:
            return None
        r = math.sqrt(disc)
        return -b - r, -b + r
    lo, hi = -math.inf, math.inf
    for q, v, h in ((qx, vx, hx), (qy, vy, hy)):
        if abs(v) < 1e-12:
            if abs(q) > h:
                return None
            continue
        a, b = (-h - q) / v, (h - q) / v
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    return (lo, hi) if lo <= hi else None


def _chord(P: dict[str, np.ndarray], k: int, x: float, y: float) -> tuple[float, float, float, float]:
    """(f, b, ux, uy): for a point (x, y) on object k's top face (world parts P, arrays (n, 2)), how far the
    face reaches from it towards the camera (f: to the object's front along the horizontal line from the
    camera's eye through the point) and away from it (b), across parts that meet along the line, and the
    line's unit vector."""
    ux, uy = x - EYE[0], y - EYE[1]
    norm = math.hypot(ux, uy)
    ux, uy = ux / norm, uy / norm
    spans = [iv for j in range(P["valid"].shape[1]) if P["valid"][k, j]
             and (iv := _part_interval(P, k, j, x, y, ux, uy)) is not None]
    lo, hi = 0.0, 0.0
    grown = True
    while grown:                                            # the union of the spans that reach t = 0
        grown = False
        for a, b in spans:
            if a <= hi + 1e-12 and b >= lo - 1e-12 and (a < lo or b > hi):
                lo, hi, grown = min(lo, a), max(hi, b), True
    return -lo, hi, ux, uy


def near_front(P: dict[str, np.ndarray], k: int, x: float, y: float, depth: float) -> bool:
    """Whether (x, y), a point on object k's top face (world parts P), lies at most ``depth`` behind k's
    front along the camera's line of sight through it (``_chord``)."""
    return _chord(P, k, x, y)[0] <= depth + 1e-9


def toward_front(P: dict[str, np.ndarray], k: int, x: float, y: float, depth: float) -> tuple[float, float]:
    """The point (x, y) on object k's top face moved along the camera's line of sight into the band from
    ``PICK_MARGIN`` to ``depth`` behind k's front: its place between the rims of the face's chord along
    that line (each ``PICK_MARGIN`` wide) scaled into the band, so a uniform point stays uniform along the
    line. A chord whose inner part fits the band is left as it is."""
    f, b, ux, uy = _chord(P, k, x, y)
    m = PICK_MARGIN
    inner, band = f + b - 2 * m, depth - m
    if inner <= band or band <= 0:
        return x, y
    f_new = m + band * min(max(f - m, 0.0), inner) / inner
    return x - (f - f_new) * ux, y - (f - f_new) * uy


def family_support(states: np.ndarray, weights: np.ndarray, s: np.ndarray, k: int, share: float,
                   rng: np.random.Generator) -> list[np.ndarray]:
    """For object k: one state of each shape family other than k's family in s that holds at least
    ``share`` of the weight of ``states`` (m, sdim) / ``weights`` (m,), drawn by weight among that
    family's states (``PICK_FAMILY_SHARE``)."""
    fams = np.rint(objects(states)[:, k, FAM]).astype(int)
    own = int(round(objects(s)[k, FAM]))
    out = []
    for f in np.unique(fams):
        if f == own:
            continue
        w = np.where(fams == f, weights, 0.0)
        total = w.sum()
        if total >= share and total > 0:
            out.append(states[int(rng.choice(len(w), p=w / total))])
    return out


def belief_share(belief: tuple[np.ndarray, np.ndarray], k: int, x: float, y: float) -> float:
    """The share of the weight of ``belief`` (states (m, sdim), weights (m,)) in which (x, y) lies on
    object k's top face, k present there (on a support, not held) and not covered from above."""
    states, weights = belief
    O = objects(states)
    on = point_on_top(world_parts(O[:, k:k + 1]), np.full((len(O), 1), x), np.full((len(O), 1), y))[:, 0]
    on &= (O[:, k, FALLEN] < 0.5) & (np.rint(global_fields(states)[:, 0]).astype(int) != k)
    idx = np.flatnonzero(on)
    share = float(weights[idx].sum())
    for i in idx:                                           # covered from above: rare (footprints do not overlap)
        if fast.covered(states[i], k, x, y):
            share -= float(weights[i])
    return share / float(weights.sum())


def sample_pick(s: np.ndarray, rng: np.random.Generator, choices: np.ndarray | None = None,
                support: Sequence[np.ndarray] | Callable[[int], Sequence[np.ndarray]] = (),
                belief: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """PICK at a uniform point of the top face of an object drawn uniformly from ``choices`` (default:
    every object present in s, the hidden target included), the point retried (at most ``PICK_TRIES``)
    until no other object covers it from above (and, with ``support`` states, until it lies uncovered
    on the same object's top face in each of them: ``PICK_SUPPORT``, or ``support(k)`` of the drawn
    object k when it is a function: ``PICK_FAMILY_SHARE``; when no point is, the uncovered
    point on it in the most of them, the first of equals; with ``PICK_FRONT``, each point first moved
    along the camera's line of sight to near k's front: ``toward_front``; with ``belief`` (states, weights)
    instead, until the point holds ``PICK_BELIEF_SHARE`` of its weight, else the one with the largest
    share: ``belief_share``). When every point is covered: the last one."""
    choices = present_objects(s) if choices is None else np.asarray(choices, dtype=int)
    if len(choices) == 0:
        return np.array([PICK, 0.5, 0.0, 0.0])
    k = int(choices[int(rng.integers(len(choices)))])
    if callable(support):
        support = support(k)
    P = world_parts(objects(s))
    best, best_count = None, -1
    for _ in range(PICK_TRIES):
        x, y = _top_point(P, k, rng)
        if PICK_FRONT > 0:
            x, y = toward_front(P, k, x, y, PICK_FRONT)
        if fast.covered(s, k, x, y):                       # covered: compiled (the same answers)
            continue
        if belief is not None:                             # PICK_BELIEF_SHARE: the share reached counts
            share = belief_share(belief, k, x, y)
            if share > best_count:
                best, best_count = (x, y), share
            if share >= PICK_BELIEF_SHARE - 1e-12:
                break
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
            if PLACE_BELIEF_SHARE is not None:
                return sample_feasible_place(s, rng, belief=self.belief_arrays(node, rng))
            return sample_feasible_place(s, rng)
        if PICK_BELIEF_SHARE is not None:
            return sample_pick(s, rng, belief=self.belief_arrays(node, rng))
        support = [self.particle(node, rng) for _ in range(PICK_SUPPORT)]
        if PICK_FAMILY_SHARE is None:
            return sample_pick(s, rng, support=support)
        states, weights = self.belief_arrays(node, rng)
        return sample_pick(s, rng, support=lambda k: support + family_support(states, weights, s, k,
                                                                               PICK_FAMILY_SHARE, rng))

    def belief_arrays(self, node: Any, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(states (m, sdim), weights (m,)) of node h's belief, as ``particle`` draws from it (a root
        belief without particles and weights, only ``sample_many``: ``BELIEF_DRAWS`` equal-weight draws)."""
        if node.states:
            return node.belief_weights()
        belief = getattr(node.tree, "belief", None)
        if belief is not None:
            if hasattr(belief, "particles") and hasattr(belief, "weights"):
                return np.asarray(belief.particles, dtype=float), np.asarray(belief.weights, dtype=float)
            drawn = np.asarray(belief.sample_many(BELIEF_DRAWS, rng), dtype=float)
            return drawn, np.full(len(drawn), 1.0 / len(drawn))
        if "proposal" not in node.cache:
            node.cache["proposal"] = node.tree.model.observation_proposal(node.o, self.k, rng)
        P = np.asarray(node.cache["proposal"], dtype=float)
        return P, np.full(len(P), 1.0 / len(P))

    def value(self, node: Any, state: np.ndarray, rng: np.random.Generator) -> Rollout:
        return node.tree.model.rollout(state, node.steps_left, rng, node.tree.recording)
