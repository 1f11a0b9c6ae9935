"""The fixed camera of object fetching and the planner's ray caster (docs/fetching.md).

The camera's eye is at (0.2, 0, 0.67) looking along +x with an 87 degree field of view, ``IMAGE`` x
``IMAGE`` rays (32 x 32 by default: the reference renders 64 x 64, which quadruples the ray-casting
cost; the likelihood is defined for either). ``render`` gives depth (metres along each ray,
``MAX_DEPTH`` where nothing is hit; row-major, row 0 at the top, column 0 on the +y side) and
segmentation (0 = static scene, k + 1 = object k) of a batch of states; ``covers_nearer`` is the same
caster's early-exit test. The innermost loop (``_cast``) is a numba kernel (``cache=True``).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from selflearn.envs.fetch.geometry import world_parts
from selflearn.envs.fetch.scene import (BACK_THICK, BACK_TOP, FALLEN, GOAL_C, GOAL_HALF, GOAL_TOP, P3, SHELF_TOP,
                                        SHELF_X0, SHELF_X1, SHELF_Y, X, Y, base_z, distinct_rows, global_fields,
                                        objects)

EYE = np.array([0.2, 0.0, 0.67])
FOV_DEG = 87.0
IMAGE = 32
MAX_DEPTH = 3.0
DEPTH_NOISE = 1e-4   # metres, the reference's (SPEC B.10)


# ---- rays ----------------------------------------------------------------------------------------
@lru_cache(maxsize=4)
def ray_directions(size: int = IMAGE) -> np.ndarray:
    """(size*size, 3) unit ray directions, row-major, row 0 at the top, column 0 at +y (left)."""
    t = math.tan(math.radians(FOV_DEG) / 2)
    u = (2 * (np.arange(size) + 0.5) / size - 1) * t
    yy = np.broadcast_to(-u[None, :], (size, size))          # columns: left (+y) to right (-y)
    zz = np.broadcast_to(-u[:, None], (size, size))          # rows: top to bottom
    d = np.stack([np.ones((size, size)), yy, zz], -1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance along rays (o + t d) to axis-aligned boxes [lo, hi] (broadcast), inf on a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
        t1, t2 = (lo - o) * inv, (hi - o) * inv
    tn = np.minimum(t1, t2).max(-1)
    tf = np.maximum(t1, t2).min(-1)
    hit = (tn <= tf) & (tf > 0)
    return np.where(hit, np.maximum(tn, 0.0), np.inf)


@lru_cache(maxsize=4)
def static_depth(size: int = IMAGE) -> np.ndarray:
    """Depth of the static scene (shelf, back plate, goal platform, floor) for every ray."""
    d = ray_directions(size)
    boxes = np.array([[[SHELF_X0, -SHELF_Y, 0.0], [SHELF_X1, SHELF_Y, SHELF_TOP]],
                      [[SHELF_X1, -SHELF_Y, 0.0], [SHELF_X1 + BACK_THICK, SHELF_Y, BACK_TOP]],
                      [[GOAL_C[0] - GOAL_HALF, GOAL_C[1] - GOAL_HALF, 0.0],
                       [GOAL_C[0] + GOAL_HALF, GOAL_C[1] + GOAL_HALF, GOAL_TOP]]])
    t = _ray_box(EYE[None, None, :], d[:, None, :], boxes[None, :, 0], boxes[None, :, 1]).min(1)
    with np.errstate(divide="ignore"):
        tf = np.where(d[:, 2] < 0, -EYE[2] / d[:, 2], np.inf)
    return np.minimum(np.minimum(t, tf), MAX_DEPTH)


@lru_cache(maxsize=4)
def camera_grid(size: int = IMAGE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(column slopes yy (size,), row slopes zz (size,), ray lengths |(1, yy, zz)| (size, size))."""
    t = math.tan(math.radians(FOV_DEG) / 2)
    u = (2 * (np.arange(size) + 0.5) / size - 1) * t
    yy, zz = -u, -u
    norm = np.sqrt(1.0 + yy[None, :] ** 2 + zz[:, None] ** 2)
    return yy, zz, norm


