"""Beliefs from the image: the observation proposal of object fetching (docs/fetching.md).

``observation_proposal(o, n, rng, shapes_fn, n_objects, image)`` gives n states that could have
produced the observation o, from the prior over shapes and o only (never the true state): the particle
filter draws from it to recover from deprivation (``FetchModel.observation_proposal``). Visible objects
are fitted to their observed points, one independent fit per particle; unseen ones are placed where
the image allows them, each particle's on its own draw.
"""

from __future__ import annotations

import math

import numpy as np

from selflearn.envs.fetch.camera import EYE, FOV_DEG, IMAGE, camera_grid, covers_nearer, ray_directions
from selflearn.envs.fetch.geometry import bounding_radius, objects_meet, solid_sdf, world_parts
from selflearn.envs.fetch.likelihood import points, split_observation, thin
from selflearn.envs.fetch.scene import (FALLEN, FAM, FIELDS_PER_OBJECT, P1, P2, P3, P4, PLACE_SHELF, TARGET_REGION,
                                        YAW_HALF, X, Y, YAW, base_z, distinct_rows, global_fields, objects, state_dim,
                                        uniform_in)

FIT_SIGMA = 0.006          # fit residual scale of the pose proposal (metres)
FIT_CANDIDATES = 16        # candidates per fit and round
FIT_POINTS = 32            # observed points of the object a fit is scored on (evenly spaced ranks)


def observation_proposal(o: np.ndarray, n: int, rng: np.random.Generator, shapes_fn, n_objects: int,
                         image: int = IMAGE) -> np.ndarray:
    """n states that could have produced o (a checked observation of ``image`` x ``image`` pixels), from the
    prior ``shapes_fn(rng, m, only=None)`` over the ``n_objects`` objects' shapes and o only (never the true state).

    Visible objects: candidates (shape from the prior, yaw uniform, centre behind a random observed
    point of the object along the view ray) are weighted by how well the observed points lie on
    their surface and in free space in front of it, exp(-r^2 / 2 (6 mm)^2); each particle takes one
    candidate by weight. Unseen objects: held (when the grasp flag says so) or hidden: poses drawn
    from the prior region and kept only if the image allows it (every pixel the object would cover
    is at least as far as the observed depth there) and it does not overlap the fitted objects.
    """
    depth, seg, flag = split_observation(o, image)
    S = np.zeros((n, state_dim(n_objects)))
    O, G = objects(S), global_fields(S)
    O[:, :, FAM:P4 + 1] = shapes_fn(rng, n)
    G[:, 0] = -1
    visible = [k for k in range(n_objects) if (seg == k + 1).any()]
    unseen = [k for k in range(n_objects) if k not in visible]
    held = np.full(n, -1)
    if flag > 0.5:
        pool = unseen if unseen else list(range(n_objects))
        held = np.asarray(pool)[rng.integers(len(pool), size=n)]
        G[:, 0] = held
    for k in visible:
        O[:, k] = fit_object(o, k, n, rng, shapes_fn, image)
    for k in unseen:
        free = held != k
        if free.any():
            _place_hidden(S, k, free, depth, rng, shapes_fn, n_objects, image)
    return S


def fit_object(o: np.ndarray, k: int, n: int, rng: np.random.Generator, shapes_fn, image: int = IMAGE) -> np.ndarray:
    """n independent fits (n, FIELDS_PER_OBJECT) of object k, which o shows, to its observed points (one
    fit per row: ``_fit_visible``), from the image and the shape prior only."""
    depth, seg, _ = split_observation(o, image)
    mask = seg == k + 1
    img_seg = seg.reshape(image, image)
    img_depth = depth.reshape(image, image)
    here = img_seg == k + 1
    nearest = np.where(here, img_depth, np.inf).min(0)             # per column, the object's depth
    other = (img_seg > 0) & ~here
    front = np.where(other, img_depth, np.inf).min(0)
    cols = here.any(0) | (front < nearest.min() + 0.05)            # columns that allow object k
    O = np.zeros((n, k + 1, FIELDS_PER_OBJECT))
    p, d = thin(points(depth, image)[mask], FIT_POINTS), thin(ray_directions(image)[mask], FIT_POINTS)
    _fit_visible(O, k, p, d, cols, rng, shapes_fn, image)
    return O[:, k]


