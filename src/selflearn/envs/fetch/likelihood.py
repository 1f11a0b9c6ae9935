"""The observation of object fetching and its likelihood Z(o | s') (docs/fetching.md).

Observation (float vector of ``obs_dim = 2 * IMAGE**2 + 1``)
    ``[depth (IMAGE*IMAGE, row-major, row 0 at the top, metres along each ray, MAX_DEPTH where nothing
    is hit), segmentation (IMAGE*IMAGE: 0 = static scene, k + 1 = object k, so 1 is the target),
    grasp flag (1 = holding)]``. Depth carries N(0, ``DEPTH_NOISE``) noise (:mod:`.camera`).

Likelihood (reference: Hausdorff distance of object point clouds, sigma 8.5 mm, times the grasp-flag
match), with a floor: Z(o | s') = (1 - eps) * [flag(o) == flag(s')] * exp(-H^2 / (2 sigma^2)) + eps,
eps = ``LIK_FLOOR`` (a uniform outlier component: weights never all vanish). H is the largest, over
objects, of the symmetric Hausdorff distance between the object's points seen in o and the object in s'
(``distances``: observed points to the solid's exact surface one way, up to ``RENDER_POINTS`` rendered
points to the observed cloud the other way; ``H_MISS`` = 5 cm when an object is seen in one image only).
The rank selection of rendered pixels (``_ranked_pixels``) is a numba kernel (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from selflearn.core.errors import UserError
from selflearn.envs.fetch.camera import EYE, IMAGE, ray_directions, render
from selflearn.envs.fetch.geometry import solid_sdf, world_parts
from selflearn.envs.fetch.scene import P3, X, Y, base_z, distinct_rows, global_fields, n_objects_of, objects

SIGMA_H = 0.0085
H_MISS = 0.05
LIK_FLOOR = 1e-12
CLOUD_POINTS = 512
RENDER_POINTS = 32


def split_observation(o: np.ndarray, size: int = IMAGE) -> tuple[np.ndarray, np.ndarray, float]:
    """(depth (R,), segmentation (R,), grasp flag) of one observation; a wrong length is one UserError."""
    o = np.asarray(o, dtype=float)
    r = size * size
    if o.ndim != 1 or o.shape[0] != 2 * r + 1:
        raise UserError(f"a fetch observation is a flat vector of 2 * {size}*{size} + 1 = {2 * r + 1} floats "
                        f"(depth, segmentation, grasp flag); got shape {tuple(o.shape)}")
    return o[:r], o[r:2 * r], float(o[2 * r])


def points(depth: np.ndarray, size: int = IMAGE) -> np.ndarray:
    """World points (R, 3) of a depth image."""
    return EYE + depth[:, None] * ray_directions(size)


def thin(p: np.ndarray, k: int) -> np.ndarray:
    """At most k rows of p, at evenly spaced ranks."""
    if len(p) <= k:
        return p
    return p[np.linspace(0, len(p) - 1, k).round().astype(int)]


def object_clouds(o: np.ndarray, n: int, size: int = IMAGE) -> list[np.ndarray | None]:
    """Per object, its observed points (thinned to ``CLOUD_POINTS``), or None when it is not seen."""
    depth, seg, _ = split_observation(o, size)
    pts = points(depth, size)
    return [thin(pts[seg == k + 1], CLOUD_POINTS) if (seg == k + 1).any() else None for k in range(n)]


@njit(cache=True)
def _ranked_pixels(seg, q, cnt, idx):  # pragma: no cover  (compiled)
    """Per state b and object k: cnt[b, k] = the number of k's pixels (label k + 1) in seg (B, R), and
    idx[b, k, m] = the pixel of k at rank floor(q_m (cnt - 1)) in raster order (R - 1 if k is not seen)."""
    R = seg.shape[1]
    for b in range(seg.shape[0]):
        cnt[b, :] = 0
        for r in range(R):
            k = int(seg[b, r]) - 1
            if k >= 0:
                cnt[b, k] += 1
        for k in range(cnt.shape[1]):
            idx[b, k, :] = R - 1
        seen = np.zeros(cnt.shape[1], dtype=np.int64)
        nxt = np.zeros(cnt.shape[1], dtype=np.int64)
        for r in range(R):
            k = int(seg[b, r]) - 1
            if k < 0:
                continue
            seen[k] += 1
            while nxt[k] < q.shape[0] and int(math.floor(q[nxt[k]] * (cnt[b, k] - 1))) + 1 == seen[k]:
                idx[b, k, nxt[k]] = r
                nxt[k] += 1


def distances(clouds: list[np.ndarray | None], SP: np.ndarray, depth: np.ndarray, seg: np.ndarray,
              size: int = IMAGE) -> np.ndarray:
    """H (B,) between an observation's object clouds and states SP (B, D) rendered as (depth, seg).

    Per object k, the symmetric Hausdorff distance max(h(o -> s'), h(s' -> o)):
    h(o -> s') = the largest distance of an observed point of k to the surface of k's solid in s'
    (exact, from the solid's signed distance: the limit of a dense rendering of s'); h(s' -> o) = the
    largest distance of up to ``RENDER_POINTS`` rendered points of k (even ranks) to the observed
    cloud. An object seen in only one of the two images counts ``H_MISS``. H = the max over objects.
    """
    SP = np.atleast_2d(SP)
    rep = distinct_rows(SP)
    if rep is not None:                                   # each distinct state once
        return distances(clouds, SP[rep[0]], depth[rep[0]], seg[rep[0]], size)[rep[1]]
    O = objects(SP)
    B, n = O.shape[:2]
    P = world_parts(O)
    zb = base_z(O[..., X], O[..., Y])
    dirs = ray_directions(size)
    H = np.zeros(B)
    # the rendered pixels of every object at evenly spaced ranks (raster order), and their counts
    counts, ranked = np.zeros((B, n), dtype=np.int64), np.zeros((B, n, RENDER_POINTS), dtype=np.intp)
    _ranked_pixels(np.ascontiguousarray(seg, dtype=float), np.linspace(0.0, 1.0, RENDER_POINTS), counts, ranked)
    for k in range(n):
        seen = counts[:, k] > 0
        a = clouds[k]
        if a is None:
            H = np.where(seen, np.maximum(H, H_MISS), H)
            continue
        # h(o -> s') depends on object k alone: once per distinct pose and shape of k
        rep = distinct_rows(O[:, k])
        u = slice(None) if rep is None else rep[0]
        Pk = {key: v[u, k] for key, v in P.items()}
        h1 = np.abs(solid_sdf(Pk, zb[u, k], O[u, k, P3], a)).max(1)
        h1 = h1 if rep is None else h1[rep[1]]
        idx = ranked[:, k]
        r = EYE + np.take_along_axis(depth, idx, 1)[..., None] * dirs[idx]      # (B, RENDER_POINTS, 3)
        # nearest observed point of each rendered one: a k-d tree of the cloud (exact; no BLAS product,
        # whose threads stall on a shared machine)
        r = r.reshape(B, -1)
        rep = distinct_rows(r)                            # states that show k the same way
        ru = r if rep is None else r[rep[0]]
        h2 = cKDTree(a).query(ru.reshape(-1, 3), workers=1)[0].reshape(len(ru), -1).max(1)
        h2 = h2 if rep is None else h2[rep[1]]
        H = np.maximum(H, np.where(seen, np.maximum(h1, h2), H_MISS))
    return H


def log_likelihood(o: np.ndarray, SP: np.ndarray, size: int = IMAGE, rendered=None, clouds=None) -> np.ndarray:
    """log Z(o | s') for states (B, D): floored Hausdorff-Gaussian times the grasp-flag match."""
    SP = np.atleast_2d(SP)
    n = n_objects_of(SP.shape[1])
    if clouds is None:
        clouds = object_clouds(o, n, size)
    depth, seg = rendered if rendered is not None else render(SP, size)
    H = distances(clouds, SP, depth, seg, size)
    match = (global_fields(SP)[:, 0] >= 0) == (float(o[-1]) > 0.5)
    z = (1 - LIK_FLOOR) * match * np.exp(-0.5 * (H / SIGMA_H) ** 2) + LIK_FLOOR
    return np.log(z)