# ---- the ray caster ------------------------------------------------------------------------------
def _prisms(S: np.ndarray) -> tuple[tuple[np.ndarray, ...], int]:
    """The vertical prisms of states (B, D) as contiguous (B, parts) arrays for ``_cast``: centre x, y,
    yaw cos, sin, half extents hx, hy (radius for a cylinder), is-cylinder, shown (valid, on a support,
    not held), bottom and top z; and the parts per object (2 when some object is an L-shape, else 1)."""
    O, G = objects(S), global_fields(S)
    B, n = O.shape[:2]
    P = world_parts(O)
    held = G[:, 0].astype(int)
    shown = (O[..., FALLEN] < 0.5) & (np.arange(n)[None, :] != held[:, None])
    npart = 2 if P["valid"][..., 1].any() else 1                          # no L-shape: one part per object
    flat = lambda v: np.ascontiguousarray(v[..., :npart].reshape(B, npart * n))  # noqa: E731
    zb = np.repeat(base_z(O[..., X], O[..., Y]), npart, axis=1)
    z1 = zb + 2 * np.repeat(O[..., P3], npart, axis=1)
    valid = P["valid"][..., :npart] & shown[..., None]
    return (flat(P["cx"]), flat(P["cy"]), flat(P["c"]), flat(P["s"]), flat(P["hx"]), flat(P["hy"]), flat(P["cyl"]),
            flat(valid), np.ascontiguousarray(zb), np.ascontiguousarray(z1)), npart


@njit(cache=True)
def _cast(cx, cy, c, s, hx, hy, cyl, valid, zb, z1, yy, izz, norm, eye, limit, tmin, part):  # pragma: no cover
    """The ray caster's loop over states b, parts p, columns j and rows i (compiled).

    The ray through pixel (i, j) is eye + tau (1, yy_j, zz_i). In the part's frame its horizontal path
    depends on the column only: the footprint's entry and exit [hn, hf] per column (slab method for a
    box, the quadratic for a cylinder); the z range gives [vn, vf] per row; the pixel's hit interval is
    [max(hn, vn), min(hf, vf)], a hit when non-empty and in front of the eye, at distance
    max(near, 0) * |(1, yy_j, zz_i)| along the ray. A hit nearer than ``tmin`` so far (the static scene's
    depth to begin with) becomes the pixel's nearest (the first part wins ties), ``part`` its index.
    With ``limit`` (rows, cols) non-empty the kernel only tells, per state, whether some hit is nearer
    than the limit (tmin[b, 0, 0] = 0 then)."""
    check = limit.shape[0] > 0
    vn, vf = np.empty(izz.shape[0]), np.empty(izz.shape[0])
    for b in range(cx.shape[0]):
        found = False
        for p in range(cx.shape[1]):
            if found or not valid[b, p]:
                continue
            for i in range(izz.shape[0]):                                     # the z range per row
                t1, t2 = (zb[b, p] - eye[2]) * izz[i], (z1[b, p] - eye[2]) * izz[i]
                vn[i], vf[i] = min(t1, t2), max(t1, t2)
            ox, oy = eye[0] - cx[b, p], eye[1] - cy[b, p]
            cp, sp, ax, ay = c[b, p], s[b, p], hx[b, p], hy[b, p]
            lox, loy = ox * cp + oy * sp, oy * cp - ox * sp                  # the eye in the part's frame
            for j in range(yy.shape[0]):
                ldx, ldy = cp + yy[j] * sp, yy[j] * cp - sp                   # the column's direction
                if cyl[b, p]:
                    qa = ldx * ldx + ldy * ldy
                    qb = lox * ldx + loy * ldy
                    disc = qb * qb - qa * (lox * lox + loy * loy - ax * ax)
                    sq = math.sqrt(max(disc, 0.0))
                    h0 = (-qb - sq) / qa if disc >= 0 else np.inf
                    h1 = (-qb + sq) / qa
                else:
                    ix = 1.0 / (1e-12 if abs(ldx) < 1e-12 else ldx)
                    iy = 1.0 / (1e-12 if abs(ldy) < 1e-12 else ldy)
                    tx1, tx2 = (-ax - lox) * ix, (ax - lox) * ix
                    ty1, ty2 = (-ay - loy) * iy, (ay - loy) * iy
                    h0 = max(min(tx1, tx2), min(ty1, ty2))
                    h1 = min(max(tx1, tx2), max(ty1, ty2))
                if not (h0 <= h1 and h1 > 0):                                 # the column misses the footprint
                    continue
                for i in range(izz.shape[0]):
                    near, far = max(h0, vn[i]), min(h1, vf[i])
                    if near <= far and far > 0:
                        t = max(near, 0.0) * norm[i, j]
                        if check:
                            if t < limit[i, j]:
                                found = True
                                tmin[b, 0, 0] = 0.0
                                break
                        elif t < tmin[b, i, j]:
                            tmin[b, i, j] = t
                            part[b, i, j] = p
                if found:
                    break


