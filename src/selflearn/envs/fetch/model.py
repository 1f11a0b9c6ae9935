"""Object fetching on a cabinet shelf (PGP, Ahn et al., CoRL 2023; slides 2, 17, 20-22; docs/fetching.md): the shared analytic model.

A target object stands on a shelf, completely hidden from the camera behind other objects. The robot
must bring it into a goal square in few actions; pulling the target out rashly knocks an occluder off
the shelf. ``fetch_known.py`` (object classes of known size) and ``fetch_unknown.py`` (per-problem
shapes the agent must infer) are thin layers over this module.

Scene (metres, the reference's numbers where it has them)
    shelf top z = 0.60, front edge x = 0.33, back plate x = 0.795, y in [-0.46, 0.46];
    goal platform top z = 0.40 (below the shelf, out of the pull-out path), square centred (0.15, -0.2)
    with half side 0.1; anything below z = 0.2 has fallen; camera eye (0.2, 0, 0.67) looking along +x,
    87 degree field of view, ``IMAGE`` x ``IMAGE`` rays (32 x 32 by default: the reference renders
    64 x 64, which quadruples the ray-casting cost; the likelihood below is defined for either).

State (float vector, ``OBJ_FIELDS`` per object, object 0 is the target, then ``GLOBAL_FIELDS``)
    per object: x, y (centre of mass on the support), yaw, family (0 box, 1 cylinder, 2 L-shape),
    p1..p4 (box: half extents hx, hy, hz; cylinder: radius, -, hz; L: arm lengths Lx, Ly, hz,
    thickness w), fallen flag; global: held object index (-1 = hand empty), status (0 running,
    1 success, 2 failure), failure kind (``FAIL_*``). An object rests on the shelf or on the goal
    platform, whichever its centre of mass is over; a held object is in the hand, out of view.

Action (float vector of 4): kind (0 PICK, 1 PLACE), x, y, delta yaw.
    PICK(x, y): top-down suction at the world point (x, y) (delta yaw ignored). It is feasible when the
    hand is empty and the point lies on the top face of an object; the object is then dragged out of
    the cabinet along -x, ``LIFT`` above the shelf, before it is lifted clear: an object on the shelf
    whose footprint meets the swept footprint is knocked; it is carried off the shelf and falls when
    its centre of mass lies in the swept corridor (the dragged footprint's y extent, narrowed by
    ``-PUSH_MARGIN`` = 2 cm a side: a glancing hit turns the object aside, as MuJoCo's physics shows;
    the margin was calibrated on MuJoCo pairs, see ``fetch_mujoco``). A fall while the target is
    dragged is a *rash fetch*.
    PLACE(x, y, dyaw): the held object's centre goes to (x, y), its yaw turns by dyaw, set down from
    above. Infeasible if its footprint overlaps another object or the back plate; it falls when its
    centre of mass is over neither the shelf nor the goal square.
    A kind that does not match the hand (PLACE with an empty hand, PICK while holding) is infeasible.
    Which kind applies follows from the grasp flag of the last observation, so a guide can tell.

Rewards and termination (reference): +100 when the target is in the goal square (success, episode
ends); -100 on a failure (infeasible action, any object fallen, a non-target in the goal square;
episode ends); -1 for every other PICK or PLACE; discount 1; at most 8 actions.

Observation (float vector of ``obs_dim = 2 * IMAGE**2 + 1``)
    ``[depth (IMAGE*IMAGE, row-major, row 0 at the top, metres along each ray, MAX_DEPTH where nothing
    is hit), segmentation (IMAGE*IMAGE: 0 = static scene, k + 1 = object k, so 1 is the target),
    grasp flag (1 = holding)]``. Depth carries N(0, ``DEPTH_NOISE``) noise.

Likelihood (reference: Hausdorff distance of object point clouds, sigma 8.5 mm, times the grasp-flag
match), with a floor: Z(o | s') = (1 - eps) * [flag(o) == flag(s')] * exp(-H^2 / (2 sigma^2)) + eps,
eps = ``LIK_FLOOR`` (a uniform outlier component: weights never all vanish). H is the largest, over
objects, of the symmetric Hausdorff distance between the object's points seen in o and the object in s'
(``distances``: observed points to the solid's exact surface one way, up to ``RENDER_POINTS`` rendered
points to the observed cloud the other way; ``H_MISS`` = 5 cm when an object is seen in one image only).

The transition and the belief proposal are vectorised numpy; the three innermost loops (the ray
caster's per-pixel hits ``_cast``, the signed distances ``_sdf_kernel``, the rank selection of rendered
pixels ``_ranked_pixels``) are small numba kernels (``cache=True``), as in prioritized replay.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from selflearn.core.errors import UserError
from selflearn.plan.model import Rollout

# ---- scene ---------------------------------------------------------------------------------------
SHELF_X0, SHELF_X1, SHELF_Y, SHELF_TOP = 0.33, 0.795, 0.46, 0.60
BACK_THICK, BACK_TOP = 0.02, 1.0
GOAL_C = (0.15, -0.2)
GOAL_HALF = 0.10
GOAL_TOP = 0.40
FALL_Z = 0.20
EYE = np.array([0.2, 0.0, 0.67])
FOV_DEG = 87.0
IMAGE = 32
MAX_DEPTH = 3.0
DEPTH_NOISE = 1e-3
LIFT = 0.01
PUSH_MARGIN = -0.02   # calibrated against MuJoCo (see fetch_mujoco.check_agreement)

# ---- likelihood ----------------------------------------------------------------------------------
SIGMA_H = 0.0085
H_MISS = 0.05
LIK_FLOOR = 1e-12
CLOUD_POINTS = 512
RENDER_POINTS = 32

# ---- task ----------------------------------------------------------------------------------------
R_SUCCESS, R_FAILURE, R_STEP = 100.0, -100.0, -1.0
HORIZON = 8
TARGET_REGION = ((0.6, 0.1), (0.0, 0.15))      # (centre, half range) in x and y (reference)
OCCLUDER_REGION = ((0.5, 0.05), (0.0, 0.10))
YAW_HALF = math.pi / 2
MIN_GAP = 0.01
PLACE_SHELF = ((0.55, 0.15), (0.0, 0.25))     # PLACE samples: 80 % here, 20 % in the goal square
PLACE_GOAL_SHARE = 0.2
DYAW_HALF = math.pi / 2

# ---- layouts -------------------------------------------------------------------------------------
BOX, CYLINDER, LSHAPE = 0, 1, 2
FAMILIES = ("box", "cylinder", "L-shape")
OBJ_FIELDS = ("x", "y", "yaw", "family", "p1", "p2", "p3", "p4", "fallen")
X, Y, YAW, FAM, P1, P2, P3, P4, FALLEN = range(9)
NOBJ = len(OBJ_FIELDS)
GLOBAL_FIELDS = ("held", "status", "failure")
RUNNING, SUCCESS, FAILURE = 0, 1, 2
FAIL_NONE, FAIL_INFEASIBLE, FAIL_FELL, FAIL_RASH, FAIL_NONTARGET_GOAL = range(5)
FAILURE_NAMES = ("none", "infeasible", "fell", "rash fetch", "non-target in goal")
PICK, PLACE = 0, 1
ACTION_FIELDS = ("kind", "x", "y", "dyaw")


def state_dim(n_objects: int) -> int:
    return NOBJ * n_objects + len(GLOBAL_FIELDS)


def n_objects_of(state_dim_: int) -> int:
    return (state_dim_ - len(GLOBAL_FIELDS)) // NOBJ


def objects(S: np.ndarray) -> np.ndarray:
    """(..., n, NOBJ) view of the object block of states (..., D)."""
    n = n_objects_of(S.shape[-1])
    return S[..., : NOBJ * n].reshape(S.shape[:-1] + (n, NOBJ))


def glob(S: np.ndarray) -> np.ndarray:
    """(..., 3) view: held, status, failure."""
    return S[..., -len(GLOBAL_FIELDS):]


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ---- shapes: every object is at most two parts, each a box or a vertical cylinder ----------------
_PARTS_CACHE: dict[bytes, np.ndarray] = {}


def local_parts(O: np.ndarray) -> np.ndarray:
    """``_local_parts`` memoised on the shape fields of small batches (shapes do not change in an episode)."""
    if O.size > 64 * NOBJ:
        return _local_parts(O)
    key = O[..., FAM:FALLEN].tobytes() + bytes(str(O.shape), "ascii")
    out = _PARTS_CACHE.get(key)
    if out is None:
        if len(_PARTS_CACHE) > 20000:
            _PARTS_CACHE.clear()
        out = _PARTS_CACHE[key] = _local_parts(O)
    return out


def _local_parts(O: np.ndarray) -> np.ndarray:
    """Parts of objects (..., n, NOBJ) in the object frame: (..., n, 2, 6) = cx, cy, hx, hy, is_cyl, valid.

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
    return {"cx": x[..., None] + c * lx - s * ly, "cy": y[..., None] + s * lx + c * ly,
            "c": np.broadcast_to(c, lx.shape), "s": np.broadcast_to(s, lx.shape),
            "hx": L[..., 2], "hy": L[..., 3], "cyl": L[..., 4] > 0.5, "valid": L[..., 5] > 0.5}


