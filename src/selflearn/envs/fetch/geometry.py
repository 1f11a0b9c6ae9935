"""Shapes and footprints of the fetching objects: parts, overlap tests, signed distances (docs/fetching.md).

Every object is at most two parts, each a box or a vertical cylinder (an L-shape is two boxes), in the
object frame whose origin is the centre of mass (``local_parts``), placed in the world plane by the
object's pose (``world_parts``). Footprint tests are separating-axis tests on support functions,
vectorised over particles (``parts_meet``, ``objects_meet``, ``point_on_top``); ``solid_sdf`` is the
signed distance of points to the solids (the vertical prisms over the footprints), one compiled
kernel (numba, ``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from selflearn.envs.fetch.scene import CYLINDER, FALLEN, FAM, FIELDS_PER_OBJECT, LSHAPE, P1, P2, P4, X, Y, YAW

# ---- parts ---------------------------------------------------------------------------------------
_PARTS_CACHE: dict[bytes, np.ndarray] = {}


def local_parts(O: np.ndarray) -> np.ndarray:
    """``_local_parts`` memoised on the shape fields of small batches (shapes do not change in an episode)."""
    if O.size > 64 * FIELDS_PER_OBJECT:
        return _local_parts(O)
    key = O[..., FAM:FALLEN].tobytes() + bytes(str(O.shape), "ascii")
    out = _PARTS_CACHE.get(key)
    if out is None:
        if len(_PARTS_CACHE) > 20000:
            _PARTS_CACHE.clear()
        out = _PARTS_CACHE[key] = _local_parts(O)
    return out


def _local_parts(O: np.ndarray) -> np.ndarray:
    """Parts of objects (..., n, FIELDS_PER_OBJECT) in the object frame: (..., n, 2, 6) = cx, cy, hx, hy, is_cyl, valid.

    Box: one part (hx, hy). Cylinder: one part of radius r (hx = hy = r, is_cyl). L-shape with arm
    lengths Lx, Ly and thickness w: arm A = [0, Lx] x [0, w], arm B = [0, w] x [w, Ly], shifted so the
    object frame's origin is the centre of mass.
    """
    fam = O[..., FAM]
    p1, p2, p4 = O[..., P1], O[..., P2], O[..., P4]
    out = np.zeros(O.shape[:-1] + (2, 6))
    is_l = fam == LSHAPE
    w = np.where(is_l, p4, 0.0)
    # arm A and B of an L (areas for the centre of mass)
    ax, ay, ahx, ahy = p1 / 2, w / 2, p1 / 2, w / 2
    bx, by, bhx, bhy = w / 2, (w + p2) / 2, w / 2, np.maximum(p2 - w, 0.0) / 2
    area_a, area_b = 4 * ahx * ahy, 4 * bhx * bhy
    tot = np.maximum(area_a + area_b, 1e-12)
    comx, comy = (ax * area_a + bx * area_b) / tot, (ay * area_a + by * area_b) / tot
    cyl = fam == CYLINDER
    out[..., 0, 0] = np.where(is_l, ax - comx, 0.0)
    out[..., 0, 1] = np.where(is_l, ay - comy, 0.0)
    out[..., 0, 2] = np.where(is_l, ahx, p1)
    out[..., 0, 3] = np.where(is_l, ahy, np.where(cyl, p1, p2))
    out[..., 0, 4] = cyl
    out[..., 0, 5] = 1.0
    out[..., 1, 0] = np.where(is_l, bx - comx, 0.0)
    out[..., 1, 1] = np.where(is_l, by - comy, 0.0)
    out[..., 1, 2] = np.where(is_l, bhx, 0.0)
    out[..., 1, 3] = np.where(is_l, bhy, 0.0)
    out[..., 1, 5] = is_l
    return out


def world_parts(O: np.ndarray, x=None, y=None, yaw=None) -> dict[str, np.ndarray]:
    """Parts in the world plane: arrays (..., n, 2) cx, cy, c, s (yaw cos/sin), hx, hy, cyl, valid."""
    L = local_parts(O)
    x = O[..., X] if x is None else x
    y = O[..., Y] if y is None else y
    yaw = O[..., YAW] if yaw is None else yaw
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    lx, ly = L[..., 0], L[..., 1]
    cc, ss = np.empty(lx.shape), np.empty(lx.shape)     # c, s spread over the parts (a fill: cheaper than
    cc[...], ss[...] = c, s                              # np.broadcast_to's view on small arrays)
    return {"cx": x[..., None] + c * lx - s * ly, "cy": y[..., None] + s * lx + c * ly, "c": cc, "s": ss,
            "hx": L[..., 2], "hy": L[..., 3], "cyl": L[..., 4] > 0.5, "valid": L[..., 5] > 0.5}


# ---- footprint tests -----------------------------------------------------------------------------
def half_width(P: dict[str, np.ndarray], nx: np.ndarray, ny: np.ndarray) -> np.ndarray:
    """Half-width of parts along unit axes (nx, ny) (trailing axis of axes), the support function of each
    footprint about its centre: box hx |n.ex| + hy |n.ey|, cylinder r."""
    c, s, hx, hy = P["c"][..., None], P["s"][..., None], P["hx"][..., None], P["hy"][..., None]
    box = hx * np.abs(nx * c + ny * s) + hy * np.abs(ny * c - nx * s)
    return np.where(P["cyl"][..., None], hx, box)


_EVEN = np.arange(4) % 2 == 0
_CYL_AXES = np.array([[1.0, 0.0], [math.sqrt(0.5), math.sqrt(0.5)], [0.0, 1.0], [-math.sqrt(0.5), math.sqrt(0.5)]])


def _axes(P: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Candidate separating axes (..., 4): box (ex, ey, ex, ey), cylinder four fixed directions."""
    c, s, cyl = P["c"][..., None], P["s"][..., None], P["cyl"][..., None]
    bx = np.where(_EVEN, c, -s)
    by = np.where(_EVEN, s, c)
    return np.where(cyl, _CYL_AXES[:, 0], bx), np.where(cyl, _CYL_AXES[:, 1], by)