def _cast_states(S: np.ndarray, size: int, limit: np.ndarray | None):
    """``_cast`` on states (B, D): (depth (B, size, size), the part seen there or -parts per object for
    the static scene, parts per object), or with ``limit`` (size, size) a (B,) flag: some object nearer
    than the limit somewhere."""
    yy, zz, norm = camera_grid(size)
    prisms, npart = _prisms(S)
    B = len(S)
    if limit is None:
        depth = np.repeat(static_depth(size)[None], B, axis=0).reshape(B, size, size)
        part = np.full((B, size, size), -npart, dtype=np.intp)
        _cast(*prisms, yy, 1.0 / zz, norm, EYE, np.empty((0, 0)), depth, part)
        return depth, part, npart
    flag = np.ones((B, 1, 1))
    _cast(*prisms, yy, 1.0 / zz, norm, EYE, np.ascontiguousarray(limit, dtype=float), flag, np.zeros((B, 1, 1), dtype=np.intp))
    return flag[:, 0, 0] == 0.0


def render(S: np.ndarray, size: int = IMAGE) -> tuple[np.ndarray, np.ndarray]:
    """Depth (B, size*size) and segmentation (B, size*size) of states (B, D) from the fixed camera.

    Every object part on a support (not fallen, not held) is a vertical prism (box or cylinder) from the
    support's height up to 2 hz. The ray through pixel (row i, column j) is eye + tau (1, yy_j, zz_i):
    its horizontal path depends on the column only, so each part's footprint is intersected once per
    column (slab method for boxes, a quadratic for cylinders) and its z range once per row; a pixel's
    hit interval is the intersection of the two (``_cast``, a compiled loop that skips the columns a
    part misses). States that repeat (a resampled belief) are rendered once.
    """
    S = np.atleast_2d(np.asarray(S, dtype=float))
    rep = distinct_rows(S)
    if rep is not None:                                   # render each distinct state once
        depth, seg = render(S[rep[0]], size)
        return depth[rep[1]], seg[rep[1]]
    B = len(S)
    depth, part, npart = _cast_states(S, size, None)
    seg = (part // npart + 1).astype(float)               # 0 for the static scene
    return depth.reshape(B, -1), seg.reshape(B, -1)


def covers_nearer(S: np.ndarray, limit: np.ndarray, size: int = IMAGE) -> np.ndarray:
    """(B,) whether some object of each state (B, D) would show at some pixel nearer than ``limit``
    (size*size,) there: ``render`` shows an object at a pixel when it is nearer than the static scene,
    so this is ``((seg > 0) & (depth < limit)).any(1)`` without building the images."""
    S = np.atleast_2d(np.asarray(S, dtype=float))
    lim = np.minimum(np.asarray(limit, dtype=float).reshape(size, size), static_depth(size).reshape(size, size))
    return _cast_states(S, size, lim)