def _radius(P: dict[str, np.ndarray], nx: np.ndarray, ny: np.ndarray) -> np.ndarray:
    """Support half-width of parts along unit axes (nx, ny) (trailing axis of axes): box
    hx |n.ex| + hy |n.ey|, cylinder r."""
    c, s, hx, hy = P["c"][..., None], P["s"][..., None], P["hx"][..., None], P["hy"][..., None]
    box = hx * np.abs(nx * c + ny * s) + hy * np.abs(ny * c - nx * s)
    return np.where(P["cyl"][..., None], hx, box)


_CYL_AXES = np.array([[1.0, 0.0], [math.sqrt(0.5), math.sqrt(0.5)], [0.0, 1.0], [-math.sqrt(0.5), math.sqrt(0.5)]])


def _axes(P: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Candidate separating axes (..., 4): box (ex, ey, ex, ey), cylinder four fixed directions."""
    c, s, cyl = P["c"][..., None], P["s"][..., None], P["cyl"][..., None]
    bx = np.where(np.arange(4) % 2 == 0, c, -s)
    by = np.where(np.arange(4) % 2 == 0, s, c)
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
    nx = np.concatenate([np.broadcast_to(pax, shape + (4,)), np.broadcast_to(qax, shape + (4,)), np.zeros(shape + (1,)),
                         np.broadcast_to((dcx / dn)[..., None], shape + (1,))], -1)
    ny = np.concatenate([np.broadcast_to(pay, shape + (4,)), np.broadcast_to(qay, shape + (4,)), np.ones(shape + (1,)),
                         np.broadcast_to((dcy / dn)[..., None], shape + (1,))], -1)
    d = dcx[..., None] * nx + dcy[..., None] * ny
    rp, rq = _radius(P, nx, ny), _radius(Q, nx, ny)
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


def support_of(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """0 = over the shelf, 1 = over the goal square, -1 = over nothing (the object falls)."""
    shelf = (x >= SHELF_X0) & (x <= SHELF_X1) & (np.abs(y) <= SHELF_Y)
    goal = in_goal(x, y)
    return np.where(shelf, 0, np.where(goal, 1, -1))


def in_goal(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return (np.abs(x - GOAL_C[0]) <= GOAL_HALF) & (np.abs(y - GOAL_C[1]) <= GOAL_HALF)


def base_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height of the surface an object with centre (x, y) rests on."""
    return np.where(support_of(x, y) == 1, GOAL_TOP, SHELF_TOP)


# ---- the generative model ------------------------------------------------------------------------
def transition(S: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Analytic next states and rewards for states (B, D) and actions (B, 4) (see the module docstring)."""
    S = np.asarray(S, dtype=float)
    A = np.broadcast_to(np.asarray(A, dtype=float), (len(S), 4))
    SP = S.copy()
    O, G = objects(SP), glob(SP)
    n = O.shape[-2]
    B = len(S)
    rows = np.arange(B)
    held = G[:, 0].astype(int)
    running = G[:, 1] == RUNNING
    holding = held >= 0
    place = A[:, 0] >= 0.5
    idx = np.arange(n)[None, :]
    present = (O[..., FALLEN] < 0.5) & (idx != held[:, None])            # on a support, not in the hand
    sup_all = support_of(O[..., X], O[..., Y])
    infeasible = running & (place != holding)
    fell = np.zeros(B, dtype=bool)
    rash = np.zeros(B, dtype=bool)
    parts = world_parts(O)
    # PICK: the object whose top face holds the suction point, dragged out along -x
    pick = running & ~place & ~holding
    if pick.any():
        on_top = point_on_top(parts, A[:, 1:2], A[:, 2:3]) & present   # (B, n)
        got = pick & on_top.any(1)
        infeasible |= pick & ~got
        k = on_top.argmax(1)
        on_shelf = sup_all[rows, k] == 0
        drag = got & on_shelf
        if drag.any():
            Pk = {key: v[rows, k][:, None, :] for key, v in parts.items()}          # (B, 1, 2)
            hits = objects_meet(Pk, parts, sweep=2.0) & present & (idx != k[:, None])
            # a glancing hit pushes an object aside; it is carried off the shelf (and falls) when its
            # centre of mass lies in the corridor the dragged object sweeps (narrowed by -PUSH_MARGIN a side)
            ylo = np.where(Pk["valid"], Pk["cy"] - _radius(Pk, np.zeros(1), np.ones(1))[..., 0], np.inf).min(-1)
            yhi = np.where(Pk["valid"], Pk["cy"] + _radius(Pk, np.zeros(1), np.ones(1))[..., 0], -np.inf).max(-1)
            hits &= (O[..., Y] >= ylo - PUSH_MARGIN) & (O[..., Y] <= yhi + PUSH_MARGIN)
            hits &= (sup_all == 0) & drag[:, None]
            O[..., FALLEN] = np.where(hits, 1.0, O[..., FALLEN])
            knocked = hits.any(1)
            fell |= knocked
            rash |= knocked & (k == 0)
        G[:, 0] = np.where(got, k, G[:, 0])
    # PLACE: the held object's centre to (x, y), yaw + dyaw, set down from above
    put = running & place & holding
    if put.any():
        h = np.maximum(held, 0)
        newx, newy = A[:, 1], A[:, 2]
        newyaw = wrap(O[rows, h, YAW] + A[:, 3])
        Oh = O[rows, h][:, None, :]                                                   # (B, 1, NOBJ)
        Ph = world_parts(Oh, newx[:, None], newy[:, None], newyaw[:, None])
        overlap = (objects_meet(Ph, parts) & present).any(1)
        back = (np.max(np.where(Ph["valid"], Ph["cx"] + _radius(Ph, np.ones(1), np.zeros(1))[..., 0], -np.inf), axis=(-1, -2))
                > SHELF_X1) & (np.abs(newy) <= SHELF_Y)
        bad = put & (overlap | back)
        infeasible |= bad
        ok = put & ~bad
        sup = support_of(newx, newy)
        O[rows, h, X] = np.where(ok, newx, O[rows, h, X])
        O[rows, h, Y] = np.where(ok, newy, O[rows, h, Y])
        O[rows, h, YAW] = np.where(ok, newyaw, O[rows, h, YAW])
        drop = ok & (sup < 0)
        O[rows, h, FALLEN] = np.where(drop, 1.0, O[rows, h, FALLEN])
        fell |= drop
        G[:, 0] = np.where(ok, -1.0, G[:, 0])
    # outcome
    target_goal = (G[:, 0] != 0) & (O[:, 0, FALLEN] < 0.5) & in_goal(O[:, 0, X], O[:, 0, Y])
    held2 = G[:, 0].astype(int)
    others_goal = ((O[:, 1:, FALLEN] < 0.5) & (idx[:, 1:] != held2[:, None]) & in_goal(O[:, 1:, X], O[:, 1:, Y])).any(1)
    fail = running & (infeasible | fell | others_goal)
    success = running & ~fail & target_goal
    kind = np.where(infeasible, FAIL_INFEASIBLE, np.where(rash, FAIL_RASH, np.where(fell, FAIL_FELL, FAIL_NONTARGET_GOAL)))
    G[:, 1] = np.where(fail, FAILURE, np.where(success, SUCCESS, G[:, 1]))
    G[:, 2] = np.where(fail, kind, G[:, 2])
    R = np.where(fail, R_FAILURE, np.where(success, R_SUCCESS, np.where(running, R_STEP, 0.0)))
    return SP, R


# ---- camera and ray casting ----------------------------------------------------------------------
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
def _camera_grid(size: int = IMAGE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(column slopes yy (size,), row slopes zz (size,), ray lengths |(1, yy, zz)| (size, size))."""
    t = math.tan(math.radians(FOV_DEG) / 2)
    u = (2 * (np.arange(size) + 0.5) / size - 1) * t
    yy, zz = -u, -u
    norm = np.sqrt(1.0 + yy[None, :] ** 2 + zz[:, None] ** 2)
    return yy, zz, norm


def distinct_rows(A: np.ndarray, min_rows: int = 8) -> tuple[np.ndarray, np.ndarray] | None:
    """(first, inverse) such that ``A[first][inverse] == A``, when A (B, .) has repeated rows (a
    resampled belief does: the analytic transition is deterministic), else None. Work done on the
    distinct rows and spread back with ``inverse`` is exact."""
    if len(A) < min_rows:
        return None
    A = np.ascontiguousarray(A)
    v = A.view(np.dtype((np.void, A.dtype.itemsize * int(np.prod(A.shape[1:]))))).ravel()
    _, first, inverse = np.unique(v, return_index=True, return_inverse=True)
    if len(first) == len(A):
        return None
    return first, inverse.ravel()


def _prisms(S: np.ndarray) -> tuple[tuple[np.ndarray, ...], int]:
    """The vertical prisms of states (B, D) as contiguous (B, parts) arrays for ``_cast``: centre x, y,
    yaw cos, sin, half extents hx, hy (radius for a cylinder), is-cylinder, shown (valid, on a support,
    not held), bottom and top z; and the parts per object (2 when some object is an L-shape, else 1)."""
    O, G = objects(S), glob(S)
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
    yy, zz, norm = _camera_grid(size)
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


def _thin(p: np.ndarray, k: int) -> np.ndarray:
    """At most k rows of p, at evenly spaced ranks."""
    if len(p) <= k:
        return p
    return p[np.linspace(0, len(p) - 1, k).round().astype(int)]


def object_clouds(o: np.ndarray, n: int, size: int = IMAGE) -> list[np.ndarray | None]:
    """Per object, its observed points (thinned to ``CLOUD_POINTS``), or None when it is not seen."""
    depth, seg, _ = split_observation(o, size)
    pts = points(depth, size)
    return [_thin(pts[seg == k + 1], CLOUD_POINTS) if (seg == k + 1).any() else None for k in range(n)]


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
    match = (glob(SP)[:, 0] >= 0) == (float(o[-1]) > 0.5)
    z = (1 - LIK_FLOOR) * match * np.exp(-0.5 * (H / SIGMA_H) ** 2) + LIK_FLOOR
    return np.log(z)


# ---- sampling scenes -----------------------------------------------------------------------------
def uniform_in(rng: np.random.Generator, region, shape) -> tuple[np.ndarray, np.ndarray]:
    (xc, xh), (yc, yh) = region
    return xc + xh * rng.uniform(-1, 1, shape), yc + yh * rng.uniform(-1, 1, shape)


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
        glob(S)[:, 0] = -1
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


# ---- actions ---------------------------------------------------------------------------------------
def sample_place(rng: np.random.Generator) -> np.ndarray:
    """PLACE as the reference: 80 % uniform on the shelf (x 0.55 +- 0.15, y +- 0.25), 20 % in the goal
    square; delta yaw uniform in +-pi/2."""
    if rng.random() < PLACE_GOAL_SHARE:
        x, y = GOAL_C[0] + GOAL_HALF * rng.uniform(-1, 1), GOAL_C[1] + GOAL_HALF * rng.uniform(-1, 1)
    else:
        x, y = uniform_in(rng, PLACE_SHELF, ())
    return np.array([PLACE, x, y, rng.uniform(-DYAW_HALF, DYAW_HALF)])


def sample_top_point(o_row: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """A uniform point on the top face of one object (row of NOBJ fields), by area."""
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
    G = glob(s)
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


def describe_action(a: np.ndarray) -> str:
    if a[0] >= 0.5:
        return f"PLACE({a[1]:.3f}, {a[2]:.3f}, {math.degrees(a[3]):+.0f} deg)"
    return f"PICK({a[1]:.3f}, {a[2]:.3f})"


def outcome(s: np.ndarray) -> dict[str, Any]:
    """Status of one state as plain values: status, failure kind, fallen objects, held object."""
    G = glob(np.asarray(s))
    O = objects(np.asarray(s))
    return {"status": int(G[1]), "failure": FAILURE_NAMES[int(G[2])], "held": int(G[0]),
            "fallen": [int(i) for i in np.flatnonzero(O[:, FALLEN] > 0.5)]}




# ---- signed distances (belief proposals) -------------------------------------------------------------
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


WORLDS = ("mujoco", "analytic")   # where executed episodes run; the first is the default
FIT_SIGMA = 0.006          # fit residual scale of the pose proposal (metres)
FIT_CANDIDATES = 16        # candidates per fit and round
FIT_CHAINS = 24            # independent fits per object (particles share them)


class FetchModel:
    """One fetching problem (a POMDP model, ``selflearn.plan.model``); see the module docstring.

    ``shapes_fn(rng, m, only=None) -> (m, n, 5)`` is the prior over every object's family and dimensions (fixed
    for known classes); the belief never sees the true state: ``initial_belief`` samples the prior with
    the reference's rejection rule, and ``observation_proposal`` fits visible objects to the image and
    samples hidden ones where the image allows.
    """

    discount = 1.0
    max_loglik = 0.0     # Z(o | s') <= 1 (a probability): lets the particle filter skip needless proposals
    action_dim = 4
    action_low = np.array([0.0, GOAL_C[0] - GOAL_HALF, -SHELF_Y, -DYAW_HALF])
    action_high = np.array([1.0, SHELF_X1, SHELF_Y, DYAW_HALF])

    def __init__(self, n_objects: int, shapes_fn, name: str, horizon: int = HORIZON, image: int = IMAGE,
                 world: str = "mujoco"):
        if world not in WORLDS:
            raise UserError(f"unknown fetch world {world!r}; choose one of: {', '.join(WORLDS)}")
        self.world_kind = world
        if n_objects < 2:
            raise UserError(f"a fetch problem needs the target and at least one occluder; got {n_objects} objects")
        self.n_objects = int(n_objects)
        self.shapes_fn = shapes_fn
        self.name = name
        self.horizon = int(horizon)
        self.image = int(image)
        self.state_dim = state_dim(self.n_objects)
        self.obs_dim = 2 * self.image ** 2 + 1
        #: the observation starts with an image (depth, segmentation planes): learned guides encode it with a CNN
        self.observation_image = (2, self.image, self.image)
        self.goal = np.array([GOAL_C[0], GOAL_C[1], GOAL_HALF, GOAL_HALF])
        self._cache: tuple[Any, np.ndarray, np.ndarray] | None = None   # (states, depth, seg) last rendered
        self._clouds: tuple[Any, list] | None = None                     # (observation, its object clouds)

    def world(self, s: np.ndarray):
        """The simulator that executes the episode from true state s: a MuJoCo scene (default), or None
        for ``world="analytic"`` (the episode then runs in this model itself)."""
        if self.world_kind == "analytic":
            return None
        from selflearn.envs.fetch.mujoco_world import MujocoWorld

        return MujocoWorld(self, self.check_state(s))

    # ---- generative model ------------------------------------------------------------------------
    def _observe(self, SP: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        depth, seg = render(SP, self.image)
        self._cache = (SP, depth, seg)
        B, R = depth.shape
        out = np.empty((B, 2 * R + 1))
        if rng is None:
            out[:, :R] = depth
        else:                                              # depth + N(0, DEPTH_NOISE), at most MAX_DEPTH
            noise = rng.standard_normal((B, R))
            noise *= DEPTH_NOISE
            noise += depth
            np.minimum(noise, MAX_DEPTH, out=out[:, :R])
        out[:, R:2 * R] = seg
        out[:, 2 * R] = glob(SP)[:, 0] >= 0
        return out

    def check_state(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if s.shape[-1] != self.state_dim:
            raise UserError(f"{self.name}: a state has {self.state_dim} floats ({self.n_objects} objects); got shape {s.shape}")
        return s

    def check_obs(self, o: np.ndarray) -> np.ndarray:
        split_observation(o, self.image)
        return np.asarray(o, dtype=float)

    def initial_belief(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """b0 from the prior only: scenes of the reference's sampler (target hidden), shapes from the prior."""
        return sample_scenes(rng, self.shapes_fn, self.n_objects, n)

    def initial_observation(self, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        s = self.check_state(s)
        return self._observe(s[None], rng)[0]

    def step(self, s, a, rng):
        SP, R = transition(np.asarray(s, dtype=float)[None], np.asarray(a, dtype=float)[None])
        o = self._observe(SP, rng)[0]
        sp = SP[0]
        self._cache = (sp, self._cache[1][0], self._cache[2][0])
        return sp, o, float(R[0]), bool(glob(sp)[1] != RUNNING)

    def step_batch(self, S, A, rng):
        S = np.asarray(S, dtype=float)
        SP, R = transition(S, np.broadcast_to(np.asarray(A, dtype=float), (len(S), 4)))
        O = self._observe(SP, rng)
        return SP, O, R, glob(SP)[:, 1] != RUNNING

    def _rendered(self, SP: np.ndarray):
        c = self._cache
        if c is not None and c[0] is SP:
            d, g = c[1], c[2]
            return (d[None], g[None]) if SP.ndim == 1 else (d, g)
        return None

    def _clouds_of(self, o: np.ndarray):
        c = self._clouds
        if c is not None and c[0] is o:
            return c[1]
        clouds = object_clouds(self.check_obs(o), self.n_objects, self.image)
        self._clouds = (o, clouds)
        return clouds

    def obs_loglik(self, o, S, a, SP) -> np.ndarray:
        clouds = self._clouds_of(o)
        return log_likelihood(o, SP, self.image, self._rendered(SP), clouds)

    def obs_lik(self, o, s, a, sp) -> float:
        clouds = self._clouds_of(o)
        return math.exp(float(log_likelihood(o, np.asarray(sp)[None], self.image, self._rendered(sp), clouds)[0]))

    def sample_action(self, rng: np.random.Generator, hint: bool = False) -> np.ndarray:
        """A state-free uniform action (kind 50/50; PICK uniform over the objects' region, PLACE as the
        reference). The domain's guide (``FetchGuide``) is what POMCPOW uses: it knows the hand state."""
        if rng.random() < 0.5:
            x, y = uniform_in(rng, ((0.55, 0.2), (0.0, 0.2)), ())
            return np.array([PICK, x, y, 0.0])
        return sample_place(rng)

    def policy_proposes(self, actions: np.ndarray) -> np.ndarray:
        """Which actions (..., 4) are of the kind the learned policy proposes: PLACE only (reference; PICK
        stays the random guide's). The VAE learns at the decision points whose action was a PLACE."""
        return np.asarray(actions)[..., 0] > 0.5

    def sample_policy_actions(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n uniform actions of the kind the policy proposes (the reference's PLACE distribution), the
        candidates the Q-weighted VAE is trained on."""
        return np.stack([sample_place(rng) for _ in range(n)]) if n else np.zeros((0, 4))

    def node_action(self, node: Any, rng: np.random.Generator, proposal: np.ndarray | None = None) -> np.ndarray:
        """The action a learned guide adds at search node h (reference): with an empty hand a PICK from
        the domain's random guide (uniform on a visible top face; the learned policy does not propose
        picks), while holding a PLACE at the learned ``proposal``'s (x, y, delta yaw), or the reference's
        uniform PLACE when there is no proposal."""
        r = self.image ** 2
        if node.o[2 * r] <= 0.5:
            return FetchGuide().propose_action(node, rng)
        if proposal is None:
            return sample_place(rng)
        a = np.clip(np.asarray(proposal, dtype=float), self.action_low, self.action_high)
        a[0] = PLACE
        return a

    def is_success(self, s) -> bool:
        return bool(glob(np.asarray(s))[1] == SUCCESS)

    def is_terminal(self, s) -> bool:
        return bool(glob(np.asarray(s))[1] != RUNNING)

    def rollout(self, s, depth: int, rng: np.random.Generator, record: bool = False) -> Rollout:
        """Random rollout with the domain policy (``policy_action``: PICK on any present object's top face,
        PLACE as the reference), analytic transitions; observations rendered only when recording."""
        value, steps, reached = 0.0, 0, False
        acts, obs, rews = [], [], []
        s = np.asarray(s, dtype=float)
        for _ in range(depth):
            if glob(s)[1] != RUNNING:
                break
            a = policy_action(s, rng)
            SP, R = transition(s[None], a[None])
            s, r = SP[0], float(R[0])
            value += r
            steps += 1
            if record:
                acts.append(a), rews.append(r), obs.append(self._observe(SP, rng)[0])
            if glob(s)[1] != RUNNING:
                reached = bool(glob(s)[1] == SUCCESS)
                break
        if not record:
            return Rollout(value, steps, reached)
        return Rollout(value, steps, reached, np.asarray(acts, dtype=float).reshape(steps, 4),
                       np.asarray(obs, dtype=float).reshape(steps, self.obs_dim), np.asarray(rews, dtype=float))

    # ---- beliefs from the image ----------------------------------------------------------------
    def observation_proposal(self, o: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """n states that could have produced o, from the prior and o only (never the true state).

        Visible objects: candidates (shape from the prior, yaw uniform, centre behind a random observed
        point of the object along the view ray) are weighted by how well the observed points lie on
        their surface and in free space in front of it, exp(-r^2 / 2 (6 mm)^2); each particle takes one
        candidate by weight. Unseen objects: held (when the grasp flag says so) or hidden: poses drawn
        from the prior region and kept only if the image allows it (every pixel the object would cover
        is at least as far as the observed depth there) and it does not overlap the fitted objects.
        """
        o = self.check_obs(o)
        depth, seg, flag = split_observation(o, self.image)
        pts = points(depth, self.image)
        dirs = ray_directions(self.image)
        n_obj = self.n_objects
        S = np.zeros((n, self.state_dim))
        O, G = objects(S), glob(S)
        O[:, :, FAM:P4 + 1] = self.shapes_fn(rng, n)
        G[:, 0] = -1
        visible = [k for k in range(n_obj) if (seg == k + 1).any()]
        unseen = [k for k in range(n_obj) if k not in visible]
        held = np.full(n, -1)
        if flag > 0.5:
            pool = unseen if unseen else list(range(n_obj))
            held = np.asarray(pool)[rng.integers(len(pool), size=n)]
            G[:, 0] = held
        img_seg = seg.reshape(self.image, self.image)
        img_depth = depth.reshape(self.image, self.image)
        for k in visible:
            mask = seg == k + 1
            here = img_seg == k + 1
            nearest = np.where(here, img_depth, np.inf).min(0)             # per column, the object's depth
            other = (img_seg > 0) & ~here
            front = np.where(other, img_depth, np.inf).min(0)
            cols = here.any(0) | (front < nearest.min() + 0.05)            # columns that allow object k
            self._fit_visible(O, k, _thin(pts[mask], 32), _thin(dirs[mask], 32), cols, rng)
        for k in unseen:
            free = held != k
            if free.any():
                self._place_hidden(S, k, free, depth, rng)
        return S

    def _fit_visible(self, O: np.ndarray, k: int, p: np.ndarray, d: np.ndarray, cols: np.ndarray,
                     rng: np.random.Generator) -> None:
        """Per particle, a pose (and shape) of object k whose surface holds the observed points p (rays d)
        and whose silhouette stays within the image columns ``cols`` that allow it (see ``_select``).
        ``FIT_CHAINS`` independent fits, each refined three times by jittering; particles share them."""
        n, M = min(len(O), FIT_CHAINS), FIT_CANDIDATES
        shapes = self.shapes_fn(rng, 4 * n * M, k).reshape(4, n * M, -1)     # from the prior, all rounds at once
        C = np.zeros((n * M, NOBJ))
        C[:, FAM:P4 + 1] = shapes[0]
        j = rng.integers(len(p), size=n * M)
        view = d[j, :2] / np.linalg.norm(d[j, :2], axis=1, keepdims=True)
        reach = np.maximum(C[:, P1], C[:, P2])
        back = rng.uniform(0.0, 1.0, n * M) * reach
        C[:, X] = p[j, 0] + view[:, 0] * back
        C[:, Y] = p[j, 1] + view[:, 1] * back
        C[:, YAW] = rng.uniform(-math.pi, math.pi, n * M)
        best = self._select(C, p, d, cols, n, M, rng)
        for fresh, scale in zip(shapes[1:], (1.0, 0.4, 0.15)):   # refine: jitter around each chain's choice
            C = np.repeat(best, M, axis=0)
            jit = np.arange(n * M) % M != 0                # keep the unjittered one
            C[jit, X] += 0.02 * scale * rng.standard_normal(jit.sum())
            C[jit, Y] += 0.02 * scale * rng.standard_normal(jit.sum())
            C[jit, YAW] += 0.3 * scale * rng.standard_normal(jit.sum())
            mix = jit & (rng.random(n * M) < 0.3 * scale)  # some fresh shapes (for unknown classes)
            C[mix, FAM:P4 + 1] = fresh[mix]
            best = self._select(C, p, d, cols, n, M, rng)
        chain = rng.integers(n, size=len(O))
        O[:, k, :FALLEN] = best[chain, :FALLEN]
        O[:, k, FALLEN] = 0.0

    def _select(self, C: np.ndarray, p: np.ndarray, d: np.ndarray, cols: np.ndarray, n: int, M: int,
                rng: np.random.Generator) -> np.ndarray:
        """One candidate per chain, drawn by exp(-r^2 / 2 FIT_SIGMA^2) with r^2 the mean of: squared
        distance of the observed points to the candidate's surface, squared depth by which the ray just
        in front of each point is inside the candidate, and (pixel spacing)^2 per image column the
        candidate's silhouette covers although that column shows neither the object nor anything nearer."""
        P = world_parts(C[:, None, :])
        P = {key: v[:, 0] for key, v in P.items()}
        z0 = base_z(C[:, X], C[:, Y])
        both = solid_sdf(P, z0, C[:, P3], np.concatenate([p, p - 0.015 * d]))
        on, front = both[:, :len(p)], both[:, len(p):]                    # points on the surface; the ray
                                                                           # just before each hit is free
        r2 = np.mean(on ** 2 + np.minimum(front, 0.0) ** 2, axis=1)
        # silhouette columns: slopes (y - eye_y) / (x - eye_x) of the footprint's extreme points
        yy, _, _ = _camera_grid(self.image)
        dx = np.maximum(P["cx"] - EYE[0], 1e-3)
        rad = np.sqrt(P["hx"] ** 2 + P["hy"] ** 2)
        rad = np.where(P["cyl"], P["hx"], rad)
        lo = np.where(P["valid"], (P["cy"] - rad - EYE[1]) / dx, np.inf).min(1)
        hi = np.where(P["valid"], (P["cy"] + rad - EYE[1]) / dx, -np.inf).max(1)
        covered = (yy[None, :] >= lo[:, None]) & (yy[None, :] <= hi[:, None])
        bad = (covered & ~cols[None, :]).sum(1)
        spacing = 2 * math.tan(math.radians(FOV_DEG) / 2) / self.image * np.maximum(P["cx"][:, 0] - EYE[0], 0.1)
        r2 = r2 + (bad * spacing) ** 2
        logw = (-0.5 * r2 / FIT_SIGMA ** 2).reshape(n, M)
        w = np.exp(logw - logw.max(1, keepdims=True))
        cum = np.cumsum(w, 1)
        pick = np.minimum((cum < rng.random((n, 1)) * cum[:, -1:]).sum(1), M - 1)
        return C.reshape(n, M, NOBJ)[np.arange(n), pick]

    def _place_hidden(self, S: np.ndarray, k: int, rows: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                      rounds: int = 4, candidates: int = 128) -> None:
        """Unseen object k of the particles ``rows``: each round draws ``candidates`` poses from the prior
        region (the target's, or the shelf's placement region for a moved object) with shapes from the
        prior, keeps those that, rendered alone, cover no pixel nearer than the observed depth there
        (1 cm slack), and gives each particle one of them that overlaps none of its other objects; the
        last round gives the rest a draw regardless (the filter weighs it)."""
        O = objects(S)
        todo = np.flatnonzero(rows)
        region = TARGET_REGION if k == 0 else PLACE_SHELF
        others = [i for i in range(self.n_objects) if i != k]
        for attempt in range(rounds):
            if len(todo) == 0:
                return
            m = len(todo)
            cand = np.zeros((candidates, NOBJ))
            cand[:, FAM:P4 + 1] = self.shapes_fn(rng, candidates, k)
            cand[:, X], cand[:, Y] = uniform_in(rng, region, candidates)
            cand[:, YAW] = rng.uniform(-YAW_HALF, YAW_HALF, candidates)
            alone = np.zeros((candidates, state_dim(1)))                              # the object by itself
            alone[:, :NOBJ] = cand
            glob(alone)[:, 0] = -1
            hidden = ~covers_nearer(alone, depth - 0.01, self.image)
            last = attempt == rounds - 1
            if not hidden.any() and not last:
                continue
            pool = cand[hidden] if hidden.any() else cand
            clear = np.ones((m, len(pool)), dtype=bool)
            rc = bounding_radius(pool)
            for i in others:
                shown = (O[todo, i, FALLEN] < 0.5) & (glob(S)[todo, 0] != i)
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
        if glob(s)[1] != RUNNING or glob(s)[0] >= 0:
            s = s.copy()
            glob(s)[:] = (-1, RUNNING, FAIL_NONE)
        return policy_action(s, rng, visible if len(visible) else None)

    def value(self, node: Any, state: np.ndarray, rng: np.random.Generator) -> Rollout:
        return node.tree.model.rollout(state, node.steps_left, rng, node.tree.recording)


# ---- pictures ----------------------------------------------------------------------------------------
def object_colour(k: int) -> tuple[float, float, float]:
    """Object k's colour in every picture: the target red, the others shades of blue."""
    if k == 0:
        return (0.85, 0.2, 0.2)
    return ((0.2, 0.45, 0.9), (0.15, 0.6, 0.6), (0.45, 0.3, 0.8))[(k - 1) % 3]


def draw_top(ax: Any, s: np.ndarray, title: str = "") -> None:
    """The scene from above, as the camera would see it from overhead: across = -y (left is +y, as in the
    camera image), up = x (away from the camera). Shelf grey, goal square green, target red, others blue."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    s = np.asarray(s)
    O, G = objects(s), glob(s)
    uv = lambda x, y: (-y, x)  # noqa: E731 - world (x, y) to the plot's (across, up)
    ax.add_patch(Rectangle(uv(SHELF_X0, SHELF_Y), 2 * SHELF_Y, SHELF_X1 - SHELF_X0, color="0.85"))
    ax.add_patch(Rectangle(uv(GOAL_C[0] - GOAL_HALF, GOAL_C[1] + GOAL_HALF), 2 * GOAL_HALF, 2 * GOAL_HALF,
                           color="tab:green", alpha=0.3))
    ax.plot(*uv(EYE[0], EYE[1]), "k^", ms=5)
    P = world_parts(O[None])
    notes = []
    for k in range(len(O)):
        colour = object_colour(k)
        if k == int(G[0]):
            notes.append(f"holding {'target' if k == 0 else f'object {k}'}")
            continue
        alpha = 0.25 if O[k, FALLEN] > 0.5 else 0.8
        for j in range(2):
            if not P["valid"][0, k, j]:
                continue
            cx, cy, c, sn, hx, hy = (P[key][0, k, j] for key in ("cx", "cy", "c", "s", "hx", "hy"))
            if P["cyl"][0, k, j]:
                ax.add_patch(Circle(uv(cx, cy), hx, color=colour, alpha=alpha))
            else:
                corners = [uv(cx + c * u * hx - sn * v * hy, cy + sn * u * hx + c * v * hy)
                           for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
                ax.add_patch(Polygon(corners, color=colour, alpha=alpha))
        if O[k, FALLEN] > 0.5:
            notes.append(f"object {k} fell")
    ax.set_xlim(-0.45, 0.45)
    ax.set_ylim(0.0, 0.85)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title + ("\n" + ", ".join(notes) if notes else ""), fontsize=7)


def draw_camera(ax: Any, o: np.ndarray, size: int = IMAGE, title: str = "") -> None:
    """The camera's view: depth (grey, near = bright) with the segmentation (target red, others blue)."""
    depth, seg, flag = split_observation(o, size)
    d = depth.reshape(size, size)
    g = seg.reshape(size, size)
    near = np.clip((1.2 - d) / 1.1, 0, 1)
    rgb = np.stack([near, near, near], -1)
    for k in np.unique(g[g > 0]).astype(int):
        rgb[g == k] = object_colour(k - 1)
    ax.imshow(rgb, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title + (" (holding)" if flag > 0.5 else ""), fontsize=7)


def plot_episode(episode: Any, path, title: str | None = None, size: int = IMAGE):
    """One column per step of an episode: the camera's depth + segmentation above, the scene from above
    below (the true state: MuJoCo's when it was the world), the action taken in the title."""
    from selflearn.core.figures import new_figure, save_figure

    T = len(episode.actions)
    cols = T + 1
    fig, axes = new_figure(2, cols, size=(2.0 * cols, 4.4), squeeze=False)
    for t in range(cols):
        what = "start" if t == 0 else f"{t}: {describe_action(episode.actions[t - 1])}"
        draw_camera(axes[0, t], episode.observations[t], size, what)
        draw_top(axes[1, t], episode.states[t])
    outcome = ("success" if episode.success else f"failure ({FAILURE_NAMES[int(glob(episode.states[-1])[2])]})")
    axes[0, 0].set_ylabel("camera", fontsize=8)
    axes[1, 0].set_ylabel("from above", fontsize=8)
    fig.suptitle(f"{title} [{outcome}]" if title else f"seed {episode.seed}: {outcome} after {T} actions", fontsize=9)
    return save_figure(fig, path)




#: POMCPOW settings of the reference on object fetching (PGP slides 2, 17, 20-22; docs/fetching.md): one simulation per particle
POMCPOW_DEFAULTS = {"c": 100.0, "k_a": 2.5, "alpha_a": 0.15, "k_o": 2.5, "alpha_o": 0.15, "sims": 100}
#: the time target of the whole PGP pipeline on a fetch domain (collect, train, evaluate) on 2 CPU cores
PIPELINE_MINUTES = 90


class FetchDomain:
    """What both fetching domains share: a domain differs only in ``name`` and ``shapes(n_objects)``,
    the sampler of object families and sizes (``shapes_fn(rng, m, only=None) -> (m, n, 5)``, or (m, 5) of
    object ``only``)."""

    name = "fetch"
    pomcpow_defaults = POMCPOW_DEFAULTS

    @staticmethod
    def shapes(n_objects: int):  # pragma: no cover - every domain overrides it
        raise NotImplementedError

    def sample_problem(self, rng: np.random.Generator, n_occluders: int = 2, horizon: int = HORIZON,
                       image: int = IMAGE, world: str = "mujoco", **options) -> tuple["FetchModel", np.ndarray]:
        if options:
            raise UserError(f"unknown {self.name} option(s) {sorted(options)}; valid: n_occluders, horizon, image, world")
        n = 1 + int(n_occluders)
        shapes = self.shapes(n)
        model = FetchModel(n, shapes, self.name, horizon, image, world)
        return model, sample_scenes(rng, shapes, n, 1)[0]

    def random_guide(self, params=None) -> "FetchGuide":
        """Unguided POMCPOW's guide on this domain (PICK on visible top faces, PLACE as the reference)."""
        return FetchGuide()

    def plot_episode(self, episode, path, title: str | None = None):
        """The scene from the camera and from above at every step of an episode."""
        return plot_episode(episode, path, title)


__all__ = [name for name in dir() if not name.startswith("_")]
