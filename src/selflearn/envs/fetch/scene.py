"""The fetching scene's numbers and the layouts of its states and actions (PGP slides 2, 17, 20-22; docs/fetching.md).

Scene (metres, the reference's numbers where it has them)
    shelf top z = 0.60, front edge x = 0.33, back plate x = 0.795, y in [-0.46, 0.46];
    goal platform top z = 0.40 (below the shelf, out of the pull-out path), square centred (0.15, -0.2)
    with half side 0.1; anything below z = 0.2 has fallen. The camera: :mod:`.camera`.

State (float vector, ``OBJ_FIELDS`` per object, object 0 is the target, then ``GLOBAL_FIELDS``)
    per object: x, y (centre of mass on the support), yaw, family (0 box, 1 cylinder, 2 L-shape),
    p1..p4 (box: half extents hx, hy, hz; cylinder: radius, -, hz; L: arm lengths Lx, Ly, hz,
    thickness w), fallen flag; global: held object index (-1 = hand empty), status (0 running,
    1 success, 2 failure), failure kind (``FAIL_*``). An object rests on the shelf or on the goal
    platform, whichever its centre of mass is over (``support_of``); a held object is in the hand, out
    of view.

Action (float vector of 4): kind (0 ``PICK``, 1 ``PLACE``), x, y, delta yaw; what they do:
:mod:`.transition`.

Also here: the task's numbers (rewards, horizon, the sampling regions of start poses and placements),
the state accessors (``objects``, ``global_fields``) and ``distinct_rows``, the shortcut every batched
computation of the package takes on a resampled belief.
"""

from __future__ import annotations

import math

import numpy as np

# ---- scene ---------------------------------------------------------------------------------------
SHELF_X0, SHELF_X1, SHELF_Y, SHELF_TOP = 0.33, 0.795, 0.46, 0.60
BACK_THICK, BACK_TOP = 0.02, 1.0
GOAL_C = (0.15, -0.2)
GOAL_HALF = 0.10
GOAL_TOP = 0.40
FALL_Z = 0.20
LIFT = 0.01
# the drag's pushes (transition._push), fitted on MuJoCo's drag (benchmarks/fetch_push_fit.py, seeds 1-8)
PUSH_INSIDE = 1.93    # a hit object falls when its centre of mass is nearer the shelf front than
PUSH_CLEAR = 0.50     # PUSH_INSIDE x its depth inside the dragged corridor + PUSH_CLEAR x the lateral
PUSH_AWAY = 0.114     # shift that clears it - PUSH_AWAY x the angle (rad) by which the contact normal
PUSH_REACH = 0.157    # turns it away from the corridor + PUSH_REACH (metres) - PUSH_ROUND for a
PUSH_ROUND = 0.020    # cylinder (it turns about its axis instead of being carried); else it is turned aside:
PUSH_X, PUSH_X0 = 1.34, 0.0   # pushed along -x by PUSH_X x that shift - PUSH_X0 (at least 0),
PUSH_Y = 0.81         # aside by PUSH_Y x it,
PUSH_TURN = 8.0       # and turned away from the corridor by PUSH_TURN radians per metre of it

# ---- task ----------------------------------------------------------------------------------------
R_SUCCESS, R_FAILURE, R_STEP = 100.0, -100.0, -1.0
HORIZON = 8
TARGET_REGION = ((0.6, 0.1), (0.0, 0.15))      # (centre, half range) in x and y (reference)
OCCLUDER_REGION = ((0.5, 0.05), (0.0, 0.10))
YAW_HALF = math.pi / 2
MIN_GAP = 0.01
PLACE_SHELF = ((0.55, 0.15), (0.0, 0.25))     # PLACE samples: 80 % here, 20 % in the goal square
PLACE_GOAL_SHARE = 0.2
DYAW_HALF = math.pi   # PLACE turns the held object by at most this (reference: +-pi)

# ---- layouts -------------------------------------------------------------------------------------
BOX, CYLINDER, LSHAPE = 0, 1, 2
OBJ_FIELDS = ("x", "y", "yaw", "family", "p1", "p2", "p3", "p4", "fallen")
X, Y, YAW, FAM, P1, P2, P3, P4, FALLEN = range(9)
FIELDS_PER_OBJECT = len(OBJ_FIELDS)
GLOBAL_FIELDS = ("held", "status", "failure")
RUNNING, SUCCESS, FAILURE = 0, 1, 2
FAIL_NONE, FAIL_INFEASIBLE, FAIL_FELL, FAIL_RASH, FAIL_NONTARGET_GOAL = range(5)
FAILURE_NAMES = ("none", "infeasible", "fell", "rash fetch", "non-target in goal")
PICK, PLACE = 0, 1


def state_dim(n_objects: int) -> int:
    return FIELDS_PER_OBJECT * n_objects + len(GLOBAL_FIELDS)


def n_objects_of(state_dim_: int) -> int:
    return (state_dim_ - len(GLOBAL_FIELDS)) // FIELDS_PER_OBJECT


def objects(S: np.ndarray) -> np.ndarray:
    """(..., n, FIELDS_PER_OBJECT) view of the object block of states (..., D)."""
    n = n_objects_of(S.shape[-1])
    return S[..., : FIELDS_PER_OBJECT * n].reshape(S.shape[:-1] + (n, FIELDS_PER_OBJECT))


def global_fields(S: np.ndarray) -> np.ndarray:
    """(..., 3) view of the global fields of states (..., D): held, status, failure."""
    return S[..., -len(GLOBAL_FIELDS):]


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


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


def uniform_in(rng: np.random.Generator, region, shape) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) uniform in a region ((x centre, x half range), (y centre, y half range))."""
    (xc, xh), (yc, yh) = region
    return xc + xh * rng.uniform(-1, 1, shape), yc + yh * rng.uniform(-1, 1, shape)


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