def parts_meet(P: dict[str, np.ndarray], Q: dict[str, np.ndarray], sweep: float = 0.0, margin: float = 0.0) -> np.ndarray:
    """Whether part P (swept by ``sweep`` metres along -x) and part Q overlap (closer than ``margin``).

    Separating-axis test on support functions: the swept P projects onto axis n as P's interval widened
    by min(0, -sweep n_x) below and max(0, -sweep n_x) above. Axes: P's, Q's, the y axis (the sweep's
    normal) and the line between the centres. Boxes and cylinder pairs are exact; a cylinder against a
    box is tested as its circumscribed octagon (conservative, <= 8 %).
    Arrays broadcast; the result is True where they meet.
    """
    shape = np.broadcast_shapes(P["cx"].shape, Q["cx"].shape)
    pax, pay = _axes(P)
    qax, qay = _axes(Q)
    dcx, dcy = Q["cx"] - P["cx"], Q["cy"] - P["cy"]
    dn = np.maximum(np.hypot(dcx, dcy), 1e-12)
    nx, ny = np.empty(shape + (10,)), np.empty(shape + (10,))       # the axes, filled in place (no broadcast views)
    nx[..., :4], nx[..., 4:8], nx[..., 8], nx[..., 9] = pax, qax, 0.0, dcx / dn
    ny[..., :4], ny[..., 4:8], ny[..., 8], ny[..., 9] = pay, qay, 1.0, dcy / dn
    d = dcx[..., None] * nx + dcy[..., None] * ny
    rp, rq = half_width(P, nx, ny), half_width(Q, nx, ny)
    shift = -sweep * nx
    hi = rp + np.maximum(0.0, shift) + rq + margin
    lo = -rp + np.minimum(0.0, shift) - rq - margin
    return ((d <= hi) & (d >= lo)).all(-1)