def _fit_visible(O: np.ndarray, k: int, p: np.ndarray, d: np.ndarray, cols: np.ndarray, rng: np.random.Generator,
                 shapes_fn, image: int) -> None:
    """Per particle, a pose (and shape) of object k whose surface holds the observed points p (rays d)
    and whose silhouette stays within the image columns ``cols`` that allow it (see ``_select``).
    One independent fit per particle (its own candidates), refined three times by jittering."""
    n, M = len(O), FIT_CANDIDATES
    shapes = shapes_fn(rng, 4 * n * M, k).reshape(4, n * M, -1)     # from the prior, all rounds at once
    C = np.zeros((n * M, FIELDS_PER_OBJECT))
    C[:, FAM:P4 + 1] = shapes[0]
    j = rng.integers(len(p), size=n * M)
    view = d[j, :2] / np.linalg.norm(d[j, :2], axis=1, keepdims=True)
    reach = np.maximum(C[:, P1], C[:, P2])
    back = rng.uniform(0.0, 1.0, n * M) * reach
    C[:, X] = p[j, 0] + view[:, 0] * back
    C[:, Y] = p[j, 1] + view[:, 1] * back
    C[:, YAW] = rng.uniform(-math.pi, math.pi, n * M)
    best = _select(C, p, d, cols, n, M, rng, image)
    for fresh, scale in zip(shapes[1:], (1.0, 0.4, 0.15)):   # refine: jitter around each chain's choice
        C = np.repeat(best, M, axis=0)
        jit = np.arange(n * M) % M != 0                # keep the unjittered one
        C[jit, X] += 0.02 * scale * rng.standard_normal(jit.sum())
        C[jit, Y] += 0.02 * scale * rng.standard_normal(jit.sum())
        C[jit, YAW] += 0.3 * scale * rng.standard_normal(jit.sum())
        mix = jit & (rng.random(n * M) < 0.3 * scale)  # some fresh shapes (for unknown classes)
        C[mix, FAM:P4 + 1] = fresh[mix]
        best = _select(C, p, d, cols, n, M, rng, image)
    O[:, k, :FALLEN] = best[:, :FALLEN]
    O[:, k, FALLEN] = 0.0


def _select(C: np.ndarray, p: np.ndarray, d: np.ndarray, cols: np.ndarray, n: int, M: int,
            rng: np.random.Generator, image: int) -> np.ndarray:
    """One candidate per chain, drawn by exp(-r^2 / 2 FIT_SIGMA^2) with r^2 the largest (the likelihood's
    Hausdorff distance takes the worst point too), over the observed points, of the squared
    distance of the observed points to the candidate's surface, squared depth by which the ray just
    in front of the point is inside the candidate; plus (pixel spacing)^2 per image column the
    candidate's silhouette covers although that column shows neither the object nor anything nearer."""
    P = world_parts(C[:, None, :])
    P = {key: v[:, 0] for key, v in P.items()}
    z0 = base_z(C[:, X], C[:, Y])
    both = solid_sdf(P, z0, C[:, P3], np.concatenate([p, p - 0.015 * d]))
    on, front = both[:, :len(p)], both[:, len(p):]                    # points on the surface; the ray
                                                                       # just before each hit is free
    r2 = np.max(on ** 2 + np.minimum(front, 0.0) ** 2, axis=1)              # the worst point, as H
    # silhouette columns: slopes (y - eye_y) / (x - eye_x) of the footprint's extreme points
    yy, _, _ = camera_grid(image)
    dx = np.maximum(P["cx"] - EYE[0], 1e-3)
    rad = np.sqrt(P["hx"] ** 2 + P["hy"] ** 2)
    rad = np.where(P["cyl"], P["hx"], rad)
    lo = np.where(P["valid"], (P["cy"] - rad - EYE[1]) / dx, np.inf).min(1)
    hi = np.where(P["valid"], (P["cy"] + rad - EYE[1]) / dx, -np.inf).max(1)
    covered = (yy[None, :] >= lo[:, None]) & (yy[None, :] <= hi[:, None])
    bad = (covered & ~cols[None, :]).sum(1)
    spacing = 2 * math.tan(math.radians(FOV_DEG) / 2) / image * np.maximum(P["cx"][:, 0] - EYE[0], 0.1)
    r2 = r2 + (bad * spacing) ** 2
    logw = (-0.5 * r2 / FIT_SIGMA ** 2).reshape(n, M)
    w = np.exp(logw - logw.max(1, keepdims=True))
    cum = np.cumsum(w, 1)
    pick = np.minimum((cum < rng.random((n, 1)) * cum[:, -1:]).sum(1), M - 1)
    return C.reshape(n, M, FIELDS_PER_OBJECT)[np.arange(n), pick]