def bounding_radius(O: np.ndarray) -> np.ndarray:
    """(...,) radius about the centre of mass of a disk containing each object's footprint."""
    L = local_parts(O)
    r = np.hypot(L[..., 0], L[..., 1]) + np.hypot(L[..., 2], L[..., 3])
    return np.where(L[..., 5] > 0.5, r, 0.0).max(-1)


def objects_meet(A: dict[str, np.ndarray], B: dict[str, np.ndarray], sweep: float = 0.0, margin: float = 0.0) -> np.ndarray:
    """Object-level meet: any valid part pair. A, B: part dicts with a trailing parts axis of 2."""
    if not A["valid"][..., 1].any():
        A = {k: v[..., :1] for k, v in A.items()}
    if not B["valid"][..., 1].any():
        B = {k: v[..., :1] for k, v in B.items()}
    a = {k: v[..., :, None] for k, v in A.items()}           # (..., 2, 1) x (..., 1, 2)
    b = {k: v[..., None, :] for k, v in B.items()}
    m = parts_meet(a, b, sweep, margin) & a["valid"] & b["valid"]
    return m.any(axis=(-1, -2))


def point_on_top(P: dict[str, np.ndarray], px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """(..., n) whether (px, py) (shape (..., 1), one point per scene) lies on an object's top face."""
    dx, dy = px[..., None] - P["cx"], py[..., None] - P["cy"]
    lx, ly = dx * P["c"] + dy * P["s"], -dx * P["s"] + dy * P["c"]
    box = (np.abs(lx) <= P["hx"]) & (np.abs(ly) <= P["hy"])
    cyl = lx * lx + ly * ly <= P["hx"] ** 2
    return (np.where(P["cyl"], cyl, box) & P["valid"]).any(-1)


# ---- signed distances (likelihood and belief proposal) -------------------------------------------
@njit(cache=True)
def _sdf_kernel(cx, cy, c, s, hx, hy, cyl, valid, z0, hz, pts, out):  # pragma: no cover  (compiled)
    """out[i, j] = signed distance of point j to solid i, the union of its valid parts (vertical
    prisms from z0 to z0 + 2 hz). Box part: q = (|lx| - hx, |ly| - hy, |z - zc| - hz) in the part's
    frame, d = |max(q, 0)| + min(max_k q_k, 0); a cylinder part is the same with the radial excess
    sqrt(lx^2 + ly^2) - r as its only horizontal term."""
    for i in range(cx.shape[0]):
        zc = z0[i] + hz[i]
        for j in range(pts.shape[0]):
            qz = abs(pts[j, 2] - zc) - hz[i]
            best = np.inf
            for k in range(cx.shape[1]):
                if not valid[i, k]:
                    continue
                dx, dy = pts[j, 0] - cx[i, k], pts[j, 1] - cy[i, k]
                lx, ly = dx * c[i, k] + dy * s[i, k], -dx * s[i, k] + dy * c[i, k]
                if cyl[i, k]:
                    qx, qy = math.sqrt(lx * lx + ly * ly) - hx[i, k], -np.inf
                else:
                    qx, qy = abs(lx) - hx[i, k], abs(ly) - hy[i, k]
                ex, ey, ez = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
                d = math.sqrt(ex * ex + ey * ey + ez * ez) + min(max(max(qx, qy), qz), 0.0)
                best = min(best, d)
            out[i, j] = best


def solid_sdf(P: dict[str, np.ndarray], z0: np.ndarray, hz: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Signed distance (C, Np) from points (Np, 3) to candidate solids: parts (C, 2), base z0 (C,), hz (C,).

    The solid is the union of its parts; one compiled pass over solids, points and parts."""
    arr = lambda key: np.ascontiguousarray(P[key])  # noqa: E731
    out = np.empty((len(z0), len(pts)))
    _sdf_kernel(arr("cx"), arr("cy"), arr("c"), arr("s"), arr("hx"), arr("hy"), arr("cyl"), arr("valid"),
                np.ascontiguousarray(z0, dtype=float), np.ascontiguousarray(hz, dtype=float),
                np.ascontiguousarray(pts, dtype=float), out)
    return out