def _place_hidden(S: np.ndarray, k: int, rows: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                  shapes_fn, n_objects: int, image: int, rounds: int = 4, candidates: int = 128) -> None:
    """Unseen object k of the particles ``rows``: each round draws ``candidates`` poses from the prior
    region (the target's, or the shelf's placement region for a moved object) with shapes from the
    prior, keeps those that, rendered alone, cover no pixel nearer than the observed depth there
    (1 cm slack), and gives each particle one of them that overlaps none of its other objects; the
    last round gives the rest a draw regardless (the filter weighs it)."""
    O = objects(S)
    todo = np.flatnonzero(rows)
    region = TARGET_REGION if k == 0 else PLACE_SHELF
    others = [i for i in range(n_objects) if i != k]
    for attempt in range(rounds):
        if len(todo) == 0:
            return
        m = len(todo)
        cand = np.zeros((candidates, FIELDS_PER_OBJECT))
        cand[:, FAM:P4 + 1] = shapes_fn(rng, candidates, k)
        cand[:, X], cand[:, Y] = uniform_in(rng, region, candidates)
        cand[:, YAW] = rng.uniform(-YAW_HALF, YAW_HALF, candidates)
        alone = np.zeros((candidates, state_dim(1)))                              # the object by itself
        alone[:, :FIELDS_PER_OBJECT] = cand
        global_fields(alone)[:, 0] = -1
        hidden = ~covers_nearer(alone, depth - 0.01, image)
        last = attempt == rounds - 1
        if not hidden.any() and not last:
            continue
        pool = cand[hidden] if hidden.any() else cand
        clear = np.ones((m, len(pool)), dtype=bool)
        rc = bounding_radius(pool)
        for i in others:
            shown = (O[todo, i, FALLEN] < 0.5) & (global_fields(S)[todo, 0] != i)
            rep = distinct_rows(O[todo, i])               # particles share the fitted poses: test each once
            Oi = O[todo, i] if rep is None else O[todo[rep[0]], i]
            dist = np.hypot(Oi[:, None, X] - pool[None, :, X], Oi[:, None, Y] - pool[None, :, Y])
            near = dist < bounding_radius(Oi)[:, None] + rc[None, :]
            meets = np.zeros(near.shape, dtype=bool)
            if near.any():                                                      # exact test on close pairs only
                a, b = np.nonzero(near)
                Pa = {key: v[:, 0] for key, v in world_parts(Oi[a][:, None, :]).items()}
                Pb = {key: v[:, 0] for key, v in world_parts(pool[b][:, None, :]).items()}
                meets[a, b] = objects_meet(Pa, Pb)
            clear &= ~((meets if rep is None else meets[rep[1]]) & shown[:, None])
        if last:
            clear[:, 0] |= ~clear.any(1)
        got = clear.any(1)
        score = np.where(clear, rng.random(clear.shape), -1.0)
        choice = score.argmax(1)
        O[todo[got], k] = pool[choice[got]]
        todo = todo[~got]
